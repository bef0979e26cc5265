#!/usr/bin/env python3
"""Issue #22's size rules over `src/`: no function longer than 120 lines, no file longer than 900.
Lists the longest functions and files and exits 1 if a rule is broken.

    python3 tools/check_sizes.py [--top N]

A function is counted from its `fn` line to the line that closes its body, braces matched with
strings, chars and line comments blanked (a rough parse, enough for rustfmt'd code).
"""
import re
import sys
from pathlib import Path

MAX_FN, MAX_FILE = 120, 900
FN = re.compile(r'\s*(pub(\([^)]*\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?(extern\s+"C"\s+)?fn\s+(\w+)')


def blank(line: str) -> str:
    line = re.sub(r'"(\\.|[^"\\])*"', '""', line)
    line = re.sub(r"'(\\.|[^'\\])'", "''", line)
    return re.sub(r"//.*", "", line)


def functions(path: Path):
    lines = path.read_text().split("\n")
    for i, line in enumerate(lines):
        m = FN.match(line)
        if not m:
            continue
        depth, started = 0, False
        for j in range(i, len(lines)):
            s = blank(lines[j])
            depth += s.count("{") - s.count("}")
            started = started or "{" in s
            if started and depth <= 0:
                yield j - i + 1, i + 1, m.group(7)
                break
            if not started and s.rstrip().endswith(";"):
                break


def main() -> int:
    top = int(sys.argv[sys.argv.index("--top") + 1]) if "--top" in sys.argv else 5
    root = Path(__file__).resolve().parent.parent / "src"
    fns, files = [], []
    for p in sorted(root.rglob("*.rs")):
        rel = p.relative_to(root.parent)
        files.append((len(p.read_text().split("\n")) - 1, str(rel)))
        fns.extend((n, f"{rel}:{line}", name) for n, line, name in functions(p))
    fns.sort(reverse=True)
    files.sort(reverse=True)
    for n, at, name in fns[:top]:
        print(f"fn {n:4} lines  {at} {name}")
    for n, rel in files[:top]:
        print(f"file {n:4} lines  {rel}")
    bad = [f for f in fns if f[0] > MAX_FN] + [f for f in files if f[0] > MAX_FILE]
    for b in bad:
        print(f"over the limit: {b}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
