#!/usr/bin/env python3
"""How well does the rollout-improved state teacher (`bge.teacher`) play by itself?

`bge.teacher.RolloutImprover` tries each action in a scratch copy of the physics, the state
policy driving after it, and keeps the policy's own choice unless another is clearly better;
`bge-distill --teacher-rollouts H` labels pixel students with it. This probe plays the
improved policy closed-loop on episodes seeded as `bge eval --seed SEED` plays them and
prints the SPEC §9 rates (the improvement's ceiling for a student):

    python -m research.rollouts --level levels/exp3.ron \\
        --teacher models/teachers/exp3_state_teacher.zip --horizon 40 --episodes 100
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from bge import common
from bge.teacher import RolloutImprover, add_args, load_state_policy


def play(improver: RolloutImprover, level: str, episodes: int, seed: int, *, overrides: dict | None = None,
         curriculum: str = "final", envs: int = 50, threads: int | None = None) -> dict:
    """The improved policy closed-loop on `episodes` episodes seeded as `bge eval --seed`
    seeds them (episode i: `episode_seed(seed, i)`); returns the outcome rates."""
    import bge
    from bge._bge import NativeVectorEnv

    counts = {"success": 0, "failure": 0, "truncated": 0}
    lengths = []
    done_episodes = 0
    while done_episodes < episodes:
        n = min(envs, episodes - done_episodes)
        vec = NativeVectorEnv(n, level, overrides, curriculum, threads, "next_step")
        vec.set_pixels(False)
        _, _, term, trunc, _ = vec.buffers()
        vec.reset([bge.episode_seed(seed, done_episodes + i) for i in range(n)])
        alive = np.ones(n, bool)
        steps = np.zeros(n, int)
        while alive.any():
            live = np.flatnonzero(alive)
            actions = np.zeros(n, np.int64)
            actions[live] = improver.improve(vec.snapshots()[live], np.asarray(vec.states())[live])[0]
            vec.step(actions)
            steps[live] += 1
            ended = (term | trunc) & alive
            if ended.any():
                infos = vec.infos()
                for i in np.flatnonzero(ended):
                    ok = bool(infos[i] and infos[i].get("is_success"))
                    counts["success" if ok else ("failure" if term[i] else "truncated")] += 1
                    lengths.append(int(steps[i]))
                alive &= ~ended
        done_episodes += n
    rates = {f"{k}_rate": v / episodes for k, v in {"success": counts["success"], "failure": counts["failure"], "truncation": counts["truncated"]}.items()}
    return dict(rates, episodes=episodes, mean_length=float(np.mean(lengths)))


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.rollouts", description=__doc__.split("\n\n")[0])
    ap.add_argument("--level", required=True, help="level file or name in levels/")
    ap.add_argument("--teacher", type=Path, required=True, help="state policy MODEL.zip (bge-train --obs state)")
    add_args(ap)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="episodes seeded as `bge eval --seed` (default 0)")
    ap.add_argument("--envs", type=int, default=50, help="episodes played together (default 50)")
    ap.add_argument("--threads", type=int, default=None, help="env threads (default: all cores)")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--json", type=Path, help="also write the result here")
    a = ap.parse_args(argv)
    for name in ("horizon", "episodes", "envs"):
        if getattr(a, name) < 1:
            ap.error(f"--{name} must be at least 1")
    import torch

    import bge

    torch.set_num_threads(a.torch_threads)
    level = str(common.resolve_level(a.level))
    probe = bge.NativeVectorEnv(1, level, None, "final", 1, "next_step")
    policy = load_state_policy(a.teacher, probe.state_len)
    imp = RolloutImprover(policy, level, horizon=a.horizon, margin=a.margin, reward_scale=a.reward_scale,
                          batch=a.envs, threads=a.threads)
    t0 = time.time()
    res = play(imp, level, a.episodes, a.seed, envs=a.envs, threads=a.threads)
    res.update(horizon=a.horizon, margin=a.margin, teacher=str(a.teacher), decisions=imp.decisions,
               deviations=imp.deviations, wall_s=round(time.time() - t0, 1),
               decisions_per_s=round(imp.decisions / max(time.time() - t0, 1e-9), 1))
    print(json.dumps(res))
    if a.json:
        common.write_json(a.json, res)
    return 0


def main(argv=None) -> int:
    """The `research.rollouts` command."""
    return common.run_tool("research.rollouts", lambda: _main(argv), (common.TrainError,))


if __name__ == "__main__":
    sys.exit(main())
