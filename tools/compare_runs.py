#!/usr/bin/env python3
"""Paired comparison of `tinynav eval` runs on the episodes they share.

    python3 tools/compare_runs.py BASE RUN [RUN ...] [--episode-index K]

Each argument is a run directory (its `results.json`). The episodes common to all runs (by scene
seed and episode index) are compared: SR with its Wilson 95 % interval, contacts per 10 m with their 95 %
interval (quasi-Poisson, as in summary.md) and hard contacts per 10 m, episodes with a contact, fallback share of plans, candidate spread, and the episodes each
run gained and lost against the first (a paired view: two runs with the same SR can differ on many
episodes). Per family: successes / episodes and contacts per 10 m. `--episode-index K` keeps only
the K-th episode of each scene (e.g. 1: the half of `--episodes 2` a tuning run on `--episodes 1`
did not see).
"""

import argparse
import collections
import json
import math
import sys


def wilson(k, n, z=1.96):
    """Wilson score interval of k successes in n trials, in percent."""
    if n == 0:
        return (0.0, 0.0)
    p = k / n
    d = 1 + z * z / n
    c = p + z * z / (2 * n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (100 * (c - h) / d, 100 * (c + h) / d)


def rate95(per_episode, z=1.96):
    """95 % interval of a contact rate per 10 m from (contacts, metres) per episode: the Poisson
    interval of the count (Wilson-Hilferty), widened by the episodes' overdispersion
    (quasi-Poisson) — the formula of `sim::bench::metrics::rate95`."""
    length = sum(l for _, l in per_episode)
    if length <= 0:
        return (0.0, 0.0)
    k = sum(c for c, _ in per_episode)
    rate = k / length
    driven = [(c, l) for c, l in per_episode if l > 0]
    phi = 1.0
    if rate > 0 and len(driven) > 1:
        chi2 = sum((c - rate * l) ** 2 / (rate * l) for c, l in driven)
        phi = max(chi2 / (len(driven) - 1), 1.0)
    ke = k / phi
    lo = ke * max(1 - 1 / (9 * ke) - z / (3 * math.sqrt(ke)), 0) ** 3 if ke > 0 else 0.0
    k1 = ke + 1
    hi = k1 * (1 - 1 / (9 * k1) + z / (3 * math.sqrt(k1))) ** 3
    return (10 * phi * lo / length, 10 * phi * hi / length)


def load(run):
    with open(f"{run}/results.json") as f:
        r = json.load(f)
    return r["planner"], {
        (e["episode"]["scene_seed"], e["episode"]["index"]): e for e in r["episodes"]
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="run directories; the first is the base")
    ap.add_argument("--episode-index", type=int, default=None)
    a = ap.parse_args(argv)
    runs = [(p, *load(p)) for p in a.runs]
    common = set(runs[0][2])
    for _, _, eps in runs[1:]:
        common &= set(eps)
    if a.episode_index is not None:
        common = {k for k in common if k[1] == a.episode_index}
    common = sorted(common)
    if not common:
        sys.exit("no common episodes")
    n = len(common)
    print(f"{n} common episodes")
    base = runs[0][2]
    for path, planner, eps in runs:
        e = [eps[k] for k in common]
        k = sum(x["success"] for x in e)
        dist = sum(x["path_length"] for x in e) or 1e-9
        contacts = sum(len(x["contacts"]) for x in e)
        hard = sum(sum(c["hard"] for c in x["contacts"]) for x in e)
        fb = sum(x["fallbacks"] for x in e)
        calls = max(sum(x["planner_calls"] for x in e), 1)
        cp = max(sum(x.get("candidate_plans", 0) for x in e), 1)
        spread = sum(x.get("candidate_spread_sum", 0.0) for x in e) / cp
        # Runs made before the diagnostic existed have no count: say so rather than 0 %.
        both = (f"{100 * sum(x['both_sides_plans'] for x in e) / cp:.1f} %"
                if all("both_sides_plans" in x for x in e) else "n/a")
        routes = (f"{100 * sum(x['route_plans'] for x in e) / calls:.1f} %"
                  if all("route_plans" in x for x in e) else "n/a")
        picked = (f"{100 * sum(x['picked_other_plans'] for x in e) / cp:.1f} %"
                  if all("picked_other_plans" in x for x in e) else "n/a")
        with_c = sum(bool(x["contacts"]) for x in e)
        gained = sum(eps[c]["success"] and not base[c]["success"] for c in common)
        lost = sum(base[c]["success"] and not eps[c]["success"] for c in common)
        lo, hi = wilson(k, n)
        clo, chi = rate95([(len(x["contacts"]), x["path_length"]) for x in e])
        print(
            f"{path} [{planner}]: SR {100 * k / n:.1f} [{lo:.1f}–{hi:.1f}], "
            f"contacts/10 m {10 * contacts / dist:.3f} [{clo:.3f}–{chi:.3f}] (hard {10 * hard / dist:.3f}), "
            f"w/ contact {100 * with_c / n:.1f} %, fallback {100 * fb / calls:.1f} %, route {routes}, "
            f"spread {spread:.3f} m, both sides {both}, pick ≠ 0 {picked}, +{gained}/−{lost} vs {runs[0][0]}"
        )
        fam = collections.defaultdict(lambda: [0, 0, 0.0, 0])
        for x in e:
            f = fam[x["episode"]["family"]]
            f[0] += 1
            f[1] += x["success"]
            f[2] += x["path_length"]
            f[3] += len(x["contacts"])
        print(
            "    "
            + ", ".join(
                f"{name} {v[1]}/{v[0]} ({10 * v[3] / max(v[2], 1e-9):.2f}/10 m)"
                for name, v in sorted(fam.items())
            )
        )


if __name__ == "__main__":
    main()
