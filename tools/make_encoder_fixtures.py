#!/usr/bin/env python3
"""Writes tests/fixtures/encoder_small{,_weights}.safetensors from transformers' Dinov2Model
(offline, random init).

Reduced config (hidden 64, 2 layers, 2 heads, mlp ratio 4, patch 14, pretrained grid 7x7) so the
fixture stays small; every parameter (LayerScale, cls token, position embeddings included) is drawn
at random so nothing is trivially 0 or 1. Contents:
- encoder_small_weights.safetensors: the model's state dict in the bare Dinov2Model layout of the
  published checkpoints (`attention.attention.{query,key,value}`, `attention.output.dense`; f32).
encoder_small.safetensors:
- `image`: a u8 RGB image, 61x93 (H x W x 3).
- `pixels.HxW`: torch's preprocessing of it: F.interpolate(bilinear, antialias=True,
  align_corners=False) to HxW, /255, ImageNet mean/std (C x H x W).
- `tokens.HxW.original`: final-norm patch tokens (grid_h*grid_w x 64) with the original DINOv2 /
  Depth Anything position-embedding recipe (scale_factor with the +0.1 offset).
- `tokens.HxW.hf`: the same with transformers' own recipe (size=(H//14, W//14), no offset).
- `taps.HxW.original`: final-norm patch tokens after each block (layers x tokens x 64).
Sizes: 56x84 (4x6 grid, non-square) and 98x70 (7x5).

Run: python3 tools/make_encoder_fixtures.py   (needs torch, transformers, safetensors)
"""
import os

import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from transformers import Dinov2Config, Dinov2Model
from transformers.models.dinov2 import modeling_dinov2

FIX = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures")
OUT = os.path.join(FIX, "encoder_small.safetensors")
WEIGHTS = os.path.join(FIX, "encoder_small_weights.safetensors")
MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
SIZES = [(56, 84), (98, 70)]


def original_interpolate(self, embeddings, height, width):
    """DINOv2 / Depth Anything V2: scale_factor = (h0/sqrt_N, w0/sqrt_N) with h0 = H//14 + 0.1."""
    num_patches = embeddings.shape[1] - 1
    num_positions = self.position_embeddings.shape[1] - 1
    n = int(num_positions**0.5)
    h0, w0 = height // 14, width // 14
    if num_patches == num_positions and h0 == w0:
        return self.position_embeddings
    cls = self.position_embeddings[:, :1]
    grid = self.position_embeddings[:, 1:].reshape(1, n, n, -1).permute(0, 3, 1, 2)
    grid = F.interpolate(
        grid.float(),
        scale_factor=((h0 + 0.1) / n, (w0 + 0.1) / n),
        mode="bicubic",
        align_corners=False,
        antialias=False,
    )
    assert grid.shape[-2:] == (h0, w0)
    grid = grid.permute(0, 2, 3, 1).reshape(1, -1, grid.shape[1])
    return torch.cat((cls, grid), dim=1)


def main():
    torch.manual_seed(20261212)
    cfg = Dinov2Config(
        hidden_size=64, num_hidden_layers=2, num_attention_heads=2, mlp_ratio=4, hidden_act="gelu",
        layer_norm_eps=1e-6, image_size=98, patch_size=14, qkv_bias=True, layerscale_value=1.0,
        drop_path_rate=0.0, use_swiglu_ffn=False,
    )
    model = Dinov2Model(cfg).eval()
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "layer_scale" in name:
                p.copy_(torch.rand_like(p) + 0.5)
            elif name.endswith("weight") and "norm" in name:
                p.copy_(1.0 + 0.2 * torch.randn_like(p))
            else:
                p.copy_(0.1 * torch.randn_like(p))
    # Store the names of the published checkpoints (transformers 4 / Depth-Anything-V2-Small-hf);
    # transformers 5 renamed the attention projections internally (q_proj, ..., o_proj).
    rename = {
        "attention.q_proj.": "attention.attention.query.",
        "attention.k_proj.": "attention.attention.key.",
        "attention.v_proj.": "attention.attention.value.",
        "attention.o_proj.": "attention.output.dense.",
    }
    weights = {}
    for k, v in model.state_dict().items():
        for a, b in rename.items():
            k = k.replace(a, b)
        weights[k] = v.contiguous()
    t = {}
    img = torch.randint(0, 256, (61, 93, 3), dtype=torch.uint8)
    t["image"] = img
    stock = modeling_dinov2.Dinov2Embeddings.interpolate_pos_encoding
    for h, w in SIZES:
        x = F.interpolate(img.permute(2, 0, 1)[None].float(), size=(h, w), mode="bilinear",
                          antialias=True, align_corners=False)[0]
        x = (x / 255.0 - MEAN) / STD
        key = f"{h}x{w}"
        t[f"pixels.{key}"] = x.contiguous()
        with torch.no_grad():
            modeling_dinov2.Dinov2Embeddings.interpolate_pos_encoding = stock
            hf = model(pixel_values=x[None]).last_hidden_state[0, 1:]
            modeling_dinov2.Dinov2Embeddings.interpolate_pos_encoding = original_interpolate
            out = model(pixel_values=x[None], output_hidden_states=True)
            orig = out.last_hidden_state[0, 1:]
            taps = torch.stack([model.layernorm(hs[0])[1:] for hs in out.hidden_states[1:]])
        modeling_dinov2.Dinov2Embeddings.interpolate_pos_encoding = stock
        t[f"tokens.{key}.original"] = orig.contiguous()
        t[f"tokens.{key}.hf"] = hf.contiguous()
        t[f"taps.{key}.original"] = taps.contiguous()
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    save_file(t, OUT)
    save_file(weights, WEIGHTS)
    print(f"wrote {OUT}: {len(t)} tensors, {sum(p.numel() for p in model.parameters())} params")


if __name__ == "__main__":
    main()
