#!/usr/bin/env python3
"""Probes for a pixel policy split into perception and control: a network that estimates the
state a view-limited teacher reads (`bge.sb3.SeenState`), and the teacher acting on the
estimate. Three probes (none has trained a shipped model so far):

    python -m research.perception_probe teacher --level levels/exp3.ron \\
        --teacher models/teachers/exp3_seen_teacher.zip --episodes 200 --vel-noise 0.05 --vel-noise 0.1

plays the teacher on the `bge eval --seed SEED` episodes three ways: on the state vector as it
is, on its *canonical* form (below), and on the canonical form with Gaussian noise on every
position (`--pos-noise` px) and velocity (each `--vel-noise`, a fraction of `agent_speed`).
That is how well a perfect, and a slightly wrong, state estimator would do with this teacher.

    python -m research.perception_probe localize --level levels/exp3.ron \\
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

    python -m research.perception_probe student --level levels/exp3.ron \\
        --teacher models/teachers/exp3_seen_teacher.zip --out runs/perc1 [--bc-steps 150000 --rounds 1]

builds the split as one policy: the `values` network estimates the canonical seen state, and
the teacher's own actor and critic (copied, not trained) act on the estimate. Round 0 trains
the estimator by regression on teacher-driven frames; each later round lets the student drive,
adds its frames and trains on all of them (DAgger, with the state as the label). After each
round it plays `--eval-episodes` closed-loop episodes (seed `--eval-seed`). OUT gets
student_round<R>.pt (the policy's state dict) and model.onnx, an engine model written with only
the operators the engine's model check allows (`engine_form`), so `bge eval` runs it.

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

from bge import common, distill, state_layout
from bge.sb3 import GOAL_IN_VIEW, SLOT_IN_VIEW, STATE_HEAD as H, STATE_SLOT as S, TARGET_IN_VIEW

# The fields this probe reads, by name from the binding's layout (`bge.state_layout`).
_HEAD, _SLOT = state_layout(0)["head"], state_layout(0)["slot"]


def _at(table, *names) -> tuple:
    return tuple(i for n in names for i in range(*table[n]))


GOAL_ANGLE, SLOT_ANGLE, SLOT_SIDES = _at(_HEAD, "goal_angle"), _at(_SLOT, "angle"), _at(_SLOT, "half_size")
FLAGS_HEAD = (GOAL_IN_VIEW, TARGET_IN_VIEW)
SLOT_FLAGS = (_SLOT["present"][0], SLOT_IN_VIEW)  # present, inside the view
POSITIONS_HEAD = _at(_HEAD, "goal_position", "target_position")
VELOCITIES_HEAD = _at(_HEAD, "gripper_velocity", "goal_velocity")
SLOT_POSITIONS, SLOT_VELOCITIES = _at(_SLOT, "position"), _at(_SLOT, "velocity")
#: What `localize` reports: field group -> (indices, unit multiplier, unit).
GROUPS = {
    "gripper velocity": (_at(_HEAD, "gripper_velocity"), 1.0, "agent_speed"),
    "gripper spin": (_at(_HEAD, "gripper_spin"), 1.0, "agent_ang_speed"),
    "goal position": (_at(_HEAD, "goal_position"), 400.0, "px"),
    "goal velocity": (_at(_HEAD, "goal_velocity"), 1.0, "agent_speed"),
    "target position": (_at(_HEAD, "target_position"), 400.0, "px"),
    "nearest clutter position": (tuple(H + i for i in SLOT_POSITIONS), 400.0, "px"),
}


def slots_of(d: int) -> int:
    k = (d - H) // S
    if d != H + S * k:
        raise common.TrainError(f"a state vector has {H} + {S} x slots values, found {d}")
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


def _quarter(c4, s4, sqrt=None, sign=None):
    """cos and sin of a from those of 4a, a within 45 degrees of 0, by two half-angle steps (no
    atan2). `sqrt` and `sign` are torch's unless given: the engine form passes its own, made of
    the operators the engine's model check allows (`engine_form`)."""
    import torch

    sqrt, sign = sqrt or torch.sqrt, sign or torch.sign
    r = torch.clamp(sqrt(c4 * c4 + s4 * s4), 1e-6, 1e9)
    c4, s4 = c4 / r, s4 / r
    c2 = sqrt(torch.clamp((1 + c4) / 2, 0.0, 1.0))
    s2 = sign(s4) * sqrt(torch.clamp((1 - c4) / 2, 0.0, 1.0))
    return sqrt(torch.clamp((1 + c2) / 2, 0.0, 1.0)), sign(s2) * sqrt(torch.clamp((1 - c2) / 2, 0.0, 1.0))


