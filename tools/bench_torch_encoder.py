#!/usr/bin/env python3
"""Median eager time (ms) of transformers' Dinov2Model ViT-S/14 (random init) on 1x3xHxW, in fp32
or with the model and input in bf16 (oneDNN runs bf16 matmuls on AMX where the CPU has it).
Usage: bench_torch_encoder.py H W [reps] [fp32|bf16|both]. Prints one number, or with `both`
the fp32 and the bf16 medians on one line (benches/encoder.rs)."""
import sys
import time

import torch
from transformers import Dinov2Config, Dinov2Model

h, w = int(sys.argv[1]), int(sys.argv[2])
reps = int(sys.argv[3]) if len(sys.argv) > 3 else 7
modes = {"fp32": ["fp32"], "bf16": ["bf16"], "both": ["fp32", "bf16"]}[sys.argv[4] if len(sys.argv) > 4 else "fp32"]
cfg = Dinov2Config(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, mlp_ratio=4, image_size=518,
                   patch_size=14, layerscale_value=1.0, layer_norm_eps=1e-6)


def median_ms(dtype):
    model = Dinov2Model(cfg).eval().to(dtype)
    x = torch.randn(1, 3, h, w, dtype=dtype)
    with torch.inference_mode():
        for _ in range(2):
            model(pixel_values=x)
        ts = []
        for _ in range(reps):
            t = time.perf_counter()
            model(pixel_values=x)
            ts.append((time.perf_counter() - t) * 1e3)
    return sorted(ts)[len(ts) // 2]


dtypes = {"fp32": torch.float32, "bf16": torch.bfloat16}
print(" ".join(f"{median_ms(dtypes[m]):.2f}" for m in modes))
