#!/usr/bin/env python3
"""Prints the closed-loop tables of BENCHMARKS.md from the folders tools/closed_loop_tables.sh
writes under results/ (each an `eval --out` folder with results.json). Missing runs are skipped.

Run: python3 tools/closed_loop_report.py [results]
"""
import json
import os
import statistics
import sys

ROOT = sys.argv[1] if len(sys.argv) > 1 else "results"
FAMS = ["cluttered-easy", "cluttered-hard", "home", "commercial"]
FAM_OF = {"ClutteredEasy": "cluttered-easy", "ClutteredHard": "cluttered-hard", "Home": "home",
          "Commercial": "commercial"}


def load(name):
    p = os.path.join(ROOT, name, "results.json")
    if not os.path.exists(p):
        if name.startswith("cor_") and name.endswith("_clean"):
            return first_episodes(load("main_" + name[4:-6]))
        return None
    with open(p) as f:
        return json.load(f)


def first_episodes(r):
    """The clean corruption row: episode 0 of every scene of a main-table run (the same episodes
    `--episodes 1` runs; each is deterministic and independent of the others)."""
    if r is None:
        return None
    eps = [e for e in r["episodes"] if e["episode"]["index"] == 0]
    n = len(eps)
    length = sum(e["path_length"] for e in eps)
    contacts = sum(len(e["contacts"]) for e in eps)
    overall = {"sr": 100.0 * sum(e["success"] for e in eps) / n,
               "collisions_per_10m": 10.0 * contacts / length if length else 0.0}
    return {"overall": overall, "episodes": eps, "families": [], "wall_s": 0.0}


def fam_sr(r):
    out = {}
    for f, m in r["families"]:
        out[FAM_OF.get(f, f)] = m["sr"]
    return out


def contact_split(r):
    eps = r["episodes"]
    n = len(eps)
    with_c = [e for e in eps if e["contacts"]]
    failed = sum(1 for e in with_c if not e["success"])
    return 100.0 * failed / n, 100.0 * (len(with_c) - failed) / n


def main_table(prefix, rows, title):
    print(f"\n### {title}\n")
    print("| planner | CE SR | CH SR | Home SR | Comm. SR | **SR %** | SPL % (straight) | SPL % (geodesic) | coll./10 m "
          "| hard/10 m | episodes w/ contact % | contact → failed / succeeded % | planner ms/call | wall s |")
    print("|---|" + "---:|" * 13)
    for name, label in rows:
        r = load(prefix + name)
        if r is None:
            continue
        o, fs = r["overall"], fam_sr(r)
        cf, cs = contact_split(r)
        cells = " | ".join(f"{fs[f]:.1f}" if f in fs else "–" for f in FAMS)
        print(f"| {label} | {cells} | **{o['sr']:.1f}** | {o['spl_straight']:.1f} | {o['spl_geodesic']:.1f} | "
              f"{o['collisions_per_10m']:.3f} | {o['hard_per_10m']:.3f} | {o['with_contact']:.1f} | {cf:.1f} / {cs:.1f} | "
              f"{o['planner_ms']:.2f} | {r['wall_s']:.0f} |")


def ablations():
    print("\n### Ablations (60 Home episodes: the first 3 of each of the 20 Home scenes)\n")
    print("| variant | how | SR % | SPL % (straight) | coll./10 m | paper SR (Home, 101 eps) | paper SPL |")
    print("|---|---|---:|---:|---:|---:|---:|")
    rows = [
        ("abl_full", "full system", "shipped heads", "58.4", "52.0"),
        ("abl_sampling", "sampling from the egress distribution", "`--ablation egress-sampling`", "54.5", "50.2"),
        ("abl_novel", "no velocity conditioning", "generator retrained with v = 0", "55.5", "49.3"),
        ("abl_nocollmem", "no collision memory", "`--ablation no-collision-memory`", "54.6", "50.8"),
        ("abl_gt", "generator trained on τ_gt", "generator retrained on the ground-truth path", "34.7", "33.9"),
        ("abl_noegress", "no egress predictor", "`--ablation no-egress` (goal clamped into the window)", "20.8", "20.4"),
        ("abl_occ", "no navigation predictor", "generator retrained on the occupancy map", "3.0", "3.0"),
        ("abl_astar", "A* on C_t", "`--planner astar`", "21.8", "21.6"),
    ]
    for name, label, how, psr, pspl in rows:
        r = load(name)
        if r is None:
            continue
        o = r["overall"]
        print(f"| {label} | {how} | {o['sr']:.1f} | {o['spl_straight']:.1f} | {o['collisions_per_10m']:.3f} | "
              f"{psr or '–'} | {pspl or '–'} |")


