#!/usr/bin/env bash
# Usage: bash tools/run.sh ARGS...   builds the release binary if needed, then runs `bge ARGS...`.
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/env.sh
cargo build --release --locked --features "$BGE_FEATURES" --bin bge >&2
# Models run on ONNX Runtime, the onnxruntime wheel's library (fetched once, tools/ort.sh);
# ORT_DYLIB_PATH set beforehand wins (set it empty to use a `--features tract` build's tract).
if [ -z "${ORT_DYLIB_PATH+x}" ]; then
    ORT_DYLIB_PATH=$(bash tools/ort.sh)
    export ORT_DYLIB_PATH
fi
exec "$BGE_BIN" "$@"
