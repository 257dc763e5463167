"""A short SB3 PPO run trains on the binding and exports a model that `bge eval` runs."""

import json
import subprocess
import sys

from conftest import ROOT, run_bge


def test_short_ppo_run_trains_exports_and_evaluates(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable, "tools/train.py", "--algo", "ppo", "--level", "levels/exp2.ron",
        "--timesteps", "1024", "--n-envs", "2", "--hp", "n_steps=256", "--hp", "n_epochs=1",
        "--eval-every", "512", "--eval-episodes", "2", "--checkpoint-every", "512",
        "--device", "cpu", "--torch-threads", "1", "--out", str(out),
    ]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rows = (out / "eval.csv").read_text().strip().splitlines()
    assert rows[0].startswith("timesteps,") and len(rows) >= 2
    run = json.loads((out / "run.json").read_text())
    assert run["algo"] == "ppo"
    model = out / "best.onnx"
    assert model.exists()
    info = run_bge("model", "info", model, "--level", "levels/exp2.ron")
    assert info.returncode == 0, info.stderr
    assert "bge.level = exp2" in info.stdout
    r = run_bge("eval", "levels/exp2.ron", "--policy", model, "--episodes", "3", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    assert "| metric | best | random |" in r.stdout
