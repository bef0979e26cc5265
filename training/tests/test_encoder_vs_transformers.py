"""Full-size ViT-S: the Rust encoder (`tinynav encode`, CPU backend) against transformers'
Dinov2Model on the same stand-in weights and image, at the default 224x126 input."""
import os
import subprocess

import numpy as np
import torch
from safetensors.torch import load_file

from tinynav_training.dinov2_ref import preprocess, vits_model

ROOT = os.path.join(os.path.dirname(__file__), "..", "..")


def tinynav(*args):
    subprocess.run(["cargo", "run", "-q", "--bin", "tinynav", "--", *args], cwd=ROOT, check=True)


def test_rust_encoder_matches_transformers_full_size(tmp_path):
    from PIL import Image

    w, img, out = tmp_path / "w.safetensors", tmp_path / "i.png", tmp_path / "f.safetensors"
    rng = np.random.default_rng(5)
    rgb = (rng.random((180, 320, 3)) * 255).astype(np.uint8)
    Image.fromarray(rgb).save(img)
    tinynav("standin", "--out", str(w), "--seed", "11")
    tinynav("encode", "--backend", "cpu", "--size", "224x126", "--weights", str(w), "--image", str(img),
            "--out", str(out))
    ours = load_file(str(out))["tokens"].reshape(-1, 384)
    model = vits_model(str(w))
    with torch.inference_mode():
        ref = model(pixel_values=preprocess(torch.from_numpy(rgb), 126, 224)[None]).last_hidden_state[0, 1:]
    err = (ours - ref).abs().max() / ref.abs().max().clamp(min=1.0)
    print("full ViT-S, Rust CPU vs transformers: rel err", float(err))
    assert err <= 1e-4
