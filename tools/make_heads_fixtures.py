#!/usr/bin/env python3
"""Writes tests/fixtures/heads_random.{safetensors,json} (seeded random-init heads, exported with
tinynav_training.export) and tests/fixtures/heads_io.safetensors (inputs and outputs of each head);
and, when the shipped trained heads exist (weights/heads.{safetensors,json}), the same inputs through
them in tests/fixtures/heads_trained_io.safetensors.
Run: python3 tools/make_heads_fixtures.py   (needs the training package: pip install -e training)"""
import os

import torch
from safetensors.torch import save_file

from tinynav_training import TinyNavHeads
from tinynav_training.export import export, load

FIX = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures")
torch.manual_seed(20261212)
heads = TinyNavHeads().eval()
with torch.no_grad():  # random init is tiny for some layers; widen so every path matters
    for p in heads.parameters():
        p.add_(0.05 * torch.randn_like(p))
export(heads, os.path.join(FIX, "heads_random.safetensors"), os.path.join(FIX, "heads_random.json"))


def io_tensors(heads, seed):
    torch.manual_seed(seed)
    gh, gw = 9, 16
    t = {}
    with torch.no_grad():
        tokens = torch.randn(1, gh, gw, 384)
        goal_feat = torch.randn(1, 8)
        patch_feat = torch.randn(1, gh, gw, 4)
        t.update(tokens=tokens[0], goal_feat=goal_feat[0], patch_feat=patch_feat[0])
        t["egress.logits"] = heads.egress(tokens, goal_feat, patch_feat)[0]
        bev = (torch.rand(1, 3, 64, 64) < 0.2).float()
        t["bev"] = bev[0]
        outs = heads.navpred(bev)
        for k, (lg, hd) in enumerate(outs):
            t[f"navpred.{k}.logits"] = lg[0]
            t[f"navpred.{k}.heading"] = hd[0]
        post = torch.softmax(outs[-1][0].flatten(1), -1).view(1, 64, 64)
        t["posterior"] = post[0]
        code = heads.generator.encode_posterior(post)
        t["generator.code"] = code[0]
        delta = torch.randn(1, 16, 12)
        goal = torch.tensor([[3.5, -1.25]])
        vel = torch.tensor([[0.3, 0.1]])
        t.update(delta=delta[0], goal=goal[0], vel=vel[0])
        for step in (9, 0):
            t[f"generator.x0.t{step}"] = heads.generator(delta, torch.tensor([step]), code, goal, vel)[0]
    return t


save_file({k: v.contiguous() for k, v in io_tensors(heads, 20261213).items()}, os.path.join(FIX, "heads_io.safetensors"))
trained = os.path.join(os.path.dirname(__file__), "..", "weights", "heads")
if os.path.exists(trained + ".json"):
    th = load(trained + ".safetensors", trained + ".json").eval()
    save_file({k: v.contiguous() for k, v in io_tensors(th, 20261215).items()},
              os.path.join(FIX, "heads_trained_io.safetensors"))
    print("wrote trained-heads fixture")
print("wrote heads fixtures")
