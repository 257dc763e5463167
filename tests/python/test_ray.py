"""Distributed evaluation on a real local Ray cluster of the module's own: a head and a second
node, each `ray start --block` in a session of its own (two raylets on this machine), ended by
pid at the end; driven by `python -m bge.ray`. The merged table equals `bge eval`'s; a worker of
this cluster killed mid-run (found among the cluster's processes) still gives the identical
table, alone on stdout; `suite` is `bge suite`; a bad model fails before any task runs."""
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

from tests.python.conftest import ROOT, run_bge

import ray  # noqa: E402,F401  (tools/requirements.txt pins it: a missing Ray fails, not skips)

VENV_BIN = Path(sys.executable).parent
MODEL = "tests/fixtures/ppo_gray.onnx"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray(*args, **kw):
    return subprocess.run([str(VENV_BIN / "ray"), *args], capture_output=True, text=True, timeout=180, **kw)


def _procs() -> dict:
    """{pid: (ppid, session id, command line)} of every live process now (from /proc;
    zombies are left out: they are dead, waiting for a parent to reap them)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        # pid (comm) state ppid pgrp session ...: comm may hold spaces and parentheses.
        fields = stat[stat.rindex(")") + 2:].split()
        if fields[0] == "Z":
            continue
        out[int(d.name)] = (int(fields[1]), int(fields[3]), cmd)
    return out


class Cluster:
    """A Ray cluster of this test module's own: `ray start --block` for the head and for the
    second node, each the leader of a session of its own (start_new_session), so that the
    cluster's processes are those sessions' members and the descendants of the two."""

    def __init__(self, address: str, roots: list):
        self.address = address
        self.roots = roots

    def __str__(self) -> str:
        return self.address

    def pids(self) -> dict:
        """{pid: command line} of the cluster's processes now."""
        procs = _procs()
        sessions = {r.pid for r in self.roots}
        mine = {pid for pid, (_ppid, sid, _cmd) in procs.items() if sid in sessions}
        mine |= {r.pid for r in self.roots if r.pid in procs}
        grew = True
        while grew:  # descendants, in case a process left the session (setsid)
            new = {pid for pid, (ppid, _sid, _cmd) in procs.items() if ppid in mine and pid not in mine}
            mine |= new
            grew = bool(new)
        return {pid: procs[pid][2] for pid in mine}

    def stop(self) -> None:
        """Ends the cluster's processes, by pid: SIGTERM, then SIGKILL for what is left."""
        for sig, wait in ((signal.SIGTERM, 15.0), (signal.SIGKILL, 10.0)):
            pids = self.pids()
            for pid in pids:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.time() + wait
            while time.time() < deadline:
                for r in self.roots:
                    r.poll()  # reaps the two roots (our children)
                if not self.pids():
                    return
                time.sleep(0.2)
        left = self.pids()
        assert not left, f"cluster processes still alive: {left}"


def _start(args, env, log: Path):
    with open(log, "ab") as f:
        return subprocess.Popen([str(VENV_BIN / "ray"), "start", "--block", *args], env=env, stdout=f,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Two raylets: the head and a second node, one CPU each; ended by pid at the end."""
    port = _free_port()
    temp = tmp_path_factory.mktemp("ray")
    # Ray 2.61 authenticates every node and driver with one token: a fresh one for this cluster.
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_TOKEN=secrets.token_hex(32))
    os.environ["RAY_AUTH_TOKEN"] = env["RAY_AUTH_TOKEN"]  # the drivers the tests start
    address = f"127.0.0.1:{port}"
    c = Cluster(address, [])
    try:
        c.roots.append(_start(["--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false",
                               f"--temp-dir={temp}", "--disable-usage-stats"], env, temp / "head.log"))
        _wait_nodes(c, env, 1, temp)
        c.roots.append(_start([f"--address={address}", "--num-cpus=1"], env, temp / "node.log"))
        _wait_nodes(c, env, 2, temp)
        yield c
    finally:
        c.stop()


def _wait_nodes(c: Cluster, env, n: int, temp: Path) -> None:
    """Until `ray status` lists n nodes (both raylets registered before the tests run)."""
    deadline = time.time() + 90
    while True:
        dead = [r for r in c.roots if r.poll() is not None]
        logs = "".join(p.read_text(errors="replace") for p in sorted(temp.glob("*.log")))
        assert not dead, f"ray start exited: {logs}"
        st = _ray("status", f"--address={c.address}", env=env)
        if st.stdout.count("node_") >= n:
            return
        assert time.time() < deadline, st.stdout + st.stderr + logs
        time.sleep(1)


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
    r = _module("eval", *args, "--task-size", "3", "--address", str(cluster), "--json", out, "--csv", csv)
    assert r.returncode == 0, r.stderr
    assert r.stdout == local_text
    merged = json.loads(out.read_text())
    assert merged == local
    # 3 agents (the model, the expert, random) x 4 slices of 10 episodes.
    assert "12 tasks" in r.stderr
    assert csv.read_text().splitlines()[0].startswith("agent,episodes,mean_reward")


def test_a_killed_worker_is_retried_and_the_table_is_identical(cluster, tmp_path):
    args = ["levels/exp3.ron", "--policy", "expert", "--episodes", "16", "--seed", "9", "--no-baseline"]
    local_text, local = _bge_eval_json(tmp_path, *args)
    out = tmp_path / "ray.json"
    proc = subprocess.Popen([sys.executable, "-m", "bge.ray", "eval", *args, "--task-size", "2", "--address", str(cluster),
                             "--json", str(out)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.time() + 120
    while killed is None and time.time() < deadline and proc.poll() is None:
        # A worker of this test's cluster running a task: never a process of another cluster.
        for pid, cmd in cluster.pids().items():
            if cmd.startswith("ray::_run_slice"):
                os.kill(pid, signal.SIGKILL)
                killed = pid
                break
        time.sleep(0.2)
    stdout, stderr = proc.communicate(timeout=600)
    assert killed is not None, "no task's worker process was found to kill"
    assert proc.returncode == 0, stderr
    assert json.loads(out.read_text()) == local
    # The table alone on stdout, byte for byte bge eval's (Ray's lines about the dead worker
    # go to stderr).
    assert stdout == local_text, stdout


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
                "--task-size", "3", "--address", str(cluster), "--record", rec)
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
    r = subprocess.run([sys.executable, "-m", "bge.rllib_train", "--level", "exp1", "--out", str(tmp_path / "rl"),
                        "--address", str(cluster), "--env-runners", "2", "--num-envs", "2", "--iterations", "1",
                        "--train-batch", "128", "--minibatch", "64", "--epochs", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    runners = [line.split("env runner ", 1)[1] for line in r.stdout.splitlines() if "env runner " in line]
    assert len(runners) == 2 and all(": bge.VectorEnv x 2 on node " in x for x in runners), r.stdout
    assert len({x.rsplit(" ", 1)[1] for x in runners}) == 2, runners
    assert (tmp_path / "rl" / "model.onnx").is_file()
