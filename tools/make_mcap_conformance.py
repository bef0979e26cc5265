#!/usr/bin/env python3
"""The MCAP project's reader-conformance inputs, regenerated from their JSON specs.

The `.mcap` files in foxglove/mcap's `tests/conformance/data` are Git LFS pointers; the JSON
beside each says what the file holds (its records, in order) and which writer features made it
(`meta.variant.features`: ch chunks, mx message index, chx chunk index, st statistics, rsh/rch
repeated schemas/channels in the summary, ax/mdx attachment/metadata index, sum summary
offsets, pad extra bytes in records). The official Python writer (`mcap` on PyPI), configured by
those features, writes every variant but `pad` byte for byte as the official files: this script
checks each against the SHA-256 the LFS pointer records. `pad` variants (no writer makes them)
are left out.

  tools/make_mcap_conformance.py --import GIT_DIR   copy the specs and official hashes from a
                                                    foxglove/mcap clone (git dir, no work tree)
  tools/make_mcap_conformance.py                    write the .mcap files beside the specs
  tools/make_mcap_conformance.py --check            regenerate in memory; fail on any difference
                                                    from the committed files or official hashes

`tests/mcap_conformance.rs` reads the committed files with tinynav's bag reader.
"""

import argparse
import hashlib
import json
import re
import subprocess
import sys
from io import BytesIO
from pathlib import Path

from mcap.writer import CompressionType, IndexType, Writer

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "fixtures" / "mcap_conformance"
SRC = "tests/conformance/data"


def git(git_dir: str, *args: str) -> bytes:
    return subprocess.run(
        ["git", "-C", git_dir, *args], check=True, capture_output=True
    ).stdout


def import_specs(git_dir: str) -> None:
    names = git(git_dir, "ls-tree", "-r", "--name-only", "HEAD", SRC).decode().split()
    rev = git(git_dir, "rev-parse", "HEAD").decode().strip()
    official = {}
    for name in sorted(n for n in names if n.endswith(".json")):
        spec = json.loads(git(git_dir, "show", f"HEAD:{name}"))
        if "pad" in spec["meta"]["variant"]["features"]:
            continue
        pointer = git(git_dir, "show", f"HEAD:{name[:-5]}.mcap").decode()
        sha = re.search(r"oid sha256:([0-9a-f]{64})", pointer)
        size = re.search(r"size (\d+)", pointer)
        if not (sha and size):
            sys.exit(f"{name[:-5]}.mcap is not an LFS pointer")
        rel = name[len(SRC) + 1 :]
        dest = OUT / rel
        dest.parent.mkdir(parents=True, exist_ok=True)
        dest.write_text(json.dumps(spec, indent=1, sort_keys=True) + "\n")
        official[rel[:-5] + ".mcap"] = {"sha256": sha.group(1), "size": int(size.group(1))}
    (OUT / "official.json").write_text(
        json.dumps({"foxglove/mcap": rev, "files": official}, indent=1, sort_keys=True) + "\n"
    )
    print(f"imported {len(official)} specs from foxglove/mcap {rev[:10]}")


def index_types(features) -> IndexType:
    t = IndexType.NONE
    for f, bit in (
        ("ax", IndexType.ATTACHMENT),
        ("chx", IndexType.CHUNK),
        ("mx", IndexType.MESSAGE),
        ("mdx", IndexType.METADATA),
    ):
        if f in features:
            t |= bit
    return t


def write(spec) -> bytes:
    """The spec's records through the official writer with the variant's features."""
    feats = spec["meta"]["variant"]["features"]
    out = BytesIO()
    w = Writer(
        output=out,
        index_types=index_types(feats),
        compression=CompressionType.NONE,
        repeat_channels="rch" in feats,
        repeat_schemas="rsh" in feats,
        use_chunking="ch" in feats,
        use_statistics="st" in feats,
        use_summary_offsets="sum" in feats,
        enable_crcs=True,
        enable_data_crcs=True,
    )
    schemas, channels = set(), set()

    def raw(v):
        return bytes(int(x) for x in v)

    for rec in spec["records"]:
        kind, f = rec["type"], dict(rec["fields"])
        # The summary repeats schemas and channels: each is registered once, where it first
        # appears (the data section).
        if kind == "Header":
            w.start(f["profile"], f["library"])
        elif kind == "Schema" and f["name"] not in schemas:
            schemas.add(f["name"])
            w.register_schema(name=f["name"], encoding=f["encoding"], data=raw(f["data"]))
        elif kind == "Channel" and f["topic"] not in channels:
            channels.add(f["topic"])
            w.register_channel(
                schema_id=int(f["schema_id"]),
                topic=f["topic"],
                message_encoding=f["message_encoding"],
                metadata=f["metadata"],
            )
        elif kind == "Message":
            w.add_message(
                channel_id=int(f["channel_id"]),
                log_time=int(f["log_time"]),
                data=raw(f["data"]),
                publish_time=int(f["publish_time"]),
                sequence=int(f["sequence"]),
            )
        elif kind == "Attachment":
            w.add_attachment(
                create_time=int(f["create_time"]),
                log_time=int(f["log_time"]),
                name=f["name"],
                media_type=f["media_type"],
                data=raw(f["data"]),
            )
        elif kind == "Metadata":
            w.add_metadata(f["name"], f["metadata"])
    w.finish()
    return out.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--import", dest="import_from", metavar="GIT_DIR")
    ap.add_argument("--check", action="store_true")
    a = ap.parse_args()
    if a.import_from:
        import_specs(a.import_from)
    official = json.loads((OUT / "official.json").read_text())["files"]
    bad = []
    for rel, want in sorted(official.items()):
        spec = json.loads((OUT / rel).with_suffix(".json").read_text())
        data = write(spec)
        sha = hashlib.sha256(data).hexdigest()
        if sha != want["sha256"] or len(data) != want["size"]:
            bad.append(f"{rel}: the writer's bytes differ from the official file's")
            continue
        path = OUT / rel
        if a.check:
            if not path.exists() or path.read_bytes() != data:
                bad.append(f"{rel}: the committed file differs (rerun without --check)")
        else:
            path.write_bytes(data)
    if bad:
        sys.exit("\n".join(bad))
    print(f"{len(official)} conformance files {'checked' if a.check else 'written'}: "
          "each equals the official file (SHA-256 of its LFS pointer)")


if __name__ == "__main__":
    main()
