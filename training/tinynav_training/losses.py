"""The paper's losses (PAPER.tex, Method) and the geometry they need, on tinynav's BEV grid.

Grid convention (the runtime's, DESIGN.md §2): 64×64 cells of 0.1 m over robot-frame x ∈ [0, 6.4),
y ∈ [-3.2, 3.2); row 0 = far edge (x max), column 0 = left edge (y max). Heading channels of the
navigation predictor are a 2-vector per cell in the **robot frame**: channel 0 = forward (x),
channel 1 = left (y); the loss compares directions only (cosine similarity).
"""
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .bspline import basis_matrix, greville


@dataclass
class Grid:
    rows: int = 64
    cols: int = 64
    res: float = 0.1
    x_min: float = 0.0
    y_min: float = -3.2

    @property
    def x_max(self):
        return self.x_min + self.rows * self.res

    @property
    def y_max(self):
        return self.y_min + self.cols * self.res

    def to_cell(self, p):
        """(..., 2) robot-frame points -> (..., 2) fractional (row, col) of cell centres."""
        r = (self.x_max - p[..., 0]) / self.res - 0.5
        c = (self.y_max - p[..., 1]) / self.res - 0.5
        return torch.stack([r, c], -1)

    def centres(self, device=None):
        """(rows*cols, 2) robot-frame cell centres, row-major."""
        r = torch.arange(self.rows, device=device, dtype=torch.float32)
        c = torch.arange(self.cols, device=device, dtype=torch.float32)
        x = self.x_max - (r + 0.5) * self.res
        y = self.y_max - (c + 0.5) * self.res
        return torch.stack([x.view(-1, 1).expand(-1, self.cols), y.view(1, -1).expand(self.rows, -1)], -1).view(-1, 2)


def resample(path, n):
    """(B, P, 2) polylines (equal lengths, padded paths have repeated ends) -> (B, n, 2) points
    evenly spaced by arc length."""
    seg = (path[:, 1:] - path[:, :-1]).norm(dim=-1)
    s = torch.cat([torch.zeros_like(seg[:, :1]), seg.cumsum(1)], 1)
    total = s[:, -1:].clamp(min=1e-6)
    q = torch.linspace(0, 1, n, device=path.device).view(1, n) * total
    idx = torch.searchsorted(s.contiguous(), q.contiguous(), right=True).clamp(1, path.shape[1] - 1)
    s0 = torch.gather(s, 1, idx - 1)
    s1 = torch.gather(s, 1, idx)
    a = ((q - s0) / (s1 - s0).clamp(min=1e-9)).clamp(0, 1).unsqueeze(-1)
    p0 = torch.gather(path, 1, (idx - 1).unsqueeze(-1).expand(-1, -1, 2))
    p1 = torch.gather(path, 1, idx.unsqueeze(-1).expand(-1, -1, 2))
    return p0 + a * (p1 - p0)


def annealed_routes(tau_prior, tau_gt, k_steps):
    """tau_k = (1 - k/K) tau_prior + (k/K) tau_gt for k = 1..K (both (B, n, 2), same n)."""
    return [(1 - k / k_steps) * tau_prior + (k / k_steps) * tau_gt for k in range(1, k_steps + 1)]


def _blur_kernel(sigma_cells, device):
    r = max(1, int(math.ceil(2.5 * sigma_cells)))
    x = torch.arange(-r, r + 1, device=device, dtype=torch.float32)
    g = torch.exp(-x * x / (2 * sigma_cells * sigma_cells))
    g = g / g.sum()
    return g, r


