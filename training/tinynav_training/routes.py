"""Several routes where the world has several ways (DESIGN.md §7, "Multimodality is the point").

Two jobs, both on the 64×64 BEV grid (row 0 = far, column 0 = left) with SciPy's Dijkstra over the
8-connected cells (NumPy/SciPy only: the posterior-target workers are forked processes):

* **Route labels** (`route_set`): the distinct routes from the robot to a local goal on the *true*
  map (the dataset's `true_clearance`), every one within `stretch` × the shortest. Alternatives are
  via-cell routes (shortest robot → w plus shortest w → goal), taken in order of their length and
  kept when an obstacle lies between them and every route already kept (a different way around,
  not a wiggle in open floor). The shortest comes first: the ground-truth route of the GT ablation.
* **Posterior targets** (`posterior_modes`): paths through the trained navigation predictor's
  posterior, grouped into modes, and `n` targets drawn with each mode's share of the posterior
  mass, so a two-peaked P gives targets on both sides in proportion.
"""
import math

import numpy as np

from .losses import resample_np as resample  # (P, 2) polyline -> (n, 2) points even in arc length

_GRAPHS = {}


def grid_graph(rows, cols):
    """8-neighbour edges (src, dst, length in cells) sorted by src, and the CSR row pointers."""
    key = (rows, cols)
    if key not in _GRAPHS:
        src, dst, ln = [], [], []
        for r in range(rows):
            for c in range(cols):
                for dr in (-1, 0, 1):
                    for dc in (-1, 0, 1):
                        if dr == 0 and dc == 0:
                            continue
                        rr, cc = r + dr, c + dc
                        if 0 <= rr < rows and 0 <= cc < cols:
                            src.append(r * cols + c)
                            dst.append(rr * cols + cc)
                            ln.append(math.hypot(dr, dc))
        src, dst, ln = np.array(src), np.array(dst), np.array(ln)
        _GRAPHS[key] = (src, dst, ln, np.searchsorted(src, np.arange(rows * cols + 1)))
    return _GRAPHS[key]


def cell_index(p, grid):
    """Robot-frame point -> flat cell index (clamped into the grid)."""
    r = int(min(max((grid.x_max - p[0]) / grid.res, 0), grid.rows - 1))
    c = int(min(max((grid.y_max - p[1]) / grid.res, 0), grid.cols - 1))
    return r * grid.cols + c


def centres(grid):
    """(rows*cols, 2) robot-frame cell centres, row-major (NumPy twin of Grid.centres)."""
    r, c = np.meshgrid(np.arange(grid.rows), np.arange(grid.cols), indexing="ij")
    return np.stack([grid.x_max - (r.ravel() + 0.5) * grid.res, grid.y_max - (c.ravel() + 0.5) * grid.res], -1)


