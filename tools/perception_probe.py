#!/usr/bin/env python3
"""Probes for a pixel policy split into perception and control: a network that estimates the
state a view-limited teacher reads (`bge.sb3.SeenState`), and the teacher acting on the
estimate. Two measurements, neither of which trains a shipped model:

    python tools/perception_probe.py teacher --level levels/exp3.ron \\
        --teacher models/teachers/exp3_seen_teacher.zip --episodes 200 --vel-noise 0.05 --vel-noise 0.1

plays the teacher on the `bge eval --seed SEED` episodes three ways: on the state vector as it
is, on its *canonical* form (below), and on the canonical form with Gaussian noise on every
position (`--pos-noise` px) and velocity (each `--vel-noise`, a fraction of `agent_speed`).
That is how well a perfect, and a slightly wrong, state estimator would do with this teacher.

    python tools/perception_probe.py localize --level levels/exp3.ron \\
        --teacher models/teachers/exp3_seen_teacher.zip --samples 30000 --steps 1200 [--fields goal]

collects frames with the teacher driving (each action random with probability `--noise`), and
trains a network to regress the canonical seen state from the stacked frames: `--arch nature`,
SB3's Nature CNN and an FC layer; `ssm`, the same with a spatial soft-argmax over 32 keypoint
maps of its first layer; `values`, the Nature trunk beside an FC layer over each frame's
per-gray-value moments (the share of the pixels of each of the 256 gray values, their centroid
and second moments: the frames are flat colours, so a gray value is an object class; the
moments have no weights). Every `--eval-every` steps it prints the mean
absolute error on frames of other episodes (seed + 1), in px and fractions of `agent_speed`,
next to predicting the training mean.

The canonical form removes what the pixels cannot tell apart, so that a regression target is
a function of the frames: the goal (a square) looks the same turned by 90 degrees, so its angle is
written as the cos and sin of 4x the angle (decoded to the representative within 45 degrees of the
heading); a clutter rectangle looks the same turned by 180 degrees or turned by 90 with its sides
swapped, so its angle is taken to the representative within 45 degrees (its sides swapped to
match), written the same way; the clutter slots, which the pixels do not number, are sorted
by distance to the gripper (those in view first); and everything outside the view is zero, as
`SeenState` makes it.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train as _train  # noqa: E402  (level resolution, errors, JSON)

H, S = 21, 12  # the state vector's head and clutter-slot sizes (levels/README.md)
GOAL_ANGLE, SLOT_ANGLE, SLOT_SIDES = (9, 10), (3, 4), (5, 6)
FLAGS_HEAD = (13, 16)  # goal and target inside the view
SLOT_FLAGS = (0, 7)  # present, inside the view
POSITIONS_HEAD = (7, 8, 14, 15)
VELOCITIES_HEAD = (0, 1, 11, 12)
SLOT_POSITIONS, SLOT_VELOCITIES = (1, 2), (8, 9)
#: What `localize` reports: field group -> (indices, unit multiplier, unit).
GROUPS = {
    "gripper velocity": ((0, 1), 1.0, "agent_speed"),
    "gripper spin": ((2,), 1.0, "agent_ang_speed"),
    "goal position": ((7, 8), 400.0, "px"),
    "goal velocity": ((11, 12), 1.0, "agent_speed"),
    "target position": ((14, 15), 400.0, "px"),
    "nearest clutter position": ((H + 1, H + 2), 400.0, "px"),
}


def slots_of(d: int) -> int:
    k = (d - H) // S
    if d != H + S * k:
        raise _train.TrainError(f"a state vector has {H} + {S} x slots values, found {d}")
    return k


def encode(raw: np.ndarray) -> np.ndarray:
    """The canonical seen state of state vectors `raw` [B, D] (module doc), angles as the cos
    and sin of 4x the angle: what a perception network regresses."""
    from bge.sb3 import seen_state_gate
    import torch

    x = np.array(raw, np.float32, copy=True)
    k = slots_of(x.shape[1])
    phi = np.arctan2(x[:, GOAL_ANGLE[1]], x[:, GOAL_ANGLE[0]])
    x[:, GOAL_ANGLE[0]], x[:, GOAL_ANGLE[1]] = np.cos(4 * phi), np.sin(4 * phi)
    for j in range(k):
        o = H + S * j
        psi = np.arctan2(x[:, o + SLOT_ANGLE[1]], x[:, o + SLOT_ANGLE[0]])
        psi = (psi + np.pi / 2) % np.pi - np.pi / 2
        swap = np.abs(psi) >= np.pi / 4
        w, h = x[:, o + SLOT_SIDES[0]].copy(), x[:, o + SLOT_SIDES[1]].copy()
        x[:, o + SLOT_SIDES[0]], x[:, o + SLOT_SIDES[1]] = np.where(swap, h, w), np.where(swap, w, h)
        present = x[:, o] > 0
        x[:, o + SLOT_ANGLE[0]] = np.where(present, np.cos(4 * psi), 0.0)
        x[:, o + SLOT_ANGLE[1]] = np.where(present, np.sin(4 * psi), 0.0)
    if k:
        slots = x[:, H:].reshape(len(x), k, S)
        seen = slots[:, :, SLOT_FLAGS[0]] * slots[:, :, SLOT_FLAGS[1]]
        dist = np.hypot(slots[:, :, SLOT_POSITIONS[0]], slots[:, :, SLOT_POSITIONS[1]]) + (1 - seen) * 100.0
        order = np.argsort(dist, 1, kind="stable")
        x[:, H:] = np.take_along_axis(slots, order[:, :, None], 1).reshape(len(x), -1)
    return x * seen_state_gate(torch.from_numpy(x)).numpy()


def _quarter(c4, s4):
    """cos and sin of a from those of 4a, a within 45 degrees of 0 (two half-angle steps;
    no atan2, so the function exports to ONNX as it is)."""
    import torch

    r = torch.sqrt(c4 * c4 + s4 * s4).clamp_min(1e-6)
    c4, s4 = c4 / r, s4 / r
    c2 = torch.sqrt(((1 + c4) / 2).clamp_min(0))
    s2 = torch.sign(s4) * torch.sqrt(((1 - c4) / 2).clamp_min(0))
    return torch.sqrt(((1 + c2) / 2).clamp_min(0)), torch.sign(s2) * torch.sqrt(((1 - c2) / 2).clamp_min(0))


def decode(z):
    """An encoded (or estimated) state, torch [B, D], as the state vector the teacher reads:
    flags rounded to 0/1, angles back to cos and sin, everything outside the view zeroed."""
    import torch
    from bge.sb3 import seen_state_gate

    z = z.clone()
    k = slots_of(z.shape[1])
    for i in FLAGS_HEAD + tuple(H + S * j + f for j in range(k) for f in SLOT_FLAGS):
        z[:, i] = (z[:, i] > 0.5).float()
    z[:, GOAL_ANGLE[0]], z[:, GOAL_ANGLE[1]] = _quarter(z[:, GOAL_ANGLE[0]], z[:, GOAL_ANGLE[1]])
    for j in range(k):
        o = H + S * j
        z[:, o + SLOT_ANGLE[0]], z[:, o + SLOT_ANGLE[1]] = _quarter(z[:, o + SLOT_ANGLE[0]], z[:, o + SLOT_ANGLE[1]])
    return z * seen_state_gate(z)


def canonical(raw: np.ndarray) -> np.ndarray:
    """The state vector the teacher reads from a perfect estimate: decode(encode(raw))."""
    import torch

    return decode(torch.from_numpy(encode(raw))).numpy()


def add_noise(x: np.ndarray, pos_px: float, vel: float, rng) -> np.ndarray:
    """Gaussian noise on every non-zero position (px) and velocity (fraction of agent_speed)."""
    x = x.copy()
    k = slots_of(x.shape[1])
    pos = list(POSITIONS_HEAD) + [H + S * j + f for j in range(k) for f in SLOT_POSITIONS]
    v = list(VELOCITIES_HEAD) + [H + S * j + f for j in range(k) for f in SLOT_VELOCITIES]
    x[:, pos] += rng.normal(0.0, pos_px / 400.0, (len(x), len(pos))) * (x[:, pos] != 0)
    x[:, v] += rng.normal(0.0, vel, (len(x), len(v))) * (x[:, v] != 0)
    return x


class Teacher:
    """The state teacher, greedy, reading `view(raw states)`."""

    def __init__(self, path: Path, state_len: int):
        from rollouts import load_state_policy

        self.policy = load_state_policy(path, state_len)

    def probs(self, x: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            return self.policy.get_distribution(torch.from_numpy(np.asarray(x, np.float32))).distribution.probs.numpy()


def probe_teacher(a) -> dict:
    from bge.evaluation import evaluate_seeded
    import bge

    level = str(_train.resolve_level(a.level))
    d = bge.NativeVectorEnv(1, level, None, "final", 1, "next_step").state_len
    teacher = Teacher(Path(a.teacher), d)
    rng = np.random.default_rng(a.seed)
    views = [("as given", lambda x: x), ("canonical", canonical)]
    for v in a.vel_noise or [0.05]:
        views.append((f"canonical, noise {a.pos_noise:g} px and {v:g} of agent_speed",
                      lambda x, v=v: add_noise(canonical(x), a.pos_noise, v, rng)))
    rows = []
    for name, view in views:
        m = evaluate_seeded(lambda s: teacher.probs(view(s)).argmax(1), level, a.episodes, a.seed,
                            obs_type="state", batch=32)
        rows.append({"view": name, "success": m["success_rate"], "failure": m["failure_rate"],
                     "truncation": m["truncation_rate"]})
        print(f"{name:50s} success {m['success_rate']:.3f}  failure {m['failure_rate']:.3f}  "
              f"truncation {m['truncation_rate']:.3f}", flush=True)
    return {"probe": "teacher", "level": a.level, "teacher": a.teacher, "episodes": a.episodes, "seed": a.seed,
            "rows": rows}


def build_net(arch: str, channels: int, out: int):
    """The regression network for `localize` (module doc)."""
    import torch
    from torch import nn

    def rest(fc: int):
        return nn.Sequential(nn.Conv2d(32, 64, 4, 2), nn.ReLU(), nn.Conv2d(64, 64, 3, 1), nn.ReLU(), nn.Flatten(),
                             nn.Linear(3136, fc), nn.ReLU())

    class Nature(nn.Module):
        def __init__(self):
            super().__init__()
            self.c1 = nn.Sequential(nn.Conv2d(channels, 32, 8, 4), nn.ReLU())
            self.rest = rest(512)
            self.out = nn.Linear(512, out)

        def forward(self, x):
            return self.out(self.rest(self.c1(x)))

    class SoftArgmax(nn.Module):
        def __init__(self, k: int = 32):
            super().__init__()
            self.c1 = nn.Sequential(nn.Conv2d(channels, 32, 8, 4), nn.ReLU())
            self.kp = nn.Conv2d(32, k, 1)
            self.rest = rest(256)
            g = (torch.arange(20).float() + 0.5) / 20 * 2 - 1
            self.register_buffer("gx", g.view(1, 20).expand(20, 20).reshape(-1).clone())
            self.register_buffer("gy", g.view(20, 1).expand(20, 20).reshape(-1).clone())
            self.out = nn.Sequential(nn.Linear(3 * k + 256, 512), nn.ReLU(), nn.Linear(512, out))

        def forward(self, x):
            h = self.c1(x)
            m = self.kp(h).flatten(2)
            p = torch.softmax(m, -1)
            f = torch.cat([(p * self.gx).sum(-1), (p * self.gy).sum(-1), torch.tanh(m.amax(-1) / 5)], 1)
            return self.out(torch.cat([f, self.rest(h)], 1))

    class Values(nn.Module):
        """Per frame and gray value, the share of the frame's pixels of that value and their
        centroid and second moments (no weights: the frames are flat colours, so each object
        class is a gray value), read by an FC layer beside the Nature trunk."""

        def __init__(self):
            super().__init__()
            self.channels = channels
            g = (torch.arange(84).float() + 0.5) / 84 * 2 - 1
            gx, gy = g.view(1, 84).expand(84, 84).reshape(-1), g.view(84, 1).expand(84, 84).reshape(-1)
            self.register_buffer("basis", torch.stack([torch.ones_like(gx), gx, gy, gx * gx, gy * gy, gx * gy], 1))
            self.fc = nn.Sequential(nn.Linear(channels * 256 * 6, 512), nn.ReLU())
            self.c1 = nn.Sequential(nn.Conv2d(channels, 32, 8, 4), nn.ReLU())
            self.rest = rest(256)
            self.out = nn.Sequential(nn.Linear(512 + 256, 512), nn.ReLU(), nn.Linear(512, out))

        def moments(self, x):
            n = x.shape[0] * self.channels
            v = torch.round(x.reshape(n, -1) * 255).long().clamp(0, 255)
            onehot_sum = torch.zeros(n, 256, 6)
            onehot_sum.scatter_add_(1, v.unsqueeze(-1).expand(n, v.shape[1], 6), self.basis.expand(n, -1, -1))
            area = onehot_sum[..., 0]
            safe = area.clamp_min(1.0)
            cx, cy = onehot_sum[..., 1] / safe, onehot_sum[..., 2] / safe
            has = (area > 0).float()
            f = torch.stack([area / 7056 * 10, cx, cy, (onehot_sum[..., 3] / safe - cx * cx) * 10 * has,
                             (onehot_sum[..., 4] / safe - cy * cy) * 10 * has, (onehot_sum[..., 5] / safe - cx * cy) * 10 * has], -1)
            return f.reshape(x.shape[0], -1)

        def forward(self, x):
            with torch.no_grad():
                f = self.moments(x)
            return self.out(torch.cat([self.fc(f), self.rest(self.c1(x))], 1))

    return {"nature": Nature, "ssm": SoftArgmax, "values": Values}[arch]()


class _CanonicalTeacher:
    """distill.collect's labeller: the teacher on the canonical state."""

    def __init__(self, teacher: Teacher):
        self.teacher = teacher

    def label(self, vec, live):
        p = self.teacher.probs(canonical(np.asarray(vec.states())))
        return p.argmax(1), p.astype(np.float16)


