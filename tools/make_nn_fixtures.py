#!/usr/bin/env python3
"""Writes tests/fixtures/nn_torch.safetensors: torch references for the heads' ops.
conv.<i>.{x,w,b,y} with attributes encoded in conv.<i>.meta = [cin, cout, h, w, k, stride, groups, gelu]
and up.<i>.{x,y} with up.<i>.meta = [c, h, w, ho, wo] (bilinear, align_corners=False).
Run: python3 tools/make_nn_fixtures.py   (needs torch, safetensors)"""
import os

import torch
import torch.nn.functional as F
from safetensors.torch import save_file

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures", "nn_torch.safetensors")
torch.manual_seed(20261212)
t = {}
convs = [(5, 32, 64, 64, 3, 2, 1, 1), (32, 64, 32, 32, 3, 2, 1, 1), (129, 64, 16, 16, 3, 1, 1, 1),
         (64, 3, 16, 16, 1, 1, 1, 0), (160, 160, 9, 16, 3, 1, 160, 0), (3, 5, 7, 11, 3, 2, 1, 0)]
for i, (cin, cout, h, w, k, s, g, act) in enumerate(convs):
    x = torch.randn(cin, h, w)
    wt = torch.randn(cout, cin // g, k, k) * (1.0 / (cin // g * k * k)) ** 0.5
    b = torch.randn(cout) * 0.1
    y = F.conv2d(x[None], wt, b, stride=s, padding=k // 2, groups=g)[0]
    if act:
        y = F.gelu(y)
    t.update({f"conv.{i}.x": x, f"conv.{i}.w": wt, f"conv.{i}.b": b, f"conv.{i}.y": y,
              f"conv.{i}.meta": torch.tensor([cin, cout, h, w, k, s, g, act], dtype=torch.int32)})
for i, (c, h, w, ho, wo) in enumerate([(3, 16, 16, 64, 64), (2, 5, 7, 20, 28), (1, 4, 4, 9, 13)]):
    x = torch.randn(c, h, w)
    y = F.interpolate(x[None], size=(ho, wo), mode="bilinear", align_corners=False)[0]
    t.update({f"up.{i}.x": x, f"up.{i}.y": y, f"up.{i}.meta": torch.tensor([c, h, w, ho, wo], dtype=torch.int32)})
save_file({k: v.contiguous() for k, v in t.items()}, OUT)
print(f"wrote {OUT}: {len(t)} tensors")
