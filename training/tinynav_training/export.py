"""Export the heads to one safetensors file + a JSON config (the layout the Rust runtime will load).

Tensor names are the module state_dict keys under `egress.`, `navpred.`, `generator.` (PyTorch
layouts: Linear `out x in`, Conv2d `out x in x kh x kw`). The JSON holds the HeadsConfig, the
parameter counts, the camera/grid/diffusion settings and the encoder identity, so that a mismatch is
a clear error at load time rather than a silent wrong answer.
"""
import json

import torch
from safetensors.torch import load_file, save_file

from .modules import HeadsConfig, TinyNavHeads, count_parameters

FORMAT = "tinynav-heads/1"


def default_metadata():
    return {
        "camera": {"width": 640, "height": 360, "hfov_deg": 67.8, "height_m": 0.45, "pitch": 0.0},
        "grid": {"rows": 64, "cols": 64, "resolution": 0.1, "x_min": 0.0, "y_min": -3.2},
        "diffusion": {"train_steps": 10, "inference_steps": 10, "beta_schedule": "squaredcos_cap_v2",
                      "prediction_type": "sample", "clip_sample": 1.0, "variance_type": "fixed_small",
                      "candidates": 16},
        "encoder": {"name": "depth-anything-v2-small (dinov2 vits14)", "dim": 384, "standin": True},
    }


def export(heads: TinyNavHeads, weights_path: str, config_path: str, metadata: dict | None = None):
    tensors = {k: v.detach().contiguous().float() for k, v in heads.state_dict().items()}
    save_file(tensors, weights_path, metadata={"format": FORMAT})
    cfg = {
        "format": FORMAT,
        "heads": heads.config_dict(),
        "parameters": {
            "egress": count_parameters(heads.egress),
            "navpred": count_parameters(heads.navpred),
            "generator": count_parameters(heads.generator),
            "total": count_parameters(heads),
        },
        "tensors": {k: list(v.shape) for k, v in tensors.items()},
        **(metadata or default_metadata()),
    }
    with open(config_path, "w") as f:
        json.dump(cfg, f, indent=2, sort_keys=True)
    return cfg


def load(weights_path: str, config_path: str) -> TinyNavHeads:
    with open(config_path) as f:
        cfg = json.load(f)
    if cfg.get("format") != FORMAT:
        raise ValueError(f"{config_path}: format {cfg.get('format')!r}, expected {FORMAT!r}")
    heads = TinyNavHeads(HeadsConfig(**cfg["heads"]))
    state = load_file(weights_path)
    missing = set(heads.state_dict()) - set(state)
    if missing:
        raise ValueError(f"{weights_path}: missing tensors {sorted(missing)[:5]}")
    for k, v in heads.state_dict().items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise ValueError(f"{weights_path}: {k} has shape {tuple(state[k].shape)}, expected {tuple(v.shape)}")
    heads.load_state_dict(state)
    return heads


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="export random-init (seeded) heads")
    ap.add_argument("--weights", default="heads.safetensors")
    ap.add_argument("--config", default="heads.json")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    cfg = export(TinyNavHeads(), a.weights, a.config)
    print(f"wrote {a.weights} and {a.config}: {cfg['parameters']}")
