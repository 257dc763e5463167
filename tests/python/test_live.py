"""The live view with a real WebSocket client (`websockets`): `bge eval --live` and `bge
replay --live` serve the channels and schemas of a recording over the Foxglove WebSocket
protocol; every message decodes against the schema the server advertised (protobuf through
the advertised FileDescriptorSet, JSON with json); a replay streams the recorded bytes, step
by step, in order; a viewer that stops reading stalls nothing and grows no memory."""

import base64
import json
import os
import re
import signal
import struct
import subprocess
import time

import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from websockets.sync.client import connect

from tests.python.conftest import ROOT, bge_bin, run_bge

TOPICS = {
    "/bge/episode": ("json", "bge.Episode", "jsonschema"),
    "/bge/step": ("json", "bge.Step", "jsonschema"),
    "/bge/state": ("json", "bge.State", "jsonschema"),
    "/bge/obs": ("protobuf", "foxglove.RawImage", "protobuf"),
    "/bge/scene": ("protobuf", "foxglove.SceneUpdate", "protobuf"),
    "/tf": ("protobuf", "foxglove.FrameTransforms", "protobuf"),
}


class Bge:
    """A bge process the test started (ended by its pid only), and the URL it serves."""

    def __init__(self, *args):
        self.proc = subprocess.Popen([bge_bin(), *map(str, args)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.stderr = []
        deadline = time.time() + 60
        while time.time() < deadline:
            line = self.proc.stderr.readline()
            if not line:
                break
            self.stderr.append(line)
            m = re.search(r"live: serving (ws://\S+)", line)
            if m:
                self.url = m.group(1)
                return
        self.end()
        pytest.fail("bge did not say where it serves: " + "".join(self.stderr))

    def rss_kb(self) -> int:
        with open(f"/proc/{self.proc.pid}/status") as f:
            return int(re.search(r"VmRSS:\s+(\d+) kB", f.read()).group(1))

    def end(self):
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait()


def decoders(channels):
    """{channel id: (topic, decode(bytes) -> value)} from the advertised schemas."""
    out = {}
    for c in channels:
        if c["encoding"] == "json":
            assert c["schemaEncoding"] == "jsonschema"
            schema = json.loads(c["schema"])
            assert schema["title"] == c["schemaName"]
            out[c["id"]] = (c["topic"], json.loads)
        else:
            assert c["encoding"] == "protobuf" and c["schemaEncoding"] == "protobuf"
            fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(c["schema"]))
            pool = descriptor_pool.DescriptorPool()
            for f in fds.file:
                pool.Add(f)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(c["schemaName"]))
            out[c["id"]] = (c["topic"], lambda b, cls=cls: cls.FromString(b))
    return out


def handshake(ws):
    """Reads serverInfo and advertise; checks every topic is there as a recording has it;
    subscribes to every channel (subscription id = channel id + 100)."""
    info = json.loads(ws.recv(timeout=10))
    assert info["op"] == "serverInfo"
    adv = json.loads(ws.recv(timeout=10))
    assert adv["op"] == "advertise"
    got = {c["topic"]: (c["encoding"], c["schemaName"], c["schemaEncoding"]) for c in adv["channels"]}
    assert got == TOPICS
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c["id"] + 100, "channelId": c["id"]} for c in adv["channels"]]}))
    return decoders(adv["channels"])


def receive(ws, dec, seconds, until=None):
    """[(topic, log time, raw bytes, decoded, wall time)] received for `seconds` (or until `until`
    says so), every binary frame a Message Data of a subscription."""
    out = []
    end = time.time() + seconds
    while time.time() < end:
        try:
            m = ws.recv(timeout=max(0.05, end - time.time()))
        except TimeoutError:
            break
        except Exception:  # the server closed: the run is over
            break
        if isinstance(m, str):
            assert json.loads(m)["op"] in ("status",), m
            continue
        op, sub, t = struct.unpack_from("<BIQ", m)
        assert op == 1
        topic, decode = dec[sub - 100]
        data = bytes(m[13:])
        out.append((topic, t, data, decode(data), time.time()))
        if until and until(out):
            break
    return out


