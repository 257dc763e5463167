#!/usr/bin/env bash
# The test command: builds everything with one profile (release), sharing one cargo target
# dir (tools/env.sh), then runs the Rust tests (on ONNX Runtime, the onnxruntime wheel's
# library: the default backend) and the Python tests against the freshly built wheel.
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/env.sh

# System packages (Xvfb and lavapipe for the window tests, python3-venv): installed when
# missing, or the one command that would install them is printed.
bash tools/system-deps.sh

venv=$(bash tools/venv.sh py tools/requirements.txt)
py="$venv/bin/python"
ort=$(ls "$venv"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* 2>/dev/null | head -n 1 || true)
if [ -z "$ort" ]; then
    echo "test.sh: the onnxruntime wheel in $venv has no libonnxruntime.so" >&2
    exit 1
fi
export BGE_ORT_DYLIB="$ort" ORT_DYLIB_PATH="$ort"

echo "== cargo build (release, features: ${BGE_FEATURES:-none})"
cargo build --release --locked --features "$BGE_FEATURES" --bin bge
echo "== cargo test (release, features: ${BGE_FEATURES:-none})"
# The window tests open real windows under Xvfb; Mesa's lavapipe draws them.
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$BGE_CACHE/xdg}
mkdir -p "$XDG_RUNTIME_DIR" && chmod 700 "$XDG_RUNTIME_DIR"
cargo test --release --locked --features "$BGE_FEATURES"

echo "== the Python wheel (maturin, same target dir and profile)"
wheels="$BGE_CACHE/wheels"
rm -f "$wheels"/bge-*.whl "$wheels"/bge_gripper-*.whl
"$venv/bin/maturin" build --release --locked --features "python${BGE_FEATURES:+,$BGE_FEATURES}" -i "$py" --out "$wheels"
# The distribution was called "bge" before it became "bge-gripper" (the same import name):
# an old install would own the same files.
"$py" -m pip uninstall --disable-pip-version-check -q -y bge 2>/dev/null || true
"$py" -m pip install --disable-pip-version-check -q --force-reinstall --no-deps "$wheels"/bge_gripper-*.whl
echo "== pytest (the product's tests, the research probes' and the fresh-venv install: -m \"\")"
export BGE_BIN BGE_WHEEL_DIR="$wheels"
"$py" -m pytest -q -m "" tests/python research/tests