def _moment_features(a, s1, s2, s3, s4, s5):
    """One gray value's features in a frame from its pixel count `a` and its pixels' sums of x,
    y, x^2, y^2 and xy (each with a trailing axis of 1): its share of the frame, its centroid and
    its (co)variances, all zero for a value absent from the frame. Written with Clip, not a
    comparison, so that the engine form shares it."""
    import torch

    safe, has = torch.clamp(a, 1.0, 1e9), torch.clamp(a, 0.0, 1.0)
    cx, cy = s1 / safe, s2 / safe
    return torch.cat([a / 7056 * 10, cx, cy, (s3 / safe - cx * cx) * 10 * has, (s4 / safe - cy * cy) * 10 * has,
                      (s5 / safe - cx * cy) * 10 * has], -1)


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


def probe_teacher(a) -> dict:
    from bge.evaluation import evaluate_seeded
    import bge

    level = str(common.resolve_level(a.level))
    d = bge.NativeVectorEnv(1, level, None, "final", 1, "next_step").state_len
    teacher = distill.StateTeacher(Path(a.teacher), d)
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
            f = _moment_features(*(onehot_sum[..., j:j + 1] for j in range(6)))
            return f.reshape(x.shape[0], -1)

        def forward(self, x):
            with torch.no_grad():
                f = self.moments(x)
            return self.out(torch.cat([self.fc(f), self.rest(self.c1(x))], 1))

    return {"nature": Nature, "ssm": SoftArgmax, "values": Values}[arch]()


class _CanonicalTeacher:
    """distill.collect's labeller: the teacher on the canonical state."""

    def __init__(self, teacher: distill.StateTeacher):
        self.teacher = teacher

    def label(self, vec, live):
        p = self.teacher.probs(canonical(np.asarray(vec.states())))
        return p.argmax(1), p.astype(np.float16)


def probe_localize(a) -> dict:
    import torch

    import bge

    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    level = str(common.resolve_level(a.level))
    vec = bge.NativeVectorEnv(a.n_envs, level, None, "final", a.threads, "next_step")
    cfg = vec.config()
    hist, channels = int(cfg["agent_history_len"]), 1 if cfg["grayscale"] else 3
    teacher = _CanonicalTeacher(distill.StateTeacher(Path(a.teacher), vec.state_len))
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


# --------------------------------------------------------------------------- the student

def _seen_student_class():
    """SB3 features extractor of the perception student: the `values` network's estimate,
    de-standardised and decoded into the state vector the teacher's MLP reads."""
    import torch
    from bge.sb3 import _Extractor

    class SeenEstimate(_Extractor):
        def __init__(self, observation_space, state_len: int, mean: list, std: list):
            super().__init__(observation_space, state_len)
            self.net = build_net("values", int(observation_space.shape[0]), state_len)
            self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32))
            self.register_buffer("std", torch.tensor(std, dtype=torch.float32))

        def regress(self, x):
            return self.net(x)

        def forward(self, x):
            return decode(self.regress(x) * self.std + self.mean)

    return SeenEstimate


def build_student(level: str, teacher: distill.StateTeacher, mean: np.ndarray, std: np.ndarray):
    """An SB3 PPO model whose features extractor estimates the canonical seen state from the
    frames and whose actor and critic are the teacher's (copied, not trained here)."""
    import stable_baselines3 as sb3
    from torch import nn

    import bge.sb3

    env = bge.sb3.BgeVecEnv(1, level)
    kw = dict(features_extractor_class=_seen_student_class(),
              features_extractor_kwargs=dict(state_len=len(mean), mean=mean.tolist(), std=std.tolist()),
              net_arch=teacher.policy.net_arch, activation_fn=teacher.policy.activation_fn, ortho_init=False)
    model = sb3.PPO("CnnPolicy", env, policy_kwargs=kw, device="cpu", verbose=0, seed=0)
    own, src = model.policy.state_dict(), teacher.policy.state_dict()
    for k in own:
        if k.startswith(("mlp_extractor.", "action_net.", "value_net.")):
            if k not in src or src[k].shape != own[k].shape:
                raise common.TrainError(f"the teacher has no {k} of shape {tuple(own[k].shape)}")
            own[k] = src[k]
    model.policy.load_state_dict(own)
    model.policy.set_training_mode(False)
    return model


