"""A recording as the viewers people use read it: the Python `mcap` reader with
`mcap-protobuf-support` decodes every channel; the protobuf channels parse with the official
Foxglove schemas (`foxglove-schemas-protobuf`); the JSON channels' embedded schemas pass a
reader as strict as Lichtblick's and every message validates against them (`jsonschema`)."""

import json
import math
import pathlib

import jsonschema
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from tests.python.conftest import ROOT, run_bge

OFFICIAL = {"foxglove.RawImage": RawImage, "foxglove.SceneUpdate": SceneUpdate, "foxglove.FrameTransforms": FrameTransforms}


class JsonDecoderFactory(McapDecoderFactory):
    """The `json` message encoding (the mcap package ships decoders for the binary ones)."""

    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def lichtblick_strict(schema: dict, where: str = "$") -> None:
    """What Lichtblick's JSON-schema reader needs to turn a schema into message fields:
    one string `type` per node (no unions, no empty schemas), `properties` on every
    object, `items` on every array."""
    t = schema.get("type")
    assert isinstance(t, str), f"{where}: type must be one string, found {t!r}"
    assert t in ("object", "array", "string", "number", "integer", "boolean"), f"{where}: type {t!r}"
    if t == "object":
        props = schema.get("properties")
        assert isinstance(props, dict) and props, f"{where}: an object without properties"
        for k, v in props.items():
            lichtblick_strict(v, f"{where}.{k}")
    if t == "array":
        assert isinstance(schema.get("items"), dict), f"{where}: an array without items"
        lichtblick_strict(schema["items"], f"{where}[]")


