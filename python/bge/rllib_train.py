#!/usr/bin/env python3
"""Train a BGE pixel policy with RLlib's PPO, on one machine or a Ray cluster, and export it
to the engine's ONNX contract.

    bge-rllib-train --level exp3 --out runs/rl1 --iterations 50
        [--num-envs 16] [--env-runners 0] [--address auto] [--init-from models/exp3_distilled.onnx]
        [--lr 2.5e-4] [--train-batch 2048] [--minibatch 256] [--epochs 4] [--gamma 0.99] [--seed 0]
        [--set KEY=VALUE ...] [--resume]

The environment and the network come from `bge.rllib`: BGE's native vector env on every env
runner (`--num-envs` each; `--env-runners 0` samples in this process, more are Ray actors,
spread over the cluster `--address` names), and SPEC §10's network as an RLModule. Because
that module is the engine's PPO network layer for layer, the export copies its weights into
SB3's `CnnPolicy` and goes through `bge-export` like every other engine model
(checked there against ONNX Runtime); there is no second exporter.

Outputs in OUT: checkpoint/ (RLlib's `algo.save_to_path`, what `--resume` restores),
model.zip (the SB3 copy), model.onnx (the engine model: `bge eval --policy OUT/model.onnx`),
progress.csv (per iteration), config.json and run.json (for `bge-card`).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


from .export import export_model
from . import common
from . import nets
from . import distill


class RllibTrainError(Exception):
    """A problem the user must fix; reported without a traceback."""


log = common.logger("rllib_train")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="bge-rllib-train", description=__doc__.split("\n\n")[0])
    common.add_level_and_out(ap)
    ap.add_argument("--iterations", type=int, default=10, help="RLlib training iterations (each --train-batch steps)")
    ap.add_argument("--num-envs", type=int, default=8, help="environments per env runner (one native vector env)")
    ap.add_argument("--env-runners", type=int, default=0, help="remote env runners (0: sample in this process)")
    ap.add_argument("--address", default=None, help="a Ray cluster to join (default: start a local one)")
    ap.add_argument("--init-from", type=Path, help="start from an engine model (.onnx) or an SB3 PPO .zip")
    ap.add_argument("--resume", action="store_true", help="restore OUT/checkpoint and continue")
    ap.add_argument("--lr", type=float, default=2.5e-4)
    ap.add_argument("--train-batch", type=int, default=2048, help="env steps per iteration")
    ap.add_argument("--minibatch", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="SPEC §7 overrides")
    return ap


def run(a) -> int:
    import ray
    import bge
    import bge.rllib
    from ray.rllib.core import DEFAULT_MODULE_ID

    common.require_at_least_one(a, ("iterations", "num_envs", "train_batch", "minibatch", "epochs"), RllibTrainError)
    if a.env_runners < 0:
        raise RllibTrainError("--env-runners must not be negative")
    if a.minibatch > a.train_batch:
        raise RllibTrainError(f"--minibatch {a.minibatch} is larger than --train-batch {a.train_batch}")
    if a.resume and not (a.out / "checkpoint").is_dir():
        raise RllibTrainError(f"--resume: {a.out / 'checkpoint'} is not an RLlib checkpoint directory")
    if a.init_from is not None and not a.init_from.is_file():
        raise RllibTrainError(f"--init-from {a.init_from}: no such file")
    level = common.resolve_level(a.level)
    overrides = common.parse_kv(a.set, "--set")
    a.out.mkdir(parents=True, exist_ok=True)
    # The level is checked (and its observation settings read) before Ray starts.
    try:
        cfg = bge.NativeEnv(str(level), overrides, "final").config()
    except (ValueError, OSError) as e:
        raise RllibTrainError(str(e)) from None
    obs_meta = {"history_len": int(cfg["agent_history_len"]), "grayscale": bool(cfg["grayscale"]),
                "transpose": bool(cfg["transpose"]), "act_repeat": int(cfg["agent_act_repeat"])}

    if not ray.is_initialized():
        ray.init(address=a.address, include_dashboard=False, log_to_driver=False, configure_logging=False)
    config = bge.rllib.ppo_config(str(level), num_envs=a.num_envs, num_env_runners=a.env_runners,
                                  env_config=overrides, lr=a.lr, train_batch_size_per_learner=a.train_batch,
                                  minibatch_size=a.minibatch, num_epochs=a.epochs, gamma=a.gamma)
    config = config.debugging(seed=a.seed)
    algo = config.build_algo()

    def where(er):
        import ray as _ray

        env = er.env.unwrapped
        return f"{type(env).__module__}.{type(env).__name__} x {er.num_envs} on node {_ray.get_runtime_context().get_node_id()}"

    runners = algo.env_runner_group.foreach_env_runner(where, local_env_runner=a.env_runners == 0)
    for k, r in enumerate(runners):
        log(f"env runner {k}: {r}")
    # The SB3 twin of the module: the starting point's loader and the exporter's input.
    model, _env = distill.make_student("ppo", level, overrides, a.lr, a.seed)
    start_steps, wall_offset = 0, 0.0
    if a.resume:
        algo.restore_from_path(str((a.out / "checkpoint").resolve()))
        facts = json.loads((a.out / "run.json").read_text()) if (a.out / "run.json").is_file() else {}
        start_steps, wall_offset = int(facts.get("timesteps", 0)), float(facts.get("wall_seconds", 0.0))
        log(f"resumed {a.out / 'checkpoint'} at {start_steps} steps")
    elif a.init_from is not None:
        distill.init_student(model, "ppo", a.init_from)
        algo.learner_group.set_weights({DEFAULT_MODULE_ID: bge.rllib.from_sb3(model.policy.state_dict())})
        algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group, inference_only=True)
        log(f"the module starts from {a.init_from}")

    progress = common.CsvLog(a.out / "progress.csv")
    t0 = time.time()
    steps = start_steps
    for it in range(a.iterations):
        res = algo.train()
        envr = res.get("env_runners", {})
        sampled = int(envr.get("num_env_steps_sampled", 0) or 0)
        steps += sampled
        row = {"iteration": it + 1, "steps": steps, "wall_s": round(wall_offset + time.time() - t0, 1),
               "episodes": int(envr.get("num_episodes", 0) or 0),
               "episode_return_mean": envr.get("episode_return_mean"),
               "episode_len_mean": envr.get("episode_len_mean")}
        progress.write(row)
        log(json.dumps(row))
    progress.close()

    algo.save_to_path(str((a.out / "checkpoint").resolve()))
    weights = algo.learner_group.get_weights()[DEFAULT_MODULE_ID]
    model.policy.load_state_dict(bge.rllib.to_sb3(weights))
    model.save(a.out / "model.zip")
    export_model(model, "ppo", a.out / "model.onnx", obs_meta=obs_meta, level=Path(level).stem)
    wall = wall_offset + time.time() - t0
    hp = {k: getattr(a, k) for k in ("iterations", "num_envs", "env_runners", "lr", "train_batch", "minibatch",
                                     "epochs", "gamma")}
    hp["init_from"] = str(a.init_from) if a.init_from else None
    common.write_json(a.out / "config.json", {
        "level": Path(level).stem, "level_file": str(a.level), "algo": "ppo", "policy": "RLlib NatureCnnModule",
        "network": nets.describe_arch("ppo", "spec"), "seed": a.seed, "n_envs": a.num_envs * max(1, a.env_runners),
        "hyperparameters": hp, "timesteps_meaning": "environment steps of RLlib PPO",
        "command": common.command_line("bge-rllib-train")})
    common.write_json(a.out / "run.json", {"timesteps": steps, "wall_seconds": round(wall, 1)})
    log(f"done: {steps} steps in {wall:.0f} s; {a.out / 'checkpoint'}, {a.out / 'model.onnx'}")
    algo.stop()
    return 0


def _main(argv=None) -> int:
    return run(build_parser().parse_args(argv))


def main(argv=None) -> int:
    """The `bge-rllib-train` command."""
    return common.run_tool("bge-rllib-train", lambda: _main(argv), (RllibTrainError, distill.DistillError, common.TrainError))


if __name__ == "__main__":
    sys.exit(main())
