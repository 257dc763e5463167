"""research/perception_probe.py: the canonical seen state, and both probes at tiny sizes."""

import json
import subprocess
import sys

import numpy as np

from tests.python.conftest import ROOT

from research import perception_probe as pp

LEVEL = str(ROOT / "levels/exp3.ron")
TEACHER = str(ROOT / "models/teachers/exp3_seen_teacher.zip")


def states(n=64, steps=6):
    """Real exp3 state vectors, a few random steps into their episodes."""
    import bge

    vec = bge.NativeVectorEnv(n, LEVEL, None, "final", 1, "next_step")
    vec.set_pixels(False)
    vec.reset(3)
    rng = np.random.default_rng(0)
    for _ in range(steps):
        vec.step(rng.integers(0, 4, n))
    return np.asarray(vec.states()).copy()


def turn(x, cols, angle):
    c, s = x[:, cols[0]].copy(), x[:, cols[1]].copy()
    x[:, cols[0]], x[:, cols[1]] = c * np.cos(angle) - s * np.sin(angle), s * np.cos(angle) + c * np.sin(angle)


def test_the_canonical_state_is_the_same_for_states_the_pixels_cannot_tell_apart():
    x = states()
    base = pp.canonical(x)
    # The goal (a square) turned by 90 degrees.
    y = x.copy()
    turn(y, pp.GOAL_ANGLE, np.pi / 2)
    # A clutter rectangle turned by 180 degrees, another by 90 with its sides swapped.
    o0, o1 = pp.H, pp.H + pp.S
    turn(y, (o0 + 3, o0 + 4), np.pi)
    turn(y, (o1 + 3, o1 + 4), np.pi / 2)
    y[:, [o1 + 5, o1 + 6]] = y[:, [o1 + 6, o1 + 5]]
    # And the slots numbered the other way round.
    k = pp.slots_of(x.shape[1])
    slots = y[:, pp.H:].reshape(len(y), k, pp.S)[:, ::-1]
    y[:, pp.H:] = slots.reshape(len(y), -1)
    assert np.allclose(pp.canonical(y), base, atol=1e-5)
    # Nothing outside the view survives, and the goal's decoded angle is within 45 degrees.
    out = x[:, 13] == 0
    assert np.all(base[out][:, [7, 8, 9, 10, 11, 12]] == 0)
    seen = x[:, 13] == 1
    assert seen.any() and np.all(base[seen, 9] >= np.cos(np.pi / 4) - 1e-5)
    assert np.allclose(base[seen, 9] ** 2 + base[seen, 10] ** 2, 1, atol=1e-5)
    # Visible, present slots come first, nearest first.
    d = np.hypot(base[:, pp.H + 1::pp.S], base[:, pp.H + 2::pp.S])
    vis = base[:, pp.H::pp.S] * base[:, pp.H + 7::pp.S]
    for row_d, row_v in zip(d, vis):
        shown = row_d[row_v > 0]
        assert np.all(row_v[:len(shown)] > 0) and np.all(np.diff(shown) >= 0)


def test_decode_inverts_encode_on_canonical_states():
    import torch

    c = pp.canonical(states())
    again = pp.decode(torch.from_numpy(pp.encode(c))).numpy()
    assert np.allclose(again, c, atol=1e-5)


