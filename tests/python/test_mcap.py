"""The Python `mcap` reader (PyPI) opens a BGE recording and decodes every channel."""

import base64
import json

from mcap.reader import make_reader

from conftest import run_bge


def test_python_mcap_reader_decodes_every_channel(tmp_path):
    path = tmp_path / "eval.mcap"
    r = run_bge("eval", "levels/exp3.ron", "--episodes", "3", "--record", path, "--no-baseline")
    assert r.returncode == 0, r.stderr
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert topics == {
            "/bge/episode": "bge.Episode",
            "/bge/step": "bge.Step",
            "/bge/state": "bge.State",
            "/bge/obs": "foxglove.RawImage",
            "/bge/scene": "foxglove.SceneUpdate",
        }
        for schema in summary.schemas.values():
            assert schema.encoding == "jsonschema"
            json.loads(schema.data)
        counts = {t: 0 for t in topics}
        last_time = -1
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            assert channel.message_encoding == "json"
            msg = json.loads(message.data)
            counts[channel.topic] += 1
            assert message.log_time >= last_time
            last_time = message.log_time
            if channel.topic == "/bge/obs":
                assert msg["encoding"] == "mono8" and msg["width"] == 84 and msg["step"] == 84
                assert len(base64.b64decode(msg["data"])) == 84 * 84
            elif channel.topic == "/bge/scene":
                cubes = msg["entities"][0]["cubes"]
                assert len(cubes) == 1 + 3 + 1 + 3  # table, gripper parts, goal, clutter
            elif channel.topic == "/bge/episode":
                assert msg["policy"] == "random" and msg["seed"] is not None and msg["outcome"]
            elif channel.topic == "/bge/state":
                assert [b["name"] for b in msg["bodies"]][:2] == ["gripper", "goal"]
        assert counts["/bge/episode"] == 3
        assert counts["/bge/step"] == counts["/bge/state"] == counts["/bge/obs"] == counts["/bge/scene"] > 3
        attachments = list(reader.iter_attachments())
        assert len(attachments) == 1 and attachments[0].media_type == "text/x-ron"
        assert b"exp3" in attachments[0].data