@pytest.mark.parametrize("subprotocol", ["foxglove.websocket.v1", "foxglove.sdk.v1"])
def test_eval_live_serves_every_channel_in_order(subprotocol):
    bge = Bge("eval", "levels/exp3.ron", "--policy", "random", "--episodes", "100000", "--jobs", "2", "--no-baseline", "--live", "127.0.0.1:0", "--live-rate", "50")
    try:
        with connect(bge.url, subprotocols=[subprotocol], max_size=None) as ws:
            assert ws.subprotocol == subprotocol
            dec = handshake(ws)
            msgs = receive(ws, dec, 6)
    finally:
        bge.end()
    topics = {m[0] for m in msgs}
    assert topics == set(TOPICS), topics
    steps = [m for m in msgs if m[0] == "/bge/step"]
    assert len(steps) >= 20, len(steps)
    # Rate: at most --live-rate steps per second.
    span = steps[-1][4] - steps[0][4]
    assert len(steps) <= 50 * span + 5, (len(steps), span)
    # Log times only grow; within an episode step numbers grow; episodes come in order.
    times = [m[1] for m in steps]
    assert times == sorted(times) and len(set(times)) == len(times)
    last = {}
    for _, t, _, s, _ in steps:
        assert s["step"] > last.get(s["episode"], -1), (s, last)
        last[s["episode"]] = s["step"]
    episodes = [s["episode"] for _, _, _, s, _ in steps]
    assert episodes == sorted(episodes)
    # Each step's state, frame and transforms carry its time; every header comes before
    # its episode's steps, with its scene.
    by_time = {}
    for topic, t, _, v, _ in msgs:
        by_time.setdefault(t, {})[topic] = v
    headers = {v["episode"]: (t, v) for topic, t, _, v, _ in msgs if topic == "/bge/episode"}
    # A viewer that falls behind loses messages, each channel its oldest (and the first step
    # may straddle the subscription, channel by channel): the steps that came whole are
    # checked, and they are most of them.
    whole = [(t, s) for _, t, _, s, _ in steps if {"/bge/state", "/bge/obs", "/tf"} <= set(by_time[t])]
    assert len(whole) >= len(steps) // 2, (len(whole), len(steps))
    for t, s in whole:
        at = by_time[t]
        assert at["/bge/state"]["step"] == s["step"] and at["/bge/state"]["episode"] == s["episode"]
        assert at["/bge/obs"].width == 84 and len(at["/bge/obs"].data) == 84 * 84 * (1 if at["/bge/obs"].encoding == "mono8" else 3)
        assert [(x.parent_frame_id, x.child_frame_id) for x in at["/tf"].transforms][:2] == [("world", "gripper"), ("gripper", "agent")]
        ht, h = headers[s["episode"]]
        assert ht <= t and h["level"] == "exp3" and h["policy"] == "random"
        assert by_time[ht]["/bge/scene"].entities[0].id == "table"


def test_a_client_that_stops_reading_stalls_nothing():
    """A viewer subscribes to every channel and reads nothing more: the evaluation runs on
    at full speed (it finishes), and bge's memory stays bounded (its queue drops)."""
    n = 1500
    t0 = time.time()
    base = run_bge("eval", "levels/exp3.ron", "--policy", "random", "--episodes", n, "--jobs", "1", "--no-baseline")
    alone = time.time() - t0
    assert base.returncode == 0, base.stderr
    bge = Bge("eval", "levels/exp3.ron", "--policy", "random", "--episodes", n, "--jobs", "1", "--no-baseline", "--live", "127.0.0.1:0", "--live-rate", "100000")
    try:
        with connect(bge.url, subprotocols=["foxglove.websocket.v1"], max_size=None) as ws:
            handshake(ws)
            t1 = time.time()
            rss = []
            while bge.proc.poll() is None and time.time() - t1 < 20 * alone + 60:
                rss.append(bge.rss_kb())
                time.sleep(0.2)
            out, err = bge.proc.communicate(timeout=60)
        assert bge.proc.returncode == 0, err
        # The same table: the live view changes nothing of the evaluation.
        assert out == base.stdout
        assert len(rss) >= 3
        # Bounded: after the first second the resident size grows by less than 64 MB, though
        # every step of the run was offered to the viewer (unbounded, that is gigabytes).
        assert max(rss) - rss[min(5, len(rss) - 1)] < 64 * 1024, rss
    finally:
        bge.end()


def test_replay_live_streams_the_recorded_bytes(tmp_path):
    rec = tmp_path / "r.mcap"
    r = run_bge("eval", "levels/exp3.ron", "--policy", "random", "--episodes", "2", "--no-baseline", "--record", rec, "--set", "max_timesteps=30")
    assert r.returncode == 0, r.stderr
    recorded = []
    with open(rec, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            recorded.append((channel.topic, message.log_time, bytes(message.data)))
    bge = Bge("replay", rec, "--live", "127.0.0.1:0", "--speed", "20", "--live-rate", "100000")
    try:
        with connect(bge.url, subprotocols=["foxglove.websocket.v1"], max_size=None) as ws:
            dec = handshake(ws)
            got = receive(ws, dec, 60)
        bge.proc.wait(timeout=60)
        assert bge.proc.returncode == 0, bge.proc.stderr.read()
    finally:
        bge.end()
    key = lambda m: (m[1], list(TOPICS).index(m[0]))
    assert sorted([(t, lt, d) for t, lt, d, _, _ in got], key=key) == sorted(recorded, key=key)
