#!/usr/bin/env python3
"""Collect the states the privileged expert visits on its successful episodes, as starts
for training (`bge-train --demo-starts`).

Every step of every successful expert episode is kept as one flat snapshot
(`NativeVectorEnv.snapshots()`: each body's pose, velocity and size, the target and the
friction), so a learner can begin an episode anywhere along a demonstration: near its end
(the goal about to reach the target) as well as at its start. Failed and truncated
episodes are dropped.

    python -m research.demo_starts --level exp3 --episodes 400 --out runs/exp3-demos.npz

Writes an .npz with `snapshots` [K, D] float32, `episode` and `step` [K] int32 (which
episode and step each row is), and the level's name and snapshot length; the file is
written to a temporary name and renamed, so an interrupted run leaves nothing half-written.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np


def collect(level: str, episodes: int, envs: int, seed: int, threads: int | None = None,
            horizon: int | None = None, progress: bool = True):
    import bge
    from bge._bge import NativeVectorEnv

    path = bge.resolve_level(level)
    vec = NativeVectorEnv(envs, str(path), None, "final", threads, "same_step")
    vec.set_pixels(False)
    if horizon is not None:
        vec.set_expert_horizon(horizon)
    vec.reset([seed + i for i in range(envs)])
    _, _, terminated, truncated, _ = vec.buffers()
    current = [[] for _ in range(envs)]
    kept, ep_index, step_index = [], [], []
    started = envs
    done = successes = 0
    t0 = time.perf_counter()
    steps = 0
    active = np.ones(envs, bool)
    while done < episodes:
        snaps = vec.snapshots()
        for i in np.flatnonzero(active):
            current[i].append(snaps[i].copy())
        actions = vec.expert_actions().copy()
        vec.step(actions)
        steps += int(active.sum())
        ended = np.flatnonzero((terminated | truncated) & active)
        if len(ended):
            finals = vec.final_infos()
            for i in ended:
                if done >= episodes:
                    active[i] = False
                    continue
                ok = bool(finals[i] and finals[i]["is_success"])
                if ok:
                    successes += 1
                    kept.extend(current[i])
                    ep_index.extend([done] * len(current[i]))
                    step_index.extend(range(len(current[i])))
                done += 1
                current[i] = []
                if started >= episodes:
                    active[i] = False  # its next episode would be one too many
                else:
                    started += 1
            if progress:
                rate = steps / max(time.perf_counter() - t0, 1e-9)
                print(f"\r[demo_starts] {done}/{episodes} episodes, {successes} successes, "
                      f"{len(kept):,} states, {rate:,.0f} expert steps/s", end="", file=sys.stderr, flush=True)
        if not active.any():
            break
    if progress:
        print(file=sys.stderr)
    wall = time.perf_counter() - t0
    snapshots = np.stack(kept).astype(np.float32) if kept else np.zeros((0, vec.snapshot_len), np.float32)
    return {
        "snapshots": snapshots,
        "episode": np.asarray(ep_index, np.int32),
        "step": np.asarray(step_index, np.int32),
        "level": np.asarray(Path(path).stem),
        "snapshot_len": np.asarray(vec.snapshot_len, np.int32),
    }, {"episodes": done, "successes": successes, "states": len(kept), "steps": steps, "wall_s": wall}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.demo_starts", description=__doc__.split("\n\n")[0])
    ap.add_argument("--level", required=True, help="level file or name in levels/")
    ap.add_argument("--episodes", type=int, default=400, help="expert episodes to play (default 400)")
    ap.add_argument("--envs", type=int, default=16, help="environments stepped together (default 16)")
    ap.add_argument("--seed", type=int, default=1_000_000,
                    help="seed of the first episode; episode i of env j continues env j's stream (default 1,000,000)")
    ap.add_argument("--threads", type=int, help="Rust threads (default: every core)")
    ap.add_argument("--horizon", type=int, help="the expert's rollout horizon (default its own, 32)")
    ap.add_argument("--out", type=Path, required=True, help="the .npz to write")
    a = ap.parse_args(argv)
    if not 1 <= a.episodes <= 10_000_000:
        ap.error(f"--episodes {a.episodes} must lie in 1..=10000000")
    if not 1 <= a.envs <= 4096:
        ap.error(f"--envs {a.envs} must lie in 1..=4096")
    try:
        data, stats = collect(a.level, a.episodes, min(a.envs, a.episodes), a.seed, a.threads, a.horizon)
    except (FileNotFoundError, ValueError) as e:
        print(f"demo_starts: {e}", file=sys.stderr)
        return 2
    if stats["states"] == 0:
        print(f"demo_starts: the expert succeeded in none of {stats['episodes']} episodes; nothing written",
              file=sys.stderr)
        return 1
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_name(a.out.name + ".part.npz")
    np.savez_compressed(tmp, **data)
    os.replace(tmp, a.out)
    print(f"[demo_starts] {a.out}: {stats['states']:,} states from {stats['successes']}/{stats['episodes']} "
          f"successful episodes; {stats['steps']:,} expert steps in {stats['wall_s']:.1f} s "
          f"({stats['steps'] / max(stats['wall_s'], 1e-9):,.0f}/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
