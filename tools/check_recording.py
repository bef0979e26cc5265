#!/usr/bin/env python3
"""Reads a tinynav recording (`--mcap run.mcap`) with the official `mcap` Python reader and its
protobuf support (pip install mcap mcap-protobuf-support) — an implementation independent of the
Rust writer, which decodes each message from the descriptors stored in the file itself — and
checks what Foxglove needs: every channel's schema name and encodings, one message per channel
per step, messages that decode, and payloads whose sizes match their declared shapes.

Usage: python3 tools/check_recording.py run.mcap [--steps N]
"""
import argparse
import collections
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

WANT = {
    "/camera/rgb": "foxglove.CompressedImage",
    "/camera/depth": "foxglove.RawImage",
    "/tinynav/occupancy": "foxglove.Grid",
    "/tinynav/costmap": "foxglove.Grid",
    "/tinynav/plan": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms",
    "/tinynav/plan_info": "tinynav.PlanInfo",
}


def check(topic, m):
    """One decoded message's shape checks."""
    if topic == "/camera/rgb":
        assert m.format == "jpeg" and m.data[:2] == b"\xff\xd8", "JPEG"
    elif topic == "/camera/depth":
        assert m.encoding == "16UC1" and len(m.data) == m.step * m.height, "depth size"
        assert m.step == 2 * m.width, "depth step"
    elif topic in ("/tinynav/occupancy", "/tinynav/costmap"):
        assert m.row_stride == m.column_count * m.cell_stride, "grid stride"
        assert len(m.data) % m.row_stride == 0, "grid size"
        end = max(f.offset + (4 if f.type == 7 else 1) for f in m.fields)
        assert end <= m.cell_stride, "grid fields"
    elif topic == "/tinynav/plan":
        (e,) = m.entities
        assert e.frame_id == "base_link" and len(e.spheres) == 1, "plan entity"
        assert all(len(line.points) >= 2 for line in e.lines), "plan lines"
    elif topic == "/tf":
        pairs = [(t.parent_frame_id, t.child_frame_id) for t in m.transforms]
        assert pairs == [("odom", "base_link"), ("base_link", "camera")], pairs
    else:
        assert isinstance(m["fallback"], bool) and "timings_ms" in m, "plan info"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("path")
    ap.add_argument("--steps", type=int)
    a = ap.parse_args()
    protobuf = DecoderFactory()
    with open(a.path, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        got = {c.topic: (s.schemas[c.schema_id], c) for c in s.channels.values()}
        assert set(got) == set(WANT), f"channels {sorted(got)}"
        decoders = {}
        for topic, (schema, ch) in got.items():
            assert schema.name == WANT[topic], (topic, schema.name)
            if schema.name.startswith("foxglove."):
                assert schema.encoding == "protobuf" and ch.message_encoding == "protobuf", topic
                decoders[topic] = protobuf.decoder_for(ch.message_encoding, schema)
            else:
                assert schema.encoding == "jsonschema" and ch.message_encoding == "json", topic
                json.loads(schema.data)
                decoders[topic] = json.loads
        counts = collections.Counter()
        for _, ch, msg in r.iter_messages():
            counts[ch.topic] += 1
            check(ch.topic, decoders[ch.topic](msg.data))
        steps = counts["/camera/rgb"]
        for t in WANT:
            assert counts[t] == steps, (t, counts[t], steps)
        if a.steps is not None:
            assert steps == a.steps, f"{steps} steps, expected {a.steps}"
    print(f"{a.path}: {len(WANT)} channels, {steps} steps, {sum(counts.values())} messages: ok")


if __name__ == "__main__":
    sys.exit(main())
