"""bge.teacher: a state policy improved by one-step rollouts in scratch physics, its use as
bge-distill's labeller (--teacher-rollouts), and the research probes over it
(research.rollouts, research.state_dagger)."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from tests.python.conftest import ROOT

from bge import teacher
from bge._bge import NativeVectorEnv

LEVEL = str(ROOT / "levels/exp3.ron")


@pytest.fixture(scope="module")
def policy():
    """A small, untrained state policy of exp3's state vector (its choices and critic are
    arbitrary but fixed: what the accounting is checked against)."""
    from stable_baselines3 import PPO
    from bge.sb3 import BgeVecEnv

    torch.manual_seed(0)
    env = BgeVecEnv(1, LEVEL, obs_type="state", curriculum="final")
    model = PPO("MlpPolicy", env, policy_kwargs={"net_arch": dict(pi=[16], vf=[16])}, device="cpu", seed=0)
    model.policy.set_training_mode(False)
    return model.policy


def states_and_snapshots(n, seed):
    vec = NativeVectorEnv(n, LEVEL, None, "final", 1, "next_step")
    vec.set_pixels(False)
    vec.reset(seed)
    for _ in range(3):  # a few steps in, so the bodies move
        vec.step(np.zeros(n, np.int64))
    return np.asarray(vec.states()).copy(), vec.snapshots()


def test_a_rollout_value_is_the_discounted_scaled_return_plus_the_critic(policy):
    """q[s, a] is what a hand-played rollout gives: action a, then the policy's greedy
    choices, rewards times the scale discounted by gamma, the critic at the end (none after
    a terminal step)."""
    horizon, gamma, scale = 6, 0.9, 0.01
    imp = teacher.RolloutImprover(policy, LEVEL, horizon=horizon, gamma=gamma, reward_scale=scale, batch=3,
                                   threads=1)
    _, snaps = states_and_snapshots(5, seed=11)
    q = imp.q_values(snaps)  # 5 states in batches of 3: a partial last batch too
    assert q.shape == (5, 4) and np.isfinite(q).all()
    ref = NativeVectorEnv(1, LEVEL, None, "final", 1, "next_step")
    ref.set_pixels(False)
    ref.reset(0)
    _, rew, term, trunc, _ = ref.buffers()
    for i, row in enumerate(snaps):
        for a in range(4):
            ref.restore(0, row)
            total, disc, act, done = 0.0, 1.0, a, False
            for _ in range(horizon):
                ref.step(np.array([act], np.int64))
                total += disc * scale * float(rew[0])
                disc *= gamma
                if term[0] or trunc[0]:
                    done = True
                    break
                act = int(imp.act(ref.states())[0][0])
            if not done:
                total += disc * float(imp.value(ref.states())[0])
            assert q[i, a] == pytest.approx(total, rel=1e-5, abs=1e-6), (i, a)
    # The same states again: the same values (the scratch physics is deterministic).
    assert np.array_equal(imp.q_values(snaps), q)


def test_the_policy_is_kept_unless_another_action_is_clearly_better(policy):
    states, snaps = states_and_snapshots(4, seed=5)
    base = teacher.RolloutImprover(policy, LEVEL, horizon=4, batch=4, threads=1)
    own = base.act(states)[0]
    q = base.q_values(snaps)
    keep, _ = teacher.RolloutImprover(policy, LEVEL, horizon=4, margin=np.inf, batch=4, threads=1).improve(snaps, states)
    assert np.array_equal(keep, own)
    greedy = teacher.RolloutImprover(policy, LEVEL, horizon=4, margin=-np.inf, batch=4, threads=1)
    best, probs = greedy.improve(snaps, states)
    assert np.array_equal(best, q.argmax(1)) and probs.shape == (4, 4)
    assert greedy.decisions == 4 and greedy.deviations == int((best != own).sum())
    with pytest.raises(ValueError, match="horizon"):
        teacher.RolloutImprover(policy, LEVEL, horizon=0)


@pytest.mark.research
def test_closed_loop_play_reports_rates_and_the_cli_refuses_a_bad_teacher(tmp_path):
    out = tmp_path / "play.json"
    r = subprocess.run([sys.executable, "-m", "research.rollouts", "--level", "exp3", "--teacher",
                        "models/teachers/exp3_state_teacher.zip", "--horizon", "2", "--episodes", "3", "--envs", "2",
                        "--threads", "1", "--json", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["episodes"] == 3 and res["decisions"] > 0
    assert res["success_rate"] + res["failure_rate"] + res["truncation_rate"] == pytest.approx(1.0)
    bad = tmp_path / "teacher.zip"
    bad.write_bytes(b"not a zip")
    r = subprocess.run([sys.executable, "-m", "research.rollouts", "--level", "exp3", "--teacher", str(bad), "--episodes", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and str(bad) in r.stderr and "not an SB3 PPO or A2C model" in r.stderr, r.stderr


def test_distill_labels_with_the_rollout_improved_teacher(tmp_path):
    """distill.py --teacher-rollouts: a pixel student trained on the improved choices of
    the committed exp3 state teacher; the option needs a state teacher."""
    out = tmp_path / "student"
    cmd = [sys.executable, "-m", "bge.distill", "--level", "levels/exp3.ron", "--out", str(out),
           "--teacher", "models/teachers/exp3_state_teacher.zip", "--teacher-rollouts", "3", "--rounds", "1",
           "--bc-steps", "32", "--dagger-steps", "32", "--epochs", "1", "--n-envs", "4", "--batch-size", "16",
           "--eval-episodes", "0", "--final-episodes", "0", "--torch-threads", "1"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    hp = json.loads((out / "config.json").read_text())["hyperparameters"]
    assert hp["teacher_rollouts"] == 3 and "improved by 3-step rollouts" in hp["teacher"]
    assert len(list(csv.DictReader((out / "rounds.csv").open()))) == 2
    assert (out / "model.onnx").exists()
    r = subprocess.run([sys.executable, "-m", "bge.distill", "--level", "levels/exp3.ron", "--out", str(tmp_path / "x"),
                        "--teacher-rollouts", "3", "--rounds", "0", "--bc-steps", "8"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and "--teacher-rollouts improves a state teacher" in r.stderr, r.stderr


@pytest.mark.research
def test_state_dagger_distils_the_rollout_improved_teacher_back_into_a_state_policy(tmp_path):
    """state_dagger.py --teacher: the student starts as the teacher and learns the improved
    choices (one step of approximate policy iteration); a horizon below 1 is refused."""
    out = tmp_path / "api"
    cmd = [sys.executable, "-m", "research.state_dagger", "--level", "exp3", "--out", str(out), "--teacher",
           "models/teachers/exp3_state_teacher.zip", "--horizon", "3", "--rounds", "1", "--bc-states", "32",
           "--round-states", "32", "--envs", "4", "--epochs", "1", "--eval-episodes", "2", "--threads", "1"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rounds = json.loads((out / "rounds.json").read_text())["rounds"]
    assert [x["round"] for x in rounds] == [0, 1] and rounds[-1]["states"] >= 64
    assert (out / "model.zip").exists()
    with np.load(out / "data.npz") as f:
        assert set(np.unique(f["labels"])) <= {0, 1, 2, 3}
    r = subprocess.run(cmd[:-2] + ["--horizon", "0"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "--horizon must be at least 1" in r.stderr, r.stderr
    bad = tmp_path / "teacher.zip"
    bad.write_bytes(b"not a zip")
    r = subprocess.run([sys.executable, "-m", "research.state_dagger", "--level", "exp3", "--out", str(tmp_path / "x"),
                        "--teacher", str(bad)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and str(bad) in r.stderr and "not an SB3 PPO or A2C model" in r.stderr, r.stderr
