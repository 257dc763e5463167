#!/usr/bin/env python3
"""A state teacher by DAgger: the privileged expert's choices distilled into an SB3 PPO
`MlpPolicy` over the state vector, round after round on the states the student itself
visits, so it learns to recover from its own mistakes (Ross, Gordon, Bagnell 2011).

Round 0 is behaviour cloning on expert-driven episodes (with DART-style random executed
actions, Laskey et al. 2017); in every later round the student drives (the expert takes
over with probability beta, halving each round), the expert labels every visited state,
the data is aggregated and the student retrained. Each round ends with a closed-loop
evaluation: the student alone, greedy, on fresh seeded episodes.

With `--teacher MODEL.zip` the labeller is that state policy improved by rollouts
(`research/rollouts.py`) instead of the expert, and the student starts as the policy itself:
one step of approximate policy iteration, the improvement distilled back into a network.

    python -m research.state_dagger --level exp3 --out runs/exp3-state-dagger --rounds 8

Writes OUT/model.zip (an SB3 PPO model, loadable by `bge-distill --teacher` and
`bge-train --init-from`), OUT/data.npz (the aggregated states and labels, so a run
can be resumed with `--resume`) and OUT/rounds.json (per-round samples, wall time and
closed-loop success). Files are written atomically after every round.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from bge import ACTIONS, common
from bge import nets
from bge.teacher import RolloutImprover, load_state_policy
from bge.teacher import add_args as add_rollout_args



def collect(vec, model, n_states: int, *, expert_drives: bool, beta: float, noise: float, rng, labeller=None) -> tuple:
    """`n_states` labelled states from `vec` (a state-only NativeVectorEnv, same_step):
    who drives is the labeller (with `noise` random actions) or the student (the labeller
    instead with probability `beta`); every state is labelled with the labeller's action:
    the engine's expert, or `labeller(snapshots, states)` (a `rollouts.RolloutImprover`'s
    choices). Returns (states, labels, outcome counts of the episodes that ended)."""
    import torch

    _, _, term, trunc, _ = vec.buffers()
    xs, ys = [], []
    res = {"success": 0, "failure": 0, "truncated": 0}
    n = vec.num_envs
    while sum(len(x) for x in xs) < n_states:
        s = np.asarray(vec.states(), dtype=np.float32).copy()
        y = vec.expert_actions().copy() if labeller is None else labeller(vec.snapshots(), s)
        xs.append(s)
        ys.append(y)
        if expert_drives:
            act = y.copy()
            flip = rng.random(n) < noise
        else:
            with torch.no_grad():
                act = model.policy.get_distribution(torch.as_tensor(s)).distribution.probs.argmax(1).numpy()
            flip = np.zeros(n, bool)
            take = rng.random(n) < beta
            act[take] = y[take]
        act[flip] = rng.integers(0, ACTIONS, int(flip.sum()))
        vec.step(act.astype(np.int64))
        done = term | trunc
        if done.any():
            finals = vec.final_infos()
            for i in np.flatnonzero(done):
                ok = bool(finals[i] and finals[i]["is_success"])
                res["success" if ok else ("failure" if term[i] else "truncated")] += 1
    return np.concatenate(xs), np.concatenate(ys), res


def train(model, x: np.ndarray, y: np.ndarray, epochs: int, batch: int, lr: float, rng) -> float:
    """Behaviour cloning of the actor on (x, y): cross-entropy of the policy's action
    distribution; returns the last epoch's training accuracy."""
    import torch

    pol = model.policy
    params = list(pol.mlp_extractor.policy_net.parameters()) + list(pol.action_net.parameters())
    opt = torch.optim.Adam(params, lr)
    xt, yt = torch.as_tensor(x), torch.as_tensor(y)
    acc = 0.0
    pol.set_training_mode(True)
    for _ in range(epochs):
        perm = torch.as_tensor(rng.permutation(len(x)))
        hits = 0
        for i in range(0, len(x), batch):
            b = perm[i:i + batch]
            logits = pol.action_net(pol.mlp_extractor.forward_actor(pol.extract_features(xt[b])))
            loss = torch.nn.functional.cross_entropy(logits, yt[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            hits += int((logits.argmax(1) == yt[b]).sum())
        acc = hits / len(x)
    pol.set_training_mode(False)
    return acc


def evaluate(level: str, model, episodes: int, seed: int) -> dict:
    """The student alone, greedy, over `episodes` episodes seeded as `bge eval --seed seed`
    plays them (`bge.evaluation.evaluate_seeded`)."""
    import torch
    from bge.evaluation import evaluate_seeded

    def act(states):
        with torch.no_grad():
            return model.policy.get_distribution(torch.as_tensor(states)).distribution.probs.argmax(1).numpy()

    m = evaluate_seeded(act, level, episodes, seed, obs_type="state")
    return {"success": m["success_rate"], "failure": m["failure_rate"], "truncated": m["truncation_rate"]}


def save_atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".part" + path.suffix)
    write(tmp)
    os.replace(tmp, path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.state_dagger", description=__doc__.split("\n\n")[0])
    common.add_level_and_out(ap)
    ap.add_argument("--rounds", type=int, default=8, help="DAgger rounds after the first cloning (default 8)")
    ap.add_argument("--bc-states", type=int, default=40_000, help="expert-driven states of round 0 (default 40,000)")
    ap.add_argument("--round-states", type=int, default=30_000, help="student-driven states per round (default 30,000)")
    ap.add_argument("--envs", type=int, default=32, help="environments stepped together (default 32)")
    ap.add_argument("--noise", type=float, default=0.2, help="round 0: share of random executed actions (default 0.2)")
    ap.add_argument("--beta", type=float, default=0.5, help="round 1's expert share of the driving; halves each round")
    ap.add_argument("--net", default="512,512,512",
                    help="actor and critic hidden sizes (default 512,512,512; ReLU, as bge-train --obs state)")
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--eval-seed", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, help="Rust threads for stepping and labelling (default: every core)")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--teacher", type=Path, metavar="MODEL.zip",
                    help="label with this state policy improved by rollouts (research/rollouts.py) instead of the "
                         "engine's expert: approximate policy iteration; the student starts as this policy")
    add_rollout_args(ap)  # with --teacher
    ap.add_argument("--resume", action="store_true", help="continue from OUT/model.zip and OUT/data.npz")
    a = ap.parse_args(argv)
    for name, lo in (("rounds", 0), ("bc_states", 1), ("round_states", 1), ("envs", 1), ("epochs", 1), ("batch", 1),
                     ("eval_episodes", 0)):
        if getattr(a, name) < lo:
            ap.error(f"--{name.replace('_', '-')} must be at least {lo}")
    if a.teacher is not None and a.horizon < 1:
        ap.error("--horizon must be at least 1")
    import torch
    from stable_baselines3 import PPO

    import bge
    from bge._bge import NativeVectorEnv
    from bge.sb3 import BgeVecEnv

    torch.set_num_threads(a.torch_threads)
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    try:
        level = bge.resolve_level(a.level)
    except FileNotFoundError as e:
        print(f"state_dagger: {e}", file=sys.stderr)
        return 2
    net = [int(n) for n in a.net.split(",")]
    a.out.mkdir(parents=True, exist_ok=True)
    spaces = BgeVecEnv(1, level, obs_type="state", curriculum="final")
    state_len = spaces.observation_space.shape[0]
    labeller = None
    if a.teacher is not None:
        # The labels improve the teacher as it was given, whatever the student becomes.
        try:
            teacher = load_state_policy(a.teacher, state_len)
        except common.TrainError as e:
            print(f"state_dagger: --teacher {e}", file=sys.stderr)
            return 2
        improver = RolloutImprover(teacher, level, horizon=a.horizon, margin=a.margin,
                                             reward_scale=a.reward_scale, batch=a.envs, threads=a.threads)
        labeller = lambda snaps, states: improver.improve(snaps, states)[0]  # noqa: E731
    rounds_log = []
    x, y = np.zeros((0, state_len), np.float32), np.zeros(0, np.int64)
    if a.resume:
        model = PPO.load(a.out / "model.zip", env=spaces, device="cpu")
        with np.load(a.out / "data.npz") as f:
            x, y = f["states"], f["labels"]
        rounds_log = json.loads((a.out / "rounds.json").read_text())["rounds"]
    elif a.teacher is not None:
        model = PPO.load(a.teacher, env=spaces, device="cpu")  # the student: a copy that learns
    else:
        kwargs = {**nets.default_policy_kwargs("ppo", "spec", "state"), "net_arch": dict(pi=net, vf=net)}
        model = PPO("MlpPolicy", spaces, policy_kwargs=kwargs, device="cpu", seed=a.seed)
    first = len(rounds_log)
    vec = NativeVectorEnv(a.envs, level, None, "final", a.threads, "same_step")
    vec.set_pixels(False)
    vec.reset([a.seed * 100_003 + len(rounds_log) * 10_007 + i for i in range(a.envs)])
    for r in range(first, a.rounds + 1):
        t0 = time.perf_counter()
        beta = 0.0 if r == 0 else a.beta * 0.5 ** (r - 1)
        xs, ys, seen = collect(vec, model, a.bc_states if r == 0 else a.round_states, expert_drives=r == 0,
                               beta=beta, noise=a.noise, rng=rng, labeller=labeller)
        t_collect = time.perf_counter() - t0
        x, y = np.concatenate([x, xs]), np.concatenate([y, ys])
        t1 = time.perf_counter()
        acc = train(model, x, y, a.epochs, a.batch, a.lr, rng)
        t_train = time.perf_counter() - t1
        t2 = time.perf_counter()
        ev = evaluate(level, model, a.eval_episodes, a.eval_seed) if a.eval_episodes else {}
        t_eval = time.perf_counter() - t2
        n_ep = max(sum(seen.values()), 1)
        row = {"round": r, "driver": "expert" if r == 0 else f"student (expert share {beta:.3f})",
               "new_states": len(xs), "states": len(x), "collect_s": round(t_collect, 1),
               "labels_per_s": round(len(xs) / max(t_collect, 1e-9), 1), "train_s": round(t_train, 1),
               "train_accuracy": round(acc, 4), "driving": {k: round(v / n_ep, 3) for k, v in seen.items()},
               "eval": ev, "eval_s": round(t_eval, 1)}
        rounds_log.append(row)
        print(json.dumps(row), flush=True)
        save_atomic(a.out / "model.zip", lambda p: model.save(p))
        save_atomic(a.out / "data.npz", lambda p: np.savez_compressed(p, states=x, labels=y))
        save_atomic(a.out / "rounds.json", lambda p: p.write_text(json.dumps(
            {"level": str(level), "args": {k: str(v) for k, v in vars(a).items()}, "rounds": rounds_log}, indent=2)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