NEWTON_STEPS = 12  # square roots by Newton's method from (1 + a) / 2: below 1e-3 absolute for a >= 1e-6
# The gain of the Clips that stand for a step (a flag's 0.5 threshold, a sign): a ramp 1e-4
# wide. Steeper, the float differences between onnxruntime and torch near a threshold grow
# past the exporter's check (1e6 measured 2e-5 on its random batch).
STEP_GAIN = 1e4


def _engine_sqrt(a):
    y = 0.5 * (1.0 + a)
    for _ in range(NEWTON_STEPS):
        y = 0.5 * (y + a / y)
    return y


def _engine_sign(x):
    import torch

    return torch.clamp(x * STEP_GAIN, -1.0, 1.0)


def engine_form(student, palette: list[int]):
    """The student's features extractor rewritten with the operators the engine's model
    check allows (src/policy/onnx_check.rs: no Shape, Gather, Scatter, Round, Sqrt or Sign):
    the gray-value moments as a comparison against `palette` (the gray values that occur in
    the training frames; the FC columns of the others only ever saw zeros) and a MatMul,
    columns picked and placed by MatMuls with one-hot constants, thresholds as steep Clips,
    square roots by Newton steps. The same function to about 1e-4 (tested)."""
    import torch
    from torch import nn

    from bge.sb3 import GOAL_FIELDS, GOAL_IN_VIEW, SLOT_IN_VIEW, TARGET_FIELDS, TARGET_IN_VIEW

    fe = student.policy.features_extractor
    values, d = fe.net, int(fe.mean.shape[0])
    channels, k = values.channels, len(palette)

    class EngineValues(nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("palette", torch.tensor(palette, dtype=torch.float32).view(1, 1, -1, 1, 1))
            self.register_buffer("basis", values.basis.clone())
            self.register_buffer("pick", torch.eye(6))
            cols = [c * 256 * 6 + v * 6 + j for c in range(channels) for v in palette for j in range(6)]
            self.fc = nn.Sequential(nn.Linear(len(cols), values.fc[0].out_features), nn.ReLU())
            with torch.no_grad():
                self.fc[0].weight.copy_(values.fc[0].weight[:, cols])
                self.fc[0].bias.copy_(values.fc[0].bias)
            self.c1, self.rest, self.out = values.c1, values.rest, values.out

        def forward(self, x):
            dist = x.unsqueeze(2) * 255.0 - self.palette
            # 1 within a quarter of a gray level, 0 from half a level: exact for the integer
            # gray values of a frame, whatever the float error of x * 255.
            hot = torch.clamp(2.0 - 4.0 * (torch.relu(dist) + torch.relu(-1.0 * dist)), 0.0, 1.0)
            m = torch.matmul(hot.reshape(-1, channels, k, 7056), self.basis)
            f = _moment_features(*(torch.matmul(m, self.pick[:, j:j + 1]) for j in range(6)))
            return self.out(torch.cat([self.fc(f.reshape(-1, channels * k * 6)), self.rest(self.c1(x))], 1))

    slots = slots_of(d)
    flags = list(FLAGS_HEAD) + [H + S * j + f for j in range(slots) for f in SLOT_FLAGS]
    angles = [GOAL_ANGLE] + [(H + S * j + SLOT_ANGLE[0], H + S * j + SLOT_ANGLE[1]) for j in range(slots)]

    class EngineDecode(nn.Module):
        def __init__(self):
            super().__init__()
            keep = torch.ones(d)
            keep[flags] = 0
            keep[[i for pair in angles for i in pair]] = 0
            gated = {j: GOAL_IN_VIEW for j in GOAL_FIELDS} | {j: TARGET_IN_VIEW for j in TARGET_FIELDS}
            for j in range(slots):
                o = H + S * j
                gated |= {i: o + SLOT_IN_VIEW for i in range(o, o + S)}
            ungated, spread = torch.ones(d), torch.zeros(d, d)
            for i, f in gated.items():
                ungated[i], spread[f, i] = 0.0, 1.0
            for name, t in (("keep", keep), ("ungated", ungated), ("spread", spread), ("unit", torch.eye(d))):
                self.register_buffer(name, t)

        def forward(self, z):
            col = lambda i: torch.matmul(z, self.unit[:, i:i + 1])  # noqa: E731
            out = z * self.keep
            for i in flags:
                out = out + torch.clamp((col(i) - 0.5) * STEP_GAIN + 0.5, 0.0, 1.0) * self.unit[i]
            for ic, js in angles:
                c1, s1 = _quarter(col(ic), col(js), _engine_sqrt, _engine_sign)
                out = out + c1 * self.unit[ic] + s1 * self.unit[js]
            return out * (self.ungated + torch.matmul(out, self.spread))

    class EngineEstimate(nn.Module):
        def __init__(self):
            super().__init__()
            self.values, self.decode = EngineValues(), EngineDecode()
            self.register_buffer("mean", fe.mean.clone())
            self.register_buffer("std", fe.std.clone())
            self.features_dim = d

        def forward(self, x):
            return self.decode(self.values(x) * self.std + self.mean)

    return EngineEstimate()


def export_student(student, palette: list[int], path: Path, level_name: str, hist: int, gray: bool):
    """Writes the student as an engine model (bge-export's checks and metadata)."""
    import copy

    from bge.export import export_model

    m = copy.copy(student)
    m.policy = copy.deepcopy(student.policy)
    est = engine_form(student, palette)
    m.policy.features_extractor = m.policy.pi_features_extractor = m.policy.vf_features_extractor = est
    # onnxruntime and torch agree to about 2e-5 here, not the exporter's default 1e-5: the
    # moments' variances (E[x^2] - E[x]^2 in float32) and 12 Newton steps lose digits.
    return export_model(m, "ppo", str(path), level=level_name, tol=1e-4,
                        obs_meta={"history_len": hist, "grayscale": gray, "transpose": True, "act_repeat": 4})


def probe_student(a) -> dict:
    """Regression rounds (module doc): round 0 on teacher-driven frames, then DAgger rounds in
    which the student drives; each round's closed-loop success (seed `--eval-seed`)."""
    import torch

    import bge
    from bge.evaluation import evaluate_seeded

    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    level = str(common.resolve_level(a.level))
    a.out.mkdir(parents=True, exist_ok=True)
    vec = bge.NativeVectorEnv(a.n_envs, level, None, "final", a.threads, "next_step")
    cfg = vec.config()
    hist, channels = int(cfg["agent_history_len"]), 1 if cfg["grayscale"] else 3
    if not cfg["transpose"]:
        raise common.TrainError(f"{a.level}: the student is for the agent-centric view (transpose: true)")
    teacher = distill.StateTeacher(Path(a.teacher), vec.state_len)
    labeller = _CanonicalTeacher(teacher)
    total = a.bc_steps + a.rounds * a.dagger_steps + a.n_envs * (a.rounds + 2)
    data = distill.FrameData(total + a.n_envs * (a.rounds + 2), total, hist, (channels, 84, 84), vec.state_len)
    targets = np.zeros((total, vec.state_len), np.float32)
    student, opt, rows = None, None, []
    for r in range(a.rounds + 1):
        t0, start = time.time(), data.n
        if r == 0:
            c = distill.collect(vec, data, a.bc_steps, "expert", None, "ppo", a.noise, 1.0, False, rng, a.seed, channels,
                                labeller)
        else:
            c = distill.collect(vec, data, a.dagger_steps, "student", student, "ppo", a.noise / 2, 0.0, False, rng,
                                a.seed + 7919 * r, channels, labeller)
        targets[start:data.n] = encode(data.states[start:data.n])
        row = {"round": r, "samples": data.n, "collect_episodes": c["episodes"], "collect_success": c["success_rate"]}
        if student is None:
            mean, std = targets[:data.n].mean(0), np.maximum(targets[:data.n].std(0), 1e-2)
            student = build_student(level, teacher, mean, std)
            opt = torch.optim.Adam(student.policy.features_extractor.net.parameters(), lr=a.lr)
        else:
            new = np.arange(start, data.n)
            row["held_out_agreement"] = float((distill.act_student("ppo", student, data.batch(new), False)
                                               == data.labels[new]).mean())
        fe = student.policy.features_extractor
        steps, losses, t1 = max(1, int(a.epochs * data.n / a.batch_size)), [], time.time()
        fe.train()
        for _ in range(steps):
            idx = rng.integers(0, data.n, a.batch_size)
            obs = torch.from_numpy(data.batch(idx)).float() / 255.0
            y = (torch.from_numpy(targets[idx]) - fe.mean) / fe.std
            loss = ((fe.regress(obs) - y) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        fe.eval()
        row.update(loss=float(np.mean(losses[-max(1, steps // 10):])), samples_per_s=steps * a.batch_size / (time.time() - t1))
        if a.eval_episodes:
            m = evaluate_seeded(lambda o: distill.act_student("ppo", student, o, False), level, a.eval_episodes,
                                a.eval_seed, batch=16)
            row.update(success=m["success_rate"], failure=m["failure_rate"], truncation=m["truncation_rate"])
        row["round_s"] = time.time() - t0
        rows.append(row)
        print(json.dumps(row), flush=True)
        torch.save(student.policy.state_dict(), a.out / f"student_round{r}.pt")
    palette = sorted(int(v) for v in np.unique(data.frames[:data.n_frames]))
    res = export_student(student, palette, a.out / "model.onnx", Path(level).stem, hist, channels == 1)
    return {"probe": "student", "level": a.level, "teacher": a.teacher, "palette": palette, "rows": rows,
            "model": str(res.path)}


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.perception_probe", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="probe", required=True)
    for name in ("teacher", "localize", "student"):
        p = sub.add_parser(name)
        p.add_argument("--level", required=True, help="level file or name in levels/")
        p.add_argument("--teacher", required=True, help="a state policy MODEL.zip (bge-train --obs state)")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--torch-threads", type=int, default=None)
        p.add_argument("--json", type=Path, help="also write the result here")
    t = sub.choices["teacher"]
    t.add_argument("--episodes", type=int, default=200)
    t.add_argument("--pos-noise", type=float, default=3.0, help="px (default 3, about a cell of the 84 x 84 frame)")
    t.add_argument("--vel-noise", type=float, action="append", help="fraction of agent_speed; repeat (default 0.05)")
    for name in ("localize", "student"):  # both collect frames and train a network
        p = sub.choices[name]
        p.add_argument("--batch-size", type=int, default=256)
        p.add_argument("--lr", type=float, default=3e-4)
        p.add_argument("--noise", type=float, default=0.1,
                       help="probability of a random executed action (student: halved in its DAgger rounds)")
        p.add_argument("--n-envs", type=int, default=32)
        p.add_argument("--threads", type=int, default=None, help="env threads")
    lo = sub.choices["localize"]
    lo.add_argument("--samples", type=int, default=30000, help="training samples (10%% more are held out)")
    lo.add_argument("--steps", type=int, default=1200, help="gradient steps")
    lo.add_argument("--arch", choices=("nature", "ssm", "values"), default="nature")
    lo.add_argument("--fields", choices=("all", "groups", "goal"), default="all",
                    help="which fields the loss covers: all, the reported groups, or the goal's position")
    lo.add_argument("--invert", action="store_true", help="feed 1 - frame (dark background)")
    lo.add_argument("--eval-every", type=int, default=200)
    st = sub.choices["student"]
    st.add_argument("--out", type=Path, required=True, help="output folder")
    st.add_argument("--bc-steps", type=int, default=150000, help="teacher-driven samples of round 0")
    st.add_argument("--dagger-steps", type=int, default=100000, help="student-driven samples per later round")
    st.add_argument("--rounds", type=int, default=1, help="DAgger rounds after round 0")
    st.add_argument("--epochs", type=float, default=3.0, help="passes over all the samples per round")
    st.add_argument("--eval-episodes", type=int, default=100, help="closed-loop episodes per round (0: none)")
    st.add_argument("--eval-seed", type=int, default=1000)
    a = ap.parse_args(argv)
    if a.probe == "student":
        for name in ("bc_steps", "dagger_steps", "batch_size", "n_envs"):
            if getattr(a, name) < 1:
                ap.error(f"--{name.replace('_', '-')} must be at least 1")
        if a.rounds < 0 or a.eval_episodes < 0 or not (np.isfinite(a.epochs) and a.epochs > 0):
            ap.error("--rounds and --eval-episodes must be 0 or more, --epochs positive")
    elif a.probe == "teacher":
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
    res = {"teacher": probe_teacher, "localize": probe_localize, "student": probe_student}[a.probe](a)
    if a.json:
        common.write_json(a.json, res)
    return 0


def main(argv=None) -> int:
    """The `research.perception_probe` command."""
    return common.run_tool("research.perception_probe", lambda: _main(argv), (common.TrainError, distill.DistillError))


if __name__ == "__main__":
    sys.exit(main())
