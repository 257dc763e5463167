#!/usr/bin/env python3
"""How much of a policy's outcome a tiny nudge decides: the same episode, replayed closed-loop
from a state a few steps in, with the goal moved by a fraction of a pixel.

Every episode (seeded as `bge eval --seed SEED` seeds them) is played by the policy for
`--warmup` steps; it is then copied into copies of the environment: one restored unchanged
(its exact state, `NativeVectorEnv.get_state` / `set_state`, so it must end as the original
does: the reference) and one per `--nudge D`, its bodies (`NativeVectorEnv.snapshots`) restored
with the goal's x moved by D px (a restore starts the contacts' warm start afresh). The policy plays every copy to its end, and the report gives, per nudge, the
share of episodes whose outcome (success, failure, truncation) differs from the original's.
A policy whose outcome flips under a 1 px nudge in a quarter of the episodes is winning and
losing them by chance: the contact physics after its choices is chaotic there.

The policy is a state policy (an SB3 PPO/A2C `MODEL.zip` of `bge-train --obs state`,
greedy) or `expert`, the engine's privileged controller:

    python -m research.sensitivity --level levels/exp3.ron \\
        --policy models/teachers/exp3_state_teacher.zip --episodes 400 --nudge 0.001 --nudge 1
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from bge import common


GOAL_X = 8  # the goal's x in a flat snapshot (state::Snapshot::write_flat: gripper's 8 values, then the goal's)


def outcome(info: dict | None, terminated: bool) -> str:
    return "success" if info and info.get("is_success") else ("failure" if terminated else "truncation")


def measure(level: str, act, episodes: int, seed: int, warmup: int, nudges: list[float], *, threads: int = 1,
            expert: bool = False) -> dict:
    """Plays `episodes` episodes with `act` (a batch of state vectors -> actions; with
    `expert`, the vector env's expert actions instead) and their restored and nudged
    copies; returns the outcome rates of the originals and each copy's share of changed
    outcomes, over the episodes still running after `warmup` steps."""
    import bge
    from bge._bge import NativeVectorEnv

    copies = 2 + len(nudges)  # the original, restored unchanged, then one per nudge
    n = episodes * copies
    vec = NativeVectorEnv(n, level, None, "final", threads, "next_step")
    vec.set_pixels(False)
    _, _, term, trunc, _ = vec.buffers()
    vec.reset([bge.episode_seed(seed, i // copies) for i in range(n)])

    def actions():
        return np.asarray(vec.expert_actions() if expert else act(np.asarray(vec.states())), np.int64)

    ends = np.full(n, "", object)
    alive = np.ones(n, bool)

    def step():
        vec.step(actions())
        ended = (term | trunc) & alive
        if ended.any():
            infos = vec.infos()
            for i in np.flatnonzero(ended):
                ends[i] = outcome(infos[i], bool(term[i]))
            alive[ended] = False

    for _ in range(warmup):
        step()
    running = alive.reshape(episodes, copies).all(axis=1)  # an episode over in warm-up is left out
    snaps = np.array(vec.snapshots())
    for i in range(n):
        c = i % copies
        if c == 0 or not alive[i]:
            continue
        if c == 1:
            vec.set_state(i, vec.get_state(i - 1))
            continue
        row = snaps[i].copy()
        row[GOAL_X] += nudges[c - 2]
        vec.restore(i, row)
    while alive.any():
        step()
    g = ends.reshape(episodes, copies)[running]
    if len(g) == 0:
        raise common.TrainError(f"every episode ended within the {warmup} warm-up steps")
    base = g[:, 0]
    res = {"episodes": int(len(g)), "warmup": warmup,
           "original": {k: float(np.mean(base == k)) for k in ("success", "failure", "truncation")},
           "restored_differs": float(np.mean(g[:, 1] != base)), "nudges": []}
    for k, d in enumerate(nudges):
        res["nudges"].append({"px": d, "differs": float(np.mean(g[:, k + 2] != base)),
                              "success": float(np.mean(g[:, k + 2] == "success"))})
    return res


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.sensitivity", description=__doc__.split("\n\n")[0])
    ap.add_argument("--level", required=True, help="level file or name in levels/")
    ap.add_argument("--policy", required=True, help="a state policy MODEL.zip (bge-train --obs state) or `expert`")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0, help="episodes seeded as `bge eval --seed` (default 0)")
    ap.add_argument("--warmup", type=int, default=3, help="steps played before the copies are made (default 3)")
    ap.add_argument("--nudge", type=float, action="append", metavar="PX",
                    help="move the goal's x by PX in one copy; repeat (default 0.001 and 1)")
    ap.add_argument("--threads", type=int, default=1, help="env threads (default 1)")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--json", type=Path, help="also write the result here")
    a = ap.parse_args(argv)
    nudges = a.nudge or [0.001, 1.0]
    if a.episodes < 1:
        ap.error("--episodes must be at least 1")
    if a.warmup < 0:
        ap.error("--warmup must be 0 or more")
    if not all(np.isfinite(d) and abs(d) <= 100 for d in nudges):
        ap.error("a --nudge must be a finite number of px within ±100")
    import torch

    import bge
    from bge.teacher import load_state_policy

    torch.set_num_threads(a.torch_threads)
    level = str(common.resolve_level(a.level))
    expert = a.policy == "expert"
    act = None
    if not expert:
        probe = bge.NativeVectorEnv(1, level, None, "final", 1, "next_step")
        policy = load_state_policy(Path(a.policy), probe.state_len)

        def act(states):
            with torch.no_grad():
                return policy.predict(states, deterministic=True)[0]

    res = measure(level, act, a.episodes, a.seed, a.warmup, nudges, threads=a.threads, expert=expert)
    res.update(policy=a.policy, level=a.level, seed=a.seed)
    print(json.dumps(res))
    if a.json:
        common.write_json(a.json, res)
    return 0


def main(argv=None) -> int:
    """The `research.sensitivity` command."""
    return common.run_tool("research.sensitivity", lambda: _main(argv), (common.TrainError,))


if __name__ == "__main__":
    sys.exit(main())
