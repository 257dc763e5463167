"""RLlib (new API stack): BGE's native vector env as the env runner's vector, SPEC §10's
network as an RLModule, a short PPO run from a shipped model that trains, checkpoints,
resumes and exports to the engine's ONNX contract (`bge eval` runs it)."""
import csv
import subprocess
import sys

import numpy as np
import pytest

from tests.python.conftest import ROOT, run_bge

SHIPPED = "models/exp3_distilled.onnx"


def _train(*args):
    return subprocess.run([sys.executable, "-m", "bge.rllib_train", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=900)


def _logits(path, obs):
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return sess.run(["logits"], {sess.get_inputs()[0].name: obs})[0]


def _weights(path):
    import onnx
    from onnx import numpy_helper

    return {i.name: numpy_helper.to_array(i).astype(np.float64) for i in onnx.load(str(path)).graph.initializer
            if i.data_type == onnx.TensorProto.FLOAT and numpy_helper.to_array(i).size > 1}


def test_the_creator_gives_the_native_vector_env_and_the_weights_map_both_ways():
    import torch
    import bge
    import bge.rllib

    vec = bge.rllib.make_env({"level": "exp1", "num_envs": 3})
    one = bge.rllib.make_env({"level": "exp1"})
    assert isinstance(vec, bge.VectorEnv) and vec.num_envs == 3
    assert isinstance(one, bge.GripperEnv)
    Module = bge.rllib.NatureCnnModule
    m = Module(observation_space=one.observation_space, action_space=one.action_space, model_config={})
    sd = {k: v.clone() for k, v in m.state_dict().items()}
    back = bge.rllib.from_sb3(bge.rllib.to_sb3(sd))
    assert back.keys() == sd.keys() and all(torch.equal(back[k], sd[k]) for k in sd)
    with pytest.raises(KeyError, match="action_net.weight"):
        bge.rllib.from_sb3({k: v for k, v in bge.rllib.to_sb3(sd).items() if not k.startswith("action_net.w")})


def test_a_short_rllib_ppo_run_trains_checkpoints_resumes_and_exports(tmp_path):
    out = tmp_path / "rl"
    r = _train("--level", "exp3", "--out", out, "--iterations", "2", "--num-envs", "4", "--train-batch", "256",
               "--minibatch", "128", "--epochs", "2", "--init-from", SHIPPED)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    # The env runner sampled BGE's native vector env, not Gymnasium's Python copies.
    assert "env runner 0: bge.VectorEnv x 4" in r.stdout, r.stdout
    assert (out / "checkpoint").is_dir() and (out / "model.zip").is_file()
    rows = list(csv.DictReader((out / "progress.csv").open()))
    assert len(rows) == 2 and int(rows[1]["steps"]) >= 512

    # The engine runs the export; it is the shipped network moved by the updates, not a copy.
    ev = run_bge("eval", "levels/exp3.ron", "--policy", out / "model.onnx", "--episodes", "2", "--no-baseline")
    assert ev.returncode == 0, ev.stderr
    import bge

    env = bge.GripperEnv(level="exp3", curriculum="final")
    obs = np.stack([env.reset(seed=s)[0] for s in range(8)])
    mine = _logits(out / "model.onnx", obs)
    assert not np.allclose(mine, _logits(ROOT / SHIPPED, obs), atol=1e-6)
    # Moved, not replaced: every weight tensor is the shipped one plus a small update.
    before, after = _weights(ROOT / SHIPPED), _weights(out / "model.onnx")
    assert before.keys() == after.keys() and len(before) >= 10
    change = np.sqrt(sum(((after[k] - before[k]) ** 2).sum() for k in before) / sum((before[k] ** 2).sum() for k in before))
    assert 0 < change < 0.05, change

    # The export is the checkpoint's module, exactly.
    import torch
    from ray.rllib.core.rl_module.rl_module import RLModule

    module = RLModule.from_checkpoint(str(out / "checkpoint" / "learner_group" / "learner" / "rl_module" / "default_policy"))
    with torch.no_grad():
        ref = module.forward_inference({"obs": torch.from_numpy(obs)})["action_dist_inputs"].numpy()
    np.testing.assert_allclose(mine, ref, rtol=0, atol=1e-4)

    # --resume continues the run from its checkpoint and step count.
    r = _train("--level", "exp3", "--out", out, "--iterations", "1", "--num-envs", "4", "--train-batch", "256",
               "--minibatch", "128", "--epochs", "1", "--resume")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rows = list(csv.DictReader((out / "progress.csv").open()))
    assert len(rows) == 3 and int(rows[2]["steps"]) > int(rows[1]["steps"])


def test_bad_arguments_fail_before_ray_starts(tmp_path):
    r = _train("--level", "exp3", "--out", tmp_path / "x", "--resume")
    assert r.returncode == 2 and "is not an RLlib checkpoint directory" in r.stderr, r.stderr
    r = _train("--level", "nope", "--out", tmp_path / "x")
    assert r.returncode == 2 and "nope" in r.stderr, r.stderr
    r = _train("--level", "exp3", "--out", tmp_path / "x", "--minibatch", "512", "--train-batch", "256")
    assert r.returncode == 2 and "larger than --train-batch" in r.stderr, r.stderr
