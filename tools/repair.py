#!/usr/bin/env python3
"""Repair a pixel student's loops with rollouts of the student itself.

    python tools/repair.py --level levels/exp3.ron --init-from models/exp3_distilled.onnx --out DIR
        [--rounds 6] [--steps 60000] [--horizon 40] [--cycle-weight 20] [--n-envs 32]
        [--epochs 1] [--lr 1e-4] [--eval-episodes 200] [--eval-seed 1000] [--torch-threads 2]

A greedy pixel policy has no memory and the engine is deterministic, so once the student
comes back to a state it was in a few steps before, it repeats that cycle until the episode
is truncated. The shipped exp3 student's truncations are such cycles (its actions run
B R F L B R F L ... for 200 steps). Each round the student drives, greedily, for `--steps`
env steps. A state whose gripper pose and goal position repeat one of the last 8 steps'
is a cycle state. There each first action is tried in a scratch copy of the physics
(`NativeVectorEnv.restore`, the stacked frames carried over), played once and held for
three steps, with the student driving greedily after it for `--horizon` steps. The best action becomes the label of that state
(and of its earlier occurrences in the cycle), and it is executed, so that the collection
continues past the cycle. Best means success soonest, then the goal resting nearest the
target, and failure is worst. Each such sample counts `--cycle-weight` times. Every other
state is labelled with the starting student's own action distribution, an anchor that keeps
what it already does. The student trains on all rounds' samples with distill.py's
cross-entropy step (no augmentation: the policy acts on unshifted frames). After each round
it is evaluated greedily on `--eval-episodes` episodes (seeded as `bge eval --seed
EVAL_SEED`) and saved. best.onnx is the round with the highest success.

This is policy improvement by rollouts (as tools/rollouts.py improves a state teacher), with
the pixel student as its own base policy. Its labels depart from the student only where a
rollout of the student shows a better action, so the student can learn them from its own
pixels. A state teacher's labels in the same states did not help (`distill.py
--repair-from`, README).

Outputs in DIR: model_round<R>.zip, best.zip and best.onnx (+ .bge.json), rounds.csv,
config.json and run.json (what tools/model_card.py reads).
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import distill as _distill  # noqa: E402  (the student, its data store, training step and evaluation)
import train as _train  # noqa: E402
from export_onnx import export_model  # noqa: E402

log = _train.logger("repair")

# A state repeats an earlier one when the gripper and the goal are within this of where
# they were (px), and the heading within HEADING_TOL (its cos and sin).
POS_TOL = 2.0
HEADING_TOL = 0.02
# How far back a repeat is looked for, in agent steps (the longest cycle recognised).
CYCLE_MEMORY = 8
SUCCESS_SCORE = 100_000.0


class RepairError(Exception):
    """A problem the user must fix; reported without a traceback."""


def keys_of(states: np.ndarray) -> np.ndarray:
    """What identifies a state for cycle detection, from the state vector (levels/README.md):
    the gripper's world position (px), its heading (cos, sin) and the goal's world position
    (px)."""
    s = np.asarray(states, np.float64)
    return np.concatenate([s[:, 3:5] * 800.0, s[:, 5:7], s[:, 17:19] * 800.0], 1)


def same_state(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.abs(a[[0, 1, 4, 5]] - b[[0, 1, 4, 5]]).max() < POS_TOL and np.abs(a[2:4] - b[2:4]).max() < HEADING_TOL)


def score_of(states: np.ndarray) -> np.ndarray:
    """A rollout's end when it neither succeeded nor failed: minus the goal's distance to the
    target and a little of the gripper's distance to the goal (px)."""
    s = np.asarray(states, np.float64) * 800.0
    return -np.hypot(*(s[:, 17:19] - s[:, 19:21]).T) - 0.3 * np.hypot(*(s[:, 3:5] - s[:, 17:19]).T)


# Each first action is tried played once and held for three steps (a single step often
# only shifts a cycle's phase).
HOLDS = (1, 3)


