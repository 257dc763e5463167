"""Exact state from Python: get_state / set_state on the single and the vector env, and a
state pickled in one process and loaded in another continues bit for bit."""
import pickle
import subprocess
import sys

import numpy as np
import pytest

import bge

ACTIONS = [0, 0, 2, 0, 3, 0, 1, 0, 0, 2, 2, 0, 0, 3, 0, 0, 0, 1, 0, 0]


def play(env, actions):
    out = []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs.tobytes(), r, term, trunc, sorted((k, str(v)) for k, v in info.items()), env.body_states()))
        if term or trunc:
            break
    return out


def warm(level="exp3", seed=5, steps=7):
    env = bge.GripperEnv(level, randomise_domain=True)
    env.reset(seed=seed)
    for a in ACTIONS[:steps]:
        env.step(a)
    return env


def test_set_state_continues_exactly_and_refuses_other_levels():
    env = warm()
    s = env.get_state()
    want = play(env, ACTIONS)
    other = bge.GripperEnv("exp3", randomise_domain=True)
    other.reset(seed=99)
    other.set_state(s)
    assert play(other, ACTIONS) == want
    with pytest.raises(ValueError, match="exp3"):
        bge.GripperEnv("exp2").set_state(s)


def test_a_pickled_state_loads_in_another_process():
    env = warm()
    s = pickle.loads(pickle.dumps(env.get_state()))
    assert isinstance(s, bge.SimState) and s.level_name == "exp3" and s.step == 7
    want = play(env, ACTIONS)
    code = (
        "import pickle, sys, bge\n"
        "s = pickle.load(sys.stdin.buffer)\n"
        "env = bge.GripperEnv('exp3', randomise_domain=True)\n"
        "env.set_state(s)\n"
        f"out = []\n"
        f"for a in {ACTIONS!r}:\n"
        "    obs, r, term, trunc, info = env.step(a)\n"
        "    out.append((obs.tobytes(), r, term, trunc, sorted((k, str(v)) for k, v in info.items()), env.body_states()))\n"
        "    if term or trunc:\n"
        "        break\n"
        "pickle.dump(out, sys.stdout.buffer)\n"
    )
    got = subprocess.run([sys.executable, "-c", code], input=pickle.dumps(s), capture_output=True, check=True).stdout
    assert pickle.loads(got) == want


def test_vector_env_per_sub_env_state():
    vec = bge.VectorEnv(3, "exp3", threads=1)
    vec.reset(seed=[1, 2, 3])
    for _ in range(5):
        vec.step(np.zeros(3, np.int64))
    s = vec.get_state(0)
    vec.set_state(2, s)
    for a in ACTIONS:
        obs, *_ = vec.step(np.full(3, a, np.int64))
        assert np.array_equal(obs[0], obs[2])
    single = bge.GripperEnv("exp3")
    single.set_state(s)
    assert single.get_state().step == s.step
    with pytest.raises(IndexError):
        vec.get_state(3)
