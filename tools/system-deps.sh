#!/usr/bin/env bash
# Installs the system packages the tests need when they are missing (Debian/Ubuntu):
# Python's venv, and for the window tests Xvfb with Mesa's software Vulkan (lavapipe).
# Without root or apt it stops at once and prints the one command that would install them.
set -euo pipefail
need=()
command -v python3 >/dev/null || need+=(python3)
python3 -c 'import venv, ensurepip' 2>/dev/null || need+=(python3-venv)
for pkg in xvfb xauth mesa-vulkan-drivers libvulkan1 libx11-6 libx11-xcb1 libxcursor1 libxi6 libxrandr2 libxkbcommon-x11-0; do
    dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
[ ${#need[@]} -eq 0 ] && exit 0
cmd="apt-get update -q && apt-get install -y -q ${need[*]}"
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null; then
    echo "system-deps.sh: missing system packages: ${need[*]}" >&2
    echo "system-deps.sh: install them with: sudo sh -c '$cmd'" >&2
    exit 1
fi
echo "system-deps.sh: installing ${need[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
sh -c "$cmd" >&2
