"""tools/repair.py: a pixel student's cycles found and labelled by rollouts of the student
itself."""

import csv
import json
import subprocess
import sys

import numpy as np
import torch

from conftest import ROOT, run_bge

sys.path.insert(0, str(ROOT / "tools"))
import distill  # noqa: E402
import repair  # noqa: E402

import bge  # noqa: E402

LEVEL = ROOT / "levels/exp3.ron"


def student():
    torch.set_num_threads(1)
    model, _env = distill.make_student("ppo", LEVEL, {}, 1e-4, 0)
    distill.init_student(model, "ppo", ROOT / "models/exp3_distilled.onnx")
    return model


def test_self_rollouts_score_each_first_action_as_the_student_would_play_it():
    """SelfRollouts: each first action (once, and held for three steps), then the student
    greedily on the observed stack carried forward, scored by the outcome or the goal's
    distance to the target at the horizon; the same as playing it out by hand."""
    model = student()

    def act(obs):
        return distill.act_student("ppo", model, obs, False)

    vec = bge.NativeVectorEnv(1, str(LEVEL), None, "final", 1, "next_step")
    obs, _r, term, _tr, _ = vec.buffers()
    vec.reset(11)
    for _ in range(5):
        vec.step(act(obs))
    snap, stack = vec.snapshots()[:1].copy(), obs[:1].copy()
    horizon = 6
    got = repair.SelfRollouts(str(LEVEL), {}, horizon, 2, 1, 1).scores(act, snap, stack)
    assert got.shape == (1, 4)
    by_hand = np.full(4, -np.inf)
    for a in range(4):
        for hold in repair.HOLDS:
            env = bge.NativeVectorEnv(1, str(LEVEL), None, "final", 1, "next_step")
            o, _r2, te, tr, _ = env.buffers()
            env.reset(0)
            env.restore(0, snap[0])
            mine = stack.copy()
            score, action = None, a
            for t in range(horizon):
                env.step(np.array([action]))
                if te[0] or tr[0]:
                    ok = env.successes()[0]
                    score = (repair.SUCCESS_SCORE - 100.0 * t if ok else
                             -repair.SUCCESS_SCORE + 100.0 * t if te[0] else repair.score_of(env.states())[0])
                    break
                mine = np.concatenate([mine[:, 1:], o[:, -1:]], axis=1)
                action = a if t + 1 < hold else int(act(mine)[0])
            if score is None:
                score = repair.score_of(env.states())[0]
            by_hand[a] = max(by_hand[a], score)
    np.testing.assert_allclose(got[0], by_hand, rtol=0, atol=1e-6)


def test_a_repeated_state_is_a_cycle_state():
    s = np.zeros((2, 21 + 12 * 3), np.float32)
    s[:, 3:5], s[:, 5], s[:, 17:19] = 0.5, 1.0, 0.25
    k = repair.keys_of(s)
    assert repair.same_state(k[0], k[1])
    s[1, 3] += 3.0 / 800  # the gripper 3 px away
    k = repair.keys_of(s)
    assert not repair.same_state(k[0], k[1])


def test_short_repair_run_trains_evaluates_and_exports(tmp_path):
    out = tmp_path / "fix"
    cmd = [sys.executable, "tools/repair.py", "--level", "levels/exp3.ron", "--init-from", "models/exp3_distilled.onnx",
           "--out", str(out), "--rounds", "2", "--steps", "512", "--n-envs", "8", "--horizon", "8",
           "--eval-episodes", "4", "--torch-threads", "1", "--threads", "1"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    with open(out / "rounds.csv") as f:
        rows = list(csv.DictReader(f))
    assert [x["round"] for x in rows] == ["0", "1"]
    assert int(rows[1]["samples"]) > int(rows[0]["samples"]) >= 512 - 8
    run = json.loads((out / "run.json").read_text())
    assert set(run["start"]) == {"success_rate", "failure_rate", "truncation_rate"} and run["timesteps"] == 1024
    assert (out / "model_round1.zip").is_file()
    if run["best_round"] >= 0:  # a round that beat the starting student is exported to the contract
        info = run_bge("model", "info", out / "best.onnx", "--level", "levels/exp3.ron")
        assert info.returncode == 0, info.stderr
    else:
        assert not (out / "best.onnx").exists()
    bad = subprocess.run(cmd[:cmd.index("--rounds")] + ["--rounds", "0"], cwd=ROOT, capture_output=True, text=True)
    assert bad.returncode == 2 and "--rounds must be at least 1" in bad.stderr, bad.stderr