class SelfRollouts:
    """Each first action from a state (played once, and held for three steps), then the
    student greedily, in a scratch vector env with pixels (8 environments per state, `batch`
    states at once)."""

    def __init__(self, level: str, overrides: dict, horizon: int, batch: int, threads: int | None, channels: int):
        import bge

        self.per_state = 4 * len(HOLDS)
        self.env = bge.NativeVectorEnv(self.per_state * batch, level, overrides, "final", threads, "next_step")
        self.env.reset(0)
        self.horizon, self.batch, self.channels = horizon, batch, channels
        self.rollouts = 0

    def scores(self, act, snaps: np.ndarray, stacks: np.ndarray) -> np.ndarray:
        """[n, 4] scores of each first action from each state (its snapshot row and its
        observed stack); higher is better."""
        out = np.empty((len(snaps), 4))
        for k in range(0, len(snaps), self.batch):
            out[k:k + self.batch] = self._batch(act, snaps[k:k + self.batch], stacks[k:k + self.batch])
        return out

    def _batch(self, act, snaps, stacks) -> np.ndarray:
        env, c, k = self.env, self.channels, self.per_state
        m = k * len(snaps)
        for i, row in enumerate(snaps):
            for j in range(k):
                env.restore(k * i + j, row)
        obs, _r, term, trunc, _ = env.buffers()
        mine = np.repeat(stacks, k, axis=0)  # the observed history, not the restored copies
        score = np.zeros(m)
        done = np.zeros(m, bool)
        first = np.tile(np.repeat(np.arange(4), len(HOLDS)), len(snaps))
        hold = np.tile(np.array(HOLDS), 4 * len(snaps))
        actions = np.zeros(env.num_envs, np.int64)
        actions[:m] = first
        for t in range(self.horizon):
            env.step(actions)
            ended = (term[:m] | trunc[:m]) & ~done
            if ended.any():
                ok = np.asarray(env.successes()[:m], bool)
                score[ended & ok] = SUCCESS_SCORE - 100.0 * t
                score[ended & ~ok & term[:m]] = -SUCCESS_SCORE + 100.0 * t
                score[ended & ~ok & ~term[:m]] = score_of(np.asarray(env.states())[:m])[ended & ~ok & ~term[:m]]
                done |= ended
            if done.all():
                break
            mine = np.concatenate([mine[:, c:], obs[:m, -c:]], axis=1)
            actions[:m] = np.where(t + 1 < hold, first, act(mine))
        live = ~done
        if live.any():
            score[live] = score_of(np.asarray(env.states())[:m])[live]
        self.rollouts += m
        return score.reshape(len(snaps), 4, len(HOLDS)).max(2)