def raster(tau, grid: Grid, samples: int = 96, sigma_cells: float = 1.0):
    """Soft occupancy target of routes: `samples` points along each (B, n, 2) route splatted
    bilinearly into the grid, blurred with a Gaussian of `sigma_cells`, normalised to sum 1 over
    the cells. Routes entirely outside the grid give the uniform map. -> (B, rows, cols)."""
    b = tau.shape[0]
    pts = resample(tau, samples)
    rc = grid.to_cell(pts)
    r0 = rc[..., 0].floor()
    c0 = rc[..., 1].floor()
    fr = rc[..., 0] - r0
    fc = rc[..., 1] - c0
    out = torch.zeros(b, grid.rows * grid.cols, device=tau.device)
    for dr, dc, w in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        r = (r0 + dr).long()
        c = (c0 + dc).long()
        ok = (r >= 0) & (r < grid.rows) & (c >= 0) & (c < grid.cols)
        idx = (r.clamp(0, grid.rows - 1) * grid.cols + c.clamp(0, grid.cols - 1))
        out.scatter_add_(1, idx, w * ok)
    img = out.view(b, 1, grid.rows, grid.cols)
    if sigma_cells > 0:
        g, r = _blur_kernel(sigma_cells, tau.device)
        img = F.conv2d(F.pad(img, (r, r, 0, 0)), g.view(1, 1, 1, -1))
        img = F.conv2d(F.pad(img, (0, 0, r, r)), g.view(1, 1, -1, 1))
    img = img.view(b, -1)
    tot = img.sum(1, keepdim=True)
    uniform = torch.full_like(img, 1.0 / img.shape[1])
    img = torch.where(tot > 1e-8, img / tot.clamp(min=1e-12), uniform)
    return img.view(b, grid.rows, grid.cols)


def tangent_targets(tau, grid: Grid, samples: int = 96):
    """Per cell, the unit tangent of the route at its nearest point: (B, 2, rows, cols) in the
    robot frame (x forward, y left). `tau` (B, n, 2) is one route per frame, or (B, M, n, 2)
    several (the nearest point over all of them)."""
    if tau.dim() == 3:
        tau = tau.unsqueeze(1)
    b, m = tau.shape[:2]
    pts = resample(tau.reshape(b * m, -1, 2), samples)
    tan = torch.zeros_like(pts)
    tan[:, 1:-1] = pts[:, 2:] - pts[:, :-2]
    tan[:, 0] = pts[:, 1] - pts[:, 0]
    tan[:, -1] = pts[:, -1] - pts[:, -2]
    tan = tan / tan.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    pts, tan = pts.reshape(b, m * samples, 2), tan.reshape(b, m * samples, 2)
    cells = grid.centres(tau.device)
    d = torch.cdist(cells.unsqueeze(0).expand(b, -1, -1), pts)
    nearest = d.argmin(-1)
    t = torch.gather(tan, 1, nearest.unsqueeze(-1).expand(-1, -1, 2))
    return t.permute(0, 2, 1).reshape(b, 2, grid.rows, grid.cols)


def mixture_raster(taus, weights, grid: Grid, **kw):
    """T = sum_m w_m raster(tau_m): the route target of several routes per frame. taus (B, M, n, 2),
    weights (B, M) summing to 1 per frame. -> (B, rows, cols) summing to 1."""
    b, m = taus.shape[:2]
    r = raster(taus.reshape(b * m, *taus.shape[2:]), grid, **kw).view(b, m, grid.rows, grid.cols)
    return (r * weights.view(b, m, 1, 1)).sum(1)


def route_loss(logits, heading, target, theta_star, lambda_theta):
    """One refinement step: H(T, P) + lambda_theta <T, 1 - cossim(theta_hat, theta*)>.
    logits (B, n, n), heading (B, 2, n, n), target (B, n, n) summing to 1, theta_star (B, 2, n, n)."""
    b = logits.shape[0]
    logp = F.log_softmax(logits.reshape(b, -1), -1)
    t = target.reshape(b, -1)
    ce = -(t * logp).sum(-1)
    cos = F.cosine_similarity(heading, theta_star, dim=1, eps=1e-6).reshape(b, -1)
    head = (t * (1 - cos)).sum(-1)
    return ce + lambda_theta * head


