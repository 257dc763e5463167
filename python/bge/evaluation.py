"""Seeded evaluation of a Python-side policy, as `bge eval --seed SEED` plays its episodes.

`bge eval` runs ONNX files; a policy still in training (an SB3 model, a torch network) is
evaluated here instead, on the same episodes: episode `i` is reset with
`episode_seed(seed, i)`, the curriculum at its final stage, and the SPEC §9 metrics come
from the engine's own code (`bge.metrics`), so the numbers compare with `bge eval`'s table.
"""
from __future__ import annotations

import numpy as np

from ._bge import NativeEnv, episode_seed, metrics, suite_test_seed


def evaluate_seeded(act, level: str, episodes: int, seed: int = 0, *, overrides: dict | None = None,
                    obs_type: str = "pixels", batch: int = 16) -> dict:
    """Plays `episodes` episodes with `act`, a function from a batch of observations
    (`uint8 [B, C, 84, 84]` pixels, or `float32 [B, D]` state vectors with
    `obs_type="state"`, which skips the raster) to `B` actions. Up to `batch` environments
    step together so that `act` sees a batch. Returns `bge.metrics`' dict (`episodes`,
    `mean_reward`, ..., `success_rate`, `failure_rate`, `truncation_rate`)."""
    from . import resolve_level

    if obs_type not in ("pixels", "state"):
        raise ValueError(f"obs_type must be 'pixels' or 'state', found {obs_type!r}")
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, found {episodes}")
    if seed == suite_test_seed():
        raise ValueError(f"seed {seed} is `bge suite`'s test seed (levels/suite.json): a tool that trains, "
                         "tunes or selects models must not evaluate on it; run `bge suite` for held-out results")
    level = resolve_level(level)
    envs = [NativeEnv(level, overrides, "final") for _ in range(max(1, min(batch, episodes)))]

    def observe(env, obs):
        return env.state() if obs_type == "state" else obs

    results: dict[int, tuple[float, int, str]] = {}
    slots = []  # [env, episode index, observation, return, length]
    nxt = 0
    for env in envs:
        env.set_pixels(obs_type == "pixels")
        obs, _ = env.reset(episode_seed(seed, nxt))
        slots.append([env, nxt, observe(env, obs), 0.0, 0])
        nxt += 1
    while slots:
        actions = np.asarray(act(np.stack([s[2] for s in slots]))).reshape(-1)
        if len(actions) != len(slots):
            raise ValueError(f"the policy returned {len(actions)} actions for a batch of {len(slots)}")
        keep = []
        for s, a in zip(slots, actions):
            env = s[0]
            obs, r, term, trunc, info = env.step(int(a))
            s[3] += float(r)
            s[4] += 1
            s[2] = observe(env, obs)
            if term or trunc:
                success = bool(term and info.get("is_success", False))
                results[s[1]] = (s[3], s[4], "success" if success else ("failure" if term else "truncated"))
                if nxt < episodes:
                    obs, _ = env.reset(episode_seed(seed, nxt))
                    s[1:] = [nxt, observe(env, obs), 0.0, 0]
                    nxt += 1
                    keep.append(s)
            else:
                keep.append(s)
        slots = keep
    order = sorted(results)
    return metrics([results[i][0] for i in order], [results[i][1] for i in order], [results[i][2] for i in order])
