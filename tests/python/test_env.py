"""The Gymnasium binding: checkers, errors, determinism against `bge eval`, the vector env."""

import json

import gymnasium as gym
import numpy as np
import pytest

import bge
from tests.python.conftest import run_bge


def test_gymnasium_check_env_passes():
    from gymnasium.utils.env_checker import check_env

    for kwargs in ({}, {"grayscale": False}, {"transpose": False}):
        env = gym.make("BGE-v0", level="levels/exp3.ron", **kwargs)
        check_env(env.unwrapped)
        assert env.observation_space.shape == ((4 if kwargs.get("grayscale", True) else 12), 84, 84)


def test_stable_baselines3_check_env_passes():
    from stable_baselines3.common.env_checker import check_env

    check_env(bge.GripperEnv("levels/exp3.ron"), warn=True)


def test_render_rgb_array_is_the_full_frame():
    env = bge.GripperEnv("levels/exp1.ron", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (800, 800, 3) and frame.dtype == np.uint8
    assert (frame[0, :4] == 0).all(), "the border line is black"
    assert env.metadata["render_fps"] == 12.5


def test_info_keys_and_is_success():
    env = bge.GripperEnv("tests/levels/push_straight.ron")
    obs, info = env.reset(seed=0)
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
    for key in ("steps", "frames", "d_gg", "d_gt", "d_total", "is_success", "failure", "left_world", "curriculum"):
        assert key in info
    for _ in range(100):
        obs, r, terminated, truncated, info = env.step(0)
        if terminated or truncated:
            break
    assert terminated and info["is_success"] and r == 1.0


def test_curriculum_state_in_info():
    env = bge.GripperEnv("levels/exp6.ron")
    _, info = env.reset(seed=0)
    assert info["curriculum"] == {"radius": 150.0, "clutter": 0, "successes": 0}
    env = bge.GripperEnv("levels/exp6.ron", curriculum="final")
    _, info = env.reset(seed=0)
    assert info["clutter_items"] == 3


@pytest.mark.parametrize("action", [4, -1, 1.5, "0", None, True])
def test_invalid_actions_raise(action):
    env = bge.GripperEnv("levels/exp3.ron")
    env.reset(seed=0)
    with pytest.raises((ValueError, TypeError)):
        env.step(action)
    # The env is still usable after a refusal.
    env.step(np.int64(2))


def test_bad_keywords_and_levels_raise():
    with pytest.raises(ValueError, match="bogus"):
        bge.GripperEnv("levels/exp3.ron", bogus=1)
    with pytest.raises(ValueError, match="agent_act_repeat"):
        bge.GripperEnv("levels/exp3.ron", agent_act_repeat=0)
    with pytest.raises(ValueError, match="grayscale"):
        bge.GripperEnv("levels/exp3.ron", grayscale="yes")
    with pytest.raises(ValueError, match="reward_func"):
        bge.GripperEnv("levels/exp3.ron", reward_func="dense")
    with pytest.raises(ValueError, match="curriculum"):
        bge.GripperEnv("levels/exp6.ron", curriculum="middle")
    with pytest.raises(FileNotFoundError, match="nope.ron"):
        bge.GripperEnv("levels/nope.ron")
    with pytest.raises(RuntimeError, match="reset"):
        bge.GripperEnv("levels/exp3.ron").step(0)


def test_seeded_episode_matches_bge_eval(tmp_path):
    """The same seeded episodes give the same returns through Python as through `bge eval`."""
    import onnxruntime as ort

    model = "tests/fixtures/ppo_gray.onnx"
    out = tmp_path / "r.json"
    r = run_bge("eval", "levels/exp3.ron", "--policy", model, "--episodes", "3", "--seed", "9",
                "--no-baseline", "--jobs", "1", "--batch", "1", "--json", out)
    assert r.returncode == 0, r.stderr
    episodes = json.loads(out.read_text())["agents"][0]["episodes"]
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    env = bge.GripperEnv("levels/exp3.ron")
    for ep in episodes:
        seed = int(ep["seed"])  # a decimal string, exact for any JSON reader
        assert seed == bge.episode_seed(9, ep["index"])
        obs, info = env.reset(seed=seed)
        steps = 0
        while True:
            logits = sess.run(["logits"], {"obs": obs[None]})[0][0]
            obs, reward, terminated, truncated, info = env.step(int(np.argmax(logits)))
            steps += 1
            if terminated or truncated:
                break
        assert steps == ep["length"]
        assert info["episode_return"] == pytest.approx(ep["reward"], abs=1e-4)


def test_vector_env_shapes_and_autoreset():
    n = 3
    v = bge.VectorEnv(n, "tests/levels/spin.ron", threads=2)
    assert v.single_observation_space.shape == (4, 84, 84)
    assert v.observation_space.shape == (n, 4, 84, 84)
    assert v.action_space.shape == (n,)
    obs, infos = v.reset(seed=3)
    assert obs.shape == (n, 4, 84, 84) and obs.dtype == np.uint8
    assert infos["steps"].tolist() == [0] * n and infos["_steps"].all()
    # spin.ron truncates after 25 steps; the 26th step resets (NEXT_STEP): reward 0, no flags.
    for k in range(25):
        obs, rew, term, trunc, infos = v.step(np.full(n, 2))
        assert rew.shape == (n,) and (rew == -1.0).all()
    assert trunc.all() and not term.any()
    obs, rew, term, trunc, infos = v.step(np.full(n, 2))
    assert (rew == 0.0).all() and not trunc.any() and not term.any()
    assert infos["steps"].tolist() == [0] * n
    obs, rew, term, trunc, infos = v.step(np.full(n, 2))
    assert infos["steps"].tolist() == [1] * n
    with pytest.raises(ValueError):
        v.step(np.array([0, 1, 7]))
    with pytest.raises(ValueError):
        v.step(np.array([0, 1]))


def test_vector_env_matches_single_envs():
    v = bge.VectorEnv(2, "levels/exp3.ron", threads=2)
    obs, _ = v.reset(seed=[5, 6])
    singles = [bge.GripperEnv("levels/exp3.ron"), bge.GripperEnv("levels/exp3.ron")]
    for i, (e, s) in enumerate(zip(singles, (5, 6))):
        o, _ = e.reset(seed=s)
        assert (o == obs[i]).all()
    rng = np.random.default_rng(0)
    for _ in range(10):
        acts = rng.integers(0, 4, 2)
        obs, rew, term, trunc, _ = v.step(acts)
        for i, e in enumerate(singles):
            o, r, te, tr, _ = e.step(int(acts[i]))
            assert (o == obs[i]).all() and r == pytest.approx(rew[i]) and te == term[i] and tr == trunc[i]
        if term.any() or trunc.any():
            break


def test_sb3_vec_env_autoresets_with_terminal_observation():
    from bge.sb3 import BgeVecEnv

    v = BgeVecEnv(2, "tests/levels/spin.ron", seed=1)
    obs = v.reset()
    assert obs.shape == (2, 4, 84, 84)
    for _ in range(24):
        obs, rew, dones, infos = v.step(np.array([2, 3]))
        assert not dones.any()
    obs, rew, dones, infos = v.step(np.array([2, 3]))
    assert dones.all()
    for info in infos:
        assert info["terminal_observation"].shape == (4, 84, 84)
        assert info["TimeLimit.truncated"] is True
        assert info["is_success"] is False


def test_the_vector_info_is_the_single_info_column_by_column():
    # Both are views of the engine's Info (its serde form): same keys, same values.
    import bge

    one = bge.GripperEnv(level="exp6")
    vec = bge.VectorEnv(2, "exp6")
    _, info = one.reset(seed=4)
    _, vinfo = vec.reset(seed=[4, 5])
    for _ in range(3):
        _, _, _, _, info = one.step(0)
        _, _, _, _, vinfo = vec.step(np.array([0, 1]))
    assert set(info) == {k for k in vinfo if not k.startswith("_")}
    for k, v in info.items():
        assert vinfo[f"_{k}"].all()
        assert vinfo[k][0] == v, k
    assert isinstance(vinfo["curriculum"][0], dict) and vinfo["left_world"].dtype == object
