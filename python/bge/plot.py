#!/usr/bin/env python3
"""Draw SPEC §9's training curves from bge-train runs.

Usage:
    bge-plot RUN_DIR... --out PNG_DIR [--baseline REPORT.json] [--label NAME]...

Reads RUN_DIR/eval.csv of every run and writes four PNGs to PNG_DIR, the runs overlaid:
  mean_reward.png   mean evaluation reward, with a ±std band
  mean_length.png   mean episode length (±std band if eval.csv has std_length)
  success_rate.png  success rate
  efficiency.png    mean reward / mean length
x is training timesteps. With --baseline (a `bge eval --json` report), the agent named
"random" is drawn as a horizontal dashed line on each chart.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

CHARTS = (
    # file, eval.csv column, std column, y label, baseline metric
    ("mean_reward", "mean_reward", "std_reward", "mean episodic reward", "mean_reward"),
    ("mean_length", "mean_length", "std_length", "mean episode length (agent steps)", "mean_length"),
    ("success_rate", "success_rate", None, "success rate", "success_rate"),
    ("efficiency", "efficiency", None, "efficiency (mean reward / mean length)", "efficiency"),
)


class PlotError(Exception):
    pass


def _float(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def read_run(run_dir: Path) -> dict:
    """{column: [values]} sorted by timesteps; a repeated timestep keeps its last row."""
    path = run_dir / "eval.csv"
    if not path.is_file():
        raise PlotError(f"{path}: not found")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if rows and "timesteps" not in rows[0]:
        raise PlotError(f"{path}: no timesteps column")
    by_t = {}
    for r in rows:
        t = _float(r.get("timesteps"))
        if not math.isnan(t):
            by_t[t] = r
    ts = sorted(by_t)
    cols = set().union(*(r.keys() for r in rows)) if rows else set()
    data = {c: [_float(by_t[t].get(c)) for t in ts] for c in cols}
    data["timesteps"] = ts
    return data


def run_label(run_dir: Path) -> str:
    for name in ("run.json", "config.json"):
        p = run_dir / name
        if p.is_file():
            try:
                d = json.loads(p.read_text())
                return f"{run_dir.name} ({d.get('algo', '?')}, {d.get('level', '?')})"
            except (json.JSONDecodeError, OSError):
                pass
    return run_dir.name


def read_baseline(path: Path) -> dict:
    try:
        report = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise PlotError(f"{path}: cannot read ({e})") from e
    for agent in report.get("agents", []):
        if agent.get("name") == "random":
            m = agent.get("metrics", {})
            return {k: _float(m.get(k)) for k in ("mean_reward", "std_reward", "mean_length",
                                                  "std_length", "success_rate", "efficiency")}
    raise PlotError(f"{path}: no agent named \"random\" in agents[]")


def plot(runs: list[tuple[str, dict]], out_dir: Path, baseline: dict | None, title: str | None) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for fname, col, std_col, ylabel, base_key in CHARTS:
        fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
        for k, (label, d) in enumerate(runs):
            if col not in d or not d["timesteps"]:
                continue
            x = np.asarray(d["timesteps"])
            y = np.asarray(d[col])
            color = f"C{k % 10}"
            ax.plot(x, y, color=color, marker="o" if len(x) < 30 else None, ms=3, lw=1.5, label=label)
            if std_col and std_col in d:
                s = np.asarray(d[std_col])
                ok = ~np.isnan(s)
                if ok.any():
                    ax.fill_between(x[ok], (y - s)[ok], (y + s)[ok], color=color, alpha=0.2, lw=0)
        if baseline is not None and not math.isnan(baseline.get(base_key, math.nan)):
            ax.axhline(baseline[base_key], color="0.3", ls="--", lw=1.2,
                       label=f"random baseline ({baseline[base_key]:.3g})")
        if col == "success_rate":
            ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("training timesteps")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}: {ylabel}" if title else ylabel)
        ax.grid(True, alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        ax.legend(fontsize="small", loc="best")
        fig.tight_layout()
        p = out_dir / f"{fname}.png"
        fig.savefig(p)
        plt.close(fig)
        written.append(p)
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bge-plot", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    ap.add_argument("runs", nargs="+", type=Path, help="run directories (each with eval.csv)")
    ap.add_argument("--out", type=Path, required=True, help="directory for the PNGs")
    ap.add_argument("--baseline", type=Path, help="a `bge eval --json` report (its \"random\" agent)")
    ap.add_argument("--label", action="append", help="legend label per run, in order (default: dir name)")
    ap.add_argument("--title", help="chart title prefix")
    a = ap.parse_args(argv)
    try:
        if a.label and len(a.label) != len(a.runs):
            raise PlotError(f"{len(a.label)} --label for {len(a.runs)} runs")
        runs = []
        for k, r in enumerate(a.runs):
            d = read_run(r)
            if not d["timesteps"]:
                print(f"bge-plot: warning: {r / 'eval.csv'} has no rows", file=sys.stderr)
            runs.append((a.label[k] if a.label else run_label(r), d))
        baseline = read_baseline(a.baseline) if a.baseline else None
        for p in plot(runs, a.out, baseline, a.title):
            print(f"wrote {p}")
    except PlotError as e:
        print(f"bge-plot: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