def corruption():
    print("\n### Sensor corruption (standard suite, first episode of each of the 60 scenes)\n")
    print("| corruption | tinynav SR % | relative | A* SR % | relative | tinynav coll./10 m | A* coll./10 m | paper, relative |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    rows = [("clean", "clean", "1.00"), ("dn002", "depth noise σ = 0.02·z²", "1.00"),
            ("dn002_median", "depth noise 0.02·z² + 3×3 median", "–"), ("dn005", "depth noise σ = 0.05·z²", "0.19"),
            ("dn005_median", "depth noise 0.05·z² + 3×3 median", "1.00"),
            ("dn005_median_mp3", "depth noise 0.05·z² + median + 3 points per cell", "–"),
            ("drop010", "depth dropout 10 %", "1.00"), ("drop030", "depth dropout 30 %", "0.91"), ("dark04", "RGB darkened ×0.4", "1.00"),
            ("rgb20", "RGB noise σ = 20", "1.00")]
    base = {p: load(f"cor_{p}_clean") for p in ("tinynav", "astar")}
    for key, label, paper in rows:
        cells = []
        colls = []
        for p in ("tinynav", "astar"):
            r = load(f"cor_{p}_{key}")
            if r is None and p == "astar" and key in ("dark04", "rgb20"):
                r = base["astar"]  # A* reads no RGB: the clean run
            if r is None:
                cells += ["–", "–"]
                colls.append("–")
                continue
            sr = r["overall"]["sr"]
            b = base[p]["overall"]["sr"] if base[p] else None
            cells += [f"{sr:.1f}", f"{sr / b:.2f}" if b else "–"]
            colls.append(f"{r['overall']['collisions_per_10m']:.3f}")
        print(f"| {label} | " + " | ".join(cells) + " | " + " | ".join(colls) + f" | {paper} |")


def explore():
    print("\n### No-goal exploration (standard suite scenes, first 2 start poses of each: 120 respawns, 60 s)\n")
    print("| planner | family | respawns | area m² mean | median | time to contact s mean | median | ended by contact % | stuck % |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, label in [("explore_tinynav", "tinynav (egress without goal, generator without v, no collision memory)"),
                        ("explore_frontier", "frontier exploration on C_t")]:
        r = load(name)
        if r is None:
            continue
        for f, m in r["families"] + [["overall", r["overall"]]]:
            f = FAM_OF.get(f, f)
            print(f"| {label} | {f} | {m['respawns']} | {m['area_mean']:.1f} | {m['area_median']:.1f} | "
                  f"{m['ttc_mean']:.1f} | {m['ttc_median']:.1f} | {m['contact']:.1f} | {m['stuck']:.1f} |")


def failures():
    r = load("main_tinynav")
    if r is None:
        return
    eps = [e for e in r["episodes"] if not e["success"]]
    print(f"\n### Where tinynav fails ({len(eps)} of {len(r['episodes'])} main-table episodes)\n")
    kinds = {}
    for e in eps:
        k = (e["termination"], "contact" if e["contacts"] else "no contact",
             "fallbacks" if e.get("fallbacks", 0) * 2 >= e["planner_calls"] else "mostly plans")
        kinds[k] = kinds.get(k, 0) + 1
    print("| termination | contacts | plans vs fallbacks (≥ half the steps) | episodes |")
    print("|---|---|---|---:|")
    for k, v in sorted(kinds.items(), key=lambda kv: -kv[1]):
        print(f"| {k[0]} | {k[1]} | {k[2]} | {v} |")
    fd = [e["final_distance"] for e in eps]
    print(f"\nFinal distance of the failures: median {statistics.median(fd):.1f} m.")


main_table("main_", [("oracle", "oracle"), ("straight", "straight line"), ("astar", "A* on C_t"), ("dwa", "DWA on C_t"),
                     ("tinynav", "tinynav (stand-in encoder)")],
           "Main table (standard suite, first 2 episodes of each of the 60 scenes = 120; 2 Hz)")
def rate():
    print("\n### Planning rate: 2 Hz vs 10 Hz (`--replan-hz 10`), first episode of the 10 Cluttered-Hard and 20 Home scenes\n")
    print("| planner | rate | SR % | SPL % (straight) | coll./10 m | hard/10 m | episodes w/ contact % | planner ms/call |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for p, label in [("astar", "A* on C_t"), ("dwa", "DWA on C_t"), ("tinynav", "tinynav")]:
        main = load("main_" + p)
        if main is not None:
            eps = [e for e in main["episodes"] if e["episode"]["index"] == 0
                   and e["episode"]["family"] in ("ClutteredHard", "Home")]
            print("| " + label + " | 2 Hz (main table's episodes) | " + summary_cells(eps) + " |")
        r = load("rate10_" + p)
        if r is not None:
            print("| " + label + " | 10 Hz | " + summary_cells(r["episodes"]) + " |")


def summary_cells(eps):
    n = len(eps)
    if n == 0:
        return "–"
    length = sum(e["path_length"] for e in eps)
    c = sum(len(e["contacts"]) for e in eps)
    h = sum(sum(1 for k in e["contacts"] if k["hard"]) for e in eps)
    calls = sum(e["planner_calls"] for e in eps)
    ms = sum(e["planner_ms"] * e["planner_calls"] for e in eps) / max(calls, 1)
    return (f"{100.0 * sum(e['success'] for e in eps) / n:.1f} | {100.0 * sum(e['spl_straight'] for e in eps) / n:.1f} | "
            f"{10 * c / length:.3f} | {10 * h / length:.3f} | {100.0 * sum(1 for e in eps if e['contacts']) / n:.1f} | {ms:.2f}")


rate()
ablations()
corruption()
explore()
failures()
