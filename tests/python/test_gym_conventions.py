"""Gymnasium 1.x and Stable-Baselines3 conventions: the registry, seeding, levels by name,
render metadata, the SB3 adapter's per-environment attributes and the state observation."""

import os

import gymnasium as gym
import numpy as np
import pytest

import bge
from tests.python.conftest import ROOT


def test_make_vec_returns_the_native_vector_env():
    v = gym.make_vec(bge.ENV_ID, num_envs=8, level="exp3")
    assert isinstance(v.unwrapped, bge.VectorEnv)
    assert v.num_envs == 8
    assert v.unwrapped.config["max_timesteps"] == bge.DEFAULT_MAX_TIMESTEPS  # exp3 does not set it
    obs, _ = v.reset(seed=0)
    assert obs.shape == (8, 4, 84, 84)


def test_the_id_is_namespaced_and_the_old_one_is_an_alias():
    assert bge.ENV_ID == "bge/Gripper-v1" and gym.spec(bge.ENV_ID).namespace == "bge"
    for env_id in (bge.ENV_ID, *bge.ENV_ALIASES):
        spec = gym.spec(env_id)
        assert (spec.entry_point, spec.vector_entry_point) == ("bge:GripperEnv", "bge:VectorEnv")
        # The env truncates at its level's own max_timesteps: no registered TimeLimit.
        assert spec.max_episode_steps is None


def level_with_max_timesteps(tmp_path, n: int) -> str:
    """exp3 with `max_timesteps: n` in its config."""
    text = (ROOT / "levels/exp3.ron").read_text().replace("clutter_items: 3,", f"clutter_items: 3,\n        max_timesteps: {n},")
    assert f"max_timesteps: {n}" in text
    path = tmp_path / "long.ron"
    path.write_text(text)
    return str(path)


def test_the_level_files_max_timesteps_wins_unless_the_caller_overrides_it(tmp_path):
    level = level_with_max_timesteps(tmp_path, 420)
    assert gym.make_vec(bge.ENV_ID, num_envs=2, level=level).unwrapped.config["max_timesteps"] == 420
    assert gym.make(bge.ENV_ID, level=level).unwrapped.config["max_timesteps"] == 420
    assert gym.make_vec("BGE-v0", num_envs=2, level=level).unwrapped.config["max_timesteps"] == 420
    # Every SPEC §7 key is a keyword of make_vec too, max_timesteps included; Gymnasium's own
    # max_episode_steps is the same parameter.
    v = gym.make_vec(bge.ENV_ID, num_envs=2, level=level, max_timesteps=5, obs_type="state")
    assert v.unwrapped.config["max_timesteps"] == 5
    v.reset(seed=1)
    for t in range(1, 6):
        _, _, term, trunc, _ = v.step(np.zeros(2, np.int64))
        assert not term.any(), "exp3 ended in 5 forward steps: pick another seed"
        assert trunc.all() == (t == 5)
    assert gym.make_vec(bge.ENV_ID, num_envs=2, level=level, max_episode_steps=40).unwrapped.config["max_timesteps"] == 40
    assert gym.make(bge.ENV_ID, level=level, max_timesteps=7).unwrapped.config["max_timesteps"] == 7
    with pytest.raises(ValueError, match="disagree"):
        bge.VectorEnv(2, "exp3", max_episode_steps=40, max_timesteps=50)


def test_the_binding_defines_the_actions_the_rate_and_the_state_layout():
    env = bge.GripperEnv("exp3", obs_type="state")
    assert env.action_space.n == bge.ACTIONS
    assert env.metadata["render_fps"] == bge.PHYSICS_HZ / env.config["agent_act_repeat"]
    lay = env.state_layout()
    assert lay == bge.state_layout(env.config["clutter_items"])
    assert lay["len"] == env.observation_space.shape[0] == lay["head_len"] + lay["slot_len"] * lay["clutter_items"]
    # The head's fields tile it in order, as the slot's tile a slot.
    for table, n in ((lay["head"], lay["head_len"]), (lay["slot"], lay["slot_len"])):
        edges = [0] + [stop for _start, stop in table.values()]
        assert [start for start, _stop in table.values()] == edges[:-1] and edges[-1] == n
    # A field read by name is the value it names: the goal's world position is the body's.
    obs, _ = env.reset(seed=3)
    start, stop = lay["head"]["goal_world"]
    goal = [b for b in env.body_states() if b[0] == "goal"][0]
    assert np.allclose(obs[start:stop] * 800.0, goal[1][:2], atol=1e-3)
    with pytest.raises(ValueError, match="clutter_items"):
        bge.state_layout(10_000)


