"""A user's install: the built wheel with its [train] extra, into a fresh venv outside the
repository (not the project's venv), then Gymnasium's env checker, make_vec and a short
bge-train run there, from a directory that is not the repository. tools/test.sh builds the
wheel into $BGE_WHEEL_DIR and runs this (marker `install`); pip's cache makes the [train]
dependencies local where it caches them (this machine's pip caches nothing: the cold install
of torch and its CUDA libraries took 6 min and 6.0 GB on 2026-12-25). The time and the disk it
took are printed. BGE_INSTALL_DEPS=reuse makes the fresh venv see the running venv's packages
(a .pth file after its own site-packages), so pip installs the wheel alone (--no-deps) with
its entry points and downloads nothing: the same checks in seconds, without testing the dependency download."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.install

CHECK = """
import sys
import gymnasium as gym
import numpy as np
import bge
assert "torch" not in sys.modules, "import bge imported torch"
from gymnasium.utils.env_checker import check_env
env = gym.make(bge.ENV_ID, level="exp3")
check_env(env.unwrapped)
v = gym.make_vec(bge.ENV_ID, num_envs=4, level="exp2")
obs, _ = v.reset(seed=0)
obs, rew, term, trunc, _ = v.step(np.zeros(4, np.int64))
assert obs.shape == (4, 4, 84, 84) and v.unwrapped.config["max_timesteps"] == bge.DEFAULT_MAX_TIMESTEPS
print("ok", bge.__file__)
"""


def built_wheel() -> Path:
    d = os.environ.get("BGE_WHEEL_DIR")
    if not d:
        pytest.fail("BGE_WHEEL_DIR is not set: tools/test.sh builds the wheel there and sets it")
    found = sorted(Path(d).glob("bge_gripper-*.whl"))
    if len(found) != 1:
        pytest.fail(f"{d}: expected one bge_gripper wheel, found {[p.name for p in found]}")
    return found[0]


def disk_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink()) / 2 ** 20


def fresh_venv(tmp_path: Path, mode: str) -> tuple[Path, Path, dict]:
    """A venv outside the repository made from the project venv's base Python (not its
    packages), a work folder beside it, and the environment to run them with. mode "reuse"
    makes the venv see the running venv's packages (a .pth file after its own site-packages)."""
    venv, work = tmp_path / "venv", tmp_path / "work"
    work.mkdir()
    root = Path(__file__).resolve().parents[2]
    assert root not in venv.parents and root not in work.parents
    base = getattr(sys, "_base_executable", sys.executable)
    subprocess.run([base, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    if mode not in ("full", "reuse"):
        pytest.fail(f"BGE_INSTALL_DEPS={mode!r}: expected full or reuse")
    if mode == "reuse":
        import sysconfig

        site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                   check=True, capture_output=True, text=True).stdout.strip())
        (site / "zz_reuse_parent_venv.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    return venv, work, env


def check_and_train(venv: Path, work: Path, env: dict) -> float:
    """check_env and make_vec in the venv, then a short bge-train run from outside the repository;
    returns bge-train's seconds."""
    py, bindir = venv / "bin" / "python", venv / "bin"
    r = subprocess.run([str(py), "-c", CHECK], cwd=work, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and r.stdout.startswith("ok " + str(venv)), r.stdout + r.stderr
    t1 = time.monotonic()
    r = subprocess.run([str(bindir / "bge-train"), "--level", "exp2", "--timesteps", "256", "--n-envs", "2",
                        "--hp", "n_steps=64", "--hp", "batch_size=64", "--hp", "n_epochs=1", "--eval-every", "128",
                        "--eval-episodes", "2", "--eval-envs", "2", "--torch-threads", "1", "--verbose", "0",
                        "--out", "run"], cwd=work, env=env, capture_output=True, text=True, timeout=1800)
    train_s = time.monotonic() - t1
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    run = json.loads((work / "run" / "run.json").read_text())
    assert run["status"] == "finished" and run["timesteps"] >= 256 and run["export"]["ok"], run
    assert (work / "run" / "best.onnx").is_file()
    assert len((work / "run" / "eval.csv").read_text().strip().splitlines()) >= 3  # header + 2 evaluations
    return train_s


def test_a_fresh_venv_installs_the_wheel_with_train_and_runs_check_env_make_vec_and_bge_train(tmp_path, capsys):
    wheel = built_wheel()
    mode = os.environ.get("BGE_INSTALL_DEPS", "full")
    venv, work, env = fresh_venv(tmp_path, mode)
    py = venv / "bin" / "python"
    t0 = time.monotonic()
    # reuse: the parent venv holds a bge-gripper of the same version, so pip is told to install
    # this wheel anyway, and nothing else.
    extra = ["--no-deps", "--force-reinstall"] if mode == "reuse" else []
    r = subprocess.run([str(py), "-m", "pip", "install", "--disable-pip-version-check", "-q", *extra, f"{wheel}[train]"],
                       cwd=work, env=env, capture_output=True, text=True, timeout=3600)
    install_s = time.monotonic() - t0
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    train_s = check_and_train(venv, work, env)
    with capsys.disabled():
        print(f"\n[install] fresh venv ({mode}) + {wheel.name}[train]: {install_s:.0f} s, {disk_mb(venv):.0f} MiB; "
              f"bge-train 256 steps: {train_s:.0f} s")
    shutil.rmtree(venv, ignore_errors=True)


def test_a_fresh_venv_installs_from_the_clone_and_runs_check_env_make_vec_and_bge_train(tmp_path, capsys):
    # `pip install .` from the repository: pip builds the wheel with maturin (pyproject.toml's
    # features are the test build's, and CARGO_TARGET_DIR is the test build's target dir, so
    # cargo reuses it). The dependencies are the running venv's (the wheel test above checks
    # their download), so this tests the build from source and the entry points.
    root = Path(__file__).resolve().parents[2]
    venv, work, env = fresh_venv(tmp_path, "reuse")
    py = venv / "bin" / "python"
    t0 = time.monotonic()
    r = subprocess.run([str(py), "-m", "pip", "install", "--disable-pip-version-check", "-q", "--no-deps",
                        "--force-reinstall", str(root)], cwd=work, env=env, capture_output=True, text=True, timeout=3600)
    install_s = time.monotonic() - t0
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    train_s = check_and_train(venv, work, env)
    with capsys.disabled():
        print(f"\n[install] fresh venv + pip install {root} (maturin): {install_s:.0f} s; bge-train 256 steps: {train_s:.0f} s")
    shutil.rmtree(venv, ignore_errors=True)
