#!/usr/bin/env bash
# Usage: bash tools/run.sh ARGS...   builds the release binary if needed, then runs `bge ARGS...`.
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/env.sh
cargo build --release --locked --features "$BGE_FEATURES" --bin bge >&2
exec "$BGE_BIN" "$@"
