#!/usr/bin/env python3
"""Train a Stable-Baselines3 PPO, A2C or DQN agent (CnnPolicy) on a BGE level.

Defaults are SPEC §10's reference hyperparameters and network; override any of them with
`--hp key=value` (the value is parsed with ast.literal_eval and falls back to a string).
The training environments are `bge.sb3.BgeVecEnv` (curriculum "progress") wrapped in
VecMonitor. Every --eval-every total env steps the policy plays --eval-episodes episodes,
greedily (deterministic=True), on separate `bge.GripperEnv`s with the curriculum at its final
stage; episode i is reset with the seed `bge eval --seed EVAL_SEED` gives episode i, so the
numbers compare with a `bge eval` report. Results go to OUT/eval.csv and TensorBoard (OUT/tb).

Output directory (default runs/<level>-<algo>-<seed>):
  config.json                 the run's configuration (written at start; read by --resume)
  eval.csv                    timesteps, wall_seconds, mean_reward, std_reward, mean_length,
                              success_rate, efficiency (one row per evaluation)
  tb/                         TensorBoard: SB3's rollout/train scalars, eval/*, curriculum/*
  checkpoints/model_<T>_steps.zip (+ .bge.json sidecar; DQN replay buffer with --save-buffer)
  final.zip, best.zip         the last model and the one with the best eval mean reward
  best.onnx                   best.zip exported by bge-export (unless --no-export)
  run.json                    level, algo, hyperparameters, timesteps, wall time, steps/s, versions

Example (`pip install 'bge-gripper[train]'`, or the venv of `bash tools/venv.sh train tools/requirements.txt`):
  bge-train --algo ppo --level exp3 --timesteps 2000000
  bge-train --algo ppo --level exp3 --timesteps 4000000 --resume
  bge-plot runs/exp3-ppo-0 --out plots/
"""
from __future__ import annotations

import argparse
import csv
import importlib
import inspect
import json
import math
import os
import platform
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from .common import (TrainError, env_config, jsonable, load_bge, logger, parse_kv, resolve_level, shaped,
                     write_json)
from .nets import default_policy_kwargs, describe_arch

ALGOS = ("ppo", "a2c", "dqn")
EVAL_COLUMNS = ("timesteps", "wall_seconds", "mean_reward", "std_reward", "mean_length",
                "success_rate", "efficiency")
CKPT_RE = re.compile(r"^model_(\d+)_steps\.zip$")

# SPEC §10 (Stable-Baselines3 names). Values not listed are SB3's defaults.
SPEC_HP = {
    "dqn": dict(learning_rate=1e-4, buffer_size=1_000_000, learning_starts=50_000, batch_size=32,
                gamma=0.99, train_freq=4, gradient_steps=1, target_update_interval=10_000,
                exploration_fraction=0.1, exploration_initial_eps=1.0,
                exploration_final_eps=0.05, max_grad_norm=10.0),
    "ppo": dict(learning_rate=3e-4, n_steps=2048, batch_size=64, n_epochs=10, gamma=0.99,
                gae_lambda=0.95, clip_range=0.2, normalize_advantage=True, ent_coef=0.0,
                vf_coef=0.5, max_grad_norm=0.5),
    "a2c": dict(learning_rate=7e-4, n_steps=5, gamma=0.99, gae_lambda=1.0, ent_coef=0.0,
                vf_coef=0.5, max_grad_norm=0.5, use_rms_prop=True, rms_prop_eps=1e-5,
                normalize_advantage=False),
}
# What fits this machine instead of SPEC's 1,000,000-frame replay buffer.
DQN_MEMORY_HP = dict(buffer_size=100_000, optimize_memory_usage=True,
                     replay_buffer_kwargs={"handle_timeout_termination": False})
DQN_MEMORY_NOTE = (
    "DQN replay buffer: buffer_size defaults to 100,000 here, not SPEC §10's 1,000,000 "
    "(1M stacked 4x84x84 uint8 observations need ~28-56 GB; this machine has 24 GiB), with "
    "optimize_memory_usage=True and replay_buffer_kwargs=dict(handle_timeout_termination=False) "
    "(SB3 requires the latter with the former: truncated episodes are stored as terminal). "
    "Override with --hp buffer_size=... --hp optimize_memory_usage=False ...")

log = logger("train")


def shape_rewards(venv, scale: float, step_cost: float = 0.0, failure_cost: float = 0.0):
    """The training env with every reward shaped as `(r - step_cost - failure_cost * failed)
    * scale`, where `failed` marks a step that ended its episode in failure (neither success
    nor truncation); evaluation and the episode statistics report the level's own rewards.
    SPEC §5's shaped rewards reach ±100, so PPO's value loss dwarfs the policy loss under one
    max_grad_norm; a fixed scale (stateless, unlike SB3's VecNormalize, so a resumed run needs
    nothing more) keeps them comparable. A step cost makes a loop cost something; a failure
    cost makes pushing a body out of the world cost more than the -100 every shaped
    function gives it, against the shaping reward gathered on the way."""
    if scale == 1.0 and step_cost == 0.0 and failure_cost == 0.0:
        return venv
    import numpy as np
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class ShapedReward(VecEnvWrapper):
        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            obs, rew, done, infos = self.venv.step_wait()
            failed = None
            if failure_cost:
                failed = np.array([bool(d) and not i.get("is_success", False) and not i.get("TimeLimit.truncated", False)
                                   for d, i in zip(done, infos)])
            return obs, shaped(rew, scale, step_cost, failure_cost, failed), done, infos

    return ShapedReward(venv)


