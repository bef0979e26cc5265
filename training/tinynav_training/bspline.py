"""Clamped uniform cubic B-splines (the twin of src/geometry/bspline.rs) and the generator's
endpoint-pinned residual parameterisation.

Knots for n control points: [0,0,0,0,1,...,n-4,n-3,n-3,n-3,n-3]; S samples at u_k = (n-3)k/(S-1).
The trajectory is B @ P with B = basis_matrix(n, S) (rows sum to 1, B[0] = e_0, B[-1] = e_{n-1}).

Residual parameterisation (DESIGN.md §3.8): P_0 = origin and P_{n-1} = g_t are pinned; the n-2
interior points are the straight line from origin to g_t (at the Greville abscissae, i.e. uniform
speed) plus `scale * delta`,
with delta in roughly [-1, 1] (what the DDPM samples; clipped to ±1).
"""
import torch


def _cox_de_boor(i: int, p: int, u: float, knots, last: float, n: int) -> float:
    if p == 0:
        a, b = knots[i], knots[i + 1]
        inside = (a <= u < b) or (u == last and b == last and a < b)
        return 1.0 if inside and i < n else 0.0
    v = 0.0
    d1 = knots[i + p] - knots[i]
    if d1 > 0:
        v += (u - knots[i]) / d1 * _cox_de_boor(i, p - 1, u, knots, last, n)
    d2 = knots[i + p + 1] - knots[i + 1]
    if d2 > 0:
        v += (knots[i + p + 1] - u) / d2 * _cox_de_boor(i + 1, p - 1, u, knots, last, n)
    return v


def basis_matrix(n_ctrl: int = 8, n_samples: int = 32, dtype=torch.float32) -> torch.Tensor:
    """S x n basis matrix of the clamped uniform cubic B-spline."""
    if n_ctrl < 4 or n_samples < 2:
        raise ValueError("need n_ctrl >= 4 and n_samples >= 2")
    last = float(n_ctrl - 3)
    knots = [float(min(max(i - 3, 0), n_ctrl - 3)) for i in range(n_ctrl + 4)]
    rows = []
    for k in range(n_samples):
        u = last * k / (n_samples - 1)
        rows.append([_cox_de_boor(i, 3, u, knots, last, n_ctrl) for i in range(n_ctrl)])
    return torch.tensor(rows, dtype=torch.float64).to(dtype)


def greville(n_ctrl: int = 8) -> torch.Tensor:
    """Greville abscissae of the clamped cubic knots, as fractions in [0, 1]:
    xi_i = (t_{i+1} + t_{i+2} + t_{i+3}) / 3 / (n - 3); for 8 points (0, 1/3, 1, 2, 3, 4, 14/3, 5) / 5."""
    last = n_ctrl - 3
    knots = [min(max(i - 3, 0), last) for i in range(n_ctrl + 4)]
    return torch.tensor([(knots[i + 1] + knots[i + 2] + knots[i + 3]) / 3 / last for i in range(n_ctrl)],
                        dtype=torch.float64)


def straight_line_control_points(goal: torch.Tensor, n_ctrl: int = 8) -> torch.Tensor:
    """(..., 2) goals -> (..., n, 2) control points of the segment origin -> goal at the Greville
    abscissae: the spline is then the segment at uniform speed, so a straight path has residual 0."""
    t = greville(n_ctrl).to(dtype=goal.dtype, device=goal.device)
    return goal.unsqueeze(-2) * t.unsqueeze(-1)


def decode_residual(delta: torch.Tensor, goal: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """(..., n-2, 2) residuals + (..., 2) goals -> (..., n, 2) control points, ends pinned."""
    n = delta.shape[-2] + 2
    p = straight_line_control_points(goal, n).clone()
    p[..., 1:-1, :] = p[..., 1:-1, :] + scale * delta
    return p


def encode_residual(ctrl: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """Inverse of decode_residual for control points whose ends are origin and goal."""
    goal = ctrl[..., -1, :]
    line = straight_line_control_points(goal, ctrl.shape[-2])
    return (ctrl[..., 1:-1, :] - line[..., 1:-1, :]) / scale
