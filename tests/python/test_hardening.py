"""Issue 34 on the Python side: a killed recorder's file reads in `bge.Recording`, a closed
environment refuses to step, a vector env takes exactly one action per environment, and a
seed so near 2^64 that environment i's seed + i would wrap is refused."""

import os
import signal
import subprocess
import time

import numpy as np
import pytest

import bge
from tests.python.conftest import ROOT, bge_bin


def test_a_killed_recorders_file_reads(tmp_path):
    path = tmp_path / "killed.mcap"
    child = subprocess.Popen([bge_bin(), "eval", "levels/exp3.ron", "--episodes", "1000000", "--no-baseline",
                              "--jobs", "2", "--record", str(path)], cwd=ROOT,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.time()
        while not path.exists() or path.stat().st_size < 1_500_000:
            assert time.time() - t0 < 120, "the recording never grew"
            time.sleep(0.005)
    finally:
        os.kill(child.pid, signal.SIGKILL)  # this child only, by its pid
        child.wait()
    rec = bge.Recording(str(path))
    assert rec.truncated and rec.cut and "ends" in rec.cut
    assert len(rec) >= 1
    for k in range(len(rec)):
        frames, actions, outcome, policy = rec.episode(k)
        assert frames.shape[0] >= 1 and frames.shape[1:] in ((1, 84, 84), (3, 84, 84))
        assert policy == "random"
        if k + 1 < len(rec):
            assert outcome is not None and len(actions) == frames.shape[0] - 1


def test_a_closed_env_refuses_to_be_used():
    env = bge.GripperEnv("exp3")
    env.reset(seed=1)
    env.step(0)
    env.close()
    for call in (lambda: env.step(0), lambda: env.reset(seed=2), env.expert_action, env.body_states):
        with pytest.raises(RuntimeError, match="closed"):
            call()
    env.close()  # a second close does nothing
    vec = bge.VectorEnv(2, "exp3")
    vec.reset(seed=3)
    vec.close()
    assert vec.closed
    for call in (lambda: vec.step(np.zeros(2, dtype=np.int64)), lambda: vec.reset(seed=3), vec.expert_actions):
        with pytest.raises(RuntimeError, match="closed"):
            call()


def test_a_vector_env_takes_one_action_per_environment():
    vec = bge.VectorEnv(4, "exp3")
    vec.reset(seed=5)
    for bad in (np.zeros((2, 2), dtype=np.int64), np.zeros(3, dtype=np.int64), np.zeros((4, 1), dtype=np.int64), 0):
        with pytest.raises(ValueError, match=r"shape \(4,\)"):
            vec.step(bad)
    vec.step(np.zeros(4, dtype=np.int64))
    vec.step([0, 1, 2, 3])
    vec.close()


def test_a_seed_that_would_wrap_is_refused():
    vec = bge.VectorEnv(4, "exp3")
    top = 2**64 - 1
    with pytest.raises(ValueError, match="2\\^64"):
        vec.reset(seed=top - 2)
    vec.reset(seed=top - 3)  # environment 3 gets 2^64 - 1 exactly
    vec.reset(seed=[top, top - 1, 0, 1])  # one seed each: nothing is added
    vec.close()


def test_a_fifo_is_refused_by_recording_without_hanging(tmp_path):
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="FIFO"):
        bge.Recording(str(fifo))
    with pytest.raises(FileNotFoundError):
        bge.Recording(str(tmp_path / "missing.mcap"))


def _renumbered(src, dst, number):
    """`src` rewritten with the Python mcap writer, each episode header's number replaced by
    `number(i)` (i: the header's place in the file), everything else kept."""
    import json

    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        w = Writer(out)
        w.start()
        schemas, channels = {}, {}
        headers = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas[schema.id], channel.metadata)
            data = message.data
            if channel.topic == "/bge/episode":
                h = json.loads(data)
                h["episode"] = number(headers)
                headers += 1
                data = json.dumps(h).encode()
            w.add_message(channels[channel.id], message.log_time, data, message.publish_time)
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.finish()


def test_a_recording_laid_out_wrong_warns_in_recording(tmp_path):
    good = tmp_path / "good.mcap"
    r = subprocess.run([bge_bin(), "eval", "levels/exp3.ron", "--episodes", "3", "--no-baseline",
                        "--set", "max_timesteps=20", "--record", str(good)], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert bge.Recording(str(good)).problems == []
    bad = tmp_path / "zeros.mcap"
    _renumbered(good, bad, lambda i: 0)  # every header numbered 0: later episodes would be dropped
    with pytest.warns(UserWarning, match="numbered 0.*bge verify refuses"):
        rec = bge.Recording(str(bad))
    assert rec.problems and str(bad) not in rec.problems[0] and "claimed twice" in rec.problems[0]
    v = subprocess.run([bge_bin(), "verify", str(bad)], cwd=ROOT, capture_output=True, text=True)
    assert v.returncode == 1 and "claimed twice" in v.stdout + v.stderr


def test_a_vector_env_of_many_environments_warns_of_its_memory():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a small one warns of nothing
        bge.VectorEnv(4, "exp1").close()
    with pytest.warns(UserWarning, match=r"1024 environments will take about 1\.3 GB of memory"):
        v = bge.VectorEnv(1024, "exp1")
    v.close()