def make_train_env(bge, n_envs: int, level: Path, seed: int, overrides: dict, obs_type: str = "pixels",
                   demo_starts: str | None = None, demo_start_prob: float = 0.5):
    import numpy as np
    from stable_baselines3.common.vec_env import VecMonitor

    cls = bge.sb3.BgeVecEnv
    demo = None
    kind = f"obs_type={obs_type!r}"
    if demo_starts:
        try:
            with np.load(demo_starts) as f:
                demo = f["snapshots"]
        except (OSError, KeyError, ValueError) as e:
            raise TrainError(f"--demo-starts {demo_starts}: not a demo_starts.py file ({e})") from e
        kind += f", {len(demo):,} demo starts at p={demo_start_prob}"
    try:
        venv = cls(n_envs, str(level), seed=seed, curriculum="progress", obs_type=obs_type,
                   demo_starts=demo, demo_start_prob=demo_start_prob, **overrides)
    except ValueError as e:
        raise TrainError(f"--demo-starts {demo_starts}: {e}" if demo_starts else str(e)) from e
    return VecMonitor(venv), f"{cls.__module__}.{cls.__name__}({kind})"


def versions(bge) -> dict:
    v = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("stable_baselines3", "torch", "gymnasium", "numpy", "onnx", "onnxruntime"):
        try:
            v[name] = importlib.import_module(name).__version__
        except Exception:  # noqa: BLE001
            v[name] = None
    v["bge"] = getattr(bge, "__version__", None)
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True,
                                text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain"], capture_output=True,
                               text=True, timeout=10).stdout.strip()
        v["git_commit"] = commit + ("-dirty" if dirty else "") if commit else None
    except Exception:  # noqa: BLE001
        v["git_commit"] = None
    return v


# --------------------------------------------------------------------------- state layouts

# The state vector's layouts (levels/README.md): (values before the clutter slots, values per
# slot). Version 2 added the goal's and the target's world positions to the head and each
# clutter item's velocity and world position to its slot; the earlier fields kept their order.
STATE_LAYOUT_V1 = (17, 8)  # history: the layout before version 2 (no longer in the engine)


def state_layout_v2() -> tuple[int, int]:
    """(head values, values per slot) of today's layout, from the binding."""
    from . import state_layout

    lay = state_layout(0)
    return lay["head_len"], lay["slot_len"]