def shortest(cost, grid, sources):
    """Dijkstra over cells whose per-cell cost factor is `cost` (flat, +inf = blocked): edge
    weight = length (cells) × mean of its two cells' factors. -> (dist, pred) per source."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    src, dst, ln, indptr = grid_graph(grid.rows, grid.cols)
    w = ln * 0.5 * (cost[src] + cost[dst])
    ok = np.isfinite(w)
    # Blocked edges get a weight no path takes (CSR keeps the sparsity pattern; scipy drops
    # explicit zeros only).
    w = np.where(ok, w, 1e12)
    g = csr_matrix((w, dst, indptr), shape=(grid.rows * grid.cols,) * 2)
    d, pred = dijkstra(g, directed=True, indices=sources, return_predecessors=True)
    d = np.where(d >= 1e11, np.inf, d)
    return d, pred


def trace(pred, src, dst):
    """Cells from `src` to `dst` following predecessors of a Dijkstra rooted at `src`."""
    cells = [dst]
    while cells[-1] != src:
        p = pred[cells[-1]]
        if p < 0 or len(cells) > pred.shape[0]:
            return None
        cells.append(p)
    return cells[::-1]


def clearance_cost(clear, inflate, radius, weight=1.0, decay=0.25, penalty=20.0):
    """Per-cell cost factor on the true clearance (m): 1 + weight·exp(−(c − inflate)/decay) (the
    simulator's reference-route cost, with a shorter reach); cells closer than `inflate` cost `penalty` more (passable, so a
    robot standing near a wall still has routes), cells closer than half the radius are blocked."""
    c = clear.astype(np.float64).ravel()
    f = 1.0 + weight * np.exp(-np.maximum(c - inflate, 0.0) / decay)
    f = np.where(c < inflate, f + penalty, f)
    return np.where(c < 0.5 * radius, np.inf, f)


def _polyline(cells, pts, g_t):
    p = pts[np.asarray(cells)].copy()
    p[0] = 0.0
    return np.concatenate([p, np.asarray(g_t, np.float64).reshape(1, 2)])


def _inside(poly, q):
    """Even-odd test of points q (M, 2) against a closed polygon (P, 2)."""
    x, y = q[:, 0:1], q[:, 1:2]
    a, b = poly, np.roll(poly, -1, 0)
    cross = ((a[:, 1] > y) != (b[:, 1] > y))
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (cross & (x < xi)).sum(1) % 2 == 1


def separated(a, b, obstacle_pts):
    """True when an obstacle point lies in the region between polylines a and b (both from the
    origin to the goal): the two go round it on different sides."""
    if len(obstacle_pts) == 0:
        return False
    poly = np.concatenate([a, b[::-1]])
    return bool(_inside(poly, obstacle_pts).any())


def distinct_routes(cost, grid, g_t, separator, accept, max_routes=4, rounds=6, radius=0.6, factor=10.0,
                    s=None, g=None):
    """The cheapest route s → g under the per-cell `cost`, then alternatives: a search with the
    cells within `radius` of every route found so far costing `factor` × more (the penalty method)
    finds a way elsewhere; its cell farthest from those routes is the via cell of the candidate —
    the cheapest s → w plus w → g under the plain cost, so it hugs what it goes round instead of
    keeping away from the other routes at both ends. The candidate is kept when it is no spur (its
    halves share no cell), `accept(cells)` holds and a `separator` point lies between it and every
    route kept (it goes round something they do not); its cells join the penalised ones either
    way, for `rounds` searches. -> list of (cells, polyline), the cheapest first."""
    pts = centres(grid)
    s = cell_index((0.5 * grid.res, 0.0), grid) if s is None else s
    g = cell_index(g_t, grid) if g is None else g
    _, pred = shortest(cost, grid, [s, g])
    first = trace(pred[0], s, g)
    if first is None:
        return []
    routes = [(first, _polyline(first, pts, g_t))]
    seen = np.zeros(grid.rows * grid.cols, bool)
    seen[np.asarray(first)] = True
    for _ in range(rounds):
        if len(routes) >= max_routes:
            break
        away = _dist_to(grid, np.nonzero(seen)[0])
        _, pen = shortest(np.where(away < radius, cost * factor, cost), grid, s)
        found = trace(pen, s, g)
        if found is None:
            break
        seen[np.asarray(found)] = True
        w = found[int(np.argmax(away[np.asarray(found)]))]
        a, b = trace(pred[0], s, w), trace(pred[1], g, w)
        if a is None or b is None or set(a[:-1]) & set(b[:-1]):
            continue
        cells = a + b[::-1][1:]
        seen[np.asarray(cells)] = True
        r = _polyline(cells, pts, g_t)
        if accept(cells) and all(separated(r, q, separator) for _, q in routes):
            routes.append((cells, r))
    return routes


def polyline_length(p):
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def route_set(clear, g_t, grid, radius=0.25, inflate=0.30, max_routes=4, stretch=1.3):
    """Distinct routes robot → g_t on the true clearance `clear` (rows, cols): a list of (m, 2)
    robot-frame polylines (origin first, g_t last), the cheapest first, each within `stretch` ×
    its length (smoothed), every pair with an obstacle (clearance < radius) between them. A g_t in a blocked
    or cut-off cell is reached at the nearest reachable cell. Empty when nothing is reachable."""
    cost = clearance_cost(clear, inflate, radius)
    pts = centres(grid)
    s = cell_index((0.5 * grid.res, 0.0), grid)
    if not np.isfinite(cost[s]):
        cost = cost.copy()
        cost[s] = 21.0
    g = cell_index(g_t, grid)
    d_s, _ = shortest(cost, grid, s)
    if not np.isfinite(d_s[g]):
        if not np.isfinite(d_s).any():
            return []
        far = np.linalg.norm(pts - np.asarray(g_t)[None], axis=1)
        g = int(np.argmin(np.where(np.isfinite(d_s), far, np.inf)))
    _, pred = shortest(cost, grid, s)
    first = trace(pred, s, g)
    best = polyline_length(smooth(_polyline(first, pts, g_t)))
    accept = lambda cells: polyline_length(smooth(_polyline(cells, pts, g_t))) <= stretch * best + 1e-6
    routes = distinct_routes(cost, grid, g_t, pts[clear.ravel() < radius], accept, max_routes, s=s, g=g)
    return [r for _, r in routes]


def smooth(p, h=2):
    """Moving average over 2h+1 points, ends kept (grid routes turn in 45° steps)."""
    q = p.copy()
    for i in range(1, len(p) - 1):
        k = min(h, i, len(p) - 1 - i)
        q[i] = p[i - k:i + k + 1].mean(0)
    return q


def route_labels(clear, g_t, grid, n_points=48, max_routes=4, **kw):
    """`route_set` resampled for the trainer: (max_routes, n_points, 2) float32 (unused slots
    repeat the shortest) and the number of routes (0: none reachable, the straight line stands in)."""
    rs = route_set(clear, g_t, grid, max_routes=max_routes, **kw)
    out = np.zeros((max_routes, n_points, 2), np.float32)
    if not rs:
        out[:] = np.linspace(0, 1, n_points)[:, None] * np.asarray(g_t, np.float32)[None]
        return out, 0
    for k in range(max_routes):
        p = rs[min(k, len(rs) - 1)]
        out[k] = resample(smooth(p), n_points)
    return out, len(rs)


def posterior_cost(post, floor=0.05):
    """Per-cell cost of a posterior: floor − log(P / max P + 1e-4)."""
    p = post.astype(np.float64).ravel()
    return floor - np.log(p / p.max() + 1e-4)


def posterior_modes(post, g_t, grid, n_targets, rng, corridor=0.3, min_peak=0.01, noise_sigma=0.6,
                    max_modes=4, variants=3, separator=0.03):
    """`n_targets` paths origin → g_t through the posterior `post` (rows, cols), mode by mode.
    Modes: the cheapest path under −log P, then `distinct_routes`' penalised searches, kept when
    low-posterior cells (P < `separator` × max P) lie between them and every mode kept and 80 % of their
    inner cells have P ≥ `min_peak` × max P (a ridge of P). Each mode's share = its exclusive posterior mass (cells within `corridor` of its
    path and of no other's); targets are allotted by share (largest remainder) and each drawn by a
    search under smooth log-normal noise on the cost with the other modes' exclusive cells
    penalised, through the mode's via cell (the mode's own path, then `variants` such draws, in
    turn). -> (list of n_targets (m, 2) polylines, shares (M,),
    mode per target)."""
    pts = centres(grid)
    p = post.astype(np.float64).ravel()
    p = p / p.sum()
    cost = posterior_cost(post)
    s = cell_index((0.5 * grid.res, 0.0), grid)
    g = cell_index(g_t, grid)
    ridge = p >= min_peak * p.max()

    def accept(cells):
        # A mode runs along a ridge of P (not through the low ground beside the first one).
        inner = [c for c in cells if np.linalg.norm(pts[c]) > 0.5 and np.linalg.norm(pts[c] - g_t) > 0.5]
        return len(inner) == 0 or ridge[np.asarray(inner)].mean() >= 0.8

    modes = distinct_routes(cost, grid, g_t, pts[p < separator * p.max()], accept, max_modes, s=s, g=g)
    if not modes:
        line = np.stack([np.zeros(2), np.asarray(g_t, np.float64)])
        return [line] * n_targets, np.ones(1), np.zeros(n_targets, int)
    m = len(modes)
    near = np.stack([_dist_to(grid, c) < corridor for c, _ in modes])
    excl = near & (near.sum(0) == 1)[None]
    mass = (excl * p[None]).sum(1)
    share = mass / mass.sum() if mass.sum() > 0 else np.full(m, 1.0 / m)
    count = np.floor(share * n_targets).astype(int)
    for k in np.argsort(-(share * n_targets - count), kind="stable")[: n_targets - count.sum()]:
        count[k] += 1
    from scipy.ndimage import gaussian_filter
    out, mode = [], []
    for k in range(m):
        cells = modes[k][0]
        via = cells[len(cells) // 2]
        others = excl[np.arange(m) != k].any(0)
        drawn = [modes[k][1]]
        for _ in range(min(variants, count[k] - 1)):
            z = gaussian_filter(rng.standard_normal((grid.rows, grid.cols)), 3.0).ravel()
            c = cost * np.exp(noise_sigma * z / (z.std() + 1e-9)) + 20.0 * others
            _, pred = shortest(c, grid, [s, g])
            a, b = trace(pred[0], s, via), trace(pred[1], g, via)
            drawn.append(modes[k][1] if a is None or b is None else _polyline(a + b[::-1][1:], pts, g_t))
        for j in range(count[k]):
            out.append(drawn[j % len(drawn)])
            mode.append(k)
    return out, share, np.array(mode)


def _dist_to(grid, cells):
    """Distance (m) of every cell centre to the nearest of `cells` (flat) — the EDT of their mask."""
    from scipy.ndimage import distance_transform_edt
    m = np.ones(grid.rows * grid.cols, bool)
    m[np.asarray(cells)] = False
    return distance_transform_edt(m.reshape(grid.rows, grid.cols)).ravel() * grid.res
