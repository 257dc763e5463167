#!/usr/bin/env python3
"""Write a model card for a trained policy: models/NAME.md next to models/NAME.onnx.

Usage: bge-card RUN_DIR NAME [--model RUN_DIR/best.onnx] [--episodes 100]
       [--seed 0] [--models-dir models] [--bge PATH] [--note TEXT ...]

Copies the ONNX model to MODELS_DIR/NAME.onnx, runs `bge eval LEVEL --policy NAME.onnx
--episodes N --seed S --json` (which adds the expert and the random baseline), and writes MODELS_DIR/NAME.md:
level, algorithm, timesteps, wall time on this machine, hyperparameters, the evaluation table
against the random baseline, and the commands that made the model and the table.
Reads RUN_DIR/config.json (written by bge-train) and the model's .bge.json sidecar
(or RUN_DIR/run.json) for the timesteps and wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path



def bge_bin(explicit: str | None) -> str:
    if explicit:
        return explicit
    target = os.environ.get("CARGO_TARGET_DIR", os.path.expanduser("~/.cache/bge/target"))
    return os.environ.get("BGE_BIN", os.path.join(target, "release", "bge"))


def training_facts(run: Path, model: Path) -> dict:
    facts = {}
    sidecar = model.with_suffix("").with_suffix(".bge.json") if model.suffix == ".onnx" else None
    for cand in [sidecar, model.with_name(model.stem + ".bge.json"), run / "best.bge.json"]:
        if cand and cand.exists():
            facts.update(json.loads(cand.read_text()).get("train", {}))
            break
    rj = run / "run.json"
    if rj.exists():
        r = json.loads(rj.read_text())
        facts.setdefault("timesteps", r.get("timesteps"))
        facts["total_wall_seconds"] = r.get("wall_seconds", r.get("wall_time_seconds"))
        facts["steps_per_second"] = r.get("steps_per_second")
    return facts


def table(agents: list[dict]) -> str:
    names = [a["name"] for a in agents]
    rows = [
        ("reward", lambda m: f"{m['mean_reward']:.2f} ± {m['std_reward']:.2f}"),
        ("length", lambda m: f"{m['mean_length']:.1f} ± {m['std_length']:.1f}"),
        ("efficiency", lambda m: f"{m['efficiency']:.4f}"),
        ("success rate", lambda m: f"{m['success_rate']:.2f}"),
        ("failure rate", lambda m: f"{m['failure_rate']:.2f}"),
        ("truncation rate", lambda m: f"{m['truncation_rate']:.2f}"),
    ]
    out = ["| metric | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for label, f in rows:
        out.append(f"| {label} | " + " | ".join(f(a["metrics"]) for a in agents) + " |")
    return "\n".join(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bge-card", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path)
    p.add_argument("name")
    p.add_argument("--model", type=Path)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--models-dir", type=Path, default=Path("models"), help="where the card goes (default models/)")
    p.add_argument("--bge")
    p.add_argument("--note", action="append", default=[], help="a paragraph for the card's Training notes (repeatable)")
    a = p.parse_args(argv)
    cfg_path = a.run / "config.json"
    if not cfg_path.exists():
        print(f"bge-card: {cfg_path} is missing (is {a.run} a bge-train run?)", file=sys.stderr)
        return 1
    cfg = json.loads(cfg_path.read_text())
    model = a.model or (a.run / "best.onnx")
    if not model.exists():
        print(f"bge-card: {model} is missing", file=sys.stderr)
        return 1
    a.models_dir.mkdir(parents=True, exist_ok=True)
    dest = a.models_dir / f"{a.name}.onnx"
    shutil.copyfile(model, dest)
    level_file = cfg.get("level_file", f"levels/{cfg['level']}.ron")
    from .common import display_path

    rel = display_path(dest.resolve())
    eval_cmd = ["bge", "eval", level_file, "--policy", rel, "--episodes", str(a.episodes), "--seed", str(a.seed)]
    with tempfile.TemporaryDirectory() as td:
        js = Path(td) / "eval.json"
        r = subprocess.run([bge_bin(a.bge), *eval_cmd[1:], "--json", str(js)], capture_output=True, text=True)
        if r.returncode != 0:
            print(f"bge-card: bge eval failed:\n{r.stderr}", file=sys.stderr)
            return 1
        report = json.loads(js.read_text())
    facts = training_facts(a.run, model)
    hp = cfg.get("hyperparameters", {})
    wall = facts.get("wall_seconds")
    lines = [
        f"# {a.name}",
        "",
        f"- **Level:** `{level_file}` ({cfg['level']})",
        f"- **Algorithm:** {cfg['algo'].upper()} (Stable-Baselines3 `{cfg.get('policy', 'CnnPolicy')}`), network: {cfg.get('network', 'see config')}",
        f"- **Timesteps:** {facts.get('timesteps', 'unknown')} ({cfg.get('timesteps_meaning', 'when this model was saved: the run' + chr(39) + 's best evaluation')})",
        f"- **Wall time on this machine (2 cores, CPU torch), up to this model:** {(f'{wall / 3600:.2f} h' if wall >= 3600 else f'{wall / 60:.1f} min') if wall else 'unknown'}",
        f"- **Seed:** {cfg.get('seed')}, training envs: {cfg.get('n_envs')}",
        f"- **sha256:** `{report['agents'][0].get('sha256')}`",
        "",
        "## Hyperparameters",
        "",
        "| name | value |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in hp.items()],
        "",
        *([f"Notes: {'; '.join(cfg['notes'])}", ""] if cfg.get("notes") else []),
        f"## Evaluation ({a.episodes} episodes, seed {a.seed}, against the expert and the random baseline)",
        "",
        table(report["agents"]),
        "",
        *(["## Training notes", "", *[x for n in a.note for x in (n, "")]] if a.note else []),
        "Made by:",
        "",
        "```sh",
        cfg.get("command") or (
            f"bge-train --algo {cfg['algo']} --level {level_file} --timesteps {cfg.get('timesteps')} --seed {cfg.get('seed')} --n-envs {cfg.get('n_envs')}"
            + "".join(f" --hp {k}={v}" for k, v in cfg.get("hp_overrides", {}).items())),
        " ".join(eval_cmd),
        "```",
        "",
    ]
    card = a.models_dir / f"{a.name}.md"
    card.write_text("\n".join(lines))
    print(f"wrote {dest} and {card}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