def test_both_probes_run_and_report(tmp_path):
    out = tmp_path / "t.json"
    r = subprocess.run([sys.executable, "-m", "research.perception_probe", "teacher", "--level", LEVEL,
                        "--teacher", TEACHER, "--episodes", "3", "--vel-noise", "0.1", "--json", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    rows = json.loads(out.read_text())["rows"]
    assert [x["view"] for x in rows][:2] == ["as given", "canonical"] and len(rows) == 3
    assert all(abs(x["success"] + x["failure"] + x["truncation"] - 1) < 1e-9 for x in rows)
    for arch in ("nature", "ssm", "values"):
        out = tmp_path / f"l-{arch}.json"
        r = subprocess.run([sys.executable, "-m", "research.perception_probe", "localize", "--level", LEVEL,
                            "--teacher", TEACHER, "--samples", "320", "--steps", "2", "--eval-every", "1",
                            "--batch-size", "16", "--n-envs", "16", "--arch", arch, "--json", str(out)],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, (arch, r.stderr)
        res = json.loads(out.read_text())
        assert res["arch"] == arch and res["samples"] >= 300 and res["held_out"] >= 16
        assert [x["step"] for x in res["rows"]] == [1, 2]
        goal = res["rows"][-1]["goal position"]
        assert goal["unit"] == "px" and np.isfinite(goal["mae"]) and goal["mean_predictor"] > 0


def test_the_value_moments_are_each_gray_values_share_and_centroid():
    import torch

    net = pp.build_net("values", 1, 4)
    x = torch.full((1, 1, 84, 84), 1.0)
    x[0, 0, 10:14, 20:24] = 117 / 255  # a 4 x 4 block, rows 10-13, columns 20-23
    f = net.moments(x).view(256, 6)
    g = (np.arange(84) + 0.5) / 84 * 2 - 1
    assert np.isclose(float(f[117, 0]), 16 / 7056 * 10) and np.isclose(float(f[255, 0]), (7056 - 16) / 7056 * 10)
    assert np.isclose(float(f[117, 1]), g[20:24].mean(), atol=1e-6)  # x: the columns
    assert np.isclose(float(f[117, 2]), g[10:14].mean(), atol=1e-6)  # y: the rows
    assert float(f[0].abs().sum()) == 0.0  # an absent gray value: all zeros


def test_bad_arguments_are_refused_with_a_message():
    for args, text in ((["teacher", "--episodes", "0"], "--episodes"),
                       (["teacher", "--vel-noise", "nan"], "noise"),
                       (["localize", "--steps", "0"], "--steps")):
        r = subprocess.run([sys.executable, "-m", "research.perception_probe", args[0], "--level", LEVEL,
                            "--teacher", TEACHER, *args[1:]], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and text in r.stderr, (args, r.stderr)


def test_the_engine_form_of_a_student_is_the_same_function():
    import torch

    import bge

    vec = bge.NativeVectorEnv(8, LEVEL, None, "final", 1, "next_step")
    obs, *_ = vec.buffers()
    vec.reset(11)
    rng = np.random.default_rng(0)
    frames, raw = [], []
    for _ in range(12):
        vec.step(rng.integers(0, 4, 8))
        frames.append(np.asarray(obs).copy())
        raw.append(np.asarray(vec.states()).copy())
    frames, raw = np.concatenate(frames), np.concatenate(raw)
    teacher = pp.distill.StateTeacher(ROOT / "models/teachers/exp3_seen_teacher.zip", raw.shape[1])
    y = pp.encode(raw)
    student = pp.build_student(LEVEL, teacher, y.mean(0), np.maximum(y.std(0), 1e-2))
    # The teacher's actor and critic are copied.
    assert all(torch.equal(student.policy.state_dict()[k], v) for k, v in teacher.policy.state_dict().items()
               if k.startswith(("mlp_extractor.", "action_net.")))
    palette = sorted(int(v) for v in np.unique(frames))
    engine = pp.engine_form(student, palette)
    x = torch.from_numpy(frames).float() / 255.0
    with torch.no_grad():
        fe = student.policy.features_extractor
        z = fe.regress(x) * fe.std + fe.mean
        assert torch.allclose(engine.values(x) * fe.std + fe.mean, z, atol=1e-4)
        assert torch.allclose(engine.decode(z), pp.decode(z), atol=1e-3)
        # Decoding an exact estimate gives the canonical state the teacher was measured on.
        assert torch.allclose(engine.decode(torch.from_numpy(y)), torch.from_numpy(pp.canonical(raw)), atol=1e-3)


def test_a_tiny_student_trains_and_exports_a_model_the_engine_accepts(tmp_path):
    from tests.python.conftest import run_bge

    out = tmp_path / "st"
    r = subprocess.run([sys.executable, "-m", "research.perception_probe", "student", "--level", LEVEL,
                        "--teacher", TEACHER, "--out", str(out), "--bc-steps", "320", "--dagger-steps", "160",
                        "--rounds", "1", "--epochs", "0.2", "--eval-episodes", "0", "--n-envs", "16",
                        "--json", str(tmp_path / "s.json")], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "s.json").read_text())
    assert [x["round"] for x in res["rows"]] == [0, 1] and 0 <= res["rows"][1]["held_out_agreement"] <= 1
    assert set(res["palette"]) >= {0, 255} and (out / "student_round1.pt").exists()
    info = run_bge("model", "info", out / "model.onnx", "--level", LEVEL, timeout=120)
    assert info.returncode == 0 and "fits" in info.stdout, info.stdout + info.stderr
    ev = run_bge("eval", LEVEL, "--policy", out / "model.onnx", "--episodes", "2", "--jobs", "1", timeout=600)
    assert ev.returncode == 0 and "success rate" in ev.stdout, ev.stderr
