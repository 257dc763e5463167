#!/usr/bin/env python3
"""A state teacher for a level with fewer clutter items than the one it was trained on.

    python -m research.pad_state_teacher models/teachers/exp3_state_teacher.zip OUT.zip [--clutter 1]

The state vector (levels/README.md) is 21 values and 12 per clutter slot: exp3's teacher
reads 57 (3 slots), exp2's state has 33 (1 slot). Fed to the 57-value teacher, the missing
slots as zeros ("absent", which it never saw) make it fail (exp2 `randomise=true`, 100
episodes, seed 777: success 0.12); the level's clutter items repeated into the missing slots
(item k into slot k, k + n, ...) keep it in distribution (0.85). That repetition is a linear
map P (57 x 21+12n), folded here into the first layer of the actor and of the critic
(W' = W P), so OUT is an ordinary SB3 PPO MlpPolicy over the smaller state vector:
`bge-distill --teacher OUT.zip` and `bge-finetune --teacher OUT.zip` take it as it is.
The fold is checked: the probabilities and values of OUT on random states equal the
original's on the repeated states (to 1e-5).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.pad_state_teacher", description=__doc__.split("\n\n")[0])
    ap.add_argument("teacher")
    ap.add_argument("out")
    ap.add_argument("--clutter", type=int, default=1, help="clutter items of the target level (default 1)")
    a = ap.parse_args(argv)
    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO

    import bge

    m = PPO.load(a.teacher, device="cpu")
    lay = bge.state_layout(0)
    h, c = lay["head_len"], lay["slot_len"]
    big = int(m.observation_space.shape[0])
    slots_big = (big - h) // c
    n = a.clutter
    if h + c * slots_big != big or not 1 <= n <= slots_big:
        raise SystemExit(f"pad_state_teacher: {a.teacher} reads {big} values; need {h} + {c}k and 1 <= --clutter <= k")
    small = h + c * n
    P = torch.zeros(big, small)
    P[:h, :h] = torch.eye(h)
    for k in range(slots_big):
        j = k % n
        P[h + c * k:h + c * (k + 1), h + c * j:h + c * (j + 1)] = torch.eye(c)
    sd = m.policy.state_dict()
    for key in ("mlp_extractor.policy_net.0.weight", "mlp_extractor.value_net.0.weight"):
        sd[key] = sd[key] @ P

    class Shape(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (small,), np.float32)
        action_space = m.action_space

        def reset(self, seed=None, options=None):
            return np.zeros(small, np.float32), {}

        def step(self, action):
            return np.zeros(small, np.float32), 0.0, True, False, {}

    out = PPO("MlpPolicy", Shape(), policy_kwargs=m.policy_kwargs, device="cpu", learning_rate=m.learning_rate,
              n_steps=m.n_steps, batch_size=m.batch_size, n_epochs=m.n_epochs, gamma=m.gamma,
              gae_lambda=m.gae_lambda, clip_range=m.clip_range, ent_coef=m.ent_coef)
    out.policy.load_state_dict(sd)
    x = torch.randn(256, small)
    with torch.no_grad():
        p0 = m.policy.get_distribution(x @ P.T).distribution.probs
        p1 = out.policy.get_distribution(x).distribution.probs
        v0, v1 = m.policy.predict_values(x @ P.T), out.policy.predict_values(x)
    dp, dv = float((p0 - p1).abs().max()), float(((v0 - v1).abs() / (1 + v0.abs())).max())
    if dp > 1e-5 or dv > 1e-5:
        raise SystemExit(f"pad_state_teacher: the folded teacher differs (probabilities {dp:.2e}, values {dv:.2e})")
    out.save(a.out)
    print(f"{a.out}: {a.teacher} over {small} values ({n} clutter slot(s) repeated into {slots_big}); "
          f"max difference {dp:.1e} (probabilities), {dv:.1e} (values)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
