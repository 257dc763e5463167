#!/usr/bin/env python3
"""Distil a privileged teacher into a pixel policy: behaviour cloning, then DAgger.

    bge-distill --level levels/exp3.ron --out runs/exp3-distill
        [--teacher expert|STATE_MODEL.zip [--teacher-rollouts H]]
        [--algo ppo|dqn] [--rounds 4] [--bc-steps 60000] [--dagger-steps 40000]
        [--epochs 3] [--n-envs 16] [--batch-size 256] [--lr 3e-4] [--no-bf16]
        [--shift 4] [--noise 0.1] [--beta 0.5] [--curriculum final|progress]
        [--demos FILE.mcap ...] [--eval-episodes 50] [--torch-threads 2] [--set k=v ...]

The teacher is the engine's expert (one action per state, `VectorEnv.expert_actions()`)
or a policy over the state vector trained with `bge-train --obs state` (its action
distribution is the soft target), optionally improved by H-step rollouts in a scratch copy
of the physics (`--teacher-rollouts H`, research/rollouts.py: the teacher's choice unless
another action is clearly better with the teacher driving after it). Round 0 collects `--bc-steps` labelled steps with the
teacher driving (each action replaced by a random one with probability `--noise`,
DART-style, while the label stays the teacher's), optionally plus recorded expert episodes
(`--demos`, from `bge eval --policy expert --record`). Each later round lets the student
drive (the teacher's own action with probability beta**round) for `--dagger-steps` steps,
labels every visited state with the teacher, adds them to the data and trains on all of
it (DAgger). The student is SB3's network for the algorithm (PPO: the SPEC §10 actor-
critic CnnPolicy that bge-train builds; DQN: the CnnPolicy Q-network), trained with
cross-entropy on the teacher's distribution; random shifts of up to `--shift` px augment the
frames (DrQ); in channels-last layout, under bf16 autocast where the CPU has bf16 units
(`--bf16` / `--no-bf16` force it either way).

The data keeps every frame once and each sample as the indices of its stacked frames, so
memory is 1/agent_history_len of storing stacks.

Outputs in OUT: model.zip (+ model.bge.json) loadable by SB3 (so `bge-train
--init-from OUT/model.zip` fine-tunes it) and exported by bge-export;
model_round<R>.zip (the student after each round, to export an earlier one, or to continue
from with --init-from);
model.onnx (the engine's contract); rounds.csv (per round: samples, time, student success);
collect.npz and resume.json (each finished round's executed actions, the settings and the rng
state: `--out OUT --resume [--rounds N]` rebuilds the data by replaying the actions, checks
every round against its record, and continues with the last round's student and optimizer);
run.json (settings, timings, throughput); eval.json (`bge eval` of model.onnx, when the
bge binary is found: $BGE_BIN or the cargo target dir).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np


from .export import ExportError, export_model
from . import common
from . import nets
from ._bge import ACTIONS
from .teacher import RolloutImprover, load_state_policy
from .teacher import add_args as add_rollout_args


class DistillError(Exception):
    """A problem the user must fix; reported without a traceback."""


log = common.logger("distill")


# --------------------------------------------------------------------------- data

class FrameData:
    """Frames stored once; samples are (indices of their stacked frames, expert label)."""

    def __init__(self, max_frames: int, max_samples: int, history: int, frame_shape, state_len: int = 0):
        self.frames = np.zeros((max_frames, *frame_shape), np.uint8)
        # The privileged state vector of each sample (the auxiliary target; NaN where unknown,
        # as for recorded demonstrations).
        self.states = np.full((max_samples, state_len), np.nan, np.float32)
        self.idx = np.zeros((max_samples, history), np.int64)
        self.labels = np.zeros(max_samples, np.int64)
        # The teacher's action distribution (one-hot for the expert's single choice).
        self.probs = np.zeros((max_samples, ACTIONS), np.float16)
        self.n_frames = 0
        self.n = 0
        self.history = history

    def add_frames(self, frames: np.ndarray) -> np.ndarray:
        k = len(frames)
        if self.n_frames + k > len(self.frames):
            raise DistillError(f"the frame store is full ({len(self.frames)} frames): raise --max-frames")
        self.frames[self.n_frames:self.n_frames + k] = frames
        ids = np.arange(self.n_frames, self.n_frames + k)
        self.n_frames += k
        return ids

    def add_samples(self, idx: np.ndarray, labels: np.ndarray, probs: np.ndarray | None = None,
                    states: np.ndarray | None = None) -> None:
        k = len(labels)
        if self.n + k > len(self.labels):
            raise DistillError(f"the sample store is full ({len(self.labels)} samples): raise --max-samples")
        self.idx[self.n:self.n + k] = idx
        self.labels[self.n:self.n + k] = labels
        self.probs[self.n:self.n + k] = np.eye(ACTIONS, dtype=np.float16)[labels] if probs is None else probs
        if states is not None and self.states.shape[1]:
            self.states[self.n:self.n + k] = states
        self.n += k

    def batch(self, rows: np.ndarray) -> np.ndarray:
        """The stacked observations of samples `rows`: uint8 [B, history * C, 84, 84]."""
        f = self.frames[self.idx[rows]]  # [B, H, C, 84, 84]
        return f.reshape(len(rows), -1, *f.shape[-2:])

    def nbytes(self) -> int:
        return (self.frames[:self.n_frames].nbytes + self.idx[:self.n].nbytes + self.probs[:self.n].nbytes
                + self.states[:self.n].nbytes)


# --------------------------------------------------------------------------- teachers

class ExpertTeacher:
    """The engine's privileged expert (`VectorEnv.expert_actions()`): one action per state."""

    name = "expert"

    def label(self, vec, live: np.ndarray) -> tuple[np.ndarray, None]:
        return vec.expert_actions().copy(), None


