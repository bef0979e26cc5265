#!/usr/bin/env python3
"""Every file the docs point at exists: markdown links and images (`[..](path)`, `![..](path)`)
and inline-code paths under docs/, weights/, tools/, examples/ or training/ in README.md,
BENCHMARKS.md and docs/*.md, relative to the repository root (anchors and URLs skipped).
Exit 1 with the missing ones listed.

  python3 tools/check_links.py
"""
import glob
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LINK = re.compile(r"\]\(([^)\s]+)\)")
CODE = re.compile(r"`((?:docs|weights|tools|examples|training)/[^`\s*{}<>|]+\.[A-Za-z0-9]+)`")


def targets(text):
    for m in LINK.finditer(text):
        t = m.group(1).split("#")[0]
        if t and "://" not in t and not t.startswith("mailto:"):
            yield t
    for m in CODE.finditer(text):
        yield m.group(1)


def main():
    files = ["README.md", "BENCHMARKS.md"] + sorted(glob.glob(os.path.join(ROOT, "docs", "*.md")))
    missing = []
    for f in files:
        path = os.path.join(ROOT, f)
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
        base = ROOT if os.path.dirname(os.path.relpath(path, ROOT)) == "" else os.path.dirname(path)
        for t in targets(text):
            # Links resolve from the file's folder; code paths name repository paths.
            cands = [os.path.join(base, t), os.path.join(ROOT, t)]
            if not any(os.path.exists(c) for c in cands):
                missing.append(f"{os.path.relpath(path, ROOT)}: {t}")
    for m in missing:
        print(f"missing: {m}")
    print(f"checked {len(files)} documents: {len(missing)} missing")
    return 1 if missing else 0


if __name__ == "__main__":
    sys.exit(main())
