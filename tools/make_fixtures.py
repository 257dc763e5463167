#!/usr/bin/env python3
"""Build the ONNX test fixtures for the Rust side from real (untrained) SB3 models.

    python tools/make_fixtures.py [OUT_DIR]        # default tests/fixtures
    python tools/make_fixtures.py --nature OUT_DIR # full-size Nature CNN ppo/dqn (benchmarks)

Each model is built by Stable-Baselines3 on a dummy env (Box(0,255,(C,H,W),uint8),
Discrete(4)), saved as a .zip, and exported with bge-export's export_zip, so
the fixtures go through the same path as trained models. The policies' zero-initialised
biases are replaced by small seeded random values so that every layer's bias shows in
the graph (the exporter's optimiser drops all-zero biases) and the reference outputs are
not trivially near zero. See tests/fixtures/README.md for the list of files.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from bge import export as ex

SMALL_FEATURES_DIM = 64
NATURE_FEATURES_DIM = 512
BATCH = 3


def _torch():
    import torch

    torch.set_num_threads(1)
    return torch


def make_env(c: int, hw: int = 84):
    import gymnasium as gym

    class DummyImageEnv(gym.Env):
        metadata = {"render_modes": []}

        def __init__(self):
            self.observation_space = gym.spaces.Box(0, 255, (c, hw, hw), np.uint8)
            self.action_space = gym.spaces.Discrete(4)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(self.observation_space.shape, np.uint8), {}

        def step(self, action):
            return np.zeros(self.observation_space.shape, np.uint8), 0.0, False, False, {}

    return DummyImageEnv()


def build_model(algo: str, c: int, hw: int = 84, features_dim: int = SMALL_FEATURES_DIM,
                seed: int = 0, randomise_biases: bool = True):
    torch = _torch()
    import stable_baselines3 as sb3

    env = make_env(c, hw)
    pk = dict(features_extractor_kwargs=dict(features_dim=features_dim), normalize_images=True)
    if algo == "ppo":
        model = sb3.PPO("CnnPolicy", env, n_steps=8, batch_size=8, seed=seed, device="cpu",
                        policy_kwargs=pk)
    elif algo == "a2c":
        model = sb3.A2C("CnnPolicy", env, n_steps=5, seed=seed, device="cpu", policy_kwargs=pk)
    elif algo == "dqn":
        model = sb3.DQN("CnnPolicy", env, buffer_size=16, learning_starts=0, seed=seed,
                        device="cpu", policy_kwargs=pk)
    else:
        raise ValueError(algo)
    if randomise_biases:
        g = torch.Generator().manual_seed(seed + 1000)
        with torch.no_grad():
            for name, p in model.policy.named_parameters():
                if name.endswith(".bias"):
                    p.copy_(torch.randn(p.shape, generator=g) * 0.1)
            # SB3 initialises the actor head with gain 0.01, so untrained logits hardly depend
            # on the input; scale the last layer up and drop its bias so that the greedy
            # action differs between observations.
            head = model.policy.action_net if algo != "dqn" else model.policy.q_net.q_net[-1]
            head.weight.mul_(100.0 if algo != "dqn" else 10.0)
            head.bias.zero_()
        if algo == "dqn":
            model.policy.q_net_target.load_state_dict(model.policy.q_net.state_dict())
    return model


def save_zip(model, zip_path: Path, sidecar: dict | None = None) -> None:
    model.save(str(zip_path))
    if sidecar is not None:
        zip_path.with_name(zip_path.name[:-4] + ".bge.json").write_text(json.dumps(sidecar))


def write_reference(onnx_path: Path, res: ex.ExportResult, seed: int) -> dict:
    """NAME.input.bin + NAME.ref.json; outputs from onnxruntime on the written file."""
    obs = ex.random_batch(res.input_shape, n=BATCH, seed=seed)
    stem = onnx_path.name[:-5]
    ex.atomic_write(onnx_path.with_name(stem + ".input.bin"), obs.tobytes(order="C"))
    sess = ex.ort_session(str(onnx_path))
    _, diffs = ex.compare(res.module, sess, res.algo, obs)
    outs = dict(zip(res.outputs, sess.run(list(res.outputs), {"obs": obs})))
    ref = {
        "model": onnx_path.name,
        "input": stem + ".input.bin",
        "input_shape": [BATCH, *res.input_shape],
        "input_dtype": "uint8",
        "input_seed": seed,
        "input_generator": f"numpy.random.default_rng({seed}).integers(0, 256, size=input_shape, dtype=uint8)",
        "outputs": {
            name: {"shape": list(v.shape), "dtype": "float32",
                   "data": [float(x) for x in v.astype(np.float32).ravel(order="C")]}
            for name, v in outs.items()
        },
        "torch_max_abs_diff": max(diffs.values()),
        "torch_max_abs_diff_by_output": diffs,
        "metadata": res.metadata,
    }
    ex.atomic_write(onnx_path.with_name(stem + ".ref.json"),
                    (json.dumps(ref, indent=1) + "\n").encode())
    return ref


def make_no_outputs(path: Path) -> None:
    """Valid graph, input obs uint8 [batch,4,84,84], single output 'features' [batch]."""
    import onnx
    from onnx import TensorProto, helper

    obs = helper.make_tensor_value_info("obs", TensorProto.UINT8, ["batch", 4, 84, 84])
    out = helper.make_tensor_value_info("features", TensorProto.FLOAT, ["batch"])
    axes = helper.make_tensor("axes", TensorProto.INT64, [3], [1, 2, 3])
    nodes = [
        helper.make_node("Cast", ["obs"], ["obs_f"], to=TensorProto.FLOAT),
        helper.make_node("ReduceMean", ["obs_f", "axes"], ["features"], keepdims=0),
    ]
    graph = helper.make_graph(nodes, "no_outputs", [obs], [out], initializer=[axes])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", ex.OPSET)],
                              producer_name="tools/make_fixtures.py")
    model.ir_version = 10
    ex.set_metadata(model, {
        "bge.algo": "ppo",
        "bge.obs": json.dumps({"history_len": 4, "grayscale": True, "transpose": True,
                               "act_repeat": 4}, separators=(",", ":")),
        "bge.exporter": "tools/make_fixtures.py",
    })
    onnx.checker.check_model(model, full_check=True)
    # sanity: runs in onnxruntime
    sess = ex.ort_session(model.SerializeToString())
    y = sess.run(None, {"obs": np.full((2, 4, 84, 84), 10, np.uint8)})[0]
    assert y.shape == (2,) and np.allclose(y, 10.0), y
    ex.atomic_write(path, model.SerializeToString())


def make_fuzz_seeds(out_dir: Path) -> None:
    """The ONNX seeds of `bge fuzz onnx` (tests/fuzz/onnx): two tiny valid policies (one
    conv, one linear layer; 15 KB, so mutations reach the graph as often as the weights)
    with the logits and the q_values contract, and the no-outputs graph."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    inits = [
        numpy_helper.from_array(rng.standard_normal((2, 4, 8, 8)).astype(np.float32), "w1"),
        numpy_helper.from_array(np.zeros(2, np.float32), "b1"),
        numpy_helper.from_array((rng.standard_normal((4, 800)) * 0.01).astype(np.float32), "w2"),
        numpy_helper.from_array(np.zeros(4, np.float32), "b2"),
        numpy_helper.from_array(np.array([255.0], np.float32), "scale"),
    ]
    for name, output in (("tiny_ppo", "logits"), ("tiny_dqn", "q_values")):
        nodes = [
            helper.make_node("Cast", ["obs"], ["f"], to=TensorProto.FLOAT),
            helper.make_node("Div", ["f", "scale"], ["n"]),
            helper.make_node("Conv", ["n", "w1", "b1"], ["c"], kernel_shape=[8, 8], strides=[4, 4], pads=[0, 0, 0, 0]),
            helper.make_node("Relu", ["c"], ["r"]),
            helper.make_node("Flatten", ["r"], ["fl"], axis=1),
            helper.make_node("Gemm", ["fl", "w2", "b2"], [output], transB=1),
        ]
        graph = helper.make_graph(nodes, name, [helper.make_tensor_value_info("obs", TensorProto.UINT8, ["batch", 4, 84, 84])],
                                  [helper.make_tensor_value_info(output, TensorProto.FLOAT, ["batch", 4])], initializer=inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", ex.OPSET)], producer_name="tools/make_fixtures.py")
        model.ir_version = 10
        ex.set_metadata(model, {
            "bge.algo": "ppo" if output == "logits" else "dqn",
            "bge.level": "exp3",
            "bge.obs": json.dumps({"history_len": 4, "grayscale": True, "transpose": True, "act_repeat": 4}, separators=(",", ":")),
        })
        onnx.checker.check_model(model, full_check=True)
        ex.atomic_write(out_dir / f"{name}.onnx", model.SerializeToString())
    make_no_outputs(out_dir / "no_outputs.onnx")


def make_hostile(out_dir: Path) -> None:
    """Models the pre-backend check must refuse (tests/fixtures/hostile): each was, or is
    of the kind that was, a panic or an abort inside tract. Graph-valid ONNX, tiny files."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    out_dir.mkdir(parents=True, exist_ok=True)
    obs = helper.make_tensor_value_info("obs", TensorProto.UINT8, ["batch", 4, 84, 84])
    cast = helper.make_node("Cast", ["obs"], ["f"], to=TensorProto.FLOAT)

    def save(name, nodes, inits, out_type=TensorProto.FLOAT, out_name="logits"):
        out = helper.make_tensor_value_info(out_name, out_type, None)
        graph = helper.make_graph([cast] + nodes, name, [obs], [out], initializer=inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", ex.OPSET)], producer_name="tools/make_fixtures.py")
        model.ir_version = 10
        ex.atomic_write(out_dir / f"{name}.onnx", model.SerializeToString())

    i64 = lambda name, v: numpy_helper.from_array(np.array(v, np.int64), name)
    save("tile", [helper.make_node("Tile", ["f", "reps"], ["logits"])], [i64("reps", [1, 1, 100000, 100000])])
    save("gather", [helper.make_node("Gather", ["f", "idx"], ["logits"], axis=1)], [i64("idx", [1 << 40])])
    w = numpy_helper.from_array(np.zeros((4, 4, 3, 3), np.float32), "w")
    save("huge_pads", [helper.make_node("Conv", ["f", "w"], ["logits"], kernel_shape=[3, 3], pads=[1 << 30] * 4)], [w])
    # A broadcast against a small constant: [1,4,84,84] + [1024,1,1,1] is 29M elements.
    c = numpy_helper.from_array(np.zeros((1024, 1, 1, 1), np.float32), "c")
    save("broadcast", [helper.make_node("Add", ["f", "c"], ["logits"])], [c])
    wide = numpy_helper.from_array(np.zeros((4096, 4, 1, 1), np.float32), "wide")
    save("wide_conv", [helper.make_node("Conv", ["f", "wide"], ["logits"], kernel_shape=[1, 1], pads=[8, 8, 8, 8])], [wide])
    save("string_output", [helper.make_node("Cast", ["f"], ["logits"], to=TensorProto.STRING)], [], out_type=TensorProto.STRING)
    then = helper.make_graph([helper.make_node("Identity", ["f"], ["t"])], "then", [], [helper.make_tensor_value_info("t", TensorProto.FLOAT, None)])
    cond = numpy_helper.from_array(np.array(True), "cond")
    save("subgraph", [helper.make_node("If", ["cond"], ["logits"], then_branch=then, else_branch=then)], [cond])


# name, algo, C, H=W, export kwargs, sidecar written next to the zip (None = no sidecar)
FIXTURES = [
    ("ppo_gray", "ppo", 4, 84, dict(level="exp3"), None),
    ("a2c_gray", "a2c", 4, 84, {}, None),
    ("dqn_gray", "dqn", 4, 84, {}, None),
    # RGB settings come from the NAME.bge.json sidecar (exercises that code path)
    ("ppo_rgb", "ppo", 12, 84, {}, {"history_len": 4, "grayscale": False, "transpose": True,
                                    "act_repeat": 4}),
    ("ppo_nometa", "ppo", 4, 84, dict(metadata=False), None),
    ("wrong_shape", "ppo", 4, 64, {}, None),
]


def make_fixtures(out_dir: Path) -> list:
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bge-fixtures-") as tmp:
        for i, (name, algo, c, hw, kw, sidecar) in enumerate(FIXTURES):
            model = build_model(algo, c, hw, seed=i)
            zp = Path(tmp) / f"{name}.zip"
            save_zip(model, zp, sidecar)
            out = out_dir / f"{name}.onnx"
            print(f"== {name}")
            res = ex.export_zip(zp, out, **kw)
            ref = write_reference(out, res, seed=100 + i)
            rows.append((name, res, ref["torch_max_abs_diff"]))
    make_no_outputs(out_dir / "no_outputs.onnx")
    print("== no_outputs")
    print("\nfixture           max|ort-torch| (export check, reference input)")
    for name, res, d in rows:
        print(f"{name:16s}  {max(res.max_abs_diff.values()):.3g}, {d:.3g}")
    for p in sorted(out_dir.iterdir()):
        print(f"{p.stat().st_size:9d}  {p.name}")
    return rows


def make_nature(out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="bge-nature-") as tmp:
        for i, algo in enumerate(("ppo", "dqn")):
            model = build_model(algo, 4, 84, features_dim=NATURE_FEATURES_DIM, seed=i)
            zp = Path(tmp) / f"{algo}_nature.zip"
            save_zip(model, zp)
            ex.export_zip(zp, out_dir / f"{algo}_nature.onnx")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out_dir", nargs="?", default=None,
                    help="default tests/fixtures (or required with --nature)")
    ap.add_argument("--fuzz-seeds", action="store_true",
                    help="write the ONNX seeds of `bge fuzz onnx` (default OUT_DIR tests/fuzz/onnx) "
                         "and the hostile models of tests/fixtures/hostile")
    ap.add_argument("--nature", action="store_true",
                    help="write full-size (features_dim 512) untrained ppo/dqn models instead")
    a = ap.parse_args(argv)
    try:
        if a.fuzz_seeds:
            root = Path(__file__).resolve().parent.parent
            make_fuzz_seeds(Path(a.out_dir) if a.out_dir else root / "tests" / "fuzz" / "onnx")
            make_hostile(root / "tests" / "fixtures" / "hostile")
        elif a.nature:
            if not a.out_dir:
                ap.error("--nature needs OUT_DIR")
            make_nature(Path(a.out_dir))
        else:
            root = Path(__file__).resolve().parent.parent
            make_fixtures(Path(a.out_dir) if a.out_dir else root / "tests" / "fixtures")
    except ex.ExportError as e:
        print(f"make_fixtures: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