def collect(vec, data, steps: int, act, anchor_probs, rollouts: SelfRollouts, seed: int, channels: int,
            cycle_weight: int) -> dict:
    """Steps the vector env `steps` env-steps with the student driving greedily; every live
    state becomes a sample: a cycle state labelled by rollouts (and executed), the others by
    the anchor's distribution (module doc)."""
    n = vec.num_envs
    obs, _rew, term, trunc, _ = vec.buffers()
    vec.reset(seed)
    hist = data.history
    new = data.add_frames(obs[:, -channels:])
    stacks = np.repeat(new[:, None], hist, axis=1)
    pending = np.zeros(n, bool)
    recent = [deque(maxlen=CYCLE_MEMORY) for _ in range(n)]  # (key, sample row) of the last steps
    known = [[] for _ in range(n)]  # (key, label) of this episode's cycle states
    episodes = successes = cycles = relabelled = departures = 0
    t0 = time.time()
    for _ in range(max(1, steps // n)):
        states = np.asarray(vec.states()).copy()
        keys = keys_of(states)
        probs = anchor_probs(obs)
        labels = probs.argmax(1)
        greedy = act(obs)
        actions = greedy.copy()
        live = ~pending
        cyc = [i for i in np.flatnonzero(live) if any(same_state(keys[i], k) for k, _ in recent[i])]
        fixed = {}
        need = []
        for i in cyc:
            hit = next((lab for k, lab in known[i] if same_state(keys[i], k)), None)
            if hit is None:
                need.append(i)
            else:
                fixed[i] = hit
        if need:
            sc = rollouts.scores(act, vec.snapshots()[need], obs[need])
            for i, row in zip(need, sc):
                # The student's own action unless another is strictly better.
                lab = int(greedy[i]) if row[greedy[i]] >= row.max() else int(row.argmax())
                fixed[i] = lab
                known[i].append((keys[i], lab))
                departures += int(lab != greedy[i])
        rows = np.flatnonzero(live)
        first = data.n
        data.add_samples(stacks[rows], labels[rows], probs[rows].astype(np.float16), states[rows])
        row_of = {int(e): first + j for j, e in enumerate(rows)}
        for i, lab in fixed.items():
            cycles += 1
            one_hot = np.eye(4, dtype=np.float16)[lab]
            # The earlier occurrences of this state in the cycle get the same label.
            for k, r in recent[i]:
                if same_state(keys[i], k):
                    data.labels[r], data.probs[r] = lab, one_hot
                    relabelled += 1
            r = row_of[i]
            data.labels[r], data.probs[r] = lab, one_hot
            # A newly found departure counts `cycle_weight` times (a state seen again, or one
            # where the student's own action is best, once).
            weight = cycle_weight if (i in need and lab != greedy[i]) else 1
            extra = np.repeat(stacks[i][None], weight - 1, axis=0)
            if len(extra) and data.n + len(extra) + n <= len(data.labels):
                data.add_samples(extra, np.full(len(extra), lab), np.repeat(one_hot[None], len(extra), 0),
                                 np.repeat(states[i][None], len(extra), 0))
            actions[i] = lab
        for i in rows:
            recent[i].append((keys[i], row_of[int(i)]))
        vec.step(actions)
        new = data.add_frames(obs[:, -channels:])
        stacks = np.where(pending[:, None], np.repeat(new[:, None], hist, axis=1),
                          np.concatenate([stacks[:, 1:], new[:, None]], axis=1))
        ended = term | trunc
        episodes += int(ended.sum())
        successes += int(sum(s for s, e in zip(vec.successes(), ended) if e))
        for i in np.flatnonzero(ended):
            recent[i].clear()
            known[i].clear()
        pending = ended.copy()
    return {"episodes": episodes, "success_rate": successes / max(episodes, 1), "cycle_states": cycles,
            "departures": departures, "relabelled": relabelled, "collect_s": time.time() - t0}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    _train.add_level_and_out(ap, "output folder")
    ap.add_argument("--init-from", type=Path, required=True, metavar="MODEL.onnx|MODEL.zip",
                    help="the student to repair (an engine model, or a distill.py / finetune.py zip)")
    ap.add_argument("--algo", choices=("ppo", "dqn"), default="ppo")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--steps", type=int, default=60000, help="student-driven env steps per round (default 60,000)")
    ap.add_argument("--horizon", type=int, default=30, help="steps each rollout looks ahead (default 30)")
    ap.add_argument("--cycle-weight", type=int, default=20, help="how many times a cycle state's sample counts")
    ap.add_argument("--n-envs", type=int, default=32)
    ap.add_argument("--rollout-batch", type=int, default=4, help="cycle states tried at once (default 4)")
    ap.add_argument("--epochs", type=float, default=1.0, help="passes over all samples per round (default 1)")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--eval-episodes", type=int, default=200)
    ap.add_argument("--eval-seed", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--torch-threads", type=int, default=None)
    ap.add_argument("--threads", type=int, default=None, help="env threads (default: all cores)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="SPEC §7 overrides")
    return ap


def run(a) -> int:
    import torch

    import bge

    for name in ("rounds", "steps", "horizon", "cycle_weight", "n_envs", "rollout_batch", "batch_size", "eval_episodes"):
        if getattr(a, name) < 1:
            raise RepairError(f"--{name.replace('_', '-')} must be at least 1, found {getattr(a, name)}")
    if a.torch_threads:
        torch.set_num_threads(a.torch_threads)
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    level = _train.resolve_level(a.level)
    overrides = _train.parse_kv(a.set, "--set")
    out: Path = a.out
    out.mkdir(parents=True, exist_ok=True)
    bf16 = _distill.cpu_has_bf16()
    t_start = time.time()
    vec = bge.NativeVectorEnv(a.n_envs, str(level), overrides, "final", a.threads, "next_step")
    cfg = vec.config()
    hist, channels = int(cfg["agent_history_len"]), 1 if cfg["grayscale"] else 3
    max_samples = a.rounds * (a.steps + a.n_envs) * 2 + 1000
    data = _distill.FrameData(a.rounds * (a.steps + 2 * a.n_envs) + 1000, max_samples, hist, (channels, 84, 84),
                              vec.state_len)
    model, _env = _distill.make_student(a.algo, level, overrides, a.lr, a.seed)
    _distill.init_student(model, a.algo, a.init_from)
    frozen, _env2 = _distill.make_student(a.algo, level, overrides, a.lr, a.seed)
    _distill.init_student(frozen, a.algo, a.init_from)
    frozen.policy.set_training_mode(False)

    def act(obs):
        return _distill.act_student(a.algo, model, obs, bf16)

    def anchor(obs):
        return _distill.anchor_probs(a.algo, frozen.policy, obs, bf16)

    rollouts = SelfRollouts(str(level), overrides, a.horizon, a.rollout_batch, a.threads, channels)
    level_name = Path(level).stem
    obs_meta = {"history_len": hist, "grayscale": bool(cfg["grayscale"]), "transpose": bool(cfg["transpose"]),
                "act_repeat": int(cfg["agent_act_repeat"])}
    m0 = _distill.evaluate_student(bge, a.algo, model, level, overrides, a.eval_episodes, a.eval_seed, bf16, metrics=True)
    log(f"{a.init_from}: success {m0['success_rate']:.3f}, truncation {m0['truncation_rate']:.3f} "
        f"({a.eval_episodes} episodes, seed {a.eval_seed})")
    rows, best = [], (float(m0["success_rate"]), -1)
    for r in range(a.rounds):
        t_round = time.time()
        try:
            c = collect(vec, data, a.steps, act, anchor, rollouts, a.seed + 7919 * (r + 1), channels, a.cycle_weight)
        except _distill.DistillError as e:
            raise RepairError(str(e)) from e
        tr = _distill.train_round(a.algo, model, data, a.epochs, a.batch_size, bf16, 0, rng)
        m = _distill.evaluate_student(bge, a.algo, model, level, overrides, a.eval_episodes, a.eval_seed, bf16,
                                      metrics=True)
        row = {"round": r, "samples": data.n, "collect_episodes": c["episodes"],
               "collect_success": round(c["success_rate"], 3), "cycle_states": c["cycle_states"],
               "departures": c["departures"], "collect_s": round(c["collect_s"], 1), "train_s": round(tr["train_s"], 1),
               "samples_per_s": round(tr["samples_per_s"]), "loss": round(tr["loss"], 4),
               "train_acc": round(tr["train_acc"], 3), "success": m["success_rate"], "failure": m["failure_rate"],
               "truncation": m["truncation_rate"], "round_s": round(time.time() - t_round, 1)}
        rows.append(row)
        log(json.dumps(row))
        with open(out / "rounds.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            w.writeheader()
            w.writerows(rows)
        model.save(out / f"model_round{r}.zip")
        if m["success_rate"] > best[0]:
            best = (float(m["success_rate"]), r)
            model.save(out / "best.zip")
            (out / "best.bge.json").write_text(json.dumps(dict(obs_meta, level=level_name), indent=2) + "\n")
            export_model(model, a.algo, out / "best.onnx", obs_meta=obs_meta, level=level_name)
    wall = time.time() - t_start
    _train.write_json(out / "run.json", {
        "level": str(level), "level_name": level_name, "algo": a.algo, "args": {k: str(v) for k, v in vars(a).items()},
        "start": {k: m0[k] for k in ("success_rate", "failure_rate", "truncation_rate")}, "rounds": rows,
        "best_round": best[1], "best_success": best[0], "rollouts": rollouts.rollouts, "samples": data.n,
        "timesteps": a.rounds * a.steps, "wall_seconds": round(wall, 1), "bf16": bf16})
    log(f"done in {wall:.0f} s; best round {best[1]} ({best[0]:.3f})" if best[1] >= 0 else
        f"done in {wall:.0f} s; no round beat the starting student ({best[0]:.3f}): no best.onnx")
    return 0


def main(argv=None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    _train.run_tool("repair.py", main, (RepairError, _distill.DistillError, _train.TrainError))
