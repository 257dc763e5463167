#!/usr/bin/env bash
# Usage: bash tools/ort.sh   prints the path of an ONNX Runtime library (libonnxruntime.so)
# for ORT_DYLIB_PATH, the engine's default inference backend, fetching it when missing.
# It is the onnxruntime wheel's own library, at the version tools/requirements.txt pins, in a
# small venv of its own (${BGE_CACHE:-$HOME/.cache/bge}/venv-ort, about 20 MB, pip install
# --no-deps): the main job needs neither torch nor the test venv. Progress goes to stderr.
set -euo pipefail
cd "$(dirname "$0")/.."
pin=$(grep -E '^onnxruntime==' tools/requirements.txt | head -n 1)
if [ -z "$pin" ]; then
    echo "ort.sh: tools/requirements.txt pins no onnxruntime" >&2
    exit 2
fi
cache=${BGE_CACHE:-$HOME/.cache/bge}
venv="$cache/venv-ort"
stamp="$venv/.bge-onnxruntime"
find_lib() { ls "$venv"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* 2>/dev/null | head -n 1; }
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$pin" ] && lib=$(find_lib) && [ -n "$lib" ]; then
    echo "$lib"
    exit 0
fi
py=${PYTHON:-}
if [ -z "$py" ]; then
    if command -v python3.11 >/dev/null 2>&1; then py=python3.11; else py=python3; fi
fi
mkdir -p "$cache"
if [ ! -x "$venv/bin/python" ]; then
    echo "ort.sh: creating $venv with $py" >&2
    "$py" -m venv "$venv" >&2
fi
rm -f "$stamp"
echo "ort.sh: installing $pin (its library only) into $venv" >&2
"$venv/bin/python" -m pip install --disable-pip-version-check -q --no-deps "$pin" >&2
lib=$(find_lib)
if [ -z "$lib" ]; then
    echo "ort.sh: $pin installed no onnxruntime/capi/libonnxruntime.so.*" >&2
    exit 1
fi
echo "$pin" > "$stamp"
echo "$lib"
