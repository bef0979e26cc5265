"""The three learned heads (DESIGN.md §1, §3). Built from ops the Rust/WGSL side implements:
Linear, Conv2d 3x3 (padding 1, stride 1 or 2) and depthwise 3x3, exact GELU, FiLM, bilinear x4
upsampling (align_corners=False), softmax over the grid, sinusoidal step embedding.

Parameter budget (printed by `count_parameters`): egress ~121.5k, navigation predictor ~131k,
generator ~331k; total ~0.58M.
"""
import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F


@dataclass
class HeadsConfig:
    token_dim: int = 384        # encoder width
    goal_features: int = 8      # see goal_features()
    patch_features: int = 4     # see patch_features()
    egress_width: int = 160
    egress_hidden: int = 64
    bev_size: int = 64          # BEV grid side (cells)
    np_width: int = 64          # navigation predictor state channels (at bev/4)
    np_steps: int = 4           # K recurrent refinements (shared weights)
    gen_ctrl: int = 8           # B-spline control points (2 pinned)
    gen_hidden: int = 256
    gen_post: int = 128         # posterior encoding width
    gen_cond: int = 64          # goal/velocity and step embedding widths
    step_embed: int = 32        # sinusoidal step features
    residual_scale: float = 1.0 # metres per unit of delta

    @property
    def delta_dim(self) -> int:
        return (self.gen_ctrl - 2) * 2


def goal_features(goal: torch.Tensor, half_fov: float) -> torch.Tensor:
    """(..., 2) robot-frame goal (m) -> (..., 8): x/10, y/10, d/10, cos b, sin b, in-FOV, log1p d, 1."""
    x, y = goal[..., 0], goal[..., 1]
    d = torch.sqrt(x * x + y * y).clamp(min=1e-6)
    b = torch.atan2(y, x)
    in_fov = (b.abs() <= half_fov).to(goal.dtype)
    one = torch.ones_like(x)
    return torch.stack([x / 10, y / 10, d / 10, torch.cos(b), torch.sin(b), in_fov, torch.log1p(d), one], -1)


