#!/usr/bin/env python3
"""Generator diversity, before/after (issue #21): two heads files on the same validation frames of a
dataset folder with its finished `routes` phase (the training g_t and label routes), the same noise:
residual scale, candidate spread (all frames / frames with >= 2 label routes), ||dx0/dx_t||_F/sqrt(12)
at t = 0, frames with candidates > 0.3 m on both sides of the straight line, lowest-cost pick != 0.

  python3 tools/generator_diversity.py --data train_work/data --work train_work/train \
      --heads A.safetensors A.json --heads B.safetensors B.json
"""
import argparse
import json

import torch
from tinynav_training import train as T, losses as L
from tinynav_training.data import Dataset
from tinynav_training.export import load
from tinynav_training.bspline import basis_matrix
from tinynav_training.ddpm import DdpmSchedule
ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--data", required=True)
ap.add_argument("--work", required=True, help="training work folder holding routes.pt")
ap.add_argument("--heads", nargs=2, action="append", required=True, metavar=("SAFETENSORS", "JSON"))
a = ap.parse_args()
ds = Dataset(a.data)
labels = torch.load(f"{a.work}/routes.pt", weights_only=False)
ds.t["local_goal"] = labels["goals"]
_, va = ds.split()
print("| heads | residual scale m | spread cm | spread cm (>= 2 routes) | dx0/dxt | both sides % | pick != 0 % |")
print("|---|---:|---:|---:|---:|---:|---:|")
for w, j in a.heads:
    name = w
    heads = load(w, j).eval()
    scale = json.load(open(j))["heads"]["residual_scale"]
    inp = T.Inputs(ds, heads.config)
    b = va[:256]; n = len(b)
    with torch.no_grad():
        post = torch.softmax(heads.navpred(inp.bev(b))[-1][0].flatten(1), -1).view(n, 64, 64)
        code = heads.generator.encode_posterior(post)
    goal, vel = ds.t["local_goal"][b], ds.t["velocity"][b]
    gen = torch.Generator().manual_seed(0); sch = DdpmSchedule(10, 10)
    x = torch.randn(n, 16, 12, generator=gen)
    for st in sch.timesteps:
        if st == 0:
            sens = T.input_sensitivity(heads.generator, x, code, goal, vel)
        with torch.no_grad():
            x0 = heads.generator(x, torch.full((n,), st), code, goal, vel)
            x = sch.step(x0, st, x, torch.randn(x.shape, generator=gen))
    basis = basis_matrix(8, 32)
    curves = torch.einsum("sk,bmkd->bmsd", basis, T.decode(x.view(n, 16, 6, 2), goal, scale))
    sp, both = T.candidate_spread(curves, goal)
    two = labels["count"][b] >= 2
    cost = L.coll(ds.t["costmap"][b], T.decode(x.view(n, 16, 6, 2), goal, scale), inp.grid, basis)
    print(f"| {name} | {scale:.3f} | {sp.mean()*100:.1f} | {sp[two].mean()*100:.1f} | {sens:.4f} | {both.float().mean()*100:.1f} | {(cost.argmin(-1)!=0).float().mean()*100:.1f} |")