def collision_mass(logits, occupied):
    """Omega(P) = posterior mass on occupied cells. logits (B, n, n), occupied (B, n, n) 0/1."""
    b = logits.shape[0]
    p = torch.softmax(logits.reshape(b, -1), -1)
    return (p * occupied.reshape(b, -1)).sum(-1)


def bilinear_lookup(costmap, pts, grid: Grid):
    """Differentiable bilinear C(x) at robot-frame points (B, S, 2) of costmaps (B, rows, cols)
    (row 0 = far, column 0 = left; border values outside). -> (B, S)."""
    rc = grid.to_cell(pts)
    # grid_sample: x indexes columns, y rows, in [-1, 1] with align_corners=False.
    gx = (rc[..., 1] + 0.5) / grid.cols * 2 - 1
    gy = (rc[..., 0] + 0.5) / grid.rows * 2 - 1
    g = torch.stack([gx, gy], -1).unsqueeze(1)
    v = F.grid_sample(costmap.unsqueeze(1), g, mode="bilinear", padding_mode="border", align_corners=False)
    return v[:, 0, 0]


def coll(costmap, ctrl, grid: Grid, basis):
    """coll(C, tau) = mean of C over the curve's samples. ctrl (B, M, 8, 2) control points,
    basis (S, 8). -> (B, M)."""
    b, m = ctrl.shape[:2]
    pts = torch.einsum("sk,bmkd->bmsd", basis, ctrl)
    v = bilinear_lookup(costmap.repeat_interleave(m, 0), pts.reshape(b * m, -1, 2), grid)
    return v.view(b, m, -1).mean(-1)


def fit_pinned_residual(path, goal, n_ctrl=8, scale=1.0):
    """Least-squares fit of the endpoint-pinned residual B-spline to paths: control points
    P_0 = 0, P_{n-1} = goal, interior = Greville line + scale * delta, minimising
    sum_s |B(u_s) P - path(u_s)|^2 with u_s by arc length. path (B, S, 2) evenly spaced by arc
    length from the origin to (about) the goal; goal (B, 2). -> delta (B, n-2, 2)."""
    s = path.shape[1]
    basis = basis_matrix(n_ctrl, s, dtype=torch.float64).to(path.device)
    a = basis[:, 1:-1]                                   # (S, n-2)
    rhs = path.double() - basis[:, -1:].unsqueeze(0) * goal.double().unsqueeze(1)
    sol = torch.linalg.lstsq(a.unsqueeze(0).expand(path.shape[0], -1, -1), rhs).solution  # (B, n-2, 2)
    line = greville(n_ctrl).to(path.device)[1:-1].view(1, -1, 1) * goal.double().unsqueeze(1)
    return ((sol - line) / scale).float()


def resample_np(path, n):
    """NumPy twin of `resample` for one (P, 2) polyline -> (n, 2)."""
    import numpy as np
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.linspace(0.0, max(s[-1], 1e-6), n)
    return np.stack([np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1])], -1)


def pinned_fit_matrix(n_ctrl=8, samples=32):
    """(pinv of the interior basis columns (n-2, S), last basis column (S,), interior Greville
    fractions (n-2,)) for `fit_pinned_residual_np`: the least-squares fit is one matrix product."""
    import numpy as np
    b = basis_matrix(n_ctrl, samples, dtype=torch.float64).numpy()
    return np.linalg.pinv(b[:, 1:-1]), b[:, -1].copy(), greville(n_ctrl).numpy()[1:-1]


def fit_pinned_residual_np(pts, goal, fit, scale=1.0):
    """NumPy twin of `fit_pinned_residual` for one path (S, 2) evenly spaced by arc length, with
    `fit = pinned_fit_matrix(8, S)`. -> delta (n-2, 2)."""
    import numpy as np
    pinv, last, gre = fit
    goal = np.asarray(goal, np.float64)
    x = pinv @ (pts - last[:, None] * goal[None, :])
    return ((x - gre[:, None] * goal[None, :]) / scale).astype(np.float32)
