#!/usr/bin/env python3
"""Export a Stable-Baselines3 PPO / A2C / DQN model (.zip, CnnPolicy on uint8 [C,84,84]
image observations) to ONNX following the BGE model contract (see models/README.md).

Usage:
    bge-export MODEL.zip OUT.onnx [--algo ppo|a2c|dqn]
        [--history-len H] [--grayscale | --rgb] [--transpose | --no-transpose]
        [--act-repeat N] [--level NAME] [--no-metadata]

Contract:
  input   obs       uint8 [batch, C, H, W], raw 0..255 (the graph divides by 255 itself)
  outputs PPO/A2C:  logits [batch, 4] (actor logits), value [batch, 1]
          DQN:      q_values [batch, 4]
  metadata_props: bge.algo, bge.obs (JSON), bge.level (optional), bge.exporter

Observation settings come from, in order of precedence: the CLI flags, a sidecar file
NAME.bge.json next to NAME.zip (keys history_len, grayscale, transpose, act_repeat, level),
then the defaults (grayscale, transpose, act_repeat 4, history = C or C/3 for RGB).

After export the file is checked with onnxruntime against the torch model on a random uint8
batch of 3; the export fails (exit 1) if any output differs by more than 1e-5 relative to
1 + |torch value| (absolute for small outputs such as logits, relative for large ones such
as a critic's values, whose float32 rounding grows with their size).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

EXPORTER = "bge-export"
OPSET = 18
TOLERANCE = 1e-5
ALGOS = ("ppo", "a2c", "dqn")
OUTPUTS = {"ppo": ("logits", "value"), "a2c": ("logits", "value"), "dqn": ("q_values",)}
OBS_KEYS = ("history_len", "grayscale", "transpose", "act_repeat")


class ExportError(Exception):
    """A problem the user must fix; reported without a traceback."""


@dataclass
class ExportResult:
    path: str
    algo: str
    input_shape: list  # [C, H, W]
    outputs: tuple
    metadata: dict
    max_abs_diff: dict = field(default_factory=dict)  # output name -> max |ort - torch|
    module: object = field(default=None, repr=False)  # the torch module that was exported


# --------------------------------------------------------------------------- loading

def detect_algo(zip_path: str | os.PathLike) -> str:
    """Guess the algorithm from the SB3 zip's `data` JSON (its saved hyperparameters)."""
    try:
        with zipfile.ZipFile(zip_path) as zf:
            data = json.loads(zf.read("data").decode("utf-8"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise ExportError(f"{zip_path}: not a Stable-Baselines3 model zip ({e})") from e
    module = str(data.get("policy_class", {}).get("__module__", ""))
    if "dqn" in module or "target_update_interval" in data or "exploration_rate" in data:
        return "dqn"
    if "clip_range" in data or "n_epochs" in data:
        return "ppo"
    if "n_steps" in data:
        return "a2c"
    raise ExportError(f"{zip_path}: cannot tell PPO/A2C/DQN apart; pass --algo")


def load_model(zip_path: str | os.PathLike, algo: str | None = None):
    """Load the SB3 model on CPU. Returns (algo, model)."""
    import torch

    algo = (algo or detect_algo(zip_path)).lower()
    if algo not in ALGOS:
        raise ExportError(f"unsupported algorithm {algo!r} (expected one of {', '.join(ALGOS)})")
    if algo in ("ppo", "a2c"):
        torch.distributions.Distribution.set_default_validate_args(False)
    import stable_baselines3 as sb3

    cls = {"ppo": sb3.PPO, "a2c": sb3.A2C, "dqn": sb3.DQN}[algo]
    model = cls.load(str(zip_path), device="cpu")
    return algo, model


def read_sidecar(zip_path: str | os.PathLike) -> dict:
    """NAME.bge.json next to NAME.zip, or {}."""
    p = Path(zip_path)
    side = p.with_name((p.name[:-4] if p.name.endswith(".zip") else p.name) + ".bge.json")
    if not side.is_file():
        return {}
    try:
        d = json.loads(side.read_text())
    except json.JSONDecodeError as e:
        raise ExportError(f"{side}: invalid JSON ({e})") from e
    if not isinstance(d, dict):
        raise ExportError(f"{side}: expected a JSON object")
    return d


def resolve_obs_meta(obs_shape, *, history_len=None, grayscale=None, transpose=None,
                     act_repeat=None, sidecar: dict | None = None) -> dict:
    """The bge.obs dict: explicit arguments > sidecar > defaults; checked against C."""
    sidecar = sidecar or {}

    def pick(value, key, default):
        if value is not None:
            return value
        if key in sidecar and sidecar[key] is not None:
            return sidecar[key]
        return default

    if len(obs_shape) != 3:
        raise ExportError(f"observation shape {tuple(obs_shape)} is not [C, H, W]")
    c = int(obs_shape[0])
    gray = bool(pick(grayscale, "grayscale", True))
    per_frame = 1 if gray else 3
    if c % per_frame:
        raise ExportError(f"RGB observations need C divisible by 3, got C={c}")
    hist = int(pick(history_len, "history_len", c // per_frame))
    if hist * per_frame != c:
        raise ExportError(
            f"history_len {hist} x {per_frame} channel(s) per frame != C={c} of the model input")
    return {
        "history_len": hist,
        "grayscale": gray,
        "transpose": bool(pick(transpose, "transpose", True)),
        "act_repeat": int(pick(act_repeat, "act_repeat", 4)),
    }


# --------------------------------------------------------------------------- modules

def build_module(algo: str, policy):
    """An nn.Module: uint8 obs -> the contract's outputs (tuple), using SB3's own code path
    (extract_features -> preprocess_obs does obs.float() / 255)."""
    import torch
    from torch import nn

    class ActorCritic(nn.Module):
        def __init__(self, policy):
            super().__init__()
            self.policy = policy

        def forward(self, obs: torch.Tensor):
            p = self.policy
            features = p.extract_features(obs)
            if p.share_features_extractor:
                latent_pi, latent_vf = p.mlp_extractor(features)
            else:
                pi_features, vf_features = features
                latent_pi = p.mlp_extractor.forward_actor(pi_features)
                latent_vf = p.mlp_extractor.forward_critic(vf_features)
            return p.action_net(latent_pi), p.value_net(latent_vf)

    class QValues(nn.Module):
        def __init__(self, policy):
            super().__init__()
            self.q_net = policy.q_net

        def forward(self, obs: torch.Tensor):
            return (self.q_net(obs),)

    policy.set_training_mode(False)
    m = ActorCritic(policy) if algo in ("ppo", "a2c") else QValues(policy)
    return m.eval()


def torch_outputs(module, algo: str, obs: np.ndarray) -> dict:
    """{output name: float32 array} from the torch module on a uint8 batch."""
    import torch

    with torch.no_grad():
        outs = module(torch.from_numpy(np.ascontiguousarray(obs)))
    return {name: t.detach().cpu().numpy() for name, t in zip(OUTPUTS[algo], outs)}


def random_batch(shape, n=3, seed=0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(n, *shape), dtype=np.uint8)


def ort_session(model_bytes_or_path):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    return ort.InferenceSession(model_bytes_or_path, so, providers=["CPUExecutionProvider"])


def compare(module, session, algo: str, obs: np.ndarray) -> tuple[dict, dict]:
    """Returns ({name: ort array}, {name: max |ort - torch| / (1 + |torch|)})."""
    names = OUTPUTS[algo]
    t = torch_outputs(module, algo, obs)
    o = session.run(list(names), {"obs": obs})
    ort_out, diffs = {}, {}
    for name, ov in zip(names, o):
        tv = t[name]
        if tv.shape != ov.shape:
            raise ExportError(f"output {name}: onnxruntime shape {ov.shape} != torch {tv.shape}")
        ort_out[name] = ov
        t64 = tv.astype(np.float64)
        diffs[name] = float(np.max(np.abs(t64 - ov.astype(np.float64)) / (1.0 + np.abs(t64))))
    return ort_out, diffs


# --------------------------------------------------------------------------- export

def _export_proto(module, algo: str, obs_shape):
    import torch

    dummy = torch.from_numpy(random_batch(obs_shape, n=2, seed=12345))
    names = list(OUTPUTS[algo])
    batch = torch.export.Dim("batch")
    prog = torch.onnx.export(
        module,
        (dummy,),
        dynamo=True,
        opset_version=OPSET,
        external_data=False,
        input_names=["obs"],
        output_names=names,
        dynamic_shapes={"obs": {0: batch}},
        verbose=False,
    )
    return prog.model_proto


def _fix_batch_dims(proto) -> None:
    """Name the dynamic leading axis 'batch' on the input and every output."""
    for vi in list(proto.graph.input) + list(proto.graph.output):
        dims = vi.type.tensor_type.shape.dim
        if len(dims) and not dims[0].HasField("dim_value"):
            dims[0].dim_param = "batch"


def _check_signature(proto, algo: str, obs_shape) -> None:
    import onnx

    ins = [i for i in proto.graph.input]
    if len(ins) != 1 or ins[0].name != "obs":
        raise ExportError(f"exported graph inputs {[i.name for i in ins]} != ['obs']")
    tt = ins[0].type.tensor_type
    if tt.elem_type != onnx.TensorProto.UINT8:
        raise ExportError("exported input 'obs' is not uint8")
    dims = [d.dim_param if not d.HasField("dim_value") else d.dim_value for d in tt.shape.dim]
    if dims[1:] != list(obs_shape) or isinstance(dims[0], int):
        raise ExportError(f"exported input shape {dims} != [batch, {', '.join(map(str, obs_shape))}]")
    outs = [o.name for o in proto.graph.output]
    if outs != list(OUTPUTS[algo]):
        raise ExportError(f"exported outputs {outs} != {list(OUTPUTS[algo])}")
    opset = {o.domain: o.version for o in proto.opset_import}
    if opset.get("", opset.get("ai.onnx")) != OPSET:
        raise ExportError(f"exported opset {opset} is not {OPSET}")


def set_metadata(proto, props: dict) -> None:
    keep = [p for p in proto.metadata_props if not p.key.startswith("bge.")]
    del proto.metadata_props[:]
    for p in keep:
        proto.metadata_props.add(key=p.key, value=p.value)
    for k, v in props.items():
        proto.metadata_props.add(key=k, value=v)


def atomic_write(path: str | os.PathLike, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def export_model(model, algo: str, out_path, *, obs_meta: dict | None, level: str | None = None,
                 metadata: bool = True, check_seed: int = 0, tol: float = TOLERANCE,
                 quiet: bool = False) -> ExportResult:
    """Export an already loaded SB3 model. obs_meta=None means defaults from the obs shape."""
    import onnx

    if algo in ("ppo", "a2c"):
        import torch
        torch.distributions.Distribution.set_default_validate_args(False)
    space = model.observation_space
    obs_shape = tuple(int(s) for s in space.shape)
    if str(space.dtype) != "uint8":
        raise ExportError(f"observation space dtype is {space.dtype}, expected uint8")
    n_actions = int(getattr(model.action_space, "n", -1))
    from . import ACTIONS

    if n_actions != ACTIONS:
        raise ExportError(f"action space has {n_actions} actions, expected Discrete({ACTIONS})")
    if not getattr(model.policy, "normalize_images", True):
        raise ExportError("policy was built with normalize_images=False; the contract needs /255 in the graph")
    if obs_shape[1:] != (84, 84) and not quiet:
        print(f"warning: observation is {obs_shape}, not [C, 84, 84]", file=sys.stderr)
    if obs_meta is None:
        obs_meta = resolve_obs_meta(obs_shape)

    module = build_module(algo, model.policy)
    proto = _export_proto(module, algo, obs_shape)
    _fix_batch_dims(proto)
    _check_signature(proto, algo, obs_shape)
    props = {}
    if metadata:
        props = {
            "bge.algo": algo,
            "bge.obs": json.dumps(obs_meta, separators=(",", ":"), sort_keys=False),
        }
        if level:
            props["bge.level"] = str(level)
        props["bge.exporter"] = EXPORTER
    set_metadata(proto, props)
    onnx.checker.check_model(proto)
    data = proto.SerializeToString()

    session = ort_session(data)
    obs = random_batch(obs_shape, n=3, seed=check_seed)
    _, diffs = compare(module, session, algo, obs)
    if not quiet:
        print("onnxruntime vs torch, max |diff| / (1 + |torch|) on a uint8 batch of 3: "
              + ", ".join(f"{k} {v:.3g}" for k, v in diffs.items()))
    bad = {k: v for k, v in diffs.items() if not (v <= tol)}
    if bad:
        raise ExportError(
            "onnxruntime output differs from torch by more than "
            f"{tol:g}: " + ", ".join(f"{k} {v:.3g}" for k, v in bad.items())
            + f"; {out_path} not written")
    atomic_write(out_path, data)
    if not quiet:
        print(f"wrote {out_path} ({len(data)} bytes): {algo}, obs [batch, "
              f"{', '.join(map(str, obs_shape))}] -> {', '.join(OUTPUTS[algo])}")
    return ExportResult(str(out_path), algo, list(obs_shape), OUTPUTS[algo], props, diffs, module)


def export_zip(zip_path, out_path, *, algo=None, history_len=None, grayscale=None,
               transpose=None, act_repeat=None, level=None, metadata=True,
               quiet=False) -> ExportResult:
    """Load MODEL.zip (plus NAME.bge.json if present) and export it to out_path."""
    if not Path(zip_path).is_file():
        raise ExportError(f"{zip_path}: no such file")
    algo, model = load_model(zip_path, algo)
    sidecar = read_sidecar(zip_path)
    obs_meta = resolve_obs_meta(model.observation_space.shape, history_len=history_len,
                                grayscale=grayscale, transpose=transpose,
                                act_repeat=act_repeat, sidecar=sidecar)
    if level is None:
        level = sidecar.get("level")
    return export_model(model, algo, out_path, obs_meta=obs_meta, level=level,
                        metadata=metadata, quiet=quiet)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bge-export", description=__doc__.split("\n\n")[0])
    ap.add_argument("model", help="SB3 model .zip")
    ap.add_argument("out", help="output .onnx")
    ap.add_argument("--algo", choices=ALGOS, help="default: detected from the zip")
    ap.add_argument("--history-len", type=int, help="frames stacked (default C or C/3)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--grayscale", dest="grayscale", action="store_true", default=None)
    g.add_argument("--rgb", dest="grayscale", action="store_false")
    t = ap.add_mutually_exclusive_group()
    t.add_argument("--transpose", dest="transpose", action="store_true", default=None)
    t.add_argument("--no-transpose", dest="transpose", action="store_false")
    ap.add_argument("--act-repeat", type=int, help="default 4")
    ap.add_argument("--level", help="level name stored as bge.level")
    ap.add_argument("--no-metadata", action="store_true", help="omit all bge.* properties")
    a = ap.parse_args(argv)
    try:
        export_zip(a.model, a.out, algo=a.algo, history_len=a.history_len,
                   grayscale=a.grayscale, transpose=a.transpose, act_repeat=a.act_repeat,
                   level=a.level, metadata=not a.no_metadata)
    except ExportError as e:
        print(f"bge-export: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
