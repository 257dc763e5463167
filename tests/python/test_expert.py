"""State observations, expert labels, recorded demonstrations and a short distillation run."""

import csv
import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import bge
from tests.python.conftest import ROOT, run_bge


def test_obs_types_and_their_spaces():
    from gymnasium.utils.env_checker import check_env

    for obs_type in bge.OBS_TYPES:
        env = gym.make("BGE-v0", level="levels/exp3.ron", obs_type=obs_type)
        check_env(env.unwrapped)
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs), obs_type
    env = bge.GripperEnv("levels/exp3.ron", obs_type="state")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (21 + 12 * 3,) and obs.dtype == np.float32
    with pytest.raises(ValueError, match="obs_type"):
        bge.GripperEnv("levels/exp3.ron", obs_type="voxels")


def test_state_obs_gives_the_same_episode_as_pixels():
    a = bge.GripperEnv("levels/exp3.ron", obs_type="both")
    b = bge.GripperEnv("levels/exp3.ron", obs_type="state")
    oa, _ = a.reset(seed=4)
    ob, _ = b.reset(seed=4)
    np.testing.assert_array_equal(oa["state"], ob)
    for _ in range(30):
        act = a.expert_action()
        assert act == b.expert_action()
        oa, ra, ta, tra, _ = a.step(act)
        ob, rb, tb, trb, _ = b.step(act)
        np.testing.assert_array_equal(oa["state"], ob)
        assert (ra, ta, tra) == (rb, tb, trb)
        if ta or tra:
            break


def test_vector_env_states_and_expert_labels():
    vec = bge.VectorEnv(4, "levels/exp3.ron", obs_type="both")
    obs, _ = vec.reset(seed=0)
    assert obs["pixels"].shape == (4, 4, 84, 84) and obs["state"].shape == (4, 57)
    singles = [bge.GripperEnv("levels/exp3.ron") for _ in range(4)]
    for i, e in enumerate(singles):
        e.reset(seed=i)
    for _ in range(10):
        labels = vec.expert_actions()
        assert labels.shape == (4,) and labels.dtype == np.int64
        assert list(labels) == [e.expert_action() for e in singles]
        obs, _, term, trunc, _ = vec.step(labels)
        for e, a in zip(singles, labels):
            e.step(int(a))
        if (term | trunc).any():
            break
    native = vec._native
    assert native.states() is native.states(), "one preallocated buffer"


