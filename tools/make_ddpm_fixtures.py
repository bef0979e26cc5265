#!/usr/bin/env python3
"""Writes tests/fixtures/ddpm_diffusers.safetensors from diffusers' DDPMScheduler.

Config: num_train_timesteps=10, beta_schedule="squaredcos_cap_v2", prediction_type="sample",
clip_sample=True (range 1), variance_type="fixed_small", 10 inference steps ("leading").
Stored: `betas`, `alphas_cumprod`, `timesteps`, the 1000-step `betas_1000` and `alphas_cumprod_1000`, and for one random trajectory batch (16 x 12):
`x_init`, then per inference step i: `model.{i}` (the x0 prediction fed in), `noise.{i}` (the
variance noise diffusers would draw, injected by patching randn_tensor) and `prev.{i}` (the
scheduler's output, fed back as the next sample).
Run: python3 tools/make_ddpm_fixtures.py   (needs torch, diffusers, safetensors)
"""
import os

import torch
from diffusers import DDPMScheduler
import diffusers.schedulers.scheduling_ddpm as ddpm_mod
from safetensors.torch import save_file

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures", "ddpm_diffusers.safetensors")


def main():
    torch.manual_seed(20261212)
    s = DDPMScheduler(num_train_timesteps=10, beta_schedule="squaredcos_cap_v2", prediction_type="sample",
                      clip_sample=True, clip_sample_range=1.0, variance_type="fixed_small")
    s.set_timesteps(10)
    t = {"betas": s.betas.clone(), "alphas_cumprod": s.alphas_cumprod.clone(),
         "timesteps": s.timesteps.clone().to(torch.int32)}
    x = torch.randn(16, 12)
    t["x_init"] = x.clone()
    for i, ts in enumerate(s.timesteps):
        model = 1.5 * torch.randn(16, 12)  # beyond ±1 so clipping is exercised
        noise = torch.randn(16, 12)
        ddpm_mod.randn_tensor = lambda *a, _n=noise, **k: _n.clone()
        x = s.step(model, ts, x).prev_sample
        t[f"model.{i}"] = model
        t[f"noise.{i}"] = noise
        t[f"prev.{i}"] = x.clone()
    # The 1000-step schedule: torch's cumprod keeps a double running product (tinynav must too).
    big = DDPMScheduler(num_train_timesteps=1000, beta_schedule="squaredcos_cap_v2")
    t["betas_1000"] = big.betas.clone()
    t["alphas_cumprod_1000"] = big.alphas_cumprod.clone()
    save_file({k: v.contiguous() for k, v in t.items()}, OUT)
    print(f"wrote {OUT}: {len(t)} tensors; timesteps {s.timesteps.tolist()}")


if __name__ == "__main__":
    main()
