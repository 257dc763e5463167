"""Distributed evaluation on a real local Ray cluster: a head started with `ray start --head`
plus a second node joined to it (two raylets on this machine), driven by `python -m bge.ray`.
The merged table equals `bge eval`'s; a worker killed mid-run (found by its pid) still gives
the identical table; a bad model fails before any task runs."""
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import ROOT, run_bge

import ray  # noqa: E402,F401  (tools/requirements.txt pins it: a missing Ray fails, not skips)

VENV_BIN = Path(sys.executable).parent
MODEL = "tests/fixtures/ppo_gray.onnx"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray(*args, **kw):
    return subprocess.run([str(VENV_BIN / "ray"), *args], capture_output=True, text=True, timeout=180, **kw)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Two raylets: the head and a second node, one CPU each."""
    port = _free_port()
    temp = tmp_path_factory.mktemp("ray")
    # Ray 2.61 authenticates every node and driver with one token: a fresh one for this cluster.
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_TOKEN=secrets.token_hex(32))
    os.environ["RAY_AUTH_TOKEN"] = env["RAY_AUTH_TOKEN"]  # the drivers the tests start
    head = _ray("start", "--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false",
                f"--temp-dir={temp}", "--disable-usage-stats", env=env)
    assert head.returncode == 0, head.stdout + head.stderr
    address = f"127.0.0.1:{port}"
    try:
        node = _ray("start", f"--address={address}", "--num-cpus=1", env=env)
        assert node.returncode == 0, node.stdout + node.stderr
        # Both raylets registered before the tests run.
        deadline = time.time() + 60
        while True:
            st = _ray("status", f"--address={address}", env=env)
            if st.stdout.count("node_") >= 2 or time.time() > deadline:
                break
            time.sleep(1)
        assert st.stdout.count("node_") >= 2, st.stdout + st.stderr
        yield address
    finally:
        _ray("stop", "--force", env=env)


def _module(*args, **kw):
    return subprocess.run([sys.executable, "-m", "bge.ray", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=600, **kw)


def _bge_eval_json(tmp_path, *args):
    out = tmp_path / "local.json"
    r = run_bge("eval", *args, "--json", out)
    assert r.returncode == 0, r.stderr
    return r.stdout, json.loads(out.read_text())


def test_merged_table_equals_bge_eval(cluster, tmp_path):
    args = ["levels/exp3.ron", "--policy", MODEL, "--episodes", "10", "--seed", "5"]
    local_text, local = _bge_eval_json(tmp_path, *args)
    out = tmp_path / "ray.json"
    csv = tmp_path / "ray.csv"
    r = _module("eval", *args, "--task-size", "3", "--address", cluster, "--json", out, "--csv", csv)
    assert r.returncode == 0, r.stderr
    assert r.stdout == local_text
    merged = json.loads(out.read_text())
    assert merged == local
    # 3 agents (the model, the expert, random) x 4 slices of 10 episodes.
    assert "12 tasks" in r.stderr
    assert csv.read_text().splitlines()[0].startswith("agent,episodes,mean_reward")


def test_a_killed_worker_is_retried_and_the_table_is_identical(cluster, tmp_path):
    args = ["levels/exp3.ron", "--policy", "expert", "--episodes", "16", "--seed", "9", "--no-baseline"]
    _local_text, local = _bge_eval_json(tmp_path, *args)
    out = tmp_path / "ray.json"
    proc = subprocess.Popen([sys.executable, "-m", "bge.ray", "eval", *args, "--task-size", "2", "--address", cluster,
                             "--json", str(out)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.time() + 120
    while killed is None and time.time() < deadline and proc.poll() is None:
        ps = subprocess.run(["ps", "-eo", "pid=,args="], capture_output=True, text=True).stdout
        for line in ps.splitlines():
            pid, _, cmd = line.strip().partition(" ")
            if cmd.startswith("ray::_run_slice"):
                os.kill(int(pid), signal.SIGKILL)
                killed = int(pid)
                break
        time.sleep(0.2)
    stdout, stderr = proc.communicate(timeout=600)
    assert killed is not None, "no task's worker process was found to kill"
    assert proc.returncode == 0, stderr
    assert json.loads(out.read_text()) == local


def test_suite_on_the_cluster_is_bge_suite(cluster, tmp_path):
    # Two experiments at --quick sizes: a gray model, one that does not fit (RGB on gray
    # levels), the expert and random; the table, the JSON and the report folder are bge suite's.
    args = ["--policy", MODEL, "--policy", "tests/fixtures/ppo_rgb.onnx", "--quick", "--only", "Exp II", "--only",
            "Exp III"]
    local_json, local_report = tmp_path / "local.json", tmp_path / "local"
    local = run_bge("suite", *args, "--json", local_json, "--report", local_report)
    assert local.returncode == 0, local.stderr
    assert "does not fit" in local.stdout
    out, report = tmp_path / "ray.json", tmp_path / "ray"
    r = _module("suite", *args, "--task-size", "20", "--address", str(cluster), "--json", out, "--report", report)
    assert r.returncode == 0, r.stderr
    assert r.stdout == local.stdout
    assert out.read_text() == local_json.read_text()
    names = sorted(p.name for p in local_report.iterdir())
    assert names == ["lengths.svg", "outcomes.svg", "report.json", "report.md", "success.svg"], names
    for name in names:
        assert (report / name).read_bytes() == (local_report / name).read_bytes(), name
    # 2 experiments x 3 agents that fit x 3 slices of 50 episodes.
    assert "18 tasks" in r.stderr, r.stderr


def test_a_bad_model_fails_on_the_driver_before_any_task(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"this is not a model")
    # The address names no cluster: the check must fail first, with the engine's message.
    r = _module("eval", "levels/exp3.ron", "--policy", bad, "--episodes", "4", "--address", "127.0.0.1:9")
    assert r.returncode == 1, r.stdout + r.stderr
    local = run_bge("eval", "levels/exp3.ron", "--policy", bad, "--episodes", "4")
    assert local.returncode == 1
    assert "not an ONNX model" in r.stderr or "protobuf" in r.stderr, r.stderr
    assert str(bad) in r.stderr
    assert "Traceback" not in r.stderr


def test_record_writes_one_recording_per_task_that_verify_accepts(cluster, tmp_path):
    rec = tmp_path / "rec"
    r = _module("eval", "levels/exp3.ron", "--policy", "expert", "--episodes", "5", "--seed", "2", "--no-baseline",
                "--task-size", "3", "--address", cluster, "--record", rec)
    assert r.returncode == 0, r.stderr
    files = sorted(rec.glob("*.mcap"))
    assert [f.name for f in files] == ["exp3-expert-0000000.mcap", "exp3-expert-0000003.mcap"]
    for f in files:
        v = run_bge("verify", f)
        assert v.returncode == 0, v.stdout + v.stderr
    # Episode i of the recordings is episode i of a local recorded evaluation.
    local = tmp_path / "local.mcap"
    assert run_bge("eval", "levels/exp3.ron", "--policy", "expert", "--episodes", "5", "--seed", "2",
                   "--no-baseline", "--record", local).returncode == 0
    from bge import Recording

    def episodes(rec):
        return [(rec.episode(k)[1].tolist(), rec.episode(k)[2]) for k in range(len(rec))]

    mine = [ep for f in files for ep in episodes(Recording(str(f)))]
    assert len(mine) == 5 and mine == episodes(Recording(str(local)))


def test_rllib_env_runners_sample_on_both_nodes(cluster, tmp_path):
    r = subprocess.run([sys.executable, "tools/rllib_train.py", "--level", "exp1", "--out", str(tmp_path / "rl"),
                        "--address", cluster, "--env-runners", "2", "--num-envs", "2", "--iterations", "1",
                        "--train-batch", "128", "--minibatch", "64", "--epochs", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    runners = [line.split("env runner ", 1)[1] for line in r.stdout.splitlines() if "env runner " in line]
    assert len(runners) == 2 and all(": bge.VectorEnv x 2 on node " in x for x in runners), r.stdout
    assert len({x.rsplit(" ", 1)[1] for x in runners}) == 2, runners
    assert (tmp_path / "rl" / "model.onnx").is_file()