def test_recorded_expert_episodes_load_as_demonstrations(tmp_path):
    rec = tmp_path / "expert.mcap"
    r = run_bge("eval", "levels/exp3.ron", "--policy", "expert", "--episodes", "3", "--no-baseline",
                "--jobs", "1", "--record", rec)
    assert r.returncode == 0, r.stderr
    demos = bge.Recording(str(rec))
    assert len(demos) == 3
    frames, actions, outcome, policy = demos.episode(0)
    assert policy == "expert" and outcome in ("success", "failure", "truncated")
    assert frames.shape == (len(actions) + 1, 1, 84, 84) and frames.dtype == np.uint8
    # The recorded actions replay to the recorded frames.
    env = bge.GripperEnv("levels/exp3.ron")
    obs, _ = env.reset(seed=bge.episode_seed(0, 0))
    np.testing.assert_array_equal(obs[-1], frames[0, 0])
    for t, a in enumerate(actions):
        assert a == env.expert_action()
        obs, *_ = env.step(int(a))
        np.testing.assert_array_equal(obs[-1], frames[t + 1, 0])
    with pytest.raises(ValueError, match="no episode"):
        demos.episode(3)


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_short_distillation_trains_exports_and_evaluates(tmp_path, algo):
    rec = tmp_path / "demos.mcap"
    r = run_bge("eval", "levels/exp2.ron", "--policy", "expert", "--episodes", "2", "--no-baseline",
                "--jobs", "1", "--record", rec)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "bge.distill", "--level", "levels/exp2.ron", "--out", str(out), "--algo", algo,
           "--rounds", "1", "--bc-steps", "256", "--dagger-steps", "128", "--epochs", "1", "--n-envs", "4",
           "--batch-size", "32", "--eval-episodes", "2", "--final-episodes", "3", "--torch-threads", "1",
           "--demos", str(rec)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rounds = (out / "rounds.csv").read_text().strip().splitlines()
    assert rounds[0].startswith("round,samples,") and len(rounds) == 3
    run = json.loads((out / "run.json").read_text())
    assert run["algo"] == algo and run["samples"] > 384
    # bf16 autocast follows the CPU unless told (emulated bf16 is 13x slower than float32).
    from bge.distill import cpu_has_bf16
    assert run["bf16"] is cpu_has_bf16() and f"bf16 autocast {'on' if run['bf16'] else 'off'} (the CPU" in r.stdout
    ev = json.loads((out / "eval.json").read_text())
    assert [a["name"] for a in ev["agents"]] == ["model", "expert", "random"]
    info = run_bge("model", "info", out / "model.onnx", "--level", "levels/exp2.ron")
    assert info.returncode == 0, info.stderr
    assert ("q_values" if algo == "dqn" else "logits") in info.stdout
    # A later run starts from a round's student; a file that is not one is refused.
    base = cmd[:cmd.index("--rounds")] + ["--rounds", "0", "--bc-steps", "64", "--epochs", "0.5", "--n-envs", "4",
                                          "--batch-size", "32", "--eval-episodes", "0", "--final-episodes", "0",
                                          "--torch-threads", "1"]
    base[base.index("--out") + 1] = str(tmp_path / "again")
    r = subprocess.run(base + ["--init-from", str(out / "model_round1.zip")], cwd=ROOT, capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "student starts from" in r.stdout
    base[base.index("--out") + 1] = str(tmp_path / "bad")
    r = subprocess.run(base + ["--init-from", "Cargo.toml"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode != 0 and "--init-from Cargo.toml: not an SB3" in r.stdout + r.stderr, r.stdout + r.stderr


def test_distillation_resumes_from_its_recorded_actions(tmp_path):
    """distill.py --resume: the data is rebuilt by replaying each finished round's recorded
    actions (no frames are kept), the student and rng continue from the last round, and the
    resumed rounds are those of an uninterrupted run, bit for bit (one thread each)."""
    level = tmp_path / "exp2.ron"
    level.write_text((ROOT / "levels/exp2.ron").read_text())
    base = [sys.executable, "-m", "bge.distill", "--level", str(level), "--bc-steps", "128", "--dagger-steps", "64",
            "--epochs", "1", "--n-envs", "4", "--batch-size", "32", "--eval-episodes", "1", "--final-episodes", "0",
            "--torch-threads", "1", "--threads", "1"]

    def distill(*args):
        r = subprocess.run(base + list(args), cwd=ROOT, capture_output=True, text=True, timeout=900)
        return r, r.stdout + r.stderr

    def rounds(out):
        with open(out / "rounds.csv") as f:
            return [{k: row[k] for k in ("round", "samples", "collect_episodes", "collect_success", "loss",
                                         "train_acc", "new_acc")} for row in csv.DictReader(f)]

    whole, cut = tmp_path / "whole", tmp_path / "cut"
    r, text = distill("--out", str(whole), "--rounds", "2")
    assert r.returncode == 0, text[-3000:]
    r, text = distill("--out", str(cut), "--rounds", "1")
    assert r.returncode == 0, text[-3000:]
    assert len(rounds(cut)) == 2
    with np.load(cut / "collect.npz") as f:  # what a resume keeps: the executed actions, not frames
        assert sorted(f.files) == ["round0", "round1"] and f["round0"].shape == (32, 4) and f["round0"].dtype == np.uint8
    # Another run into the same folder, or a resume that changes the data's settings, is refused.
    r, text = distill("--out", str(cut), "--rounds", "2")
    assert r.returncode != 0 and "already holds a distill run" in text, text
    r, text = distill("--out", str(cut), "--rounds", "2", "--resume", "--lr", "0.01")
    assert r.returncode != 0 and "--lr 0.01 differs from the run's 0.0003" in text, text
    resume = [sys.executable, "-m", "bge.distill", "--out", str(cut), "--resume", "--rounds", "2",
              "--torch-threads", "1", "--threads", "1"]
    r = subprocess.run(resume, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    assert "resume: replayed rounds 0-1" in r.stdout + r.stderr
    assert rounds(cut) == rounds(whole)
    state = json.loads((cut / "resume.json").read_text())
    assert state["rounds_done"] == 2
    assert not any(isinstance(v, dict) for v in state["args"].values())  # no earlier state nested in it
    # A damaged record of the actions is an error naming the file, not a traceback.
    good = (cut / "collect.npz").read_bytes()
    (cut / "collect.npz").write_bytes(good[:len(good) // 2])
    r = subprocess.run(resume[:-4] + ["--rounds", "3"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode != 0 and "collect.npz: the recorded actions are missing or damaged" in r.stdout + r.stderr, \
        r.stdout + r.stderr
    (cut / "collect.npz").write_bytes(good)
    # A level that changed since cannot be replayed.
    level.write_text(level.read_text() + "\n// edited\n")
    r = subprocess.run(resume[:-4] + ["--rounds", "3"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode != 0 and f"{level} has changed since" in r.stdout + r.stderr, r.stdout + r.stderr


def test_vector_expert_scores():
    from bge._bge import NativeVectorEnv
    vec = NativeVectorEnv(3, "levels/exp3.ron", None, curriculum="final", threads=1)
    vec.set_pixels(False)
    vec.reset(0)
    s = vec.expert_scores()
    assert s.shape == (3, 4) and s.dtype == np.float32 and np.isfinite(s).all()
    np.testing.assert_array_equal(s, vec.expert_scores())
    vec.set_expert_horizon(0)
    assert vec.expert_actions().shape == (3,)
    with pytest.raises(ValueError, match="horizon"):
        vec.set_expert_horizon(10_001)


def test_state_teacher_trains_and_distils_into_a_pixel_student(tmp_path):
    """bge-train --obs state makes a teacher over the state vector (no ONNX: it is no
    engine policy); bge-distill --teacher distils its action distribution into a pixel
    student that bge eval runs."""
    teacher = tmp_path / "teacher"
    cmd = [sys.executable, "-m", "bge.train", "--obs", "state", "--level", "levels/exp2.ron", "--timesteps", "512",
           "--n-envs", "2", "--hp", "n_steps=128", "--hp", "n_epochs=1", "--eval-every", "256",
           "--eval-episodes", "2", "--checkpoint-every", "0", "--reward-scale", "0.01", "--device", "cpu",
           "--torch-threads", "1", "--out", str(teacher)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    cfg = json.loads((teacher / "config.json").read_text())
    assert cfg["policy"] == "MlpPolicy" and cfg["obs_type"] == "state" and cfg["reward_scale"] == 0.01
    assert (teacher / "best.zip").exists() and not (teacher / "best.onnx").exists()
    out = tmp_path / "student"
    cmd = [sys.executable, "-m", "bge.distill", "--level", "levels/exp2.ron", "--out", str(out),
           "--teacher", str(teacher / "best.zip"), "--rounds", "1", "--bc-steps", "128", "--dagger-steps", "64",
           "--epochs", "1", "--n-envs", "4", "--batch-size", "32", "--eval-episodes", "1", "--final-episodes", "2",
           "--torch-threads", "1", "--aux", "1", "--teacher-reload"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert json.loads((out / "config.json").read_text())["hyperparameters"]["teacher"] == str(teacher / "best.zip")
    rounds = list(csv.DictReader((out / "rounds.csv").open()))
    assert [float(r["aux_loss"]) > 0 for r in rounds] == [True, True], rounds  # the auxiliary head trained
    assert rounds[0]["new_acc"] == "" and 0.0 <= float(rounds[1]["new_acc"]) <= 1.0, rounds
    ev = json.loads((out / "eval.json").read_text())
    assert [a["name"] for a in ev["agents"]] == ["model", "expert", "random"]
    # A teacher that observes something else is refused, naming the file.
    r = subprocess.run([sys.executable, "-m", "bge.distill", "--level", "levels/exp3.ron", "--out", str(tmp_path / "x"),
                        "--teacher", str(teacher / "best.zip"), "--rounds", "0", "--bc-steps", "8"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and "not this level's state vector" in r.stderr, r.stderr


@pytest.mark.research  # research.demo_starts / research.state_dagger
def test_demo_starts_collect_and_start_episodes_from_demonstrations(tmp_path):
    """research/demo_starts.py keeps the states of the expert's successful episodes; BgeVecEnv
    (and bge-train --demo-starts) starts episodes from them; bad rows are refused."""
    from bge.sb3 import BgeVecEnv
    out = tmp_path / "demos.npz"
    r = subprocess.run([sys.executable, "-m", "research.demo_starts", "--level", "levels/exp3.ron", "--episodes", "2",
                        "--envs", "2", "--threads", "1", "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    with np.load(out) as f:
        snaps, episode, step = f["snapshots"], f["episode"], f["step"]
    assert len(snaps) > 10 and snaps.dtype == np.float32 and len(episode) == len(step) == len(snaps)
    assert step[0] == 0 and set(episode) <= {0, 1}
    # Every episode starts from a demonstration state at p = 1: the state vector is the one
    # a native env restored to that row shows.
    venv = BgeVecEnv(2, "exp3", seed=3, obs_type="state", demo_starts=snaps, demo_start_prob=1.0)
    obs = venv.reset()
    from bge._bge import NativeVectorEnv
    ref = NativeVectorEnv(1, str(ROOT / "levels/exp3.ron"), None, curriculum="final", threads=1)
    ref.set_pixels(False)
    matches = []
    for row in snaps:
        ref.restore(0, row)
        matches.append(np.allclose(ref.states()[0], obs[0], atol=1e-5))
    assert any(matches), "env 0 starts from one of the demonstration's states"
    # p = 0 leaves the fresh layouts alone: the same as no demo starts at all.
    a = BgeVecEnv(2, "exp3", seed=3, obs_type="state", demo_starts=snaps, demo_start_prob=0.0).reset()
    b = BgeVecEnv(2, "exp3", seed=3, obs_type="state").reset()
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="demo_starts must be"):
        BgeVecEnv(2, "exp3", obs_type="state", demo_starts=snaps[:, :-1])
    with pytest.raises(ValueError, match="no episode of this level can have"):
        bad = snaps[0].copy()
        bad[1] = np.nan
        ref.restore(0, bad)
    with pytest.raises(ValueError, match="demo_starts must be"):
        BgeVecEnv(2, "exp2", obs_type="state", demo_starts=snaps)  # exp2 has one clutter slot


@pytest.mark.research  # research.demo_starts / research.state_dagger
def test_state_dagger_clones_aggregates_and_resumes(tmp_path):
    """research/state_dagger.py: round 0 clones expert-driven states, round 1 labels the
    student's own states; the model is an SB3 PPO MlpPolicy over the state vector (a
    distill.py teacher), and --resume continues from the saved data."""
    out = tmp_path / "sd"
    cmd = [sys.executable, "-m", "research.state_dagger", "--level", "exp3", "--out", str(out), "--rounds", "1",
           "--bc-states", "96", "--round-states", "64", "--envs", "4", "--eval-episodes", "1", "--threads", "1",
           "--net", "32,32"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    rounds = json.loads((out / "rounds.json").read_text())["rounds"]
    assert [x["round"] for x in rounds] == [0, 1] and rounds[0]["driver"] == "expert"
    assert rounds[1]["states"] == rounds[0]["states"] + rounds[1]["new_states"] >= 96 + 64
    assert set(rounds[1]["eval"]) == {"success", "failure", "truncated"}
    with np.load(out / "data.npz") as f:
        assert len(f["states"]) == len(f["labels"]) == rounds[1]["states"] and set(f["labels"]) <= {0, 1, 2, 3}
    from stable_baselines3 import PPO
    model = PPO.load(out / "model.zip", device="cpu")
    assert model.observation_space.shape == (bge.NativeEnv(str(ROOT / "levels/exp3.ron")).state_len,)
    r = subprocess.run(cmd[:cmd.index("--rounds") + 1] + ["2"] + cmd[cmd.index("--rounds") + 2:] + ["--resume"],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert [x["round"] for x in json.loads((out / "rounds.json").read_text())["rounds"]] == [0, 1, 2]


@pytest.mark.parametrize("name", ["exp3_state_teacher", "exp3_seen_teacher"])
def test_the_committed_state_teachers_load_and_solve_most_of_exp3(name):
    """models/teachers/*.zip are what their card says: SB3 PPO policies over exp3's state
    vector that distill.py --teacher and train.py --init-from take, and that succeed on most
    of exp3's fresh episodes. exp3_state_teacher: 0.815 on the card's 200, 28 of these 40
    (the teacher it replaced won 26). exp3_seen_teacher observes only what the view shows
    (bge.sb3.SeenState): 0.70 on the card's 200, 28 of these 40. The floor leaves room for
    other CPUs' rounding."""
    import torch
    from bge.sb3 import SeenState
    from stable_baselines3 import PPO
    model = PPO.load(ROOT / f"models/teachers/{name}.zip", device="cpu")
    assert isinstance(model.policy.features_extractor, SeenState) == (name == "exp3_seen_teacher")
    env = bge.GripperEnv(level="exp3", curriculum="final", obs_type="state")
    assert model.observation_space.shape == env.observation_space.shape
    wins = 0
    for i in range(40):
        s, _ = env.reset(seed=bge.episode_seed(0, i))
        while True:
            with torch.no_grad():
                a = int(model.policy.get_distribution(torch.as_tensor(s[None])).distribution.probs.argmax(1)[0])
            s, _, term, trunc, info = env.step(a)
            if term or trunc:
                wins += bool(term and info["is_success"])
                break
    assert wins >= 24, f"{wins}/40 successes"
    with np.load(ROOT / "models/teachers/exp3_demos.npz") as f:
        assert f["snapshots"].shape == (33692, bge.NativeVectorEnv(1, str(ROOT / "levels/exp3.ron")).snapshot_len)


def test_a_state_teacher_relabels_the_data_when_its_file_changes(tmp_path):
    """distill.py --teacher-reload: samples keep their state vector, so a teacher that was
    rewritten (a PPO run still improving it) labels every stored sample again."""
    import os

    from bge import distill

    teacher_zip = ROOT / "models/teachers/exp3_state_teacher.zip"
    path = tmp_path / "teacher.zip"
    path.write_bytes(teacher_zip.read_bytes())
    vec = bge.NativeVectorEnv(4, str(ROOT / "levels/exp3.ron"), {}, "final", 1, "next_step")
    teacher = distill.StateTeacher(path, vec.state_len)
    data = distill.FrameData(64, 64, 4, (1, 84, 84), vec.state_len)
    vec.reset(0)
    labels, probs = teacher.label(vec, np.ones(4, bool))
    data.add_samples(np.zeros((4, 4), np.int64), labels, probs, np.asarray(vec.states()))
    data.add_samples(np.zeros((1, 4), np.int64), np.array([2]))  # a demonstration: no state vector
    assert not teacher.reload_if_changed()
    data.labels[:4] = (labels + 1) % 4  # stale labels
    os.utime(path, (1, 1))
    assert teacher.reload_if_changed()
    assert teacher.relabel(data) == 4
    assert list(data.labels[:5]) == list(labels) + [2]


def test_init_from_widens_a_version_1_state_policy_exactly():
    """train.py --init-from: a policy over the 41-value (v1) exp3 state vector, widened to the
    57-value v2 layout, chooses exactly as before on the same fields (new fields at zero weight)."""
    import gymnasium as gym
    import stable_baselines3 as sb3
    import torch

    from bge import train

    class Box(gym.Env):
        def __init__(self, n):
            self.observation_space = gym.spaces.Box(-5, 5, (n,), np.float32)
            self.action_space = gym.spaces.Discrete(4)

        def reset(self, seed=None, options=None):
            return np.zeros(self.observation_space.shape, np.float32), {}

        def step(self, a):
            return np.zeros(self.observation_space.shape, np.float32), 0.0, True, False, {}

    kw = dict(net_arch=dict(pi=[32, 32], vf=[32, 32]))
    v1 = sb3.PPO("MlpPolicy", Box(41), policy_kwargs=kw, device="cpu", seed=1)
    v2 = sb3.PPO("MlpPolicy", Box(57), policy_kwargs=kw, device="cpu", seed=2)
    v2.policy.load_state_dict(train.adopt_state_dict(v1, v2, ROOT / "v1.zip"))
    cols = train.state_column_map(41, 57)
    assert list(cols[:17]) == list(range(17)) and list(cols[17:25]) == list(range(21, 29))
    rng = np.random.default_rng(0)
    x1 = rng.normal(size=(64, 41)).astype(np.float32)
    x2 = rng.normal(size=(64, 57)).astype(np.float32)  # the new fields: anything
    x2[:, cols] = x1
    with torch.no_grad():
        p1 = v1.policy.get_distribution(torch.from_numpy(x1)).distribution.probs
        p2 = v2.policy.get_distribution(torch.from_numpy(x2)).distribution.probs
        np.testing.assert_allclose(p1.numpy(), p2.numpy(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(v1.policy.predict_values(torch.from_numpy(x1)).numpy(),
                                   v2.policy.predict_values(torch.from_numpy(x2)).numpy(), rtol=1e-5, atol=1e-5)
    assert train.state_column_map(41, 50) is None


def test_a_shipped_onnx_model_is_a_starting_point_for_distillation():
    """distill.py --init-from MODEL.onnx: the exported engine model's weights load into the
    student, which then computes the logits ONNX Runtime computes from the file."""
    import onnxruntime as ort
    import torch

    from bge import distill

    model, _env = distill.make_student("ppo", ROOT / "levels/exp3.ron", {}, 1e-4, 0)
    path = ROOT / "models/exp3_distilled.onnx"
    distill.init_student(model, "ppo", path)
    obs = np.random.default_rng(0).integers(0, 256, (8, 4, 84, 84), dtype=np.uint8)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    want = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {sess.get_inputs()[0].name: obs})))["logits"]
    with torch.no_grad():
        got = distill.student_logits("ppo", model.policy, torch.from_numpy(obs).float()).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    # Another network's file is refused, naming it and what is missing.
    with pytest.raises(distill.DistillError, match="exp2_dqn.onnx: it has no weights for"):
        distill.init_student(model, "ppo", ROOT / "models/exp2_dqn.onnx")
    # A DQN student from the PPO-contract file computes the same function: its q_values
    # are the actor's logits (bge-convert --algo dqn makes such a copy).
    dqn, _env = distill.make_student("dqn", ROOT / "levels/exp3.ron", {}, 1e-4, 0)
    distill.init_student(dqn, "dqn", path)
    with torch.no_grad():
        q = dqn.policy.q_net(torch.from_numpy(obs).float()).numpy()
    np.testing.assert_allclose(q, want, rtol=1e-4, atol=1e-4)