def state_column_map(old_dim: int, new_dim: int):
    """Where each input of a version-1 state vector sits in version 2 (same clutter slots),
    as an index array, or None when the two lengths are not such a pair."""
    import numpy as np

    (h1, c1), (h2, c2) = STATE_LAYOUT_V1, state_layout_v2()
    if (old_dim - h1) % c1 or old_dim < h1:
        return None
    k = (old_dim - h1) // c1
    if new_dim != h2 + c2 * k:
        return None
    return np.array(list(range(h1)) + [h2 + c2 * (i // c1) + i % c1 for i in range(c1 * k)])


def adopt_state_dict(src, model, init: Path) -> dict:
    """The source model's weights for `model`. A state policy trained on the version-1
    layout is widened to version 2: its first layers' columns move to the same fields' new
    places and the new fields get zero weights, so the widened network computes exactly what
    the source did until training makes use of them."""
    sd = src.policy.state_dict()
    old = src.observation_space.shape
    new = model.observation_space.shape
    if old == new or len(old) != 1 or len(new) != 1:
        return sd
    cols = state_column_map(old[0], new[0])
    if cols is None:
        raise TrainError(f"--init-from {init}: it observes {old}, this run {new}")
    import torch

    out = {}
    for name, w in sd.items():
        if w.ndim == 2 and w.shape[1] == old[0]:
            wide = torch.zeros((w.shape[0], new[0]), dtype=w.dtype)
            wide[:, torch.from_numpy(cols)] = w
            w = wide
        out[name] = w
    log(f"--init-from {init}: state layout v1 {old} widened to v2 {new} (new inputs start at zero weight)")
    return out


# --------------------------------------------------------------------------- evaluation

class Evaluator:
    """N greedy episodes seeded as `bge eval --seed SEED` plays them
    (`bge.evaluation.evaluate_seeded`, the one seeded loop of the tools); a few envs step
    together so the policy sees a batch."""

    def __init__(self, bge, level: Path, overrides: dict, episodes: int, seed: int, n_envs: int,
                 obs_type: str = "pixels"):
        self.level, self.overrides, self.episodes, self.seed = str(level), dict(overrides), episodes, seed
        self.n_envs, self.obs_type = max(1, n_envs), obs_type

    def run(self, model) -> dict:
        from bge.evaluation import evaluate_seeded

        return evaluate_seeded(lambda obs: model.predict(obs, deterministic=True)[0], self.level, self.episodes,
                               self.seed, overrides=self.overrides, obs_type=self.obs_type, batch=self.n_envs)

    def close(self):
        pass


def read_eval_csv(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def append_eval_csv(path: Path, row: dict) -> None:
    new = not path.is_file() or path.stat().st_size == 0
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=EVAL_COLUMNS, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)


# --------------------------------------------------------------------------- run state

class Run:
    """Paths, saving (checkpoints, best, sidecars), timing, shared by the callback and main."""

    def __init__(self, out: Path, cfg: dict, obs_meta: dict, level_name: str, save_buffer: bool,
                 keep_checkpoints: int, wall_offset: float, best: dict | None):
        self.out, self.cfg, self.obs_meta, self.level_name = out, cfg, obs_meta, level_name
        self.ckpt_dir = out / "checkpoints"
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        self.save_buffer, self.keep = save_buffer, keep_checkpoints
        self.wall_offset = wall_offset
        self.t0 = time.monotonic()
        self.best = best or {"timesteps": None, "mean_reward": -math.inf}
        self.eval_seconds = 0.0
        self.ckpt_seconds = 0.0
        self.last_eval_t = None
        self.last_ckpt_t = None

    def wall(self) -> float:
        return self.wall_offset + (time.monotonic() - self.t0)

    def sidecar(self, zip_path: Path, timesteps: int) -> None:
        d = dict(self.obs_meta)
        d["level"] = self.level_name
        d["train"] = {"algo": self.cfg["algo"], "timesteps": int(timesteps),
                      "wall_seconds": round(self.wall(), 3),
                      "best_timesteps": self.best["timesteps"],
                      "best_mean_reward": self.best["mean_reward"]}
        write_json(zip_path.with_name(zip_path.name[:-4] + ".bge.json"), d)

    def save_model(self, model, path: Path) -> None:
        # Written whole, then moved into place: a reader (bge-distill --teacher-reload)
        # never sees half a file.
        tmp = path.with_name(path.stem + ".part.zip")
        model.save(str(tmp))
        os.replace(tmp, path)
        self.sidecar(path, model.num_timesteps)

    def checkpoint(self, model) -> Path:
        t0 = time.monotonic()
        t = int(model.num_timesteps)
        path = self.ckpt_dir / f"model_{t}_steps.zip"
        self.save_model(model, path)
        if self.save_buffer and hasattr(model, "save_replay_buffer"):
            model.save_replay_buffer(str(self.ckpt_dir / f"model_replay_buffer_{t}_steps.pkl"))
        self.last_ckpt_t = t
        if self.keep > 0:
            for old in list_checkpoints(self.out)[:-self.keep]:
                step = old[0]
                for p in (old[1], old[1].with_name(old[1].name[:-4] + ".bge.json"),
                          self.ckpt_dir / f"model_replay_buffer_{step}_steps.pkl"):
                    p.unlink(missing_ok=True)
        self.ckpt_seconds += time.monotonic() - t0
        return path


def list_checkpoints(out: Path) -> list[tuple[int, Path]]:
    d = out / "checkpoints"
    if not d.is_dir():
        return []
    found = []
    for p in d.iterdir():
        m = CKPT_RE.match(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return sorted(found)


def make_callback(run: Run, evaluator: Evaluator | None, eval_every: int, ckpt_every: int):
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import TensorBoardOutputFormat

    class TrainCallback(BaseCallback):
        def _on_training_start(self) -> None:
            t = self.model.num_timesteps
            self.next_eval = (t // eval_every + 1) * eval_every if eval_every > 0 else None
            self.next_ckpt = (t // ckpt_every + 1) * ckpt_every if ckpt_every > 0 else None
            self.tb = [f for f in self.logger.output_formats if isinstance(f, TensorBoardOutputFormat)]

        def _on_step(self) -> bool:
            infos = self.locals.get("infos") or ()
            cur = [i["curriculum"] for i in infos if isinstance(i.get("curriculum"), dict)]
            if cur:
                for key in ("radius", "clutter", "successes"):
                    vals = [c[key] for c in cur if isinstance(c.get(key), (int, float))]
                    if vals:
                        self.logger.record(f"curriculum/{key}", sum(vals) / len(vals))
            t = self.model.num_timesteps
            if self.next_eval is not None and t >= self.next_eval:
                self.next_eval = (t // eval_every + 1) * eval_every
                self.evaluate()
            if self.next_ckpt is not None and t >= self.next_ckpt:
                self.next_ckpt = (t // ckpt_every + 1) * ckpt_every
                run.checkpoint(self.model)
            return True

        def evaluate(self) -> dict | None:
            if evaluator is None:
                return None
            return evaluate_and_record(self.model, run, evaluator, self.tb)

    return TrainCallback(verbose=0)


def evaluate_and_record(model, run: Run, evaluator: Evaluator, tb_formats) -> dict:
    t0 = time.monotonic()
    m = evaluator.run(model)
    run.eval_seconds += time.monotonic() - t0
    t = int(model.num_timesteps)
    row = {"timesteps": t, "wall_seconds": f"{run.wall():.2f}", **{k: f"{m[k]:.10g}" for k in EVAL_COLUMNS[2:]}}
    append_eval_csv(run.out / "eval.csv", row)
    for fmt in tb_formats:
        for k, v in m.items():
            if k != "episodes":
                fmt.writer.add_scalar(f"eval/{k}", v, t)
        fmt.writer.flush()
    mark = ""
    if m["mean_reward"] > run.best["mean_reward"]:
        run.best = {"timesteps": t, "mean_reward": m["mean_reward"]}
        run.save_model(model, run.out / "best.zip")
        mark = "  (new best)"
    run.last_eval_t = t
    log(f"eval @ {t}: reward {m['mean_reward']:.2f} ± {m['std_reward']:.2f}, length "
        f"{m['mean_length']:.1f}, success {m['success_rate']:.2f}, efficiency "
        f"{m['efficiency']:.4f} ({m['episodes']} episodes, {time.monotonic() - t0:.1f} s){mark}")
    return m


# --------------------------------------------------------------------------- main

def build_parser() -> argparse.ArgumentParser:
    doc = __doc__.split("\n\n")
    ap = argparse.ArgumentParser(
        prog="bge-train", description="\n\n".join(doc[:3]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n\n".join(doc[3:]) + f"""

Notes: --resume continues from the newest OUT/checkpoints/model_<T>_steps.zip up to
--timesteps total steps; it keeps the run's saved config (config.json) and appends to
eval.csv (dropping rows newer than the checkpoint). The training envs' curriculum state
is not saved, so a curriculum level restarts from its first stage. A DQN resumed without
a saved replay buffer (--save-buffer) refills it for learning_starts steps before learning.""")
    ap.add_argument("--algo", choices=ALGOS, help="default ppo (on --resume: the run's)")
    ap.add_argument("--level", help="level file or name in levels/ (default levels/default.ron)")
    ap.add_argument("--timesteps", type=int, help="total env steps to train (default 1,000,000)")
    ap.add_argument("--n-envs", type=int, help="training envs (default 8 for PPO/A2C, 1 for DQN)")
    ap.add_argument("--seed", type=int, help="seed of the model and training envs (default 0)")
    ap.add_argument("--out", type=Path, help="output dir (default runs/<level>-<algo>-<seed>)")
    ap.add_argument("--device", default="auto", help="torch device: auto, cpu, cuda (default auto)")
    ap.add_argument("--hp", action="append", metavar="KEY=VALUE",
                    help="SB3 hyperparameter override (repeatable), e.g. --hp n_steps=128")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", dest="set",
                    help="environment config override, SPEC §7 keys (repeatable), e.g. --set max_timesteps=100")
    ap.add_argument("--arch", choices=("spec", "sb3"), default=None,
                    help="PPO/A2C network: spec = SPEC §10 (separate FC 512 for actor and "
                         "critic, default), sb3 = SB3's CnnPolicy (one shared FC 512)")
    ap.add_argument("--eval-every", type=int, default=None, help="env steps between evaluations (default 10,000; 0: none)")
    ap.add_argument("--eval-episodes", type=int, default=None, help="episodes per evaluation (default 20)")
    ap.add_argument("--eval-seed", type=int, default=None,
                    help="evaluation run seed, as bge eval --seed (default 0)")
    ap.add_argument("--eval-envs", type=int, default=4, help="eval envs stepped together (default 4)")
    ap.add_argument("--checkpoint-every", type=int, default=None, help="env steps between checkpoints (default 50,000; 0: none)")
    ap.add_argument("--keep-checkpoints", type=int, default=0, help="keep only the newest K checkpoints (0: all)")
    ap.add_argument("--save-buffer", action="store_true", help="DQN: also save the replay buffer with each checkpoint")
    ap.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in OUT")
    ap.add_argument("--init-from", type=Path, metavar="MODEL.zip",
                    help="start from this SB3 model's network weights (e.g. a bge-distill student)")
    ap.add_argument("--obs", choices=("pixels", "state"), default=None,
                    help="observation: pixels (default; an engine policy, exported to ONNX) or the "
                         "privileged state vector (a teacher for bge-distill --teacher; MlpPolicy)")
    ap.add_argument("--state-view", choices=("full", "seen"), default=None,
                    help="--obs state: the whole state vector (full, default), or only what the agent's view "
                         "shows (seen: bodies outside it read as zeros; a teacher a pixel student can imitate)")
    ap.add_argument("--reward-scale", type=float, default=1.0,
                    help="multiply training rewards by this (evaluation reports the level's own; default 1)")
    ap.add_argument("--step-cost", type=float, default=0.0,
                    help="training only: subtract this from every step's reward, before --reward-scale (default 0)")
    ap.add_argument("--failure-cost", type=float, default=0.0,
                    help="training only: subtract this from the reward of a step that ends in failure (default 0)")
    ap.add_argument("--demo-starts", type=Path, metavar="DEMOS.npz",
                    help="start a share of the training episodes from states of demonstrations "
                         "(python -m research.demo_starts) instead of fresh layouts")
    ap.add_argument("--demo-start-prob", type=float, default=0.5,
                    help="the share of episodes --demo-starts starts (default 0.5)")
    ap.add_argument("--no-export", action="store_true", help="do not export best.onnx")
    ap.add_argument("--torch-threads", type=int, help="torch.set_num_threads (default: torch's)")
    ap.add_argument("--verbose", type=int, default=1, help="SB3 verbosity: 0 quiet, 1 tables (default)")
    return ap


def resolve_config(a) -> tuple[dict, Path]:
    """The run configuration (new run: from the flags; --resume: from OUT/config.json)."""
    user_hp = parse_kv(a.hp, "--hp")
    env_set = parse_kv(a.set, "--set")
    if a.resume:
        out = a.out
        if out is None:
            if not (a.level and a.algo):
                raise TrainError("--resume needs --out, or --level and --algo (and --seed) to find the run")
            out = Path("runs") / f"{resolve_level(a.level).stem}-{a.algo}-{a.seed or 0}"
        cfg_path = out / "config.json"
        if not cfg_path.is_file():
            raise TrainError(f"--resume: {cfg_path} not found")
        cfg = json.loads(cfg_path.read_text())
        for flag, key in (("algo", "algo"), ("seed", "seed"), ("n_envs", "n_envs"), ("arch", "arch")):
            v = getattr(a, flag)
            if v is not None and v != cfg[key]:
                raise TrainError(f"--resume: --{flag.replace('_', '-')} {v} differs from the run's {cfg[key]}")
        if a.state_view is not None and a.state_view != cfg.get("state_view", "full"):
            raise TrainError(f"--resume: --state-view {a.state_view} differs from the run's {cfg.get('state_view', 'full')}")
        if a.obs is not None and a.obs != cfg.get("obs_type", "pixels"):
            raise TrainError(f"--resume: --obs {a.obs} differs from the run's {cfg.get('obs_type', 'pixels')}")
        if a.level and resolve_level(a.level).resolve() != Path(cfg["level_file"]).resolve():
            raise TrainError(f"--resume: --level {a.level} differs from the run's {cfg['level_file']}")
        if env_set and env_set != cfg["env_overrides"]:
            raise TrainError("--resume: --set overrides differ from the run's; start a new run")
        if a.timesteps is not None:
            cfg["timesteps"] = a.timesteps
        check_hp(cfg["algo"], user_hp)
        if "policy_kwargs" in user_hp:
            raise TrainError("--resume: policy_kwargs cannot change (the network is in the checkpoint)")
        cfg["resume_hp"] = user_hp
        return cfg, out
    algo = a.algo or "ppo"
    if not (math.isfinite(a.reward_scale) and a.reward_scale > 0):
        raise TrainError(f"--reward-scale {a.reward_scale} must be a positive number")
    for name in ("step_cost", "failure_cost"):
        v = getattr(a, name)
        if not (math.isfinite(v) and v >= 0):
            raise TrainError(f"--{name.replace('_', '-')} {v} must be a number >= 0")
    if not 0.0 <= a.demo_start_prob <= 1.0:
        raise TrainError(f"--demo-start-prob {a.demo_start_prob} must lie in [0, 1]")
    level = resolve_level(a.level or "default")
    seed = 0 if a.seed is None else a.seed
    n_envs = a.n_envs or (1 if algo == "dqn" else 8)
    arch = a.arch or "spec"
    obs_type = a.obs or "pixels"
    if a.state_view == "seen" and obs_type != "state":
        raise TrainError("--state-view seen needs --obs state")
    hp = dict(SPEC_HP[algo])
    notes = []
    if algo == "dqn":
        hp.update(DQN_MEMORY_HP)
        notes.append(DQN_MEMORY_NOTE)
    check_hp(algo, user_hp)
    if algo == "dqn" and "buffer_size" in user_hp:
        notes.append(f"buffer_size set by --hp to {user_hp['buffer_size']}")
    hp.update(user_hp)
    out = a.out or Path("runs") / f"{level.stem}-{algo}-{seed}"
    cfg = {
        "level": level.stem, "level_file": str(level), "algo": algo, "seed": seed, "n_envs": n_envs,
        "timesteps": a.timesteps if a.timesteps is not None else 1_000_000,
        "policy": "CnnPolicy" if obs_type == "pixels" else "MlpPolicy", "obs_type": obs_type,
        "arch": arch, "network": describe_arch(algo, arch, obs_type),
        "hyperparameters": hp, "hp_overrides": user_hp, "spec_hyperparameters": SPEC_HP[algo],
        "notes": notes, "env_overrides": env_set, "reward_scale": a.reward_scale,
        "step_cost": a.step_cost, "failure_cost": a.failure_cost,
        "demo_starts": str(a.demo_starts) if a.demo_starts else None, "demo_start_prob": a.demo_start_prob,
        "state_view": a.state_view or "full",
    }
    return cfg, out


def check_hp(algo: str, hp: dict) -> None:
    cls = sb3_class(algo)
    allowed = set(inspect.signature(cls.__init__).parameters) - {
        "self", "policy", "env", "seed", "device", "verbose", "tensorboard_log", "_init_setup_model"}
    for k in hp:
        if k not in allowed:
            raise TrainError(f"--hp {k}: not a {cls.__name__} parameter")


def sb3_class(algo: str):
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "a2c": sb3.A2C, "dqn": sb3.DQN}[algo]


def print_config(cfg: dict, out: Path) -> None:
    log(f"run dir {out}")
    log(f"level {cfg['level']} ({cfg['level_file']}), algo {cfg['algo']}, seed {cfg['seed']}, "
        f"{cfg['n_envs']} training envs, {cfg['timesteps']:,} timesteps")
    if cfg["env_overrides"]:
        log("env overrides: " + ", ".join(f"{k}={v!r}" for k, v in cfg["env_overrides"].items()))
    log(f"network: {cfg['network']}")
    log("hyperparameters:")
    spec = cfg["spec_hyperparameters"]
    for k, v in cfg["hyperparameters"].items():
        tag = ""
        if k in cfg.get("hp_overrides", {}):
            tag = "  (--hp)"
        elif k not in spec:
            tag = "  (not in SPEC §10)"
        elif spec[k] != v:
            tag = f"  (SPEC §10: {spec[k]!r})"
        log(f"    {k} = {v!r}{tag}")
    for n in cfg["notes"]:
        log(f"NOTE: {n}")


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        return train(a)
    except TrainError as e:
        print(f"bge-train: error: {e}", file=sys.stderr)
        return 2


EVAL_DEFAULTS = {"eval_every": 10_000, "eval_episodes": 20, "eval_seed": 0, "checkpoint_every": 50_000}


def train(a) -> int:
    cfg, out = resolve_config(a)
    saved = {}
    if a.resume:  # a resumed run keeps its evaluation and checkpoint settings unless given
        ev = cfg.get("eval", {})
        saved = {"eval_every": ev.get("every"), "eval_episodes": ev.get("episodes"),
                 "eval_seed": ev.get("seed"), "checkpoint_every": cfg.get("checkpoint_every")}
    for k, d in EVAL_DEFAULTS.items():
        if getattr(a, k) is None:
            setattr(a, k, saved.get(k) if saved.get(k) is not None else d)
    for flag in ("eval_every", "eval_episodes", "checkpoint_every", "eval_envs", "keep_checkpoints"):
        if getattr(a, flag) < 0 or (flag in ("eval_episodes", "eval_envs") and getattr(a, flag) < 1):
            raise TrainError(f"--{flag.replace('_', '-')} {getattr(a, flag)} is out of range")
    if not a.resume and out.exists() and (any(out.glob("*.zip")) or list_checkpoints(out)):
        raise TrainError(f"{out} already holds a run; use --resume to continue it or --out for a new one")
    algo = cfg["algo"]
    level = Path(cfg["level_file"])
    print_config(cfg, out)
    if a.resume and cfg.get("resume_hp"):
        log(f"resume: hyperparameter overrides passed to load: {cfg['resume_hp']}")

    import numpy as np  # noqa: F401  (fail early if the venv is wrong)
    import torch
    from stable_baselines3.common.logger import configure

    if a.torch_threads:
        torch.set_num_threads(a.torch_threads)
    bge = load_bge()
    cls = sb3_class(algo)
    obs_type = cfg.get("obs_type", "pixels")
    venv, env_kind = make_train_env(bge, cfg["n_envs"], level, cfg["seed"], cfg["env_overrides"], obs_type,
                                    cfg.get("demo_starts"), float(cfg.get("demo_start_prob", 0.5)))
    obs_meta, full_cfg, cfg_src = env_config(venv.venv)
    venv = shape_rewards(venv, float(cfg.get("reward_scale", 1.0)), float(cfg.get("step_cost", 0.0)),
                         float(cfg.get("failure_cost", 0.0)))
    log(f"training env {env_kind}, observation {tuple(venv.observation_space.shape)} "
        f"{venv.observation_space.dtype}; export settings {obs_meta} (from {cfg_src})")
    out.mkdir(parents=True, exist_ok=True)
    fmts = ["stdout", "tensorboard"] if a.verbose else ["tensorboard"]
    logger = configure(str(out / "tb"), fmts)

    wall_offset, best, resumed_from = 0.0, None, None
    if a.resume:
        ckpts = list_checkpoints(out)
        if not ckpts:
            raise TrainError(f"--resume: no checkpoints in {out / 'checkpoints'}")
        step, path = ckpts[-1]
        side = path.with_name(path.name[:-4] + ".bge.json")
        state = json.loads(side.read_text()).get("train", {}) if side.is_file() else {}
        wall_offset = float(state.get("wall_seconds", 0.0))
        # eval.csv: drop rows newer than the checkpoint; best = the best kept row
        rows = read_eval_csv(out / "eval.csv")
        kept = [r for r in rows if int(r["timesteps"]) <= step]
        if len(kept) != len(rows):
            log(f"resume: dropping {len(rows) - len(kept)} eval.csv rows after step {step}")
            (out / "eval.csv").unlink()
            for r in kept:
                append_eval_csv(out / "eval.csv", r)
        if kept:
            r = max(kept, key=lambda r: float(r["mean_reward"]))
            best = {"timesteps": int(r["timesteps"]), "mean_reward": float(r["mean_reward"])}
            bt, bm = state.get("best_timesteps"), state.get("best_mean_reward")
            if isinstance(bt, int) and isinstance(bm, (int, float)) and bt <= step:
                best = {"timesteps": bt, "mean_reward": float(bm)}  # exact, not the CSV's rounding
        log(f"resuming from {path} ({step:,} steps, {wall_offset:.0f} s of earlier wall time)")
        model = cls.load(str(path), env=venv, device=a.device,
                         **{"verbose": a.verbose, **cfg.get("resume_hp", {})})
        model.set_random_seed((cfg["seed"] * 1_000_003 + step) % (2 ** 31))  # fresh env seeds
        resumed_from = str(path)
        if algo == "dqn":
            buf = path.with_name(f"model_replay_buffer_{step}_steps.pkl")
            if buf.is_file():
                model.load_replay_buffer(str(buf))
                log(f"resume: loaded replay buffer {buf} ({model.replay_buffer.size():,} transitions)")
            else:
                refill = min(int(cfg["hyperparameters"]["learning_starts"]), int(model.buffer_size))
                model.learning_starts = model.num_timesteps + refill
                log(f"resume: no saved replay buffer; refilling it with {refill:,} random steps "
                    f"(learning_starts {model.learning_starts:,})")
    else:
        src = None
        policy_kwargs = {**default_policy_kwargs(algo, cfg["arch"], obs_type),
                         **cfg["hyperparameters"].get("policy_kwargs", {})}
        if getattr(a, "init_from", None):
            init = Path(a.init_from)
            if not init.is_file():
                raise TrainError(f"--init-from {init}: no such file")
            src = cls.load(str(init), device=a.device)
            if "policy_kwargs" not in cfg["hyperparameters"]:
                # The network is the source's (its sizes and activation), unless --hp says otherwise.
                policy_kwargs = dict(src.policy_kwargs)
                cfg["network"] = f"as in {init}: {jsonable(policy_kwargs)}"
                log(f"network (adopted from --init-from): {cfg['network']}")
        if cfg.get("state_view", "full") == "seen":
            # What a pixel policy can see: the extractor has no weights, so a full-state
            # policy's --init-from fits, and the saved model keeps applying it.
            from bge.sb3 import SeenState

            policy_kwargs["features_extractor_class"] = SeenState
            cfg["network"] = "seen state (bge.sb3.SeenState: bodies outside the view zeroed) -> " + cfg["network"]
        model = cls(cfg["policy"], venv, seed=cfg["seed"], device=a.device, verbose=a.verbose,
                    policy_kwargs=policy_kwargs,
                    **{k: v for k, v in cfg["hyperparameters"].items() if k != "policy_kwargs"})
        if src is not None:
            try:
                model.policy.load_state_dict(adopt_state_dict(src, model, init))
            except RuntimeError as e:
                raise TrainError(f"--init-from {init}: its network does not fit this run's ({e})") from e
            if algo == "dqn":
                model.q_net_target.load_state_dict(model.q_net.state_dict())
            log(f"initialised the network from {init}")
        if algo == "dqn":
            per = int(np.prod(venv.observation_space.shape))
            mult = 1 if model.optimize_memory_usage else 2
            log(f"replay buffer: up to {model.buffer_size * per * mult / 2**30:.1f} GiB of observations")
    model.set_logger(logger)
    cfg["policy_kwargs"] = jsonable(model.policy_kwargs)
    cfg.update(obs=obs_meta, obs_source=cfg_src, env_config=full_cfg, env_class=env_kind,
               device=str(model.device), eval={"every": a.eval_every, "episodes": a.eval_episodes,
                                               "seed": a.eval_seed, "curriculum": "final",
                                               "deterministic": True},
               checkpoint_every=a.checkpoint_every)
    save_buffer = bool(a.save_buffer or cfg.get("save_buffer"))
    cfg["save_buffer"] = save_buffer
    write_json(out / "config.json", {k: v for k, v in cfg.items() if k != "resume_hp"})
    log(f"torch {torch.__version__} on {model.device}, {torch.get_num_threads()} threads; "
        f"policy {sum(p.numel() for p in model.policy.parameters()):,} parameters")

    evaluator = None
    if a.eval_every > 0:
        evaluator = Evaluator(bge, level, cfg["env_overrides"], a.eval_episodes, a.eval_seed, a.eval_envs,
                              cfg.get("obs_type", "pixels"))
    run = Run(out, cfg, obs_meta, level.stem, save_buffer, a.keep_checkpoints, wall_offset, best)
    if a.resume:
        run.last_ckpt_t = int(model.num_timesteps)
        rows = read_eval_csv(out / "eval.csv")
        run.last_eval_t = int(rows[-1]["timesteps"]) if rows else None
    callback = make_callback(run, evaluator, a.eval_every, a.checkpoint_every)
    start_steps = int(model.num_timesteps)
    remaining = int(cfg["timesteps"]) - start_steps
    status = "finished"
    t_learn = time.monotonic()
    old_sigterm = signal.signal(signal.SIGTERM, _sigterm_to_interrupt)
    try:
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=callback, reset_num_timesteps=not a.resume,
                        tb_log_name=algo, progress_bar=False)
        else:
            log(f"nothing to train: the run is at {start_steps:,} of {cfg['timesteps']:,} steps")
    except KeyboardInterrupt:
        status = "interrupted"
        log(f"interrupted at {model.num_timesteps:,} steps; saving a checkpoint")
    finally:
        signal.signal(signal.SIGTERM, old_sigterm)
    learn_seconds = time.monotonic() - t_learn
    steps = int(model.num_timesteps) - start_steps

    tb = [f for f in logger.output_formats if f.__class__.__name__ == "TensorBoardOutputFormat"]
    if status == "finished" and evaluator is not None and run.last_eval_t != model.num_timesteps:
        evaluate_and_record(model, run, evaluator, tb)  # the final model is evaluated too
    if run.last_ckpt_t != model.num_timesteps:
        path = run.checkpoint(model)
        log(f"checkpoint {path}")
    train_seconds = max(learn_seconds - run.eval_seconds - run.ckpt_seconds, 1e-9)
    sps = steps / max(learn_seconds, 1e-9)
    sps_train = steps / train_seconds
    log(f"training speed: {steps:,} steps in {learn_seconds:.1f} s = {sps:.1f} steps/s "
        f"({sps_train:.1f} steps/s without evaluation and checkpoints)")

    export = None
    if status == "finished":
        run.save_model(model, out / "final.zip")
        if not (out / "best.zip").is_file():
            run.save_model(model, out / "best.zip")  # no evaluation ran: best = final
        if obs_type != "pixels":
            log("a state policy is a privileged teacher (bge-distill --teacher), not an engine "
                "policy: no ONNX export")
        elif not a.no_export:
            try:
                export = export_best(out, algo, obs_meta, level.stem)
            except KeyboardInterrupt:
                log("interrupted during the ONNX export; best.onnx not written")
                export, status = {"ok": False, "error": "interrupted"}, "interrupted (export)"
    run_json = {
        **{k: v for k, v in cfg.items() if k not in ("resume_hp",)},
        "status": status, "timesteps": int(model.num_timesteps), "timesteps_target": cfg["timesteps"],
        "wall_seconds": round(run.wall(), 2),
        "session": {"start_timesteps": start_steps, "steps": steps, "learn_seconds": round(learn_seconds, 2),
                    "eval_seconds": round(run.eval_seconds, 2), "checkpoint_seconds": round(run.ckpt_seconds, 2),
                    "steps_per_second": round(sps, 2), "train_steps_per_second": round(sps_train, 2),
                    "resumed_from": resumed_from, "resume_hp": cfg.get("resume_hp") or None},
        "steps_per_second": round(sps, 2),
        "best": run.best if run.best["timesteps"] is not None else None,
        "export": export, "versions": versions(bge),
    }
    write_json(out / "run.json", run_json)
    log(f"wrote {out / 'run.json'}")
    venv.close()
    if evaluator is not None:
        evaluator.close()
    if status.startswith("interrupted"):
        return 130
    return 1 if export and not export.get("ok") else 0


def _sigterm_to_interrupt(signum, frame):
    raise KeyboardInterrupt


def export_best(out: Path, algo: str, obs_meta: dict, level_name: str) -> dict:
    from . import export as export_onnx  # noqa: PLC0415

    src, dst = out / "best.zip", out / "best.onnx"
    try:
        res = export_onnx.export_zip(src, dst, algo=algo, history_len=obs_meta["history_len"],
                                     grayscale=obs_meta["grayscale"], transpose=obs_meta["transpose"],
                                     act_repeat=obs_meta["act_repeat"], level=level_name)
    except export_onnx.ExportError as e:
        log(f"ONNX export failed: {e}")
        return {"ok": False, "error": str(e)}
    return {"ok": True, "path": str(dst), "max_abs_diff": res.max_abs_diff, "metadata": res.metadata}


if __name__ == "__main__":
    sys.exit(main())
