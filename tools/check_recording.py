#!/usr/bin/env python3
"""Reads a tinynav recording (`--mcap run.mcap`) with the official `mcap` Python reader (pip
install mcap) — an implementation independent of the Rust writer — and checks what Foxglove needs:
every channel's schema name and encodings, equal message counts per step, JSON that parses, and
base64 payloads whose sizes match their declared shapes.

Usage: python3 tools/check_recording.py run.mcap [--steps N]
"""
import argparse
import base64
import collections
import json
import sys

from mcap.reader import make_reader

WANT = {
    "/camera/rgb": "foxglove.CompressedImage",
    "/camera/depth": "foxglove.RawImage",
    "/tinynav/occupancy": "foxglove.Grid",
    "/tinynav/costmap": "foxglove.Grid",
    "/tinynav/plan": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransform",
    "/tinynav/plan_info": "tinynav.PlanInfo",
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("path")
    ap.add_argument("--steps", type=int)
    a = ap.parse_args()
    with open(a.path, "rb") as f:
        r = make_reader(f)
        s = r.get_summary()
        got = {c.topic: (s.schemas[c.schema_id], c) for c in s.channels.values()}
        assert set(got) == set(WANT), f"channels {sorted(got)}"
        for topic, (schema, ch) in got.items():
            assert schema.name == WANT[topic], (topic, schema.name)
            assert schema.encoding == "jsonschema" and ch.message_encoding == "json", topic
            json.loads(schema.data)
        counts = collections.Counter()
        for _, ch, msg in r.iter_messages():
            counts[ch.topic] += 1
            j = json.loads(msg.data)
            if ch.topic == "/camera/depth":
                assert len(base64.b64decode(j["data"])) == j["step"] * j["height"], "depth size"
            elif ch.topic in ("/tinynav/occupancy", "/tinynav/costmap"):
                d = base64.b64decode(j["data"])
                assert len(d) % j["row_stride"] == 0 and j["row_stride"] == j["column_count"] * j["cell_stride"]
            elif ch.topic == "/camera/rgb":
                assert base64.b64decode(j["data"])[:2] == b"\xff\xd8", "JPEG"
        steps = counts["/camera/rgb"]
        for t in WANT:
            assert counts[t] == steps * (2 if t == "/tf" else 1), (t, counts[t], steps)
        if a.steps is not None:
            assert steps == a.steps, f"{steps} steps, expected {a.steps}"
    print(f"{a.path}: {len(WANT)} channels, {steps} steps, {sum(counts.values())} messages: ok")


if __name__ == "__main__":
    sys.exit(main())
