import json
import os

import pytest
import torch

from tinynav_training import (DdpmSchedule, HeadsConfig, TinyNavHeads, basis_matrix, count_parameters,
                              decode_residual)
from tinynav_training.bspline import encode_residual
from tinynav_training.export import export, load
from tinynav_training.modules import goal_features, patch_features, step_embedding

FIX = os.path.join(os.path.dirname(__file__), "..", "..", "tests", "fixtures")


def test_parameter_budget():
    h = TinyNavHeads()
    total = count_parameters(h)
    print("trainable", total, "egress", count_parameters(h.egress))
    assert abs(total - 580_000) <= 58_000
    assert abs(count_parameters(h.egress) - 123_000) <= 12_300
    assert abs(count_parameters(h.navpred) + count_parameters(h.generator) - 460_000) <= 46_000


def test_forward_shapes():
    torch.manual_seed(0)
    h = TinyNavHeads()
    b, gh, gw = 2, 9, 16
    goal = torch.tensor([[3.0, 1.0], [-1.0, 0.5]])
    gf = goal_features(goal, 0.59)
    assert gf.shape == (2, 8) and gf[1, 5] == 0 and gf[0, 5] == 1
    bear = torch.linspace(0.5, -0.5, gw).expand(gh, gw)
    uv = torch.stack(torch.meshgrid(torch.linspace(-1, 1, gh), torch.linspace(-1, 1, gw), indexing="ij"), -1)
    pf = patch_features(bear, torch.atan2(goal[:, 1], goal[:, 0]), uv)
    logits = h.egress(torch.randn(b, gh, gw, 384), gf, pf)
    assert logits.shape == (b, gh, gw)
    outs = h.navpred(torch.rand(b, 3, 64, 64))
    assert len(outs) == 4 and outs[-1][0].shape == (b, 64, 64) and outs[-1][1].shape == (b, 2, 64, 64)
    post = torch.softmax(outs[-1][0].flatten(1), -1).view(b, 64, 64)
    code = h.generator.encode_posterior(post)
    x0 = h.generator(torch.randn(b, 16, 12), torch.tensor([9, 3]), code, goal, torch.zeros(b, 2))
    assert x0.shape == (b, 16, 12)
    assert step_embedding(torch.tensor([0, 9])).shape == (2, 32)


def test_bspline_matches_scipy_fixture_and_pins_ends():
    from safetensors.torch import load_file

    t = load_file(os.path.join(FIX, "geometry_scipy.safetensors"))
    for name, (n, s) in {"n8s32": (8, 32), "n5s9": (5, 9), "n13s17": (13, 17)}.items():
        b = basis_matrix(n, s, torch.float64)
        assert torch.allclose(b.sum(1), torch.ones(s, dtype=torch.float64))
        got = b @ t[f"bspline.{name}.ctrl"].double()
        assert torch.allclose(got, t[f"bspline.{name}.samples"].double(), atol=2e-5)
    goal = torch.tensor([[4.0, -1.0]])
    delta = torch.randn(1, 6, 2)
    ctrl = decode_residual(delta, goal, 0.7)
    assert torch.equal(ctrl[0, 0], torch.zeros(2)) and torch.equal(ctrl[0, -1], goal[0])
    assert torch.allclose(encode_residual(ctrl, 0.7), delta, atol=1e-6)
    traj = basis_matrix() @ ctrl[0]
    assert torch.allclose(traj[0], torch.zeros(2)) and torch.allclose(traj[-1], goal[0], atol=1e-6)


def test_ddpm_matches_diffusers_fixture():
    from safetensors.torch import load_file

    t = load_file(os.path.join(FIX, "ddpm_diffusers.safetensors"))
    s = DdpmSchedule()
    assert torch.allclose(s.betas, t["betas"], atol=1e-8)
    assert torch.allclose(s.alphas_cumprod, t["alphas_cumprod"], atol=1e-7)
    assert s.timesteps == t["timesteps"].tolist()
    x = t["x_init"]
    for i, ts in enumerate(s.timesteps):
        x = s.step(t[f"model.{i}"], ts, x, t[f"noise.{i}"])
        assert torch.allclose(x, t[f"prev.{i}"], atol=1e-5)
        x = t[f"prev.{i}"]


def test_ddpm_matches_diffusers_live():
    diffusers = pytest.importorskip("diffusers")
    d = diffusers.DDPMScheduler(num_train_timesteps=10, beta_schedule="squaredcos_cap_v2",
                                prediction_type="sample", clip_sample=True, variance_type="fixed_small")
    d.set_timesteps(10)
    s = DdpmSchedule()
    assert torch.allclose(d.alphas_cumprod, s.alphas_cumprod)
    assert d.timesteps.tolist() == s.timesteps


def test_export_round_trip(tmp_path):
    torch.manual_seed(1)
    h = TinyNavHeads()
    w, c = tmp_path / "h.safetensors", tmp_path / "h.json"
    cfg = export(h, str(w), str(c))
    assert cfg["parameters"]["total"] == count_parameters(h)
    h2 = load(str(w), str(c))
    x = torch.rand(1, 3, 64, 64)
    assert torch.equal(h.navpred(x)[-1][0], h2.navpred(x)[-1][0])
    bad = json.load(open(c))
    bad["heads"]["np_width"] = 32
    json.dump(bad, open(c, "w"))
    with pytest.raises((ValueError, RuntimeError)):
        load(str(w), str(c))
    assert HeadsConfig().delta_dim == 12
