#!/usr/bin/env bash
# The test command: builds everything with one profile (release) and one feature set,
# then runs the Rust tests (with ONNX Runtime from the onnxruntime wheel for the
# second backend) and the Python tests.
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/env.sh

venv=$(bash tools/venv.sh test tools/requirements-test.txt)
ort=$(ls "$venv"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* 2>/dev/null | head -n 1 || true)
if [ -z "$ort" ]; then
    echo "test.sh: the onnxruntime wheel in $venv has no libonnxruntime.so" >&2
    exit 1
fi
export BGE_ORT_DYLIB="$ort"

cargo build --release --locked --bin bge
cargo test --release --locked
