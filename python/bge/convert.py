#!/usr/bin/env python3
"""Re-export an engine model (a `bge-export` ONNX file) for another level or
another contract, with the same choices:

    bge-convert models/exp3_distilled.onnx exp6_distilled.onnx --level exp6
    bge-convert models/exp3_distilled.onnx exp3_dqn_distilled.onnx --algo dqn

The weights are loaded into a fresh SB3 student of `--algo` for `--level`'s observation
(`bge-distill`'s `init_student`: a PPO actor becomes the DQN Q-network, its logits the
q_values, so the greedy play is the same) and exported by `export_model`, which checks the
file against torch before writing it. Then the greedy actions of the source and the result
are compared on random observations; the output is written only if they agree.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .export import ExportError, export_model
from . import common
from . import distill


def greedy(path: Path, obs: np.ndarray) -> np.ndarray:
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    name = next(n for n in ("logits", "q_values") if n in names)
    return sess.run([name], {sess.get_inputs()[0].name: obs})[0].argmax(1)


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bge-convert", description=__doc__.split("\n\n")[0])
    ap.add_argument("model", type=Path, help="source engine model (.onnx)")
    ap.add_argument("out", type=Path, help="output .onnx")
    ap.add_argument("--algo", choices=("ppo", "dqn"), default="ppo", help="the output's contract (default ppo)")
    ap.add_argument("--level", default=None, help="level of the output's bge.level and observation (default: "
                                                   "the source's bge.level)")
    ap.add_argument("--check", type=int, default=256, help="random observations the greedy actions are compared on")
    a = ap.parse_args(argv)
    import onnx

    try:
        meta = {p.key: p.value for p in onnx.load(str(a.model), load_external_data=False).metadata_props}
    except Exception as e:  # noqa: BLE001 - onnx raises several kinds for a foreign file
        raise distill.DistillError(f"{a.model}: not an ONNX model ({e})") from e
    name = a.level or meta.get("bge.level")
    if not name:
        raise distill.DistillError(f"{a.model}: it names no level (bge.level); give --level")
    level = common.resolve_level(name)
    model, env = distill.make_student(a.algo, level, {}, 1e-4, 0)
    distill.init_student(model, a.algo, a.model)
    obs_meta = common.env_config(env)[0]
    tmp = a.out.with_name(a.out.name + ".part.onnx")
    try:
        export_model(model, a.algo, tmp, obs_meta=obs_meta, level=level.stem)
        obs = np.random.default_rng(0).integers(0, 256, (a.check, *env.observation_space.shape), dtype=np.uint8)
        src, dst = greedy(a.model, obs), greedy(tmp, obs)
        if not np.array_equal(src, dst):
            raise distill.DistillError(f"{a.out}: greedy actions differ from {a.model} on "
                                        f"{int((src != dst).sum())} of {a.check} observations; not written")
        tmp.replace(a.out)
    finally:
        tmp.unlink(missing_ok=True)
    print(f"wrote {a.out}: {a.algo}, level {level.stem}, the same greedy actions as {a.model} on {a.check} observations")
    return 0


def main(argv=None) -> int:
    """The `bge-convert` command."""
    return common.run_tool("bge-convert", lambda: _main(argv), (distill.DistillError, ExportError, common.TrainError))


if __name__ == "__main__":
    sys.exit(main())
