#!/usr/bin/env python3
"""Evaluate policies on one level's own layout with the goal and the target moved.

    python -m research.perturb_eval --level levels/exp2.ron --policy models/exp2_distilled.onnx
        [--policy expert ...] [--episodes 400] [--px 40] [--seed 424242] [--set k=v ...]

A level whose episodes all share one layout (exp1, exp2: `randomise: false`) tells a
policy that pushes from one that replays a trajectory only when that layout changes.
Episode i here is the level's layout (its fixed one, or the one its seed draws) with the
goal and the target each moved by a uniform draw from a disc of radius `--px` (a draw
that brings the goal within 5 px of the gripper or a clutter item, or out of
[40, 760]², is drawn again), written as a level with that fixed layout and evaluated by
the engine's own evaluator (`bge eval`'s code, one episode per layout). The moves come
from `--seed`; `distill.py --perturb-starts` draws its training moves from other seeds.
Prints success, failure and truncation rates with Wilson 95% intervals per policy, and
with `--json F` writes them.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def base_row(bge, level: str, sets: dict) -> np.ndarray:
    v = bge.NativeVectorEnv(1, level, dict(sets, randomise=False), "final", 1, "next_step")
    v.reset(0)
    return np.asarray(v.snapshots()[0], np.float64)


def moved_layouts(row: np.ndarray, n: int, px: float, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    others = [(row[0:2], 57.0)]
    clutter = []
    o = 2 * 8 + 4
    while o + 9 <= len(row):
        if row[o] > 0:
            b = row[o + 1:o + 9]
            clutter.append(b)
            others.append((b[0:2], float(np.hypot(b[6], b[7]))))
        o += 9
    out = []
    for _ in range(n):
        for _try in range(100):
            m = []
            for _k in range(2):
                r, a = px * math.sqrt(rng.random()), rng.random() * 2 * math.pi
                m.append(np.array([r * math.cos(a), r * math.sin(a)]))
            goal, target = row[8:10] + m[0], row[16:18] + m[1]
            inside = 40 <= goal.min() and goal.max() <= 760 and 30 <= target.min() and target.max() <= 770
            if inside and all(np.hypot(*(goal - c)) > 28.3 + rad + 5 for c, rad in others):
                break
        out.append({"gripper": row[0:3], "goal": (goal[0], goal[1], row[10]), "target": target,
                    "clutter": clutter, "moved": (float(np.hypot(*m[0])), float(np.hypot(*m[1])))})
    return out


def level_text(src: str, layout: dict) -> str:
    """The level's RON with `randomise: false` and the layout appended."""
    g, goal, t = layout["gripper"], layout["goal"], layout["target"]
    cl = ", ".join(f"(x: {b[0]:.4f}, y: {b[1]:.4f}, angle: {b[2]:.6f}, w: {2 * b[6]:.4f}, h: {2 * b[7]:.4f})"
                   for b in layout["clutter"])
    lay = (f"    layout: (\n        gripper: (x: {g[0]:.4f}, y: {g[1]:.4f}, angle: {g[2]:.6f}),\n"
           f"        goal: (x: {goal[0]:.4f}, y: {goal[1]:.4f}, angle: {goal[2]:.6f}),\n"
           f"        target: (x: {t[0]:.4f}, y: {t[1]:.4f}),\n        clutter: [{cl}],\n    ),\n")
    text = src.rstrip()
    if not text.endswith(")"):
        raise SystemExit("perturb_eval: the level file does not end with its closing parenthesis")
    body = text[:-1].rstrip()
    if not body.endswith(","):
        body += ","
    return body + "\n" + lay + ")\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m research.perturb_eval", description=__doc__.split("\n\n")[0])
    ap.add_argument("--level", required=True)
    ap.add_argument("--policy", action="append", required=True, help="a model, expert or random (repeatable)")
    ap.add_argument("--episodes", type=int, default=400)
    ap.add_argument("--px", type=float, default=40.0)
    ap.add_argument("--seed", type=int, default=424242)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    import bge
    from bge import _bge

    level = bge.resolve_level(a.level)
    src = Path(level).read_text()
    if "layout:" in src:
        raise SystemExit("perturb_eval: the level has a layout section already; give one without")
    # `--set` as bge eval takes it (key=value, RON values); the layout is read with the same
    # overrides, given to the native env as Python values.
    typed = {k: {"true": True, "false": False}.get(v, v) for k, v in (kv.split("=", 1) for kv in a.set)}
    typed = {k: (float(v) if isinstance(v, str) and v.replace(".", "", 1).lstrip("-").isdigit() else v)
             for k, v in typed.items()}
    row = base_row(bge, level, typed)
    layouts = moved_layouts(row, a.episodes, a.px, a.seed)
    texts = [level_text(src, l) for l in layouts]
    report = {"level": a.level, "episodes": a.episodes, "px": a.px, "seed": a.seed, "sets": a.set, "policies": {}}
    for policy in a.policy:
        model = Path(policy).read_bytes() if Path(policy).is_file() else None
        outcomes = []
        for i, text in enumerate(texts):
            res = json.loads(_bge.eval_episodes(text, level, policy, 0, 1, a.seed + i, model=model, sets=a.set,
                                                jobs=1, any_level=False))
            outcomes.append(res[0]["outcome"])
        counts = {o: outcomes.count(o) for o in ("success", "failure", "truncated")}
        n = len(outcomes)
        row_out = {o: {"rate": counts[o] / n, "ci95": wilson(counts[o], n)} for o in counts}
        report["policies"][policy] = row_out
        s = row_out["success"]
        print(f"{policy}: success {s['rate']:.3f} [{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}], failure "
              f"{row_out['failure']['rate']:.3f}, truncated {row_out['truncated']['rate']:.3f} ({n} layouts, goal and "
              f"target moved up to {a.px:g} px, seed {a.seed})", flush=True)
    if a.json:
        a.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