def probe_localize(a) -> dict:
    import torch

    import bge
    import distill

    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    level = str(_train.resolve_level(a.level))
    vec = bge.NativeVectorEnv(a.n_envs, level, None, "final", a.threads, "next_step")
    cfg = vec.config()
    hist, channels = int(cfg["agent_history_len"]), 1 if cfg["grayscale"] else 3
    teacher = _CanonicalTeacher(Teacher(Path(a.teacher), vec.state_len))
    held = max(a.n_envs, a.samples // 10)

    def gather(n: int, seed: int):
        data = distill.FrameData(n + 2 * a.n_envs, n + a.n_envs, hist, (channels, 84, 84), vec.state_len)
        distill.collect(vec, data, n, "expert", None, "ppo", a.noise, 1.0, False, rng, seed, channels, teacher)
        return data, encode(data.states[:data.n])

    t0 = time.time()
    train_data, train_y = gather(a.samples, a.seed)
    test_data, test_y = gather(held, a.seed + 1)
    print(f"{train_data.n} training and {test_data.n} held-out samples in {time.time() - t0:.0f} s", flush=True)
    mean, std = train_y.mean(0), np.maximum(train_y.std(0), 1e-2)
    fields = sorted({i for g in GROUPS.values() for i in g[0]}) if a.fields == "groups" else (
        [7, 8] if a.fields == "goal" else list(range(train_y.shape[1])))
    net = build_net(a.arch, hist * channels, train_y.shape[1])
    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    y = torch.from_numpy((train_y - mean) / std)
    test_rows = np.arange(min(test_data.n, 2048))
    test_obs = test_data.batch(test_rows)

    def frames(obs):
        x = torch.from_numpy(obs).float() / 255.0
        return 1.0 - x if a.invert else x

    def report(step: int, loss: float) -> dict:
        with torch.no_grad():
            pred = net(frames(test_obs)).numpy() * std + mean
        err, base = np.abs(pred - test_y[test_rows]), np.abs(mean - test_y[test_rows])
        row = {"step": step, "train_loss": loss}
        parts = []
        for name, (idx, mult, unit) in GROUPS.items():
            e, b = float(err[:, idx].mean() * mult), float(base[:, idx].mean() * mult)
            row[name] = {"mae": e, "mean_predictor": b, "unit": unit}
            parts.append(f"{name} {e:.3g} ({b:.3g})")
        print(f"step {step:5d} loss {loss:.3f}  held-out MAE (the mean's): " + ", ".join(parts), flush=True)
        return row

    rows, losses, t0 = [], [], time.time()
    for step in range(1, a.steps + 1):
        idx = rng.integers(0, train_data.n, a.batch_size)
        out = net(frames(train_data.batch(idx)))
        loss = ((out - y[idx])[:, fields] ** 2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if step % a.eval_every == 0 or step == a.steps:
            rows.append(report(step, float(np.mean(losses[-50:]))))
    dt = time.time() - t0
    return {"probe": "localize", "level": a.level, "arch": a.arch, "fields": a.fields, "samples": train_data.n,
            "held_out": test_data.n, "steps": a.steps, "batch_size": a.batch_size, "lr": a.lr,
            "samples_per_s": a.steps * a.batch_size / max(dt, 1e-9), "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="probe", required=True)
    for name in ("teacher", "localize"):
        p = sub.add_parser(name)
        p.add_argument("--level", required=True, help="level file or name in levels/")
        p.add_argument("--teacher", required=True, help="a state policy MODEL.zip (tools/train.py --obs state)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--torch-threads", type=int, default=None)
        p.add_argument("--json", type=Path, help="also write the result here")
    t = sub.choices["teacher"]
    t.add_argument("--episodes", type=int, default=200)
    t.add_argument("--pos-noise", type=float, default=3.0, help="px (default 3, about a cell of the 84 x 84 frame)")
    t.add_argument("--vel-noise", type=float, action="append", help="fraction of agent_speed; repeat (default 0.05)")
    lo = sub.choices["localize"]
    lo.add_argument("--samples", type=int, default=30000, help="training samples (10%% more are held out)")
    lo.add_argument("--steps", type=int, default=1200, help="gradient steps")
    lo.add_argument("--batch-size", type=int, default=256)
    lo.add_argument("--lr", type=float, default=3e-4)
    lo.add_argument("--arch", choices=("nature", "ssm", "values"), default="nature")
    lo.add_argument("--fields", choices=("all", "groups", "goal"), default="all",
                    help="which fields the loss covers: all, the reported groups, or the goal's position")
    lo.add_argument("--invert", action="store_true", help="feed 1 - frame (dark background)")
    lo.add_argument("--noise", type=float, default=0.1, help="probability of a random executed action")
    lo.add_argument("--n-envs", type=int, default=32)
    lo.add_argument("--threads", type=int, default=None, help="env threads")
    lo.add_argument("--eval-every", type=int, default=200)
    a = ap.parse_args(argv)
    if a.probe == "teacher":
        if a.episodes < 1:
            ap.error("--episodes must be at least 1")
        if not (np.isfinite(a.pos_noise) and a.pos_noise >= 0) or not all(np.isfinite(v) and v >= 0 for v in a.vel_noise or []):
            ap.error("noise must be finite and 0 or more")
    else:
        for name in ("samples", "steps", "batch_size", "n_envs", "eval_every"):
            if getattr(a, name) < 1:
                ap.error(f"--{name.replace('_', '-')} must be at least 1")
        if a.samples < a.n_envs:
            ap.error("--samples must be at least --n-envs")
    import torch

    if a.torch_threads:
        torch.set_num_threads(a.torch_threads)
    res = probe_teacher(a) if a.probe == "teacher" else probe_localize(a)
    if a.json:
        _train.write_json(a.json, res)
    return 0


if __name__ == "__main__":
    _train.run_tool("perception_probe.py", main, (_train.TrainError,))
