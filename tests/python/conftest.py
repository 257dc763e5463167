import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _in_repo_root(monkeypatch):
    monkeypatch.chdir(ROOT)


def bge_bin() -> str:
    target = os.environ.get("CARGO_TARGET_DIR", os.path.expanduser("~/.cache/bge/target"))
    path = os.environ.get("BGE_BIN", os.path.join(target, "release", "bge"))
    if not os.path.exists(path):
        pytest.fail(f"the bge binary is not built at {path} (tools/test.sh builds it)")
    return path


def run_bge(*args, **kwargs):
    return subprocess.run([bge_bin(), *map(str, args)], cwd=ROOT, capture_output=True, text=True, **kwargs)