def cpu_has_bf16() -> bool:
    """Whether torch runs bfloat16 on this CPU's own units (AMX tiles or AVX512-BF16). Without
    them bf16 autocast is emulated: this tool's training step (batch 256, 2 threads, torch
    2.15) ran 145 samples/s under bf16 against 1,905 in float32 on an AVX2-only AMD EPYC; the
    Nature CNN trained at 5.3k against 2.0k on an AMX Xeon."""
    import torch

    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)


def resolve_bf16(flag: bool | None, log) -> bool:
    """`--bf16` / `--no-bf16` as given, or else whether the CPU has bf16 units (logged)."""
    if flag is not None:
        return flag
    on = cpu_has_bf16()
    log(f"bf16 autocast {'on' if on else 'off'} (the CPU {'has' if on else 'has no'} bf16 units; "
        "--bf16 / --no-bf16 choose)")
    return on


class StateTeacher:
    """A policy over the privileged state vector (`bge-train --obs state`, SB3 PPO/A2C
    MlpPolicy): its action distribution for every environment's `vec.states()`. A network
    teacher is smooth in the state, so a pixel student can imitate it far more closely than
    the rollout expert, whose near-tied choices look random from the pixels. Since each
    sample keeps its state vector, the whole data set can be relabelled when the teacher
    improves (`relabel`)."""

    def __init__(self, path: Path, state_len: int):
        self.path = path
        self.state_len = state_len
        self.mtime = path.stat().st_mtime if path.is_file() else None
        self._load(path)

    def _load(self, path: Path) -> None:
        try:
            self.policy = load_state_policy(path, self.state_len)
        except common.TrainError as e:
            raise DistillError(f"--teacher {e}") from e
        self.name = str(path)

    def reload_if_changed(self) -> bool:
        """Loads the teacher's file again if it was rewritten (a PPO run still improving
        it, e.g. its best.zip); True when it did."""
        try:
            mtime = self.path.stat().st_mtime
        except OSError:
            return False
        if mtime == self.mtime:
            return False
        self._load(self.path)
        self.mtime = mtime
        return True

    def probs(self, states: np.ndarray, batch: int = 8192) -> np.ndarray:
        import torch

        out = np.empty((len(states), ACTIONS), np.float32)
        with torch.no_grad():
            for k in range(0, len(states), batch):
                obs = torch.from_numpy(np.ascontiguousarray(states[k:k + batch], dtype=np.float32))
                out[k:k + batch] = self.policy.get_distribution(obs).distribution.probs.numpy()
        return out

    def label(self, vec, live: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        probs = self.probs(np.asarray(vec.states()))
        return probs.argmax(1), probs.astype(np.float16)

    def relabel(self, data: "FrameData") -> int:
        """Labels every sample that kept its state vector again; returns how many labels
        changed their argmax."""
        rows = np.flatnonzero(~np.isnan(data.states[:data.n]).any(1))
        if len(rows) == 0:
            return 0
        probs = self.probs(data.states[rows])
        labels = probs.argmax(1)
        changed = int((labels != data.labels[rows]).sum())
        data.labels[rows] = labels
        data.probs[rows] = probs.astype(np.float16)
        return changed


class RolloutTeacher:
    """A state teacher improved by rollouts (`research/rollouts.py`): the teacher's own choice
    unless trying each action in a scratch copy of the physics, the teacher driving after
    it, shows another to be clearly better. Where it keeps the teacher's choice the target is
    the teacher's distribution (soft, as `StateTeacher`'s); where it departs, the better
    action alone. Labels need each state's snapshot, so a data set cannot be relabelled."""

    def __init__(self, teacher: StateTeacher, level: Path, overrides: dict, curriculum: str, horizon: int,
                 margin: float, reward_scale: float, batch: int, threads: int | None):
        self.improver = RolloutImprover(teacher.policy, str(level), overrides=overrides,
                                                  curriculum=curriculum, horizon=horizon, margin=margin,
                                                  reward_scale=reward_scale, batch=batch, threads=threads)
        self.name = f"{teacher.name} improved by {horizon}-step rollouts (margin {margin})"

    def label(self, vec, live: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Labels for the live environments (the others' rows are uniform and unused)."""
        n = vec.num_envs
        labels, probs = np.zeros(n, np.int64), np.full((n, ACTIONS), 1.0 / ACTIONS, np.float32)
        rows = np.flatnonzero(live)
        if len(rows):
            choice, own = self.improver.improve(vec.snapshots()[rows], np.asarray(vec.states())[rows])
            labels[rows], probs[rows] = choice, own
            moved = rows[choice != own.argmax(1)]
            probs[moved] = np.eye(ACTIONS, dtype=np.float32)[labels[moved]]
        return labels, probs.astype(np.float16)


def load_demos(path: Path, data: FrameData, channels: int) -> int:
    """Adds the episodes of a `bge eval --record` file as samples (the stack before each
    step, labelled with the step's action). The file is read one episode at a time through
    its chunk index (`bge.Recording`); frames are stored once."""
    import bge

    if not path.is_file():
        raise DistillError(f"{path}: no such recording")
    rec = bge.Recording(str(path))
    added = 0
    for k in range(len(rec)):
        frames, actions, _outcome, _policy = rec.episode(k)
        if frames.shape[1] != channels:
            raise DistillError(f"{path}: episode {k} has {frames.shape[1]}-channel frames, the level {channels}")
        ids = data.add_frames(frames)
        t = len(actions)
        pos = np.arange(t)[:, None] - np.arange(data.history - 1, -1, -1)[None, :]
        stacks = ids[np.clip(pos, 0, None)]
        data.add_samples(stacks, actions)
        added += t
    return added


# --------------------------------------------------------------------------- student

def make_student(algo: str, level: Path, overrides: dict, lr: float, seed: int):
    """An SB3 model whose network is the student (PPO actor-critic or DQN Q-network)."""
    import stable_baselines3 as sb3
    import bge.sb3

    env = bge.sb3.BgeVecEnv(1, str(level), **overrides)
    kwargs = nets.default_policy_kwargs(algo, "spec")
    if algo == "ppo":
        model = sb3.PPO("CnnPolicy", env, policy_kwargs=kwargs, learning_rate=lr, seed=seed, device="cpu", verbose=0)
    else:
        model = sb3.DQN("CnnPolicy", env, policy_kwargs=kwargs, learning_rate=lr, buffer_size=1, learning_starts=0,
                        seed=seed, device="cpu", verbose=0)
    return model, env


def onnx_state_dict(policy, path: Path) -> dict:
    """The weights of an engine model (`bge-export`'s ONNX: the traced SB3 policy,
    its initializers named `policy.<parameter>`) as a state dict for `policy`, so that a
    shipped model is a starting point on a machine that has only the repository. The shared
    convolutional trunk is stored once, under any of its names; a bias the exporter left
    out (a Gemm without its C input: the critic's never-trained zero biases) is zero."""
    import onnx
    import torch
    from onnx import numpy_helper

    try:
        graph = onnx.load(str(path)).graph
    except Exception as e:  # noqa: BLE001 - onnx raises several kinds for a foreign file
        raise DistillError(f"--init-from {path}: not an ONNX model ({e})") from e
    weights = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    trunks = ("features_extractor.", "pi_features_extractor.", "vf_features_extractor.")
    out = {}
    for key, ref in policy.state_dict().items():
        names = ["policy." + key]
        if key.startswith(trunks):
            rest = key.split(".", 1)[1]
            names += ["policy." + t + rest for t in trunks]
        if key.startswith("q_net_target."):  # DQN: the target network starts as the Q-network
            names.append("policy.q_net." + key.split(".", 1)[1])
        if key.startswith(("q_net.", "q_net_target.")):
            # A DQN student from a PPO-contract model: the same function (convs, FC 512 ReLU,
            # 4 outputs), so the actor's path becomes the Q-network and its logits the
            # q_values (same argmax, same greedy play).
            rest = key.split(".", 1)[1]
            for dqn, ppo in (("features_extractor.cnn.", None), ("features_extractor.linear.0.", "mlp_extractor.policy_net.0."),
                             ("q_net.0.", "action_net.")):
                if rest.startswith(dqn):
                    tail = rest[len(dqn):]
                    names += ["policy." + t + "cnn." + tail for t in trunks] if ppo is None else ["policy." + ppo + tail]
        found = next((weights[n] for n in names if n in weights), None)
        if found is None and key.endswith(".bias") and ("policy." + key[:-4] + "weight") in weights:
            found = np.zeros(tuple(ref.shape), np.float32)
        if found is None:
            raise DistillError(f"--init-from {path}: it has no weights for {key}: not this student's network")
        if tuple(found.shape) != tuple(ref.shape):
            raise DistillError(f"--init-from {path}: {key} is {tuple(found.shape)}, the student's {tuple(ref.shape)}")
        out[key] = torch.from_numpy(np.array(found, dtype=np.float32))
    return out


def init_student(model, algo: str, path: Path) -> None:
    """Loads the network of an earlier student (`model.zip`, `model_round<R>.zip`, or an
    exported `model.onnx` such as a shipped model) into `model`, whose optimizer starts
    afresh."""
    import stable_baselines3 as sb3

    if not path.is_file():
        raise DistillError(f"--init-from {path}: no such file")
    if path.suffix == ".onnx":
        model.policy.load_state_dict(onnx_state_dict(model.policy, path))
        return
    cls = sb3.PPO if algo == "ppo" else sb3.DQN
    try:
        src = cls.load(str(path), device="cpu")
    except Exception as e:  # noqa: BLE001 - SB3 raises many kinds for a foreign file
        raise DistillError(f"--init-from {path}: not an SB3 {cls.__name__} model ({e})") from e
    try:
        model.policy.load_state_dict(src.policy.state_dict())
    except RuntimeError as e:
        raise DistillError(f"--init-from {path}: its network does not match the student's: {e}") from e


def student_forward(algo: str, policy, obs):
    """Action scores of the student for a float batch in [0, 255] (the network divides),
    and the features of its convolutional trunk (what the auxiliary head reads)."""
    if algo == "dqn":
        q = policy.q_net
        features = q.extract_features(obs, q.features_extractor)
        return q.q_net(features), features
    features = policy.extract_features(obs, policy.pi_features_extractor)
    latent_pi = policy.mlp_extractor.forward_actor(features)
    return policy.action_net(latent_pi), features


def student_logits(algo: str, policy, obs):
    return student_forward(algo, policy, obs)[0]


def features_dim(algo: str, policy) -> int:
    return int((policy.q_net.features_extractor if algo == "dqn" else policy.pi_features_extractor).features_dim)


class AuxHead:
    """An auxiliary head on the student's trunk that regresses the privileged state vector
    (Learning by Cheating, asymmetric targets): dense supervision meant to teach the convs
    where the goal, the target, the clutter and the edges are, beside 2 bits of action label
    per sample. Measured on exp3 it helps a little (a 30k-sample probe: round-1 loss 1.143
    against 1.177 without it). Training only: it is not part of the exported network."""

    def __init__(self, in_dim: int, state_len: int, lr: float, weight: float):
        import torch
        from torch import nn

        self.net = nn.Sequential(nn.Linear(in_dim, 256), nn.ReLU(), nn.Linear(256, state_len))
        self.opt = torch.optim.Adam(self.net.parameters(), lr=lr)
        self.weight = weight

    def loss(self, features, targets):
        import torch

        known = ~torch.isnan(targets).any(1)
        if not bool(known.any()):
            return None
        pred = self.net(features[known].float())
        return ((pred - targets[known].clamp(-4.0, 4.0)) ** 2).mean()


def random_shift(frames: np.ndarray, pad: int, rng) -> np.ndarray:
    """DrQ augmentation on uint8 stacks [B, C, H, W]: each stack shifted by a whole number
    of pixels, up to `pad` in each direction, edges replicated (an integer crop of the
    edge-padded image; a quarter of the training step's time went to torch's grid_sample
    for the same result)."""
    if pad <= 0:
        return frames
    n, _, h, w = frames.shape
    padded = np.pad(frames, ((0, 0), (0, 0), (pad, pad), (pad, pad)), mode="edge")
    out = np.empty_like(frames)
    dy = rng.integers(0, 2 * pad + 1, n)
    dx = rng.integers(0, 2 * pad + 1, n)
    for i in range(n):
        out[i] = padded[i, :, dy[i]:dy[i] + h, dx[i]:dx[i] + w]
    return out


def train_round(algo, model, data: FrameData, epochs: float, batch_size: int, bf16: bool, shift: int, rng,
                aux: AuxHead | None = None) -> dict:
    import torch
    import torch.nn.functional as F

    policy = model.policy
    policy.to(memory_format=torch.channels_last)
    policy.set_training_mode(True)
    opt = policy.optimizer
    n = data.n
    steps = max(1, int(epochs * n / batch_size))
    t0 = time.time()
    losses, aux_losses, correct, seen = [], [], 0, 0
    for _ in range(steps):
        rows = rng.integers(0, n, batch_size)
        obs = torch.from_numpy(random_shift(data.batch(rows), shift, rng)).float()
        obs = obs.contiguous(memory_format=torch.channels_last)
        labels = torch.from_numpy(data.labels[rows])
        targets = torch.from_numpy(data.probs[rows].astype(np.float32))
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            logits, features = student_forward(algo, policy, obs)
        logits = logits.float()
        # Cross-entropy against the teacher's distribution (one-hot for the expert).
        loss = -(targets * F.log_softmax(logits, 1)).sum(1).mean()
        losses.append(float(loss.detach()))
        aux_loss = None
        if aux is not None:
            aux_loss = aux.loss(features, torch.from_numpy(data.states[rows].astype(np.float32)))
        opt.zero_grad(set_to_none=True)
        if aux_loss is not None:
            aux.opt.zero_grad(set_to_none=True)
            loss = loss + aux.weight * aux_loss
            aux_losses.append(float(aux_loss.detach()))
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        opt.step()
        if aux_loss is not None:
            aux.opt.step()
        correct += int((logits.argmax(1) == labels).sum())
        seen += batch_size
    policy.set_training_mode(False)
    dt = time.time() - t0
    return {"grad_steps": steps, "train_s": dt, "samples_per_s": steps * batch_size / max(dt, 1e-9),
            "loss": float(np.mean(losses[-max(1, steps // 10):])), "train_acc": correct / max(seen, 1),
            "aux_loss": float(np.mean(aux_losses[-max(1, steps // 10):])) if aux_losses else None}


def accuracy_on(algo, model, data: FrameData, start: int, bf16: bool, batch: int = 512) -> float | None:
    """The student's agreement with the teacher's choice on samples start..n: measured on a
    round's new samples before training on them, it is a held-out accuracy on the states the
    student itself visits."""
    if data.n <= start:
        return None
    rows = np.arange(start, data.n)
    correct = 0
    for k in range(0, len(rows), batch):
        r = rows[k:k + batch]
        correct += int((act_student(algo, model, data.batch(r), bf16) == data.labels[r]).sum())
    return correct / len(rows)


def act_student(algo, model, obs: np.ndarray, bf16: bool) -> np.ndarray:
    import torch

    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        logits = student_logits(algo, model.policy, torch.from_numpy(obs).float())
    return logits.float().argmax(1).numpy()


# --------------------------------------------------------------------------- collection

class PerturbedStarts:
    """Layout randomisation around one layout: a share of the episodes starts from the
    level's own layout (its fixed one, or the one its seed draws) with the goal and the
    target each moved up to `px` px in a random direction (`VectorEnv.restore`), instead of
    the layout the environment drew. Each round draws its moves from its own seed, so a
    replayed round (`--resume`) restarts the same episodes from the same layouts."""

    GOAL, TARGET = 8, 16  # the goal's and the target's x in a snapshot row (bge.sb3 layout)

    def __init__(self, bge, level: Path, overrides: dict, fraction: float, px: float, seed: int):
        base = bge.NativeVectorEnv(1, str(level), dict(overrides, randomise=False), "final", 1, "next_step")
        base.reset(seed)
        self.row = np.asarray(base.snapshots()[0], np.float32).copy()
        self.fraction, self.px = fraction, px
        self.rng = np.random.default_rng(seed)

    def for_round(self, seed: int) -> "PerturbedStarts":
        self.rng = np.random.default_rng([seed, 0x9e3779b9])
        return self

    def row_moved(self) -> np.ndarray:
        row = self.row.copy()
        g, tg = self.GOAL, self.TARGET
        others = [(row[0:2], 57.0)]  # the gripper's bounding circle (its 50 px reach, rounded up)
        o = 2 * 8 + 4
        while o + 9 <= len(row):
            if row[o] > 0:
                others.append((row[o + 1:o + 3], float(np.hypot(row[o + 7], row[o + 8]))))
            o += 9
        for _ in range(20):
            moves = []
            for _k in range(2):
                r, a = self.px * np.sqrt(self.rng.random()), self.rng.random() * 2 * np.pi
                moves.append(np.array([r * np.cos(a), r * np.sin(a)], np.float32))
            goal, target = row[g:g + 2] + moves[0], row[tg:tg + 2] + moves[1]
            inside = 40 <= goal.min() and goal.max() <= 760 and 30 <= target.min() and target.max() <= 770
            apart = all(np.hypot(*(goal - c)) > 28.3 + rad + 5 for c, rad in others)
            if inside and apart:
                row[g:g + 2], row[tg:tg + 2] = goal, target
                break
        return row

    def apply(self, vec, envs) -> int:
        """Restarts each of `envs` (just reset) from a moved layout with probability
        `fraction`; returns how many."""
        k = 0
        for i in envs:
            if self.rng.random() < self.fraction:
                vec.restore(int(i), self.row_moved())
                k += 1
        return k


def collect(vec, data: FrameData, steps: int, drive: str, model, algo, noise: float, beta: float, bf16: bool,
            rng, seed: int, channels: int, teacher, replay: np.ndarray | None = None,
            starts: PerturbedStarts | None = None) -> dict:
    """Steps the vector env `steps` env-steps; every live state becomes a sample labelled
    by `teacher`. `drive`: "expert" (the teacher) or "student" (the teacher w.p. beta).
    The executed actions are returned (`actions`, uint8 [steps // n, n]); given back as
    `replay`, they are executed instead of the driver's (and `rng` is not drawn from), which
    rebuilds the same frames, states and labels: the engine is deterministic."""
    n = vec.num_envs
    n_steps = max(1, steps // n)
    if replay is not None and replay.shape != (n_steps, n):
        raise DistillError(f"the recorded round has {replay.shape} actions, the run's settings make {(n_steps, n)}")
    executed = np.zeros((n_steps, n), np.uint8)
    obs, _rew, term, trunc, _ = vec.buffers()
    vec.reset(seed)
    if starts is not None:
        starts.for_round(seed).apply(vec, range(n))
    hist = data.history
    new = data.add_frames(obs[:, -channels:])
    stacks = np.repeat(new[:, None], hist, axis=1)
    pending = np.zeros(n, bool)
    episodes = successes = 0
    t0 = time.time()
    t_expert = t_student = 0.0
    for k in range(n_steps):
        t = time.time()
        labels, probs = teacher.label(vec, ~pending)
        t_expert += time.time() - t
        live = ~pending
        data.add_samples(stacks[live], labels[live], None if probs is None else probs[live],
                         np.asarray(vec.states())[live])
        if replay is not None:
            actions = replay[k].astype(np.int64)
        elif drive == "expert":
            actions = labels.copy()
        else:
            t = time.time()
            actions = act_student(algo, model, obs, bf16)
            t_student += time.time() - t
            use_expert = rng.random(n) < beta
            actions[use_expert] = labels[use_expert]
        if replay is None:
            flip = rng.random(n) < noise
            actions[flip] = rng.integers(0, ACTIONS, int(flip.sum()))
        executed[k] = actions
        vec.step(actions)
        if starts is not None and pending.any():
            starts.apply(vec, np.flatnonzero(pending))
        new = data.add_frames(obs[:, -channels:])
        # An env that ended last step was reset by this one: its stack restarts.
        stacks = np.where(pending[:, None], np.repeat(new[:, None], hist, axis=1),
                          np.concatenate([stacks[:, 1:], new[:, None]], axis=1))
        ended = term | trunc
        episodes += int(ended.sum())
        successes += int(sum(s for s, e in zip(vec.successes(), ended) if e))
        pending = ended.copy()
    # Self-check: the rebuilt stacks are the observations.
    for e in np.flatnonzero(~pending)[:2]:
        if not np.array_equal(data.frames[stacks[e]].reshape(obs[e].shape), obs[e]):
            raise DistillError("internal: the frame-index stacks disagree with the observations")
    dt = time.time() - t0
    return {"episodes": episodes, "success_rate": successes / max(episodes, 1), "collect_s": dt,
            "expert_s": t_expert, "student_s": t_student, "actions": executed}


def evaluate_student(bge, algo, model, level: Path, overrides: dict, episodes: int, seed: int, bf16: bool,
                     batch: int = 16, metrics: bool = False):
    """Greedy success rate over episodes seeded as `bge eval --seed SEED` seeds them (with
    `metrics`, all of `bge.metrics`' dict)."""
    from bge.evaluation import evaluate_seeded

    m = evaluate_seeded(lambda obs: act_student(algo, model, obs, bf16), str(level), episodes, seed,
                        overrides=overrides, batch=batch)
    return m if metrics else float(m["success_rate"])


# --------------------------------------------------------------------------- main

def bge_binary() -> Path | None:
    p = os.environ.get("BGE_BIN")
    if p:
        return Path(p)
    target = Path(os.environ.get("CARGO_TARGET_DIR", Path.home() / ".cache/bge/target"))
    cand = target / "release" / "bge"
    return cand if cand.exists() else None


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="bge-distill", description=__doc__.split("\n\n")[0])
    ap.add_argument("--level", help="level file or name in levels/ (required unless --resume)")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--resume", action="store_true",
                    help="continue the run in OUT after its last finished round, from OUT/resume.json, "
                         "OUT/collect.npz and the round's model zip (the frames are replayed, not stored); "
                         "only --rounds and the evaluation, thread and store-size options may change")
    ap.add_argument("--algo", choices=("ppo", "dqn"), default="ppo", help="the student's contract (default ppo)")
    ap.add_argument("--teacher", default="expert",
                    help="who labels: expert (the engine's privileged controller, default) or a state "
                         "policy MODEL.zip from bge-train --obs state (soft targets)")
    ap.add_argument("--teacher-reload", action="store_true",
                    help="before each round, load a state teacher's file again if it changed (a PPO run "
                         "improving it meanwhile) and relabel every sample with it")
    ap.add_argument("--teacher-rollouts", type=int, default=0, metavar="H",
                    help="with a state teacher: label with its choice improved by H-step rollouts "
                         "(research/rollouts.py; 0: the teacher alone, the default)")
    add_rollout_args(ap, prefix="rollout-", horizon=False)
    ap.add_argument("--rounds", type=int, default=4, help="DAgger rounds after behaviour cloning (default 4)")
    ap.add_argument("--bc-steps", type=int, default=60000, help="expert-driven labelled steps (default 60,000)")
    ap.add_argument("--dagger-steps", type=int, default=40000, help="student-driven labelled steps per round")
    ap.add_argument("--epochs", type=float, default=3.0, help="passes over the data per round (default 3)")
    ap.add_argument("--n-envs", type=int, default=16, help="environments stepped together (default 16)")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=None,
                    help="bf16 autocast for training and acting (default: on when the CPU has bf16 units, AMX or "
                         "AVX512-BF16, where it measured 2.6x faster training than float32; off elsewhere, e.g. "
                         "an AVX2-only CPU, where it measured 13x slower)")
    ap.add_argument("--aux", type=float, default=0.0, metavar="WEIGHT",
                    help="weight of an auxiliary loss regressing the state vector from the student's "
                         "trunk (training only; 0: none, the default)")
    ap.add_argument("--shift", type=int, default=4, help="random-shift augmentation, px (0: none)")
    ap.add_argument("--noise", type=float, default=0.1, help="probability of a random executed action")
    ap.add_argument("--beta", type=float, default=0.5, help="expert's share of driving in round r is beta**r")
    ap.add_argument("--curriculum", choices=("final", "progress"), default="final",
                    help="a curriculum level's stage for collection (default final: the evaluated task)")
    ap.add_argument("--demos", type=Path, action="append", default=[], help="recorded expert episodes (.mcap)")
    ap.add_argument("--eval-episodes", type=int, default=50, help="student evaluation per round (0: none)")
    ap.add_argument("--eval-seed", type=int, default=1000, help="seed of the per-round evaluations")
    ap.add_argument("--final-episodes", type=int, default=100, help="episodes of the closing `bge eval`")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--init-from", type=Path, metavar="MODEL.zip|MODEL.onnx",
                    help="start the student from this model's network (an earlier run's model.zip or "
                         "model_round<R>.zip, of the same algorithm, or an exported model.onnx such as "
                         "models/exp3_distilled.onnx) instead of from scratch")
    ap.add_argument("--torch-threads", type=int, default=None)
    ap.add_argument("--threads", type=int, default=None, help="env threads (default: all cores)")
    ap.add_argument("--max-frames", type=int, default=None, help="frame store size (default: what the plan needs)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="SPEC §7 overrides")
    ap.add_argument("--perturb-starts", type=float, default=0.0, metavar="FRACTION",
                    help="this share of the episodes starts from the level's own layout (randomise=false: its "
                         "fixed one or the one its seed draws) with the goal and the target moved (layout "
                         "randomisation round one layout; with --set randomise=true the rest are random layouts)")
    ap.add_argument("--perturb-px", type=float, default=40.0, help="how far --perturb-starts moves each, at most, px")
    return ap


# What a resumed run may change: how many rounds, how it is evaluated and threaded. Every
# other option shapes the data or the training, so it is the run's.
RESUME_MAY_CHANGE = ("rounds", "eval_episodes", "eval_seed", "final_episodes", "torch_threads", "threads", "max_frames")


def given_options(argv) -> dict:
    """The options given on the command line (not defaulted), by destination."""
    ap = build_parser()
    for action in ap._actions:
        action.default = argparse.SUPPRESS
        action.required = False
    return vars(ap.parse_args(argv))


def _main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = build_parser().parse_args(argv)
    try:
        state = None
        if a.resume:
            a, state = resume_args(a, given_options(argv))
        elif a.level is None:
            raise DistillError("--level is required (unless --resume)")
        return run(a, state)
    except (DistillError, ExportError, common.TrainError) as e:
        print(f"distill: {e}", file=sys.stderr)
        return 1


RESUME_FILE = "resume.json"
COLLECT_FILE = "collect.npz"


def file_sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def arg_json(v):
    """An option's value as resume.json keeps it (paths as strings)."""
    if isinstance(v, list):
        return [arg_json(x) for x in v]
    return str(v) if isinstance(v, Path) else v


def saved_args(a) -> dict:
    """The settings a resumed run keeps, as JSON values."""
    return {k: arg_json(v) for k, v in vars(a).items() if k != "resume"}


def resume_args(a, given: dict):
    """The run's own settings from OUT/resume.json, with what the command line may change,
    and the file's contents; any other option given with a different value is refused,
    naming both."""
    path = a.out / RESUME_FILE
    if not path.is_file():
        raise DistillError(f"--resume: {path} not found (no finished round to continue from)")
    try:
        state = json.loads(path.read_text())
        saved = state["args"]
    except (ValueError, KeyError, TypeError) as e:
        raise DistillError(f"--resume: {path} is not a distill.py resume file ({e})") from e
    for k, v in given.items():
        if k in ("resume", "out") or k in RESUME_MAY_CHANGE:
            continue
        mine = arg_json(v)
        if k not in saved or mine != saved[k]:
            flag = "--" + k.replace("_", "-")
            raise DistillError(f"--resume: {flag} {mine} differs from the run's {saved.get(k)} ({path}); "
                               "start a new run (--out) to change it")
    for k, v in saved.items():
        if k in ("out", "resume") or (k in RESUME_MAY_CHANGE and k in given):
            continue
        if k == "demos":
            v = [Path(x) for x in v]
        elif k == "init_from" and v is not None:
            v = Path(v)
        setattr(a, k, v)
    return a, state


def round_plan(a, r: int) -> tuple[int, int]:
    """(labelled steps, reset seed) of round `r`: behaviour cloning in round 0, DAgger after."""
    return (a.bc_steps if r == 0 else a.dagger_steps), a.seed + 7919 * r


def write_resume(out: Path, a, level: Path, level_sha256: str, round_actions: list, rows: list, rng,
                 wall_s: float) -> None:
    """What `--resume` needs after a finished round, written atomically: the executed
    actions of every round (the frames, states and labels are rebuilt from them), then the
    settings, the rng state and the round's student (`model_round<R>.zip`, already saved)."""
    tmp = out / (COLLECT_FILE + ".tmp.npz")
    np.savez_compressed(tmp, **{f"round{r}": x for r, x in enumerate(round_actions)})
    os.replace(tmp, out / COLLECT_FILE)
    common.write_json(out / RESUME_FILE, {
        "version": 1, "args": saved_args(a), "level_file": str(level), "level_sha256": level_sha256,
        "rounds_done": len(rows) - 1, "model": f"model_round{len(rows) - 1}.zip", "rows": rows,
        "rng": rng.bit_generator.state, "wall_s": round(wall_s, 1)})


def replay_rounds(a, state: dict, out: Path, level: Path, level_sha256: str, vec, data: FrameData, model, teacher,
                  channels: int, bf16: bool, rng, starts: "PerturbedStarts | None" = None):
    """Rebuilds the data of the run's finished rounds by replaying their recorded actions
    (labelled again by the teacher), checks each round against its record, and loads the
    last round's student (network and optimizer) and the rng state. Returns the rounds'
    rows and actions and the wall time they took."""
    if state.get("level_sha256") != level_sha256:
        raise DistillError(f"--resume: {level} has changed since the run's rounds were collected "
                           "(its sha256 differs), so they cannot be replayed; start a new run")
    try:
        with np.load(out / COLLECT_FILE) as f:
            actions = [f[f"round{r}"] for r in range(state["rounds_done"] + 1)]
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise DistillError(f"--resume: {out / COLLECT_FILE}: the recorded actions are missing or damaged ({e})") from e
    rows = state["rows"]
    t0 = time.time()
    for r, (row, acts) in enumerate(zip(rows, actions)):
        steps, seed = round_plan(a, r)
        c = collect(vec, data, steps, "replay", model, a.algo, 0.0, 0.0, bf16, rng, seed, channels, teacher,
                    replay=acts, starts=starts)
        if (c["episodes"], data.n) != (row["collect_episodes"], row["samples"]) or \
                round(c["success_rate"], 3) != row["collect_success"]:
            raise DistillError(f"--resume: round {r} replays to {c['episodes']} episodes, {data.n} samples, success "
                               f"{c['success_rate']:.3f}; the run recorded {row['collect_episodes']}, {row['samples']}, "
                               f"{row['collect_success']} (a different engine build?)")
    path = out / state["model"]
    try:
        model.set_parameters(str(path), exact_match=True, device="cpu")
    except Exception as e:  # noqa: BLE001 - SB3 raises many kinds for a missing or foreign file
        raise DistillError(f"--resume: {path}: cannot load the round's student ({e})") from e
    rng.bit_generator.state = state["rng"]
    log(f"resume: replayed rounds 0-{len(rows) - 1} ({data.n} samples) in {time.time() - t0:.0f} s; "
        f"the student is {path}")
    return rows, actions, float(state.get("wall_s", 0.0))


def run(a, resume_state: dict | None = None) -> int:
    import torch

    import bge

    if a.torch_threads:
        torch.set_num_threads(a.torch_threads)
    for name in ("rounds", "bc_steps", "dagger_steps", "n_envs", "batch_size"):
        if getattr(a, name) < (0 if name == "rounds" else 1):
            raise DistillError(f"--{name.replace('_', '-')} must be at least {0 if name == 'rounds' else 1}")
    level = common.resolve_level(a.level)
    level_sha256 = file_sha256(level)
    overrides = common.parse_kv(a.set, "--set")
    out: Path = a.out
    if not a.resume and (out / RESUME_FILE).exists():
        raise DistillError(f"{out} already holds a distill run ({RESUME_FILE}): --resume continues it, "
                           "or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(a.seed)
    torch.manual_seed(a.seed)
    bf16 = resolve_bf16(a.bf16, log)
    if a.bf16 is not None:
        log(f"bf16 autocast {'on' if bf16 else 'off'}")
    t_start = time.time()

    vec = bge.NativeVectorEnv(a.n_envs, str(level), overrides, a.curriculum, a.threads, "next_step")
    cfg = vec.config()
    hist = int(cfg["agent_history_len"])
    channels = 1 if cfg["grayscale"] else 3
    level_name = Path(level).stem
    steps_total = a.bc_steps + a.rounds * a.dagger_steps
    max_samples = steps_total + a.n_envs * (a.rounds + 1) + 200_000 * len(a.demos)
    max_frames = a.max_frames or (max_samples + a.n_envs * (a.rounds + 2))
    data = FrameData(max_frames, max_samples, hist, (channels, 84, 84), vec.state_len)
    log(f"{level_name}: {a.algo} student, {steps_total} labelled steps planned, "
        f"frame store {data.frames.nbytes / 2**30:.2f} GiB")

    teacher = ExpertTeacher() if a.teacher == "expert" else StateTeacher(Path(a.teacher), vec.state_len)
    if a.teacher_rollouts < 0:
        raise DistillError(f"--teacher-rollouts must be at least 0, found {a.teacher_rollouts}")
    if a.teacher_rollouts > 0:
        if not isinstance(teacher, StateTeacher):
            raise DistillError("--teacher-rollouts improves a state teacher: give --teacher MODEL.zip")
        if a.teacher_reload:
            raise DistillError("--teacher-reload relabels stored states, which rollout labels cannot be: "
                               "drop it or --teacher-rollouts")
        teacher = RolloutTeacher(teacher, level, overrides, a.curriculum, a.teacher_rollouts, a.rollout_margin,
                                 a.rollout_reward_scale, a.n_envs, a.threads)
    log(f"teacher: {teacher.name}")
    starts = None
    if a.perturb_starts > 0:
        if not 0 < a.perturb_starts <= 1 or a.perturb_px < 0:
            raise DistillError(f"--perturb-starts must lie in (0, 1] and --perturb-px be at least 0, found "
                               f"{a.perturb_starts} and {a.perturb_px}")
        starts = PerturbedStarts(bge, level, overrides, a.perturb_starts, a.perturb_px, int(cfg["seed"]))
        log(f"{a.perturb_starts:.0%} of the episodes start from the level's own layout with the goal and the target "
            f"moved up to {a.perturb_px:g} px")
    model, _env = make_student(a.algo, level, overrides, a.lr, a.seed)
    if a.init_from is not None and not a.resume:
        init_student(model, a.algo, a.init_from)
        log(f"student starts from {a.init_from}")
    aux = AuxHead(features_dim(a.algo, model.policy), vec.state_len, a.lr, a.aux) if a.aux > 0 else None
    rows, round_actions = [], []
    for path in a.demos:
        k = load_demos(path, data, channels)
        log(f"{path}: {k} demonstration samples")
    first = 0
    if a.resume:
        rows, round_actions, wall_before = replay_rounds(a, resume_state, out, level, level_sha256, vec, data, model,
                                                         teacher, channels, bf16, rng, starts)
        t_start -= wall_before
        first = len(rows)
        if first > a.rounds:
            log(f"resume: the run has finished its {a.rounds} rounds (raise --rounds to add more); exporting")
    for r in range(first, a.rounds + 1):
        t_round = time.time()
        start = data.n
        steps, seed = round_plan(a, r)
        if r == 0:
            c = collect(vec, data, steps, "expert", model, a.algo, a.noise, 1.0, bf16, rng, seed, channels, teacher,
                        starts=starts)
        else:
            c = collect(vec, data, steps, "student", model, a.algo, a.noise * 0.5, a.beta ** r, bf16, rng, seed,
                        channels, teacher, starts=starts)
        relabelled = None
        if a.teacher_reload and isinstance(teacher, StateTeacher) and teacher.reload_if_changed():
            relabelled = teacher.relabel(data)
            log(f"teacher {teacher.name} changed: relabelled the data ({relabelled} of {data.n} choices changed)")
        new_acc = accuracy_on(a.algo, model, data, start, bf16) if r > 0 or a.init_from is not None else None
        tr = train_round(a.algo, model, data, a.epochs, a.batch_size, bf16, a.shift, rng, aux)
        succ = trunc = None
        if a.eval_episodes > 0:
            m = evaluate_student(bge, a.algo, model, level, overrides, a.eval_episodes, a.eval_seed, bf16, metrics=True)
            succ, trunc = float(m["success_rate"]), float(m["truncation_rate"])
        driver = "expert" if r == 0 else f"student (beta {a.beta ** r:.3f})"
        row = {"round": r, "samples": data.n, "driver": driver,
               "collect_episodes": c["episodes"], "collect_success": round(c["success_rate"], 3),
               "collect_s": round(c["collect_s"], 1),
               "expert_label_s": round(c["expert_s"], 2), "train_s": round(tr["train_s"], 1),
               "bc_samples_per_s": round(tr["samples_per_s"]), "loss": round(tr["loss"], 4),
               "train_acc": round(tr["train_acc"], 3),
               "new_acc": None if new_acc is None else round(new_acc, 3), "relabelled": relabelled,
               "aux_loss": None if tr["aux_loss"] is None else round(tr["aux_loss"], 4), "student_success": succ,
               "student_truncation": trunc, "round_s": round(time.time() - t_round, 1)}
        rows.append(row)
        log(json.dumps(row))
        with open(out / "rounds.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            w.writeheader()
            w.writerows(rows)
        model.save(out / "model.zip")
        # Every round's student too: the last round is not always the best one.
        model.save(out / f"model_round{r}.zip")
        round_actions.append(c["actions"])
        write_resume(out, a, level, level_sha256, round_actions, rows, rng, time.time() - t_start)

    obs_meta = {"history_len": hist, "grayscale": bool(cfg["grayscale"]), "transpose": bool(cfg["transpose"]),
                "act_repeat": int(cfg["agent_act_repeat"])}
    (out / "model.bge.json").write_text(json.dumps(dict(obs_meta, level=level_name), indent=2) + "\n")
    export_model(model, a.algo, out / "model.onnx", obs_meta=obs_meta, level=level_name)
    wall = time.time() - t_start
    run_info = {"level": str(level), "level_name": level_name, "algo": a.algo, "args": {k: str(v) for k, v in vars(a).items()},
                "samples": data.n, "data_bytes": data.nbytes(), "wall_s": round(wall, 1), "rounds": rows,
                "torch_threads": torch.get_num_threads(), "bf16": bf16}
    binary = bge_binary()
    if binary is not None and a.final_episodes > 0:
        cmd = [str(binary), "eval", str(level), "--policy", str(out / "model.onnx"), "--episodes",
               str(a.final_episodes), "--seed", "0", "--json", str(out / "eval.json")]
        cmd += [x for kv in a.set for x in ("--set", kv)]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise DistillError(f"bge eval failed: {res.stderr.strip()}")
        print(res.stdout)
        run_info["eval_command"] = " ".join(cmd)
    run_info.update(timesteps=data.n, wall_seconds=round(wall, 1))
    common.write_json(out / "run.json", run_info)
    # What bge-card reads.
    hp = {k: getattr(a, k) for k in ("rounds", "bc_steps", "dagger_steps", "epochs", "n_envs", "batch_size", "lr",
                                     "aux", "shift", "noise", "beta", "curriculum")}
    hp["bf16"] = bf16
    hp["teacher"] = teacher.name
    hp["teacher_rollouts"] = a.teacher_rollouts
    common.write_json(out / "config.json", {
        "level": level_name, "level_file": common.display_path(level),
        "algo": a.algo, "policy": "CnnPolicy",
        "network": nets.describe_arch(a.algo, "spec"), "seed": a.seed, "n_envs": a.n_envs,
        "hyperparameters": hp, "timesteps_meaning": "expert-labelled samples: behaviour cloning, then DAgger",
        "command": common.command_line("bge-distill"),
        "notes": [f"round {r['round']}: {r['samples']} samples, student success {r['student_success']}" for r in rows]})
    log(f"done in {wall:.0f} s: {out / 'model.onnx'}")
    return 0


def main(argv=None) -> int:
    """The `bge-distill` command."""
    return common.run_tool("bge-distill", lambda: _main(argv), (DistillError, common.TrainError))


if __name__ == "__main__":
    sys.exit(main())
