"""A short SB3 PPO run trains on the binding and exports a model that `bge eval` runs."""

import json
import subprocess
import sys

from tests.python.conftest import ROOT, run_bge


def test_short_ppo_run_trains_exports_and_evaluates(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "bge.train", "--algo", "ppo", "--level", "levels/exp2.ron",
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
    r = subprocess.run([sys.executable, "-m", "bge.cards", str(out), "exp2-ppo-test", "--episodes", "5",
                        "--models-dir", str(models)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    card = (models / "exp2-ppo-test.md").read_text()
    assert (models / "exp2-ppo-test.onnx").exists()
    for needle in ("**Level:** `levels/exp2.ron`", "**Algorithm:** PPO", "**Timesteps:**", "| n_steps | 256 |",
                   "| metric | exp2-ppo-test | expert | random |", "| success rate |", "bge eval levels/exp2.ron"):
        assert needle in card, (needle, card)


def test_short_finetune_run_improves_in_place_and_exports(tmp_path):
    """bge-finetune from the shipped exp3 student: PPO updates change the actor's
    head but not its frozen convolutions, the best network is exported to the contract
    (bge eval runs it), the facts for the card are written, and --resume continues."""
    import numpy as np
    import onnx
    from onnx import numpy_helper

    out = tmp_path / "ft"
    base = [sys.executable, "-m", "bge.finetune", "--level", "levels/exp3.ron",
            "--teacher", "models/teachers/exp3_state_teacher.zip", "--out", str(out), "--n-envs", "8",
            "--n-steps", "32", "--epochs", "1", "--minibatch", "128", "--eval-every", "256",
            "--eval-episodes", "2", "--temperature", "0.5", "--torch-threads", "1", "--threads", "1"]
    r = subprocess.run(base + ["--init-from", "models/exp3_distilled.onnx", "--steps", "512"], cwd=ROOT,
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rows = (out / "progress.csv").read_text().strip().splitlines()
    assert rows[0].startswith("steps,") and len(rows) == 3, rows
    assert len((out / "evals.csv").read_text().strip().splitlines()) == 3  # header + 2 evaluations
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["level"] == "exp3" and cfg["hyperparameters"]["temperature"] == 0.5
    # bf16 autocast follows the CPU unless told, as in distill.py (emulated bf16 is 13x slower).
    from bge.distill import cpu_has_bf16
    assert cfg["hyperparameters"]["bf16"] is cpu_has_bf16()
    assert f"bf16 autocast {'on' if cpu_has_bf16() else 'off'} (the CPU" in r.stdout + r.stderr

    def weights(p):
        return {i.name: numpy_helper.to_array(i) for i in onnx.load(str(p)).graph.initializer}

    before, after = weights(ROOT / "models/exp3_distilled.onnx"), weights(out / "best.onnx")
    conv = next(k for k in before if k.endswith("cnn.0.weight"))
    conv_after = next(k for k in after if k.endswith("cnn.0.weight"))
    np.testing.assert_array_equal(before[conv], after[conv_after])
    head = "policy.action_net.weight"
    assert not np.array_equal(before[head], after[head])
    r = run_bge("eval", "levels/exp3.ron", "--policy", out / "best.onnx", "--episodes", "2", "--no-baseline")
    assert r.returncode == 0, r.stderr
    # --resume continues from the run's own model and step count, with the run's settings
    # (the teacher, the sizes, the temperature) when the flags are left out.
    resume = [sys.executable, "-m", "bge.finetune", "--level", "levels/exp3.ron", "--out", str(out), "--resume",
              "--steps", "768", "--torch-threads", "1", "--threads", "1"]
    r = subprocess.run(resume, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "resumed" in r.stdout and "at 512 steps" in r.stdout, r.stdout
    assert (out / "progress.csv").read_text().strip().splitlines()[-1].startswith("768,")
    hp = json.loads((out / "config.json").read_text())["hyperparameters"]
    assert (hp["temperature"], hp["n_envs"], hp["n_steps"], hp["eval_episodes"]) == (0.5, 8, 32, 2), hp
    assert hp["teacher"] == "models/teachers/exp3_state_teacher.zip", hp


def test_finetune_trains_the_trunk_under_bf16(tmp_path):
    """finetune.py --train-trunk --bf16: the convolutions learn too (their weights change),
    the export still follows the contract, and the run records both settings."""
    import numpy as np
    import onnx
    from onnx import numpy_helper

    out = tmp_path / "ft"
    cmd = [sys.executable, "-m", "bge.finetune", "--level", "levels/exp3.ron", "--init-from", "models/exp3_distilled.onnx",
           "--teacher", "models/teachers/exp3_state_teacher.zip", "--out", str(out), "--n-envs", "8",
           "--n-steps", "32", "--epochs", "1", "--minibatch", "128", "--steps", "256", "--eval-every", "256",
           "--eval-episodes", "2", "--lr", "1e-3", "--train-trunk", "--bf16", "--torch-threads", "1", "--threads", "1"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    hp = json.loads((out / "config.json").read_text())["hyperparameters"]
    assert hp["train_trunk"] is True and hp["bf16"] is True, hp

    def conv(p):
        w = {i.name: numpy_helper.to_array(i) for i in onnx.load(str(p)).graph.initializer}
        return w[next(k for k in w if k.endswith("cnn.0.weight"))]

    assert not np.array_equal(conv(ROOT / "models/exp3_distilled.onnx"), conv(out / "best.onnx"))
    r = run_bge("model", "info", out / "best.onnx")
    assert r.returncode == 0, r.stderr


def test_training_reward_terms_cost_steps_and_failures_only(tmp_path):
    """train.py's --step-cost and --failure-cost change the training rewards only: every step
    pays the step cost, a step that ends its episode in failure (not success, not truncation)
    pays the failure cost too, and the result is scaled; the episode statistics (VecMonitor,
    inside the wrapper) keep the level's own rewards."""
    import numpy as np
    from bge import train
    from stable_baselines3.common.vec_env import VecEnv

    class Fixed(VecEnv):
        def __init__(self):
            import gymnasium as gym
            super().__init__(4, gym.spaces.Box(0, 1, (1,)), gym.spaces.Discrete(4))

        def reset(self):
            return np.zeros((4, 1), np.float32)

        def step_async(self, actions):
            pass

        def step_wait(self):
            rew = np.array([1.0, 100.0, -100.0, 5.0], np.float32)
            done = np.array([False, True, True, True])
            infos = [{}, {"is_success": True}, {"is_success": False},
                     {"is_success": False, "TimeLimit.truncated": True}]
            return self.reset(), rew, done, infos

        def close(self): pass
        def get_attr(self, *a, **k): return [None] * 4
        def set_attr(self, *a, **k): pass
        def env_method(self, *a, **k): return [None] * 4
        def env_is_wrapped(self, *a, **k): return [False] * 4

    venv = train.shape_rewards(Fixed(), 0.5, step_cost=0.2, failure_cost=50.0)
    venv.reset()
    _, rew, _, _ = venv.step(np.zeros(4, np.int64))
    assert np.allclose(rew, [(1.0 - 0.2) * 0.5, (100.0 - 0.2) * 0.5, (-100.0 - 0.2 - 50.0) * 0.5, (5.0 - 0.2) * 0.5])
    assert train.shape_rewards(Fixed(), 1.0).__class__.__name__ == "Fixed"
    r = subprocess.run([sys.executable, "-m", "bge.train", "--level", "levels/exp2.ron", "--out", str(tmp_path / "x"),
                        "--failure-cost", "-1"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode != 0 and "--failure-cost -1.0 must be a number >= 0" in r.stderr


def test_convert_model_reexports_a_student_for_another_level_and_the_dqn_contract(tmp_path):
    """bge-convert: the shipped exp3 student as exp6's and as a DQN-contract
    model, checked by `bge model info`; a file that is no ONNX model is refused, naming it."""
    for args, algo, level in ((["--level", "exp6"], "ppo", "exp6"), (["--algo", "dqn"], "dqn", "exp3")):
        out = tmp_path / f"{algo}-{level}.onnx"
        r = subprocess.run([sys.executable, "-m", "bge.convert", "models/exp3_distilled.onnx", str(out), *args,
                            "--check", "16"], cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        assert "the same greedy actions" in r.stdout
        info = run_bge("model", "info", out, "--level", f"levels/{level}.ron")
        assert info.returncode == 0, info.stderr
        assert f"bge.level = {level}" in info.stdout and f"bge.algo = {algo}" in info.stdout, info.stdout
        assert not list(tmp_path.glob("*.part*"))
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x00junk")
    r = subprocess.run([sys.executable, "-m", "bge.convert", str(bad), str(tmp_path / "o.onnx")], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and str(bad) in r.stderr and "not an ONNX model" in r.stderr, r.stderr
    assert not (tmp_path / "o.onnx").exists()
