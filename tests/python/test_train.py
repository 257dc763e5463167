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
    assert "| metric | best | expert | random |" in r.stdout
    # The model card: the model copied beside it, the evaluation table, the commands.
    models = tmp_path / "models"
    r = subprocess.run([sys.executable, "tools/model_card.py", str(out), "exp2-ppo-test", "--episodes", "5",
                        "--models-dir", str(models)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    card = (models / "exp2-ppo-test.md").read_text()
    assert (models / "exp2-ppo-test.onnx").exists()
    for needle in ("**Level:** `levels/exp2.ron`", "**Algorithm:** PPO", "**Timesteps:**", "| n_steps | 256 |",
                   "| metric | exp2-ppo-test | expert | random |", "| success rate |", "bge eval levels/exp2.ron"):
        assert needle in card, (needle, card)
