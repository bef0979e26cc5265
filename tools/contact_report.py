#!/usr/bin/env python3
"""Where a run's contacts happen (issue #21's "track why"): per family, what the robot was doing
(the planner's last answer), where the obstacle was (in the camera's view, beside, behind), and
whether the trajectory being followed itself ran into it (its true clearance below the robot
radius) or the robot left the plan. Reads the `eval` folders' results.json (contact records with
`mode`, `bearing_deg`, `plan_clearance`, and where recorded `routed` / `previous_routed` — was
the plan a route, did the contact follow a route↔candidate switch or a fallback — `off_plan`, the
robot's distance from the plan, and `plan_age`).

    python3 tools/contact_report.py RUN... [--half-fov 33.9] [--radius 0.25]
"""
import argparse
import collections
import json
from pathlib import Path


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--half-fov", type=float, default=33.9)
    ap.add_argument("--radius", type=float, default=0.25)
    a = ap.parse_args()
    for run in a.runs:
        r = json.loads((Path(run) / "results.json").read_text())
        per = collections.defaultdict(collections.Counter)
        metres = collections.Counter()
        for e in r["episodes"]:
            fam = e["episode"]["family"]
            metres[fam] += e["path_length"]
            metres["all"] += e["path_length"]
            for c in e["contacts"]:
                for f in (fam, "all"):
                    k = per[f]
                    k["contacts"] += 1
                    k["hard"] += c["hard"]
                    k[f"mode {c.get('mode') or '?'}"] += 1
                    b = c.get("bearing_deg")
                    side = "?" if b is None else (
                        "in view" if abs(b) <= a.half_fov else "beside" if abs(b) <= 100 else "behind")
                    k[f"obstacle {side}"] += 1
                    pc = c.get("plan_clearance")
                    if pc is not None:
                        k["plan hits" if pc < a.radius else "left the plan"] += 1
                    rt, pr = c.get("routed"), c.get("previous_routed")
                    if rt is not None:
                        k["on a route" if rt else "on a candidate"] += 1
                        if pr is not None and pr != rt:
                            k["after a switch"] += 1
                        elif pr is None:
                            k["after a fallback"] += 1
                    off = c.get("off_plan")
                    if off is not None:
                        k["off > 5 cm"] += off > 0.05
                    age = c.get("plan_age")
                    if age is not None:
                        k["age < 0.2 s"] += age < 0.2
        print(f"## {run}: {r['planner']} on {r['suite']} ({len(r['episodes'])} episodes)")
        keys = ["contacts", "hard", "mode trajectory", "mode turn", "mode reverse", "mode rotate",
                "mode stop", "obstacle in view", "obstacle beside", "obstacle behind",
                "plan hits", "left the plan", "on a candidate", "on a route", "after a switch",
                "after a fallback", "off > 5 cm", "age < 0.2 s"]
        print("| family | /10 m | " + " | ".join(keys) + " |")
        print("|---|" + "---:|" * (len(keys) + 1))
        for f in sorted(per, key=lambda f: (f == "all", f)):
            k = per[f]
            rate = 10 * k["contacts"] / max(metres[f], 1e-9)
            print(f"| {f} | {rate:.3f} | " + " | ".join(str(k[x]) for x in keys) + " |")
        print()


if __name__ == "__main__":
    main()
