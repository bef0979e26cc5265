#!/usr/bin/env python3
"""Checks that two `tinynav eval` output folders hold the same run, timings aside: the same
per-episode records in results.json (without `planner_ms`) and the same summary.md bytes once the
wall time and the planner ms/call column are blanked. CI runs it on an unsharded run and the merge
of its shards (by hand and through the Slurm array in deploy/slurm/).

    python3 tools/same_run.py RUN_A RUN_B
"""
import json
import re
import sys
from pathlib import Path


def episodes(run: Path):
    eps = json.loads((run / "results.json").read_text())["episodes"]
    for e in eps:
        e.pop("planner_ms", None)
    return eps


def summary(run: Path):
    out, col = [], None
    for line in (run / "summary.md").read_text().splitlines():
        line = re.sub(r"\(\d+ episodes, [0-9.]+ s wall\)", "(… s wall)", line)
        cells = line.split("|")
        if col is None and "planner ms/call" in line:
            col = [c.strip() for c in cells].index("planner ms/call")
        elif col is not None and len(cells) > col and not set(cells[col].strip()) <= set("-:"):
            cells[col] = " … "
        out.append("|".join(cells))
    return out


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    a, b = (Path(p) for p in sys.argv[1:])
    ea, eb = episodes(a), episodes(b)
    if ea != eb:
        sys.exit(f"{a} and {b}: the episodes differ ({len(ea)} vs {len(eb)} records)")
    sa, sb = summary(a), summary(b)
    if sa != sb:
        diff = [f"  {x}\n  {y}" for x, y in zip(sa, sb) if x != y]
        sys.exit(f"{a} and {b}: summary.md differs:\n" + "\n".join(diff[:5]))
    print(f"{len(ea)} episodes and summary.md (timings aside): {a} = {b}")


if __name__ == "__main__":
    main()
