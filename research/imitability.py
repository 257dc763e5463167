"""How imitable is the expert? A probe to run before a long distillation.

Drives a state-only vector env with the expert (plus random executed actions), records
each state's state vector, the expert's action and its rollout score of every action,
then trains a small MLP on the *state vector* (privileged input: an upper bound for a pixel
student) and reports, on held-out states, how often its choice is the expert's label and
how often it is near-optimal (within the expert's override margin of the best score).

    python -m research.imitability --level levels/exp3.ron --steps 1000 --envs 16

A teacher whose near-optimal rate stays far below 1 under this probe will not be learnt
from pixels either.
"""
import argparse
import sys
import time

import numpy as np

import bge


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.imitability", description=__doc__.split("\n\n")[0])
    ap.add_argument("--level", default="levels/exp3.ron")
    ap.add_argument("--steps", type=int, default=1000, help="vector steps (states = steps x envs)")
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--noise", type=float, default=0.1, help="probability of a random executed action")
    ap.add_argument("--margin", type=float, default=40.0, help="near-optimal: within this of the best score")
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--horizon", type=int, default=None, help="the expert's rollout horizon (0: its reactive controller alone)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--closed-loop", type=int, default=200, metavar="EPISODES",
                    help="then let each MLP drive this many episodes and report its outcomes (0: skip)")
    a = ap.parse_args(argv)
    import torch
    from bge._bge import NativeVectorEnv

    torch.manual_seed(a.seed)
    torch.set_num_threads(1)
    vec = NativeVectorEnv(a.envs, a.level, None, curriculum="final")
    vec.set_pixels(False)
    if a.horizon is not None:
        vec.set_expert_horizon(a.horizon)
    vec.reset(a.seed)
    rng = np.random.default_rng(a.seed)
    xs, ys, ss = [], [], []
    t0 = time.time()
    for _ in range(a.steps):
        xs.append(vec.states().copy())
        ys.append(vec.expert_actions().copy())
        ss.append(vec.expert_scores().copy())
        act = ys[-1].copy()
        flip = rng.random(a.envs) < a.noise
        act[flip] = rng.integers(0, bge.ACTIONS, int(flip.sum()))
        vec.step(act)
    collect_s = time.time() - t0
    x, y, s = np.concatenate(xs), np.concatenate(ys), np.concatenate(ss)
    near = s >= s.max(1, keepdims=True) - a.margin
    print(f"{len(y)} states in {collect_s:.0f} s; label shares F/B/L/R {np.round(np.bincount(y, minlength=4) / len(y), 3)}; "
          f"near-optimal actions per state {near.sum(1).mean():.2f}; the expert's own label near-optimal {near[np.arange(len(y)), y].mean():.3f}")
    xt = torch.tensor(x)
    xt_stats = (xt.mean(0), xt.std(0) + 1e-3)
    xt = (xt - xt_stats[0]) / xt_stats[1]
    yt, nt = torch.tensor(y), torch.tensor(near)
    cut = int(len(y) * 0.8)
    for mode in ("hard", "near-optimal set"):
        torch.manual_seed(a.seed)
        net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU(),
                                  torch.nn.Linear(256, bge.ACTIONS))
        opt = torch.optim.Adam(net.parameters(), 1e-3)
        soft = nt.float() / nt.float().sum(1, keepdim=True)
        for _ in range(a.epochs):
            perm = torch.randperm(cut)
            for i in range(0, cut, 256):
                b = perm[i:i + 256]
                logits = net(xt[b])
                if mode == "hard":
                    loss = torch.nn.functional.cross_entropy(logits, yt[b])
                else:
                    loss = -(soft[b] * torch.log_softmax(logits, 1)).sum(1).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
        with torch.no_grad():
            pick = net(xt[cut:]).argmax(1)
        acc = (pick == yt[cut:]).float().mean().item()
        ok = nt[cut:][torch.arange(len(pick)), pick].float().mean().item()
        print(f"state MLP ({mode} targets): held-out label accuracy {acc:.3f}, near-optimal choice {ok:.3f}")
        if a.closed_loop > 0:
            mean, std = xt_stats
            res = drive(a.level, a.envs, a.closed_loop, a.seed + 1000, lambda s: net((torch.tensor(s) - mean) / std).argmax(1).numpy())
            print(f"state MLP ({mode} targets) driving {a.closed_loop} episodes: success {res['success'] / a.closed_loop:.2f}, "
                  f"failure {res['failure'] / a.closed_loop:.2f}, truncation {res['truncated'] / a.closed_loop:.2f}")
    return 0


def drive(level: str, envs: int, episodes: int, seed: int, policy) -> dict:
    """Outcome counts of `episodes` state-only episodes driven by `policy(states) -> actions`."""
    import torch
    from bge._bge import NativeVectorEnv

    vec = NativeVectorEnv(envs, level, None, "final", None, "same_step")
    vec.set_pixels(False)
    vec.reset(seed)
    _obs, _rew, term, trunc, _ = vec.buffers()
    res = {"success": 0, "failure": 0, "truncated": 0}
    while sum(res.values()) < episodes:
        with torch.no_grad():
            actions = policy(np.asarray(vec.states(), dtype=np.float32))
        vec.step(np.asarray(actions, dtype=np.int64))
        if (term | trunc).any():
            finals = vec.final_infos()
            for i in np.flatnonzero(term | trunc):
                ok = bool(finals[i] and finals[i]["is_success"])
                res["success" if ok else ("failure" if term[i] else "truncated")] += 1
    return res


if __name__ == "__main__":
    sys.exit(main())