def patch_features(bearings: torch.Tensor, goal_bearing: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Per patch: normalised centre (u, v) in [-1, 1] and cos/sin of (patch ray bearing - goal bearing).
    bearings: (gh, gw); goal_bearing: (B,); uv: (gh, gw, 2) -> (B, gh, gw, 4)."""
    diff = bearings.unsqueeze(0) - goal_bearing.view(-1, 1, 1)
    uvb = uv.unsqueeze(0).expand(diff.shape[0], -1, -1, -1)
    return torch.cat([uvb, torch.cos(diff).unsqueeze(-1), torch.sin(diff).unsqueeze(-1)], -1)


class EgressHead(nn.Module):
    """Patch tokens + goal -> one logit per patch (where the route leaves the visible floor)."""

    def __init__(self, c: HeadsConfig):
        super().__init__()
        w = c.egress_width
        self.token_proj = nn.Linear(c.token_dim, w)
        self.geo_proj = nn.Linear(c.patch_features, w)
        self.film1 = nn.Linear(c.goal_features, 64)
        self.film2 = nn.Linear(64, 2 * w)
        self.dw = nn.Conv2d(w, w, 3, padding=1, groups=w)
        self.pw = nn.Linear(w, w)
        self.head1 = nn.Linear(w, c.egress_hidden)
        self.head2 = nn.Linear(c.egress_hidden, 1)

    def forward(self, tokens, goal_feat, patch_feat):
        """tokens (B, gh, gw, D), goal_feat (B, 8), patch_feat (B, gh, gw, 4) -> logits (B, gh, gw)."""
        x = self.token_proj(tokens) + self.geo_proj(patch_feat)
        gamma, beta = self.film2(F.gelu(self.film1(goal_feat))).chunk(2, -1)
        x = x * (1 + gamma[:, None, None, :]) + beta[:, None, None, :]
        x = F.gelu(x)
        x = x + self.dw(x.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)
        x = F.gelu(self.pw(x))
        return self.head2(F.gelu(self.head1(x))).squeeze(-1)


def bev_coordinates(n: int, device=None) -> torch.Tensor:
    """(2, n, n) channels: forward (row 0 = far edge -> +1) and left (col 0 = left -> +1), in [-1, 1]."""
    r = 1 - (torch.arange(n, device=device) + 0.5) * 2 / n
    return torch.stack([r.view(n, 1).expand(n, n), r.view(1, n).expand(n, n)])


class NavPredictor(nn.Module):
    """BEV (occupied, observed-free, goal heat-map) + coordinates -> K posteriors (route logits over
    the grid and a heading 2-vector per cell), K recurrent refinements with shared weights."""

    def __init__(self, c: HeadsConfig):
        super().__init__()
        w = c.np_width
        self.steps = c.np_steps
        self.conv1 = nn.Conv2d(5, 32, 3, stride=2, padding=1)
        self.conv2 = nn.Conv2d(32, w, 3, stride=2, padding=1)
        self.ref_a = nn.Conv2d(2 * w + 1, w, 3, padding=1)
        self.ref_b = nn.Conv2d(w, w, 3, padding=1)
        self.out = nn.Conv2d(w, 3, 1)

    def forward(self, bev):
        """bev (B, 3, n, n) -> list of K (logits (B, n, n), heading (B, 2, n, n))."""
        b, _, n, _ = bev.shape
        x = torch.cat([bev, bev_coordinates(n, bev.device).expand(b, -1, -1, -1)], 1)
        f = F.gelu(self.conv2(F.gelu(self.conv1(x))))
        h = torch.zeros_like(f)
        prev = torch.zeros_like(f[:, :1])
        outs = []
        for _ in range(self.steps):
            h = h + self.ref_b(F.gelu(self.ref_a(torch.cat([f, h, prev], 1))))
            o = self.out(h)
            prev = o[:, :1]
            up = F.interpolate(o, scale_factor=4, mode="bilinear", align_corners=False)
            outs.append((up[:, 0], up[:, 1:]))
        return outs


def step_embedding(t: torch.Tensor, dim: int = 32) -> torch.Tensor:
    """Sinusoidal features of integer steps: [sin(t w_i), cos(t w_i)], w_i = 1000^(-i/(dim/2))."""
    half = dim // 2
    w = torch.exp(-math.log(1000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    a = t.float().unsqueeze(-1) * w
    return torch.cat([torch.sin(a), torch.cos(a)], -1)


class Generator(nn.Module):
    """x0-predicting denoiser of the B-spline residual delta, conditioned on the posterior P_K, the
    goal g_t, the velocity v_t and the step. It never sees an image."""

    def __init__(self, c: HeadsConfig):
        super().__init__()
        self.c = c
        self.post = nn.ModuleList([
            nn.Conv2d(1, 16, 3, stride=2, padding=1),
            nn.Conv2d(16, 32, 3, stride=2, padding=1),
            nn.Conv2d(32, 64, 3, stride=2, padding=1),
            nn.Conv2d(64, 64, 3, stride=2, padding=1),
        ])
        side = c.bev_size // 16
        self.post_fc = nn.Linear(64 * side * side, c.gen_post)
        self.cond = nn.Linear(4, c.gen_cond)
        self.step = nn.Linear(c.step_embed, c.gen_cond)
        self.fc1 = nn.Linear(c.delta_dim + c.gen_post + 2 * c.gen_cond, c.gen_hidden)
        self.fc2 = nn.Linear(c.gen_hidden, c.gen_hidden)
        self.fc3 = nn.Linear(c.gen_hidden, c.delta_dim)

    def encode_posterior(self, p):
        """p (B, n, n) probabilities -> (B, gen_post). P is read at the scale P * cells (mean 1):
        raw probabilities (~1/4096 per cell) would be drowned by the conv biases. (The Rust
        runtime folds this factor into post.0's weights at load.)"""
        x = p.unsqueeze(1) * (p.shape[-1] * p.shape[-2])
        for conv in self.post:
            x = F.gelu(conv(x))
        return self.post_fc(x.flatten(1))

    def forward(self, delta, t, post_code, goal, vel):
        """delta (B, N, 12), t (B,) int — or (B, N), a step per sample (training) —, post_code
        (B, gen_post), goal (B, 2), vel (B, 2) -> x0 (B, N, 12)."""
        b, n = delta.shape[:2]
        c = self.cond(torch.cat([goal / 10, vel], -1))
        if t.dim() == 2:
            s = self.step(step_embedding(t.reshape(-1), self.c.step_embed)).view(b, n, -1)
            ctx = torch.cat([torch.cat([post_code, c], -1).unsqueeze(1).expand(-1, n, -1), s], -1)
        else:
            s = self.step(step_embedding(t, self.c.step_embed))
            ctx = torch.cat([post_code, c, s], -1).unsqueeze(1).expand(-1, n, -1)
        h = F.gelu(self.fc1(torch.cat([delta, ctx], -1)))
        h = F.gelu(self.fc2(h))
        return self.fc3(h)


class TinyNavHeads(nn.Module):
    def __init__(self, c: HeadsConfig | None = None):
        super().__init__()
        self.config = c or HeadsConfig()
        self.egress = EgressHead(self.config)
        self.navpred = NavPredictor(self.config)
        self.generator = Generator(self.config)

    def config_dict(self):
        return asdict(self.config)


def count_parameters(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters() if p.requires_grad)


if __name__ == "__main__":
    heads = TinyNavHeads()
    for name in ("egress", "navpred", "generator"):
        print(f"{name}: {count_parameters(getattr(heads, name)):,}")
    print(f"total trainable: {count_parameters(heads):,}")