def test_unseeded_vector_env_gives_distinct_layouts():
    v = bge.VectorEnv(8, "exp3", obs_type="state")
    states, _ = v.reset()
    assert len({row.tobytes() for row in states}) == 8
    # Two unseeded envs draw different streams (entropy), a seeded one replays.
    a, _ = bge.GripperEnv("exp3", obs_type="state").reset()
    b, _ = bge.GripperEnv("exp3", obs_type="state").reset()
    assert not np.array_equal(a, b)
    c, _ = bge.GripperEnv("exp3", obs_type="state").reset(seed=4)
    d, _ = bge.GripperEnv("exp3", obs_type="state").reset(seed=4)
    assert np.array_equal(c, d)


def test_unseeded_sb3_vec_env_gives_distinct_layouts():
    from bge.sb3 import BgeVecEnv

    obs = BgeVecEnv(4, "exp3", obs_type="state").reset()
    assert len({row.tobytes() for row in obs}) == 4


def test_levels_resolve_by_name_from_anywhere(tmp_path):
    os.chdir(tmp_path)  # not the repository root
    env = gym.make("BGE-v0", level="exp2")
    assert env.unwrapped.config["reward_func"] == "shaped_naive"
    assert bge.resolve_level("exp3.ron").endswith(os.path.join("levels", "exp3.ron"))
    bge.GripperEnv()  # the default level is found too
    with pytest.raises(FileNotFoundError, match="not a shipped level name"):
        bge.GripperEnv("exp9")


def test_render_fps_and_render_mode_everywhere():
    for kw in ({}, {"agent_act_repeat": 2}):
        fps = 50.0 / kw.get("agent_act_repeat", 4)
        assert bge.GripperEnv("exp1", **kw).metadata["render_fps"] == fps
        assert bge.VectorEnv(2, "exp1", **kw).metadata["render_fps"] == fps
    with pytest.raises(ValueError, match="render_mode"):
        bge.VectorEnv(2, "exp1", render_mode="human")
    from bge.sb3 import BgeVecEnv

    with pytest.raises(ValueError, match="render_mode"):
        BgeVecEnv(2, "exp1", render_mode="human")


def test_reset_options_are_refused_clearly():
    with pytest.raises(ValueError, match="options"):
        bge.GripperEnv("exp1").reset(options={"layout": 1})
    with pytest.raises(ValueError, match="options"):
        bge.VectorEnv(2, "exp1").reset(options={"layout": 1})
    bge.GripperEnv("exp1").reset(options={})  # nothing asked: fine


def test_sb3_adapter_attributes_methods_and_video(tmp_path):
    from stable_baselines3.common.vec_env import VecVideoRecorder

    from bge.sb3 import BgeVecEnv

    v = BgeVecEnv(2, "exp1", seed=0, render_mode="rgb_array")
    assert v.get_attr("render_mode") == ["rgb_array", "rgb_array"]
    assert v.get_attr("metadata", 0)[0]["render_fps"] == 12.5
    assert v.get_attr("config")[1]["clutter_items"] == 1
    v.set_attr("tag", "a", indices=[1])
    assert v.get_attr("tag", 1) == ["a"]
    with pytest.raises(AttributeError, match="read-only"):
        v.set_attr("config", {})
    with pytest.raises(AttributeError, match="no method"):
        v.env_method("fly")
    v.reset()
    assert v.env_method("expert_action") == [int(a) for a in v._native.expert_actions()]
    with pytest.raises(ValueError, match="no environment 2"):
        v._native.expert_action(2)
    frames = v.env_method("render", indices=[0])
    assert frames[0].shape == (800, 800, 3)
    rec = VecVideoRecorder(v, str(tmp_path), record_video_trigger=lambda step: step == 0, video_length=3)
    rec.reset()
    for _ in range(3):
        rec.step(np.array([0, 0]))
    rec.close()
    videos = list(tmp_path.glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 0


def test_sb3_state_observation_and_final_state():
    from bge.sb3 import BgeVecEnv

    v = BgeVecEnv(2, "tests/levels/spin.ron", seed=1, obs_type="state")
    obs = v.reset()
    d = v._native.state_len
    assert obs.shape == (2, d) and obs.dtype == np.float32
    for _ in range(25):
        obs, rew, dones, infos = v.step(np.array([2, 3]))
    assert dones.all()
    for i, info in enumerate(infos):
        final = info["terminal_observation"]
        assert final.shape == (d,)
        # The final state is the episode's last (spinning in place: the spin flag is set),
        # not the next episode's first (the gripper at rest).
        assert final[2] != 0.0 and obs[i][2] == 0.0
        assert not np.array_equal(final, obs[i])
