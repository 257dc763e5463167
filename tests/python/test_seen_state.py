"""The seen state (`bge.sb3.SeenState`, `bge-train --state-view seen`): a state policy
that observes only what the agent's view shows, so that a pixel student can imitate it."""

import json
import subprocess
import sys

import numpy as np
import pytest

from tests.python.conftest import ROOT


def states_with_bodies_out_of_view(n_wanted=8):
    """exp3 state vectors, from random play, in which some body is outside the view."""
    import bge

    env = bge.GripperEnv("levels/exp3.ron", obs_type="state", curriculum="final")
    rng = np.random.default_rng(0)
    out, seed = [], 0
    s, _ = env.reset(seed=seed)
    while len(out) < n_wanted:
        flags = [s[13], s[16]] + [s[21 + 12 * k + 7] for k in range(3)]
        if min(flags) == 0.0 and max(flags) == 1.0:
            out.append(s.copy())
        s, _, term, trunc, _ = env.step(int(rng.integers(4)))
        if term or trunc:
            seed += 1
            s, _ = env.reset(seed=seed)
    return np.stack(out)


def test_seen_state_zeroes_exactly_the_bodies_outside_the_view():
    torch = pytest.importorskip("torch")
    from bge.sb3 import SeenState
    from gymnasium import spaces

    states = states_with_bodies_out_of_view()
    ext = SeenState(spaces.Box(-np.inf, np.inf, (states.shape[1],), np.float32))
    seen = ext(torch.as_tensor(states)).numpy()
    assert seen.shape == states.shape
    for s, v in zip(states, seen):
        kept = np.ones(len(s), bool)
        if s[13] == 0.0:  # the goal: position, angle, velocity, world position
            kept[[7, 8, 9, 10, 11, 12, 17, 18]] = False
        if s[16] == 0.0:  # the target: position, world position
            kept[[14, 15, 19, 20]] = False
        for k in range(3):  # a clutter slot reads as an absent item
            o = 21 + 12 * k
            if s[o + 7] == 0.0:
                kept[o:o + 12] = False
        assert not kept.all()
        np.testing.assert_array_equal(v[kept], s[kept])
        np.testing.assert_array_equal(v[~kept], 0.0)
    with pytest.raises(ValueError, match="21 \\+ 12 x slots"):
        ext(torch.zeros((1, 30)))


def test_train_state_view_seen_keeps_the_view_in_the_saved_model(tmp_path):
    """A --state-view seen run starts from a full-state teacher (the extractor has no
    weights), and its saved policy ignores what lies outside the view wherever it is loaded."""
    torch = pytest.importorskip("torch")
    import stable_baselines3 as sb3
    from bge.sb3 import SeenState

    out = tmp_path / "seen"
    cmd = [sys.executable, "-m", "bge.train", "--obs", "state", "--state-view", "seen", "--level", "levels/exp3.ron",
           "--timesteps", "256", "--n-envs", "2", "--hp", "n_steps=128", "--hp", "n_epochs=1",
           "--eval-every", "0", "--checkpoint-every", "0", "--reward-scale", "0.01", "--device", "cpu",
           "--torch-threads", "1", "--init-from", "models/teachers/exp3_state_teacher.zip", "--out", str(out)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert json.loads((out / "config.json").read_text())["state_view"] == "seen"
    model = sb3.PPO.load(str(out / "final.zip"), device="cpu")
    assert isinstance(model.policy.features_extractor, SeenState)
    states = states_with_bodies_out_of_view()
    scrambled = states.copy()
    rng = np.random.default_rng(1)
    for s in scrambled:  # change what lies outside the view, and only that
        if s[13] == 0.0:
            s[[7, 8, 9, 10, 11, 12, 17, 18]] = rng.normal(size=8)
        if s[16] == 0.0:
            s[[14, 15, 19, 20]] = rng.normal(size=4)
        for k in range(3):
            o = 21 + 12 * k
            if s[o + 7] == 0.0:
                s[o:o + 7] = rng.normal(size=7)
                s[o + 8:o + 12] = rng.normal(size=4)
    with torch.no_grad():
        a = model.policy.get_distribution(torch.as_tensor(states)).distribution.logits
        b = model.policy.get_distribution(torch.as_tensor(scrambled)).distribution.logits
    np.testing.assert_array_equal(a.numpy(), b.numpy())
    # A full-state policy does see the difference (the test would catch a no-op gate).
    full = sb3.PPO.load(str(ROOT / "models/teachers/exp3_state_teacher.zip"), device="cpu")
    with torch.no_grad():
        c = full.policy.get_distribution(torch.as_tensor(states)).distribution.logits
        d = full.policy.get_distribution(torch.as_tensor(scrambled)).distribution.logits
    assert not np.array_equal(c.numpy(), d.numpy())
    # --state-view seen is about the state vector: refused for pixels.
    r = subprocess.run([sys.executable, "-m", "bge.train", "--level", "levels/exp3.ron", "--state-view", "seen",
                        "--out", str(tmp_path / "x")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and "--state-view seen needs --obs state" in r.stderr, r.stderr
