#!/usr/bin/env bash
# Usage: bash tools/venv.sh [--no-deps] NAME REQFILE
# Creates (or updates) the virtualenv ${BGE_CACHE:-$HOME/.cache/bge}/venv-NAME from REQFILE
# (with --no-deps: the packages REQFILE names and none of their dependencies).
# The install runs only when REQFILE's sha256 differs from the stamp kept inside the venv,
# so calling it again is cheap. Prints the venv path on stdout (progress goes to stderr).
# Env: PYTHON (default python3.11, else python3) picks the interpreter.
set -euo pipefail

nodeps=()
if [ "${1:-}" = "--no-deps" ]; then
    nodeps=(--no-deps)
    shift
fi
if [ "$#" -ne 2 ]; then
    echo "usage: $0 [--no-deps] NAME REQFILE" >&2
    exit 2
fi
name=$1
req=$2
if [ ! -f "$req" ]; then
    echo "venv.sh: requirements file not found: $req" >&2
    exit 2
fi

cache=${BGE_CACHE:-$HOME/.cache/bge}
venv="$cache/venv-$name"
stamp="$venv/.bge-requirements.sha256"
# The stamp covers the mode too: a --no-deps venv is not the full one.
want=$( (if [ "${#nodeps[@]}" -gt 0 ]; then echo "--no-deps"; fi; cat "$req") | sha256sum | cut -d' ' -f1)

if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && [ -x "$venv/bin/python" ]; then
    echo "$venv"
    exit 0
fi

py=${PYTHON:-}
if [ -z "$py" ]; then
    if command -v python3.11 >/dev/null 2>&1; then py=python3.11; else py=python3; fi
fi

mkdir -p "$cache"
if [ ! -x "$venv/bin/python" ]; then
    echo "venv.sh: creating $venv with $py" >&2
    "$py" -m venv "$venv" >&2
fi
rm -f "$stamp"
echo "venv.sh: installing $req into $venv" >&2
"$venv/bin/python" -m pip install --disable-pip-version-check -q --upgrade pip >&2
"$venv/bin/python" -m pip install --disable-pip-version-check "${nodeps[@]}" -r "$req" >&2
echo "$want" > "$stamp"
echo "$venv"
