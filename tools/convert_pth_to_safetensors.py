#!/usr/bin/env python3
"""Converts the original Depth Anything V2 checkpoint (depth_anything_v2_vits.pth) to safetensors,
keeping the encoder tensors (`pretrained.*`, fused qkv) that tinynav loads. The depth head is
dropped unless --all. Usage: convert_pth_to_safetensors.py IN.pth OUT.safetensors [--all] [--f16]
"""
import argparse

import torch
from safetensors.torch import save_file

ap = argparse.ArgumentParser()
ap.add_argument("src")
ap.add_argument("dst")
ap.add_argument("--all", action="store_true", help="keep the depth head tensors too")
ap.add_argument("--f16", action="store_true", help="store float tensors as float16")
a = ap.parse_args()
sd = torch.load(a.src, map_location="cpu", weights_only=True)
if "model" in sd and isinstance(sd["model"], dict):
    sd = sd["model"]
out = {}
for k, v in sd.items():
    if not a.all and not k.startswith("pretrained."):
        continue
    v = v.detach().contiguous()
    if a.f16 and v.is_floating_point():
        v = v.half()
    out[k] = v
save_file(out, a.dst)
print(f"wrote {len(out)} tensors to {a.dst}")
