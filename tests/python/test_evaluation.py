"""bge.evaluation.evaluate_seeded, the tools' one seeded loop, plays the episodes `bge eval`
plays: an ONNX model run in Python by onnxruntime gives the engine's own table, number for
number."""
import json
import os

import numpy as np
import pytest

from tests.python.conftest import run_bge

MODEL = "tests/fixtures/ppo_gray.onnx"


def test_a_python_policy_gets_the_episodes_and_metrics_of_bge_eval(tmp_path):
    import onnxruntime as ort
    from bge.evaluation import evaluate_seeded

    out = tmp_path / "eval.json"
    r = run_bge("eval", "levels/exp3.ron", "--policy", MODEL, "--episodes", "6", "--seed", "3", "--no-baseline",
                "--json", out)
    assert r.returncode == 0, r.stderr
    engine = json.loads(out.read_text())["agents"][0]["metrics"]

    sess = ort.InferenceSession(MODEL, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    calls = []

    def act(obs):
        calls.append(len(obs))
        logits = sess.run(["logits"], {name: obs})[0]
        return logits.argmax(1)

    mine = evaluate_seeded(act, "exp3", 6, 3, batch=4)
    assert max(calls) == 4 and min(calls) >= 1
    for k in ("episodes", "success_rate", "failure_rate", "truncation_rate", "mean_length", "std_length"):
        assert mine[k] == engine[k], (k, mine[k], engine[k])
    # The engine sums an episode's rewards in f32 (the step record's episode_return), this
    # loop sums the same per-step rewards in f64.
    for k in ("mean_reward", "std_reward", "efficiency"):
        assert mine[k] == pytest.approx(engine[k], rel=1e-6, abs=1e-6), k


def test_state_observations_and_bad_arguments():
    from bge.evaluation import evaluate_seeded

    seen = []

    def act(states):
        seen.append(states.dtype)
        return np.zeros(len(states), np.int64)

    m = evaluate_seeded(act, "exp1", 2, 0, obs_type="state")
    assert m["episodes"] == 2 and seen and all(d == np.float32 for d in seen)
    with pytest.raises(ValueError, match="obs_type"):
        evaluate_seeded(act, "exp1", 2, obs_type="both")
    with pytest.raises(ValueError, match="at least 1"):
        evaluate_seeded(act, "exp1", 0)
    with pytest.raises(ValueError, match="returned 0 actions"):
        evaluate_seeded(lambda o: np.zeros(0, np.int64), "exp1", 1)


def test_the_suite_test_seed_is_refused_by_the_tools_evaluation_loop():
    # `bge suite`'s test seed comes from levels/suite.json through the binding (one source),
    # and the tools' one seeded loop refuses it.
    from bge._bge import suite_test_seed
    from bge.evaluation import evaluate_seeded

    with open(os.path.join(os.path.dirname(__file__), "..", "..", "levels", "suite.json")) as f:
        assert suite_test_seed() == json.load(f)["test_seed"]
    with pytest.raises(ValueError, match="test seed"):
        evaluate_seeded(lambda o: np.zeros(len(o), np.int64), "exp1", 1, suite_test_seed())