def message_fields(fds_bytes: bytes, full_name: str) -> dict:
    """{field name: (number, type)} of message `full_name` in a FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
    package, _, name = full_name.rpartition(".")
    for f in fds.file:
        if f.package == package:
            for m in f.message_type:
                if m.name == name:
                    return {x.name: (x.number, x.type) for x in m.field}
    raise AssertionError(f"{full_name} is not in the embedded schema")


def official_fields(cls) -> dict:
    return {f.name: (f.number, f.type) for f in cls.DESCRIPTOR.fields}


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "eval.mcap"
    r = run_bge("eval", "levels/exp3.ron", "--episodes", "3", "--record", path, "--no-baseline")
    assert r.returncode == 0, r.stderr
    return path


def test_every_channel_decodes_and_validates(recording):
    with open(recording, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics == {
            "/bge/episode": "bge.Episode",
            "/bge/step": "bge.Step",
            "/bge/state": "bge.State",
            "/bge/obs": "foxglove.RawImage",
            "/bge/scene": "foxglove.SceneUpdate",
            "/tf": "foxglove.FrameTransforms",
        }
        validators = {}
        for c in summary.channels.values():
            schema = summary.schemas[c.schema_id]
            if schema.name.startswith("bge."):
                assert schema.encoding == "jsonschema" and c.message_encoding == "json"
                s = json.loads(schema.data)
                lichtblick_strict(s, schema.name)
                jsonschema.Draft7Validator.check_schema(s)
                validators[c.topic] = jsonschema.Draft7Validator(s)
            else:
                assert schema.encoding == "protobuf" and c.message_encoding == "protobuf"
                # The embedded schema is Foxglove's: the same fields, numbers and types.
                assert message_fields(schema.data, schema.name) == official_fields(OFFICIAL[schema.name])
        counts = {t: 0 for t in topics}
        last_time = -1
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            counts[channel.topic] += 1
            assert message.log_time >= last_time
            last_time = message.log_time
            sec, nsec = divmod(message.log_time, 1_000_000_000)
            if channel.topic in validators:
                validators[channel.topic].validate(decoded)
                continue
            official = OFFICIAL[schema.name].FromString(message.data)  # parses with the official schema
            assert official == decoded or official.SerializeToString() == decoded.SerializeToString()
            if channel.topic == "/bge/obs":
                assert official.encoding == "mono8" and official.width == 84 and official.step == 84
                assert len(official.data) == 84 * 84 and official.frame_id == "agent"
                assert (official.timestamp.seconds, official.timestamp.nanos) == (sec, nsec)
            elif channel.topic == "/bge/scene":
                # Once per episode: the last episode's entities deleted, then the table
                # and one entity per body, locked to the body's frame.
                assert [d.type for d in official.deletions] == [1]  # ALL
                entities = {e.id: e for e in official.entities}
                assert list(entities) == ["table", "gripper", "goal", "clutter 0", "clutter 1", "clutter 2"]
                assert len(entities["table"].cubes) == 1 and len(entities["table"].cylinders) == 1
                assert entities["table"].frame_id == "world" and not entities["table"].frame_locked
                assert len(entities["gripper"].cubes) == 3
                for name, e in entities.items():
                    assert (e.timestamp.seconds, e.timestamp.nanos) == (sec, nsec)
                    if name != "table":
                        assert e.frame_id == name and e.frame_locked
            elif channel.topic == "/tf":
                pairs = [(t.parent_frame_id, t.child_frame_id) for t in official.transforms]
                assert pairs == [("world", "gripper"), ("gripper", "agent"), ("world", "goal"),
                                 ("world", "clutter 0"), ("world", "clutter 1"), ("world", "clutter 2")]
                assert all((t.timestamp.seconds, t.timestamp.nanos) == (sec, nsec) for t in official.transforms)
        assert counts["/bge/episode"] == 3 and counts["/bge/scene"] == 3
        n = counts["/bge/step"]
        assert n > 3 and all(counts[t] == n for t in ("/bge/state", "/bge/obs", "/tf"))
        attachments = list(reader.iter_attachments())
        assert len(attachments) == 1 and attachments[0].media_type == "text/x-ron"
        assert b"exp3" in attachments[0].data


def test_the_gripper_transform_is_its_recorded_pose(recording):
    with open(recording, "rb") as f:
        reader = make_reader(f)
        states, tfs = {}, {}
        for _schema, channel, message in reader.iter_messages(topics=["/bge/state", "/tf"]):
            if channel.topic == "/bge/state":
                states[message.log_time] = json.loads(message.data)
            else:
                tfs[message.log_time] = FrameTransforms.FromString(message.data)
    assert states.keys() == tfs.keys()
    for t, st in list(states.items())[:20]:
        # Every body's transform is its recorded pose (the scene's entities hang in them).
        by_child = {tr.child_frame_id: tr for tr in tfs[t].transforms}
        for body in st["bodies"]:
            x, y, a = body["pose"]
            tr = by_child[body["name"]]
            assert tr.parent_frame_id == "world"
            assert tr.translation.x == pytest.approx(x * 0.01, abs=1e-6) and tr.translation.y == pytest.approx(y * 0.01, abs=1e-6)
            yaw = 2 * math.atan2(tr.rotation.z, tr.rotation.w)  # the same heading, modulo 2π
            assert (math.cos(yaw), math.sin(yaw)) == pytest.approx((math.cos(a), math.sin(a)), abs=1e-5)


def test_the_layout_file_names_channels_a_recording_has(recording):
    layout = json.loads((ROOT / "assets" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    image = next(v for k, v in panels.items() if k.startswith("Image!"))
    assert image["imageMode"]["imageTopic"] == "/bge/obs"
    three_d = next(v for k, v in panels.items() if k.startswith("3D!"))
    assert three_d["followTf"] == "gripper" and "/bge/scene" in three_d["topics"]
    plot = next(v for k, v in panels.items() if k.startswith("Plot!"))
    assert any(p["value"].startswith("/bge/step.reward") for p in plot["paths"])
    # Every panel the layout tree places is configured.
    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert sorted(leaves(layout["layout"])) == sorted(panels)


def test_a_first_format_recording_still_reads(tmp_path):
    old = ROOT / "tests" / "fixtures" / "recording_v1.mcap"
    with open(old, "rb") as f:
        encodings = {c.message_encoding for c in make_reader(f).get_summary().channels.values()}
    assert encodings == {"json"}  # the first format: every channel JSON
    r = run_bge("verify", old)
    assert r.returncode == 0, r.stdout + r.stderr
    r = run_bge("render", old, "--out", tmp_path / "old.gif")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "old.gif").stat().st_size > 0


def test_seeds_stay_exact_for_a_json_reader_with_float_numbers(tmp_path):
    """JavaScript's JSON.parse (Foxglove's, Lichtblick's) keeps every number as a float: the
    episode seed (a u64, most above 2^53) and the config's seed are decimal strings, exact
    for it, and the schema says so."""
    import bge

    run_seed, level_seed = 12035550249420947055, 2**64 - 59
    path = tmp_path / "wide.mcap"
    r = run_bge("eval", "levels/exp3.ron", "--episodes", "3", "--seed", str(run_seed), "--set", f"seed={level_seed}",
                "--set", "max_timesteps=30", "--no-baseline", "--record", path, "--json", tmp_path / "r.json")
    assert r.returncode == 0, r.stderr
    as_js = lambda text: json.loads(text, parse_int=float)  # noqa: E731  (numbers as JSON.parse has them)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schema = next(json.loads(s.data) for s in summary.schemas.values() if s.name == "bge.Episode")
        validator = jsonschema.Draft7Validator(schema)
        headers = [as_js(m.data) for _s, _c, m in reader.iter_messages(topics=["/bge/episode"])]
    for k, h in enumerate(headers):
        want = bge.episode_seed(run_seed, k)
        assert h["seed"] == str(want) and int(h["seed"]) == want
        assert h["config"]["seed"] == str(level_seed)
        validator.validate(h)
    assert any(float(bge.episode_seed(run_seed, k)) != bge.episode_seed(run_seed, k) for k in range(3)), \
        "a seed above 2^53, which a float would round"
    assert schema["properties"]["seed"]["type"] == "string" and "pattern" in schema["properties"]["seed"]
    assert schema["properties"]["config"]["properties"]["seed"]["type"] == "string"
    # The seed a float reader gets replays the recorded layout: the file verifies.
    r = run_bge("verify", path)
    assert r.returncode == 0 and "identical: 3 episodes" in r.stdout, r.stdout + r.stderr
    # `bge eval --json` follows the same rule.
    report = as_js((tmp_path / "r.json").read_text())
    assert report["seed"] == str(run_seed) and report["config"]["seed"] == str(level_seed)
    assert [e["seed"] for e in report["agents"][0]["episodes"]] == [str(bge.episode_seed(run_seed, k)) for k in range(3)]
