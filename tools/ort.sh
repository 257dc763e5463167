#!/usr/bin/env bash
# Usage: bash tools/ort.sh   prints the path of an ONNX Runtime library (libonnxruntime.so)
# for ORT_DYLIB_PATH, the engine's default inference backend, fetching it when missing.
# It is the onnxruntime wheel's own library, at the version tools/requirements.txt pins, in a
# small venv of its own (${BGE_CACHE:-$HOME/.cache/bge}/venv-ort, about 20 MB, made by
# tools/venv.sh --no-deps): the main job needs neither torch nor the test venv. Progress goes
# to stderr.
set -euo pipefail
cd "$(dirname "$0")/.."
pin=$(grep -E '^onnxruntime==' tools/requirements.txt | head -n 1)
if [ -z "$pin" ]; then
    echo "ort.sh: tools/requirements.txt pins no onnxruntime" >&2
    exit 2
fi
cache=${BGE_CACHE:-$HOME/.cache/bge}
mkdir -p "$cache"
req="$cache/ort-requirements.txt"
# Rewritten only when the pin changes, so venv.sh's stamp keeps the venv.
if [ ! -f "$req" ] || [ "$(cat "$req")" != "$pin" ]; then
    echo "$pin" > "$req.tmp" && mv "$req.tmp" "$req"
fi
venv=$(bash tools/venv.sh --no-deps ort "$req")
lib=$(ls "$venv"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* 2>/dev/null | head -n 1 || true)
if [ -z "$lib" ]; then
    echo "ort.sh: $pin installed no onnxruntime/capi/libonnxruntime.so.* in $venv" >&2
    exit 1
fi
echo "$lib"
