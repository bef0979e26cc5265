"""Trains the three heads on a dataset folder (frames + feature cache), phase by phase, resumable:

  egress      cross-entropy over the patch grid against the label target (the bilinear splat of
              the label pixel c_t, so the runtime's soft arg-max recovers the pixel);
  routes      every distinct route robot -> g_t on the frame's true clearance map (via-cell routes
              within 1.3x the shortest, an obstacle between any two; routes.py), the shortest first;
  navpred     sum_k [H(T_k, P_k) + lambda_theta <T_k, 1 - cossim(theta_k, theta*_k)>] + lambda_c Omega(P_K),
              T_k the mixture raster of the routes, each annealed from the straight line (alpha_k = k/K);
  targets     16 paths per frame through the trained predictor's posterior, grouped into modes and
              drawn with each mode's share of the posterior mass (routes.posterior_modes), fitted
              to the pinned residual B-spline; the residual scale from their statistics;
  generator   x0-prediction MSE over t in {0..9} + lambda_c coll(C_t, tau_0 + B delta_hat_0);
  export      safetensors + JSON (encoder identity, dataset, seeds, loss weights, final losses,
              validation metrics, phase wall times) and a loss-curve PNG.

Each phase writes a checkpoint per epoch under --work and is skipped when its final checkpoint
exists, so an interrupted run resumes where it stopped. Deterministic for a given seed (CPU).

  python -m tinynav_training.train --data DIR --work DIR --out weights/ [--epochs-scale 1.0]

Across processes with PyTorch's launcher (DDP semantics; gloo on CPU, NCCL with GPUs):

  torchrun --nproc-per-node N -m tinynav_training.train --data DIR --work DIR --out weights/

Every rank draws the same shuffled batches and the same noise; each computes the loss on its
contiguous slice of the batch, weighted by the slice's share, and the gradients are summed over
the ranks (all_reduce) — so a step is the one-process step on the whole batch, up to float
summation order. The label, target and validation phases run on every rank (deterministic);
rank 0 alone writes checkpoints and the export, the others wait for it (checkpoints resume either
way: one process or N).
"""
import argparse
import json
import math
import os
import time

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F

from . import losses as L
from . import routes as R
from .bspline import basis_matrix, decode_residual
from .data import DataError, Dataset, soft_argmax_pixel
from .ddpm import DdpmSchedule
from .export import default_metadata, export
from .modules import HeadsConfig, TinyNavHeads, goal_features, patch_features


class TrainError(RuntimeError):
    pass


def world():
    """(rank, world size): under torchrun the process group's, else (0, 1)."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def barrier():
    if world()[1] > 1:
        dist.barrier()


def log(msg):
    if world()[0] == 0:
        print(msg, flush=True)


def bar(phase, epoch, epochs, i, n, loss, t0):
    if i % max(1, n // 10) == 0 or i == n:
        el = time.time() - t0
        log(f"[{phase}] epoch {epoch + 1}/{epochs} {i}/{n} loss {loss:.4f} ({el:.0f} s)")


def check_finite(phase, loss):
    if not torch.isfinite(loss):
        raise TrainError(f"{phase}: loss is {loss.item()} — stopping; finished phases are kept")


class Phase:
    """Checkpointed epochs of one phase: `work/<name>.pt` holds model/optimiser state, epoch and
    the loss history; `done` marks a finished phase."""

    def __init__(self, work, name):
        self.path = os.path.join(work, f"{name}.pt")
        self.name = name

    def load(self):
        if os.path.exists(self.path):
            try:
                return torch.load(self.path, weights_only=False)
            except Exception as e:
                raise TrainError(f"{self.path}: corrupt checkpoint ({e}); delete it to redo {self.name}") from e
        return None

    def save(self, state):
        """Rank 0 writes (atomically); every rank returns once the file is there."""
        if world()[0] == 0:
            tmp = self.path + ".tmp"
            torch.save(state, tmp)
            os.replace(tmp, self.path)
        barrier()


# ---------------------------------------------------------------------------------------------
# Inputs shared by the phases


class Inputs:
    def __init__(self, ds: Dataset, cfg: HeadsConfig, goal_sigma=0.3):
        self.ds = ds
        gh, gw = ds.patch_grid
        self.gh, self.gw = gh, gw
        self.pixels, self.uv, self.bearings = ds.camera.patch_geometry(gh, gw)
        self.half_fov = ds.camera.half_fov()
        self.grid = L.Grid()
        self.cells = self.grid.centres()
        self.inv2s2 = 1.0 / (2 * goal_sigma * goal_sigma)
        self.max_range = self.grid.x_max - ds.camera.forward
        self.goal = True  # False: the egress head sees no goal (no-goal exploration)

    def egress(self, idx):
        t = self.ds.t
        goal = t["goal"][idx]
        gb = torch.atan2(goal[:, 1], goal[:, 0])
        tokens = self.ds.tokens[idx].float()
        gf, pf = goal_features(goal, self.half_fov), patch_features(self.bearings, gb, self.uv)
        if not self.goal:
            # What the Rust navigator feeds heads whose JSON says inputs.goal = false.
            gf = torch.zeros_like(gf)
            pf = torch.cat([pf[..., :2], torch.zeros_like(pf[..., 2:])], -1)
        return tokens, gf, pf

    def bev(self, idx, g_t=None):
        t = self.ds.t
        occ = t["occupancy"][idx]
        g = t["local_goal"][idx] if g_t is None else g_t
        d2 = ((self.cells.unsqueeze(0) - g.unsqueeze(1)) ** 2).sum(-1)
        heat = torch.exp(-d2 * self.inv2s2).view(-1, self.grid.rows, self.grid.cols)
        return torch.stack([(occ == 2).float(), (occ == 1).float(), heat], 1)

    def routes(self, idx, n=48):
        """(tau_prior, tau_gt) (B, n, 2): the straight line origin -> g_t and the ground-truth path
        from the robot cut at its point nearest to g_t."""
        t = self.ds.t
        path = t["path"][idx]
        valid = t["path_valid"][idx]
        g = t["local_goal"][idx]
        j = torch.arange(path.shape[1]).view(1, -1)
        d = (path - g.unsqueeze(1)).norm(dim=-1)
        d = torch.where(j < valid.view(-1, 1), d, torch.full_like(d, 1e9))
        cut = d.argmin(1).clamp(min=1)
        keep = (j <= cut.view(-1, 1)).unsqueeze(-1)
        last = torch.gather(path, 1, cut.view(-1, 1, 1).expand(-1, 1, 2))
        gt = torch.where(keep, path, last)
        s = torch.linspace(0, 1, n).view(1, n, 1)
        prior = s * g.unsqueeze(1)
        return prior, L.resample(gt, n)

    def route_set(self, idx, labels):
        """(tau_prior (B, n, 2), routes (B, M, n, 2), weights (B, M)): the straight line to g_t and
        the frames' route labels (the `routes` phase), equal weights over each frame's distinct
        routes (the straight line alone where none was found)."""
        routes, count = labels["routes"][idx].float(), labels["count"][idx]
        b, m, n = routes.shape[:3]
        g = self.ds.t["local_goal"][idx]
        prior = torch.linspace(0, 1, n).view(1, n, 1) * g.unsqueeze(1)
        k = count.clamp(min=1).view(-1, 1)
        w = (torch.arange(m).view(1, -1) < k).float() / k
        return prior, routes, w


# ---------------------------------------------------------------------------------------------
# Phases


def batches(idx, bs, gen):
    perm = idx[torch.randperm(len(idx), generator=gen)]
    return [perm[i:i + bs] for i in range(0, len(perm), bs)]


def fit(name, m, tr, epochs, work, gen, lr, bs, loss_of, clip=None, prepare=None):
    """One phase's epochs on module `m`: AdamW + one-cycle LR over `epochs`, batches of `bs` frames
    of `tr` shuffled by `gen`, `loss_of(batch)` per step; a checkpoint (model, optimiser, schedule,
    losses, RNG state, wall time) after each epoch, resumed from when present. `prepare()` runs
    once before the first epoch still to do. Returns the final checkpoint."""
    ph = Phase(work, name)
    st = ph.load()
    opt = torch.optim.AdamW(m.parameters(), lr=lr, weight_decay=1e-4)
    steps = epochs * math.ceil(len(tr) / bs)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(steps, 1), pct_start=0.1)
    hist, start, wall0 = [], 0, 0.0
    if st:
        m.load_state_dict(st["model"]), opt.load_state_dict(st["opt"]), sched.load_state_dict(st["sched"])
        hist, start, wall0 = st["hist"], st["epoch"], st.get("wall", 0.0)
        gen.set_state(st["gen"])
    t0 = time.time()
    if start < epochs and prepare is not None:
        prepare()
    rank, size = world()
    for ep in range(start, epochs):
        bl = batches(tr, bs, gen)
        tot = 0.0
        for i, b in enumerate(bl):
            if size > 1:
                # This rank's slice of the batch; the loss weighted by its share, so the summed
                # gradients are the whole batch's mean-loss gradient.
                sel = torch.tensor_split(torch.arange(len(b)), size)[rank]
                if len(sel):
                    loss = loss_of(b, sel) * (len(sel) / len(b))
                else:
                    loss = sum(p.sum() * 0.0 for p in m.parameters())
                full = loss.detach().clone()
                dist.all_reduce(full)
            else:
                loss = loss_of(b, None)
                full = loss.detach()
            check_finite(name, full)
            opt.zero_grad()
            loss.backward()
            if size > 1:
                for p in m.parameters():
                    if p.grad is not None:
                        dist.all_reduce(p.grad)
            if clip is not None:
                torch.nn.utils.clip_grad_norm_(m.parameters(), clip)
            opt.step()
            sched.step()
            tot += full.item()
            bar(name, ep, epochs, i + 1, len(bl), tot / (i + 1), t0)
        hist.append(tot / len(bl))
        ph.save({"model": m.state_dict(), "opt": opt.state_dict(), "sched": sched.state_dict(), "hist": hist,
                 "epoch": ep + 1, "gen": gen.get_state(), "wall": wall0 + time.time() - t0})
    return ph.load()


def train_egress(heads, inp: Inputs, tr, epochs, work, gen, lr=2e-3, bs=128):
    """Cross-entropy over the patch grid against the label target."""
    m = heads.egress

    def loss_of(b, sel=None):
        b = b if sel is None else b[sel]
        logits = m(*inp.egress(b)).flatten(1)
        target = inp.ds.t["egress_target"][b].flatten(1)
        return -(target * F.log_softmax(logits, -1)).sum(-1).mean()

    return fit("egress", m, tr, epochs, work, gen, lr, bs, loss_of)


def _labels_chunk(args):
    """Worker (forked, NumPy/SciPy only): route labels of a chunk of frames."""
    clear, gts, max_routes, n_points = args
    grid = L.Grid()
    routes = np.zeros((len(gts), max_routes, n_points, 2), np.float32)
    count = np.zeros(len(gts), np.int64)
    for i in range(len(gts)):
        routes[i], count[i] = R.route_labels(clear[i], gts[i], grid, n_points=n_points, max_routes=max_routes)
    return routes, count


def pool_map(fn, jobs, phase, t0, n_total, chunk):
    """`fn` over `jobs` in (at most two) forked workers, in order, with progress lines."""
    import multiprocessing as mp
    out = []
    with mp.get_context("fork").Pool(max(1, min(2, os.cpu_count() or 1))) as pool:
        for k, r in enumerate(pool.imap(fn, jobs)):
            out.append(r)
            if k % 8 == 0:
                log(f"[{phase}] {min((k + 1) * chunk, n_total)}/{n_total} frames ({time.time() - t0:.0f} s)")
    return out


def clamp_into_window(p, grid, eps=1e-3):
    """Twin of local_goal::clamp_into_window: (B, 2) points scaled along their bearing into the
    window, then clamped."""
    lo = torch.tensor([grid.x_min + eps, grid.y_min + eps])
    hi = torch.tensor([grid.x_max - eps, grid.y_max - eps])
    k = torch.ones(p.shape[0])
    k = torch.where(p[:, 0] > hi[0], torch.minimum(k, hi[0] / p[:, 0]), k)
    k = torch.where(p[:, 1] > hi[1], torch.minimum(k, hi[1] / p[:, 1]), k)
    k = torch.where(p[:, 1] < lo[1], torch.minimum(k, lo[1] / p[:, 1]), k)
    return torch.maximum(torch.minimum(p * k.clamp(min=0).unsqueeze(-1), hi), lo)


def occlusion_clamp(g, clear, grid, origin, margin=0.3, step=0.05):
    """The runtime's depth clamp of g_t ("no farther than the depth observed along its ray, less
    0.3 m"), on the true map instead of a depth image: g (B, 2) pulled back towards the camera's
    ground point `origin` to `margin` before the first obstacle cell (clearance <= 0) on the way."""
    o = torch.tensor(origin, dtype=torch.float32)
    v = g - o
    dist = v.norm(dim=-1).clamp(min=1e-6)
    d = v / dist.unsqueeze(-1)
    s = torch.arange(0, float(grid.rows * grid.res * 1.5), step)
    pts = o + s.view(1, -1, 1) * d.unsqueeze(1)                       # (B, S, 2)
    rc = grid.to_cell(pts).round().long()
    ok = (rc[..., 0] >= 0) & (rc[..., 0] < grid.rows) & (rc[..., 1] >= 0) & (rc[..., 1] < grid.cols)
    c = clear[torch.arange(g.shape[0]).view(-1, 1), rc[..., 0].clamp(0, grid.rows - 1), rc[..., 1].clamp(0, grid.cols - 1)]
    hit = ok & (c <= 0) & (s.view(1, -1) <= dist.view(-1, 1))
    first = torch.where(hit.any(-1), s[hit.float().argmax(-1)], torch.full_like(dist, float("inf")))
    keep = torch.minimum(dist, (first - margin).clamp(min=0.0))
    return o + d * keep.unsqueeze(-1)


@torch.no_grad()
def inference_goals(heads, inp, seed, bs=256):
    """The g_t each frame trains on, drawn as inference meets it (so the navigation predictor and
    generator see the goals they will get, off the route included, with routes replanned to them):
    a third each the label's g_t, the trained egress head's soft arg-max, and a patch sampled from
    its distribution (the egress-sampling variant) — both through ray ∩ ground and the occlusion
    clamp on the true map —, then the runtime's fallback rule (closer than 0.5 m: the episode goal
    clamped into the window). -> (B, 2) goals, (B,) kind 0/1/2."""
    ds, t = inp.ds, inp.ds.t
    gen = torch.Generator().manual_seed(seed * 7919 + 17)
    n = ds.n
    kind = torch.randint(3, (n,), generator=gen)
    u = torch.rand(n, generator=gen)
    out = t["local_goal"].clone()
    for i in range(0, n, bs):
        b = torch.arange(i, min(i + bs, n))
        logits = heads.egress(*inp.egress(b)).flatten(1)
        _, px_soft = soft_argmax_pixel(logits, inp.pixels, inp.gh, inp.gw)
        cdf = torch.softmax(logits, -1).cumsum(-1)
        pick = (cdf < u[b].unsqueeze(-1)).sum(-1).clamp(max=logits.shape[1] - 1)
        px = torch.where((kind[b] == 1).unsqueeze(-1), px_soft, inp.pixels[pick])
        g = ds.camera.ray_ground(px, inp.grid, inp.max_range)
        g = occlusion_clamp(g, t["true_clearance"][b], inp.grid, (ds.camera.forward, 0.0))
        sel = kind[b] > 0
        out[b[sel]] = g[sel]
    short = out.norm(dim=-1) < 0.5
    out[short] = clamp_into_window(t["goal"][short], inp.grid)
    return out, kind


def make_route_labels(heads, inp, work, seed, max_routes=4, n_points=48, chunk=256):
    """The `routes` phase: each frame's training g_t (`inference_goals`) and its distinct routes to
    it on the frame's true clearance map."""
    ph = Phase(work, "routes")
    st = ph.load()
    if st is not None:
        return st
    t0 = time.time()
    ds = inp.ds
    goals, kind = inference_goals(heads, inp, seed)
    clear = ds.t["true_clearance"].numpy()
    gts = goals.numpy()
    jobs = [(clear[i:i + chunk], gts[i:i + chunk], max_routes, n_points) for i in range(0, ds.n, chunk)]
    res = pool_map(_labels_chunk, jobs, "routes", t0, ds.n, chunk)
    count = torch.from_numpy(np.concatenate([r[1] for r in res]))
    st = {"routes": torch.from_numpy(np.concatenate([r[0] for r in res])).half(), "count": count,
          "goals": goals, "goal_kind": kind, "wall": time.time() - t0,
          "histogram": {int(k): int((count == k).sum()) for k in range(max_routes + 1)}}
    ph.save(st)
    two = [float((count[kind == k] >= 2).float().mean()) for k in range(3)]
    st["two_route_share_by_goal_kind"] = {"label": two[0], "egress_argmax": two[1], "egress_sample": two[2]}
    ph.save(st)
    log(f"[routes] {ds.n} frames in {st['wall']:.0f} s; frames by number of routes {st['histogram']}; "
        f">= 2 routes by g_t kind (label, arg-max, sample) {two}")
    return st


def route_targets(inp: Inputs, idx, k_steps, labels, bs=256):
    """Per frame and refinement step k: T_k = the mixture raster of the frame's routes, each
    annealed from the straight line (tau_k = (1 - k/K) tau_prior + (k/K) route), and theta*_k the
    tangent of the nearest of them, as f16 (B, K, n, n) and (B, K, 2, n, n). Fixed per frame, so
    computed once before training."""
    ts, hs = [], []
    for i in range(0, len(idx), bs):
        b = idx[i:i + bs]
        prior, routes, w = inp.route_set(b, labels)
        m = routes.shape[1]
        pr = prior.unsqueeze(1).expand(-1, m, -1, -1)
        taus = L.annealed_routes(pr, routes, k_steps)
        ts.append(torch.stack([L.mixture_raster(tau, w, inp.grid) for tau in taus], 1).half())
        hs.append(torch.stack([L.tangent_targets(tau, inp.grid, samples=64) for tau in taus], 1).half())
    return torch.cat(ts), torch.cat(hs)


def navpred_loss(heads, inp: Inputs, b, targets, lam_theta, lam_c):
    """The navigation predictor's loss on frames `b` with their precomputed (T_k, theta*_k)."""
    bev = inp.bev(b)
    outs = heads.navpred(bev)
    tk, hk = targets
    total = 0.0
    for k in range(len(outs)):
        lk = L.route_loss(outs[k][0], outs[k][1], tk[:, k].float(), hk[:, k].float(), lam_theta)
        total = total + lk.mean()
    omega = L.collision_mass(outs[-1][0], bev[:, 0])
    return total + lam_c * omega.mean(), outs, omega


def train_navpred(heads, inp, tr, epochs, work, gen, lam_theta, lam_c, labels, lr=2e-3, bs=64):
    """The annealed route losses on precomputed mixture targets, + lambda_c Omega(P_K)."""
    cache = {}

    def prepare():
        t0 = time.time()
        cache["t"] = route_targets(inp, tr, heads.config.np_steps, labels)
        cache["pos"] = torch.full((inp.ds.n,), -1, dtype=torch.long)
        cache["pos"][tr] = torch.arange(len(tr))
        log(f"[navpred] route targets of {len(tr)} frames in {time.time() - t0:.0f} s")

    def loss_of(b, sel=None):
        b = b if sel is None else b[sel]
        (tk, hk), pos = cache["t"], cache["pos"]
        return navpred_loss(heads, inp, b, (tk[pos[b]], hk[pos[b]]), lam_theta, lam_c)[0]

    return fit("navpred", heads.navpred, tr, epochs, work, gen, lr, bs, loss_of, clip=5.0, prepare=prepare)


# Posterior targets ---------------------------------------------------------------------------

def _targets_chunk(args):
    """Worker (a forked process: NumPy/SciPy only, no torch — torch's thread pool does not survive
    a fork): posterior-mode paths of a chunk of frames, fitted to residuals in metres, and the
    number of modes holding > 10 % of the mass."""
    posts, gts, n_paths, seed, fit, mode_test = args
    rng = np.random.default_rng(seed)
    grid = L.Grid()
    out = np.zeros((len(posts), n_paths, 6, 2), np.float32)
    modes = np.zeros(len(posts), np.int64)
    for i, (post, g) in enumerate(zip(posts, gts)):
        paths, share, _ = R.posterior_modes(post.astype(np.float64), g, grid, n_paths, rng, **mode_test)
        modes[i] = int((share > 0.1).sum())
        for j, p in enumerate(paths):
            p = R.smooth(p.astype(np.float64))
            if len(p) < 2:
                p = np.concatenate([p, p])
            out[i, j] = L.fit_pinned_residual_np(L.resample_np(p, 32), g, fit, 1.0)
    return out, modes


def residual_statistics(delta_m, idx, target_std):
    """The residual normalisation: scale (m per unit) = RMS of the training targets' residuals /
    `target_std`, so normalised residuals spread well above the DDPM's smallest noise std; the
    per-component mean and std (m) are recorded beside it."""
    d = delta_m[idx].reshape(-1, 12).double()
    rms = float(d.pow(2).mean().sqrt())
    return {"scale": max(rms / target_std, 0.05), "rms_m": rms, "target_std": target_std,
            "mean_m": d.mean(0).tolist(), "std_m": d.std(0).tolist()}


def make_targets(heads, inp, work, n_paths, seed, tr, target_std, scale=None, bs=256, mode_test=None):
    """The `targets` phase: `n_paths` posterior-mode paths per frame (`routes.posterior_modes`
    with the keyword arguments `mode_test`), fitted to residuals and normalised."""
    mode_test = mode_test or {}
    ph = Phase(work, "targets")
    st = ph.load()
    if st is not None:
        return st
    t0 = time.time()
    ds = inp.ds
    posts = torch.empty(ds.n, 64, 64, dtype=torch.float16)
    with torch.no_grad():
        for i in range(0, ds.n, bs):
            b = torch.arange(i, min(i + bs, ds.n))
            lg = heads.navpred(inp.bev(b))[-1][0]
            posts[b] = torch.softmax(lg.flatten(1), -1).view(-1, 64, 64).half()
    log(f"[targets] posteriors of {ds.n} frames in {time.time() - t0:.0f} s")
    gts = ds.t["local_goal"].numpy()
    chunk = 256
    fit = L.pinned_fit_matrix(8, 32)
    jobs = [(posts[i:i + chunk].float().numpy(), gts[i:i + chunk], n_paths, seed * 1000003 + i, fit, mode_test)
            for i in range(0, ds.n, chunk)]
    res = pool_map(_targets_chunk, jobs, "targets", t0, ds.n, chunk)
    delta_m = torch.from_numpy(np.concatenate([r[0] for r in res]))
    modes = torch.from_numpy(np.concatenate([r[1] for r in res]))
    stats = residual_statistics(delta_m, tr, target_std)
    if scale:
        stats["scale"] = scale
    d = delta_m / stats["scale"]
    st = {"posterior": posts, "delta": d.clamp(-1, 1), "delta_m": delta_m, "modes": modes, "stats": stats,
          "wall": time.time() - t0, "clipped": float((d.abs() > 1).float().mean())}
    ph.save(st)
    log(f"[targets] residual RMS {stats['rms_m']:.3f} m -> scale {stats['scale']:.3f} m/unit, "
        f"{100 * st['clipped']:.2f} % clipped; frames with >= 2 modes {float((modes >= 2).float().mean()):.3f}")
    return st


def decode(delta, goal, scale):
    """(B, M, 6, 2) residuals + (B, 2) goals -> (B, M, 8, 2) control points: `decode_residual`
    with each frame's goal shared by its M residuals."""
    return decode_residual(delta, goal.unsqueeze(1).expand(-1, delta.shape[1], -1), scale)


def generator_condition(heads, inp, b, posts, gen_input):
    """The generator's map code for frames `b`: its encoding of the posterior (the system) or, for
    the "no navigation predictor" ablation, of the occupancy field (occupied 1, unknown 0.5, free
    0), passed divided by the cell count because `encode_posterior` multiplies by it."""
    m = heads.generator
    if gen_input == "occupancy":
        occ = inp.ds.t["occupancy"][b]
        field = torch.where(occ == 2, 1.0, torch.where(occ == 1, 0.0, 0.5)).float()
        return m.encode_posterior(field / (field.shape[-1] * field.shape[-2]))
    return m.encode_posterior(posts[b].float())


def side_halves(posts, goal, grid, side, min_mass=0.02):
    """Twin of `navigator::sides::side_posterior` for a batch: (B, 64, 64) posteriors, (B, 2)
    goals and (B,) sides (+1 left of the line robot -> g_t, -1 right) -> the halves, each scaled to
    its posterior's mass, and (B,) whether the half is a way (holds >= `min_mass` of the mass;
    where not, the caller keeps the whole)."""
    c = grid.centres(posts.device)  # (cells, 2)
    dirv = goal / goal.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    d = side.view(-1, 1) * (dirv[:, :1] * c[:, 1].view(1, -1) - dirv[:, 1:] * c[:, 0].view(1, -1))
    p = posts.flatten(1)
    keep = (d > -0.5 * grid.res).float()
    total, kept = p.sum(-1), (p * keep).sum(-1)
    ok = (kept >= min_mass * total) & (kept > 0) & (goal.norm(dim=-1) > 0)
    half = p * keep * (total / kept.clamp(min=1e-12)).view(-1, 1)
    return half.view_as(posts), ok


def target_sides(delta, goal, scale, near=0.05):
    """(B, M, 12) normalised residuals, (B, 2) goals -> (B, M) side of each target's middle
    (+1 left of the line to g_t, -1 right, 0 within `near` metres of it: both)."""
    dirv = goal / goal.norm(dim=-1, keepdim=True).clamp(min=1e-9)
    mid = delta.view(*delta.shape[:2], 6, 2)[:, :, 2:4].mean(2) * scale  # control points 3-4
    lat = dirv[:, None, 0] * mid[..., 1] - dirv[:, None, 1] * mid[..., 0]
    return torch.where(lat.abs() < near, torch.zeros_like(lat), lat.sign())


def train_generator(heads, inp, tr, targets, epochs, work, gen, lam_c, scale, lr=1e-3, bs=128, m_per=16,
                    gen_input="posterior", velocity=True, name="generator", side_p=0.0):
    """x0-prediction MSE over t in {0..9} against `m_per` targets per frame (all of a frame's 16
    posterior targets, each with its own noise and step), + lambda_c times the mean costmap along
    the decoded prediction. Ablations: `gen_input="occupancy"` (conditioned on the occupancy map),
    `velocity=False` (zeros for (v, w)).

    With `side_p` > 0, that share of the frames is conditioned as the runtime's side candidates
    are (`navigator::sides`): on the half of the posterior left or right of the line to g_t (a
    side drawn at random), against the frame's targets whose middle lies on that side (drawn with
    replacement to `m_per`); a frame whose half holds no way, or whose targets are all on the
    other side, keeps the whole posterior and all its targets."""
    m = heads.generator
    sch = DdpmSchedule(10, 10)
    basis = basis_matrix(8, 32)
    posts, deltas = targets["posterior"], targets["delta"]
    t = inp.ds.t

    def loss_of(b, sel=None):
        n = len(b)
        if deltas.shape[1] == m_per:
            pick = torch.arange(m_per).view(1, -1).expand(n, -1)
        else:
            pick = torch.randint(deltas.shape[1], (n, m_per), generator=gen)
        x0 = deltas[b.view(-1, 1), pick].reshape(n, m_per, 12)
        half = None
        if side_p > 0 and gen_input == "posterior":
            goal_b = t["local_goal"][b]
            side = torch.where(torch.rand(n, generator=gen) < 0.5, 1.0, -1.0)
            on = torch.rand(n, generator=gen) < side_p
            halves, ok = side_halves(posts[b].float(), goal_b, inp.grid, side)
            match = (target_sides(x0, goal_b, scale) * side.view(-1, 1)) >= 0
            use = on & ok & match.any(-1)
            if use.any():
                rows = torch.nonzero(use).view(-1)
                pick2 = torch.multinomial(match[rows].float(), m_per, replacement=True, generator=gen)
                x0[rows] = torch.gather(x0[rows], 1, pick2.unsqueeze(-1).expand(-1, -1, 12))
                half = (use, halves)
        # A step per target (not per frame): every frame sees the whole schedule each batch.
        step = torch.randint(10, (n, m_per), generator=gen)
        noise = torch.randn(x0.shape, generator=gen)
        if sel is not None:
            # The whole batch's draws (every rank the same), then this rank's rows.
            b, x0, step, noise = b[sel], x0[sel], step[sel], noise[sel]
            if half is not None:
                half = (half[0][sel], half[1][sel])
            n = len(b)
        xt = sch.add_noise(x0.reshape(n * m_per, 12), noise.reshape(n * m_per, 12), step.reshape(-1))
        xt = xt.view(n, m_per, 12)
        if half is None:
            code = generator_condition(heads, inp, b, posts, gen_input)
        else:
            use, halves = half
            cond = torch.where(use.view(-1, 1, 1), halves, posts[b].float())
            code = heads.generator.encode_posterior(cond)
        goal, vel = t["local_goal"][b], t["velocity"][b]
        if not velocity:
            vel = torch.zeros_like(vel)
        x0_hat = m(xt, step, code, goal, vel)
        mse = ((x0_hat - x0) ** 2).mean()
        ctrl = decode(x0_hat.clamp(-1, 1).view(n, m_per, 6, 2), goal, scale)
        return mse + lam_c * L.coll(t["costmap"][b], ctrl, inp.grid, basis).mean()

    return fit(name, m, tr, epochs, work, gen, lr, bs, loss_of)


def label_targets(inp, targets, labels, work, which, n_per=16):
    """Targets from the route labels instead of the posterior, with the posterior targets' scale
    (and their posteriors, which the generator reads unless it is the occupancy ablation):
    `which="gt"` — the shortest route only (the "generator trained on tau_gt" ablation);
    `which="labels"` — `n_per` draws over all of a frame's distinct routes, equal shares (the "no
    navigation predictor" ablation: the generator conditioned on the occupancy learns the
    route distribution itself, with no predictor's posterior anywhere)."""
    ph = Phase(work, f"targets_{which}")
    st = ph.load()
    if st is not None:
        return st
    t0 = time.time()
    fit = L.pinned_fit_matrix(8, 32)
    gts = inp.ds.t["local_goal"].numpy()
    routes, count = labels["routes"].float().numpy(), labels["count"].numpy()
    scale = targets["stats"]["scale"]
    m = 1 if which == "gt" else n_per
    out = np.zeros((inp.ds.n, m, 6, 2), np.float32)
    rng = np.random.default_rng(0)
    for j in range(inp.ds.n):
        k = max(int(count[j]), 1)
        pick = [0] if which == "gt" else rng.integers(0, k, m)
        for a, r in enumerate(pick):
            out[j, a] = L.fit_pinned_residual_np(L.resample_np(routes[j, r].astype(np.float64), 32), gts[j], fit, scale)
    delta = torch.from_numpy(out)
    st = {"posterior": targets["posterior"], "delta": delta.clamp(-1, 1), "stats": targets["stats"],
          "wall": time.time() - t0, "clipped": float((delta.abs() > 1).float().mean())}
    ph.save(st)
    log(f"[targets_{which}] {inp.ds.n} frames of label routes fitted in {st['wall']:.0f} s")
    return st


# ---------------------------------------------------------------------------------------------
# Validation


@torch.no_grad()
def candidate_spread(curves, goal):
    """curves (B, M, S, 2) from the origin to g_t -> (max pairwise distance of the M curves at half
    their arc length (B,), whether some pass > 0.3 m left and some > 0.3 m right of the straight
    line there (B,))."""
    b, m, s_, _ = curves.shape
    mid = L.resample(curves.reshape(b * m, s_, 2), 33)[:, 16].view(b, m, 2)
    spread = torch.cdist(mid, mid).flatten(1).amax(-1)
    d = goal / goal.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    lat = d[:, :1] * mid[..., 1] - d[:, 1:] * mid[..., 0]
    return spread, (lat.amax(-1) > 0.3) & (lat.amin(-1) < -0.3)


def input_sensitivity(gen_model, x, code, goal, vel):
    """Mean over frames and candidates of ||d x0_hat / d x_t||_F / sqrt(12) at t = 0: how much the
    denoiser's output follows its input (a collapsed generator ignores it: ~0)."""
    with torch.enable_grad():
        x = x.detach().clone().requires_grad_(True)
        y = gen_model(x, torch.zeros(x.shape[0], dtype=torch.long), code.detach(), goal, vel)
        sq = torch.zeros(x.shape[:2])
        for k in range(y.shape[-1]):
            (g,) = torch.autograd.grad(y[..., k].sum(), x, retain_graph=True)
            sq = sq + g.pow(2).sum(-1)
    return float((sq / y.shape[-1]).sqrt().mean())


@torch.no_grad()
def validate(heads, inp: Inputs, va, targets, lam_theta, lam_c, scale, n_gen=256, seed=0,
             gen_input="posterior", velocity=True, labels=None):
    ds, t = inp.ds, inp.ds.t
    out = {"frames": int(len(va))}
    # Egress.
    top1 = near = 0
    gerr = []
    for i in range(0, len(va), 256):
        b = va[i:i + 256]
        logits = heads.egress(*inp.egress(b)).flatten(1)
        best, px = soft_argmax_pixel(logits, inp.pixels, inp.gh, inp.gw)
        cell = t["egress_cell"][b]
        r, c = best // inp.gw, best % inp.gw
        top1 += int(((r == cell[:, 0]) & (c == cell[:, 1])).sum())
        near += int((((r - cell[:, 0]).abs() <= 1) & ((c - cell[:, 1]).abs() <= 1)).sum())
        g = ds.camera.ray_ground(px, inp.grid, inp.max_range)
        gerr.append((g - t["local_goal_ray"][b]).norm(dim=-1))
    gerr = torch.cat(gerr)
    within5 = t["local_goal_ray"][va].norm(dim=-1) <= 5.0
    out["egress_top1"] = top1 / len(va)
    out["egress_within_one_patch"] = near / len(va)
    out["g_t_error_m_median"] = float(gerr.median())
    out["g_t_error_m_mean"] = float(gerr.mean())
    out["g_t_error_m_median_within_5m_labels"] = float(gerr[within5].median()) if within5.any() else None
    out["walk_label_fraction"] = float((t["egress_kind"][va] == 0).float().mean())
    # Navigation predictor: against the shortest route (tau_gt) and against all label routes.
    nll, mass, mass_any, mix_nll, omega = [], [], [], [], []
    for i in range(0, len(va), 128):
        b = va[i:i + 128]
        tk = route_targets(inp, b, heads.config.np_steps, labels)
        _, outs, om = navpred_loss(heads, inp, b, tk, lam_theta, lam_c)
        _, routes, w = inp.route_set(b, labels)
        gt = routes[:, 0]
        lg = outs[-1][0].flatten(1)
        logp = F.log_softmax(lg, -1)
        nll.append(-(L.raster(gt, inp.grid).flatten(1) * logp).sum(-1))
        mix_nll.append(-(L.mixture_raster(routes, w, inp.grid).flatten(1) * logp).sum(-1))
        cells = inp.cells.unsqueeze(0).expand(len(b), -1, -1)
        d = torch.cdist(cells, L.resample(gt, 96)).min(-1).values
        mass.append((logp.exp() * (d <= 0.3)).sum(-1))
        bm = routes.shape[1]
        da = torch.cdist(cells, L.resample(routes.reshape(-1, routes.shape[2], 2), 96).view(len(b), bm * 96, 2))
        mass_any.append((logp.exp() * (da.min(-1).values <= 0.3)).sum(-1))
        omega.append(om)
    out["route_nll"] = float(torch.cat(nll).mean())
    out["route_nll_mixture_of_label_routes"] = float(torch.cat(mix_nll).mean())
    out["posterior_mass_on_gt_corridor_0.3m"] = float(torch.cat(mass).mean())
    out["posterior_mass_on_any_label_route_0.3m"] = float(torch.cat(mass_any).mean())
    out["posterior_mass_on_occupied"] = float(torch.cat(omega).mean())
    # Generator: 16 candidates per frame, 10 DDPM steps, on the navigation predictor's posterior.
    gen = torch.Generator().manual_seed(seed)
    sch = DdpmSchedule(10, 10)
    basis = basis_matrix(8, 32)
    b = va[:n_gen]
    n = len(b)
    lg = heads.navpred(inp.bev(b))[-1][0]
    post = torch.softmax(lg.flatten(1), -1).view(n, 64, 64)
    if gen_input == "occupancy":
        code = generator_condition(heads, inp, b, None, gen_input)
    else:
        code = heads.generator.encode_posterior(post)
    goal, vel = t["local_goal"][b], t["velocity"][b]
    if not velocity:
        vel = torch.zeros_like(vel)
    x = torch.randn(n, 16, 12, generator=gen)
    for st in sch.timesteps:
        if st == 0:
            out["gen_dx0_dxt_at_t0"] = input_sensitivity(heads.generator, x, code, goal, vel)
        x0 = heads.generator(x, torch.full((n,), st), code, goal, vel)
        x = sch.step(x0, st, x, torch.randn(x.shape, generator=gen))
    ctrl = decode(x.view(n, 16, 6, 2), goal, scale)
    curves = torch.einsum("sk,bmkd->bmsd", basis, ctrl)
    gt = L.resample(labels["routes"][b][:, 0].float(), 32)
    ade = (curves - gt.unsqueeze(1)).norm(dim=-1).mean(-1)
    fde = (curves[:, :, -1] - gt[:, -1].unsqueeze(1)).norm(dim=-1)
    occ = (t["occupancy"][b] == 2).float()
    rc = inp.grid.to_cell(curves).round().long()
    inside = (rc[..., 0] >= 0) & (rc[..., 0] < 64) & (rc[..., 1] >= 0) & (rc[..., 1] < 64)
    rr, cc = rc[..., 0].clamp(0, 63), rc[..., 1].clamp(0, 63)
    ar3 = torch.arange(n).view(-1, 1, 1)
    hit = occ[ar3, rr, cc] * inside
    through = hit.amax(-1) > 0
    # The footprint: samples past the first 0.3 m closer than radius + margin to an occupied cell.
    from scipy.ndimage import distance_transform_edt
    edt = torch.from_numpy(np.stack([distance_transform_edt(o.numpy() == 0) * inp.grid.res for o in occ])).float()
    near = (edt[ar3, rr, cc] < 0.30) & inside & (torch.arange(curves.shape[2]).view(1, 1, -1) >= 2)
    cost = L.coll(t["costmap"][b], ctrl, inp.grid, basis)
    cost = torch.where(through, torch.full_like(cost, float("inf")), cost)
    pick = cost.argmin(-1)
    ar = torch.arange(n)
    some = torch.isfinite(cost).any(-1)
    out["gen_min_ade_m"] = float(ade.min(-1).values.mean())
    out["gen_min_fde_m"] = float(fde.min(-1).values.mean())
    out["gen_pick_ade_m"] = float(ade[ar, pick].mean())
    out["gen_pick_fde_m"] = float(fde[ar, pick].mean())
    out["gen_fraction_through_occupied"] = float(through.float().mean())
    out["gen_frames_all_rejected"] = float(through.all(-1).float().mean())
    out["gen_fraction_within_footprint_clearance"] = float((through | near.any(-1)).float().mean())
    out["gen_frames_all_rejected_footprint"] = float((through | near.any(-1)).all(-1).float().mean())
    out["gen_pick_not_first"] = float(((pick != 0) & some).float().sum() / some.float().sum().clamp(min=1))
    # Diversity: spread at half the arc length, both sides of the straight line.
    sp, both = candidate_spread(curves, goal)
    tgt = targets["delta"][b].float()
    tc = torch.einsum("sk,bmkd->bmsd", basis, decode(tgt.view(n, -1, 6, 2), goal, scale))
    tsp, tboth = candidate_spread(tc, goal)
    out["gen_candidate_spread_m"] = float(sp.mean())
    out["target_spread_m"] = float(tsp.mean())
    out["gen_spread_over_target_spread"] = float(sp.mean() / tsp.mean().clamp(min=1e-9))
    out["gen_frames_both_sides_0.3m"] = float(both.float().mean())
    out["target_frames_both_sides_0.3m"] = float(tboth.float().mean())
    if labels is not None:
        two = labels["count"][b] >= 2
        out["label_frames_with_two_or_more_routes"] = float((labels["count"][va] >= 2).float().mean())
        out["gen_candidate_spread_m_on_two_route_frames"] = float(sp[two].mean()) if two.any() else None
        out["target_spread_m_on_two_route_frames"] = float(tsp[two].mean()) if two.any() else None
        if "modes" in targets:
            tv = labels["count"][va] >= 2
            out["posterior_two_modes_on_two_route_frames"] = (
                float((targets["modes"][va][tv] >= 2).float().mean()) if tv.any() else None)
    # The straight line (zero residual) for reference.
    line = decode(torch.zeros(n, 1, 6, 2), goal, scale)
    lc = torch.einsum("sk,bmkd->bmsd", basis, line)
    out["straight_line_ade_m"] = float((lc[:, 0] - gt).norm(dim=-1).mean())
    out["posterior_target_ade_m"] = float((tc[:, 0] - gt).norm(dim=-1).mean())
    return out


def plot_losses(hists, path):
    """Loss curves (one panel per phase) as a PNG, with PIL only."""
    from PIL import Image, ImageDraw
    w, h, pad = 300, 200, 30
    img = Image.new("RGB", (w * len(hists), h + 20), "white")
    d = ImageDraw.Draw(img)
    for k, (name, ys) in enumerate(hists.items()):
        x0 = k * w
        d.text((x0 + pad, 4), f"{name} (epoch loss)", fill="black")
        if not ys:
            continue
        lo, hi = min(ys), max(ys)
        span = (hi - lo) or 1.0
        pts = [(x0 + pad + (w - 2 * pad) * (i / max(1, len(ys) - 1)), 20 + pad + (h - 2 * pad) * (1 - (y - lo) / span))
               for i, y in enumerate(ys)]
        d.rectangle([x0 + pad, 20 + pad, x0 + w - pad, 20 + h - pad], outline="gray")
        d.line(pts, fill="blue", width=2)
        d.text((x0 + pad, 20 + h - pad + 2), f"{hi:.3f} -> {ys[-1]:.3f}", fill="black")
    img.save(path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--work", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--epochs-egress", type=int, default=12)
    ap.add_argument("--epochs-navpred", type=int, default=5)
    ap.add_argument("--epochs-generator", type=int, default=30)
    ap.add_argument("--epochs-scale", type=float, default=1.0, help="multiply every phase's epochs (smoke runs)")
    ap.add_argument("--max-frames", type=int, default=0, help="use only the first N frames (0 = all)")
    ap.add_argument("--paths", type=int, default=16, help="posterior targets per frame (generator targets)")
    ap.add_argument("--lambda-theta", type=float, default=0.5)
    ap.add_argument("--lambda-c-np", type=float, default=2.0)
    ap.add_argument("--lambda-c-gen", type=float, default=0.1)
    ap.add_argument("--residual-scale", type=float, default=0.0,
                    help="metres per unit of the generator's residual (0: the targets' RMS / --residual-std)")
    ap.add_argument("--residual-std", type=float, default=0.4,
                    help="the normalised residuals' RMS the scale is chosen for (the DDPM's smallest noise std is 0.17)")
    ap.add_argument("--mode-separator", type=float, default=0.03,
                    help="posterior modes: cells below this fraction of max P separate two modes")
    ap.add_argument("--mode-min-peak", type=float, default=0.01,
                    help="posterior modes: 80 %% of a mode's inner cells hold at least this fraction of max P")
    ap.add_argument("--max-routes", type=int, default=4, help="route labels per frame (distinct routes to g_t)")
    ap.add_argument("--side-conditioning", type=float, default=0.0,
                    help="share of the generator's training frames conditioned on one half of the posterior "
                         "(left/right of the line to g_t) against that side's targets, as the runtime's side "
                         "candidates are (0 = off)")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--data-wall-s", type=float, default=None, help="wall time of the export (recorded)")
    ap.add_argument("--loss-png", default=None)
    ap.add_argument("--from-work", default=None,
                    help="ablations: reuse the egress, navigation-predictor and posterior-target checkpoints of "
                         "this finished run (copied into --work) and retrain only what the ablation changes")
    ap.add_argument("--generator-targets", choices=["posterior", "gt"], default="posterior",
                    help="ablation: train the generator on the ground-truth path instead of posterior samples")
    ap.add_argument("--generator-input", choices=["posterior", "occupancy"], default="posterior",
                    help="ablation (no navigation predictor): condition the generator on the occupancy map")
    ap.add_argument("--no-velocity", action="store_true",
                    help="ablation: the generator sees zeros instead of (v, w)")
    ap.add_argument("--no-goal", action="store_true",
                    help="no-goal exploration: retrain only the egress head with the goal conditioning zeroed "
                         "(with --from-work the other heads are the base run's)")
    a = ap.parse_args(argv)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not dist.is_initialized():
        # torchrun: one process per rank; gloo on the CPU, NCCL when every rank has a GPU.
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    os.makedirs(a.work, exist_ok=True)
    os.makedirs(a.out, exist_ok=True)
    gen_ablated = (a.generator_targets, a.generator_input, a.no_velocity) != ("posterior", "posterior", False)
    if a.from_work:
        import shutil
        reuse = ["run.json", "routes.pt", "navpred.pt", "targets.pt"]
        reuse += [] if a.no_goal else ["egress.pt"]
        reuse += [] if gen_ablated else ["generator.pt"]
        for ph in reuse:
            src, dst = os.path.join(a.from_work, ph), os.path.join(a.work, ph)
            if not os.path.exists(src):
                raise SystemExit(f"error: --from-work {a.from_work} has no {ph}: finish that run first")
            if not os.path.exists(dst) and world()[0] == 0:
                shutil.copyfile(src, dst)
        barrier()
    ablation = {"generator_targets": a.generator_targets, "generator_input": a.generator_input,
                "velocity": not a.no_velocity, "goal": not a.no_goal}
    walls = {}
    t0 = time.time()
    try:
        ds = Dataset(a.data)
    except DataError as e:
        raise SystemExit(f"error: {e}")
    meta_path = os.path.join(a.work, "run.json")
    run = {"data": os.path.abspath(a.data), "encoder": ds.encoder, "frames": ds.n}
    if os.path.exists(meta_path):
        with open(meta_path) as f:
            prev = json.load(f)
        if prev.get("encoder") != ds.encoder or prev.get("frames") != ds.n:
            raise SystemExit(f"error: {a.work} holds a run on {prev.get('frames')} frames of encoder "
                             f"{prev.get('encoder')!r}, the data has {ds.n} of {ds.encoder!r}: use another --work")
    if world()[0] == 0:
        with open(meta_path, "w") as f:
            json.dump(run, f)
    barrier()
    walls["load_s"] = time.time() - t0
    cfg = HeadsConfig()
    heads = TinyNavHeads(cfg)
    inp = Inputs(ds, cfg)
    inp.goal = not a.no_goal
    tr, va = ds.split()
    if a.max_frames:
        tr, va = tr[tr < a.max_frames], va[va < a.max_frames]
    if len(va) == 0:  # too few scenes to hold one out: the last tenth of the frames
        k = max(1, len(tr) // 10)
        tr, va = tr[:-k], tr[-k:]
    log(f"{ds.n} frames ({len(tr)} train, {len(va)} validation), encoder {ds.encoder}")
    E = lambda e: max(1, round(e * a.epochs_scale))
    gen = torch.Generator().manual_seed(a.seed)

    t = time.time()
    st = train_egress(heads, inp, tr, E(a.epochs_egress), a.work, gen)
    heads.egress.load_state_dict(st["model"])
    walls["egress_s"] = st.get("wall", time.time() - t)
    t = time.time()
    t = time.time()
    labels = make_route_labels(heads, inp, a.work, a.seed, max_routes=a.max_routes)
    # Every later phase trains on these goals (the label's g_t stays in local_goal_label).
    ds.t["local_goal_label"] = ds.t["local_goal"]
    ds.t["local_goal"] = labels["goals"]
    walls["routes_s"] = labels.get("wall", time.time() - t)
    t = time.time()
    st_np = train_navpred(heads, inp, tr, E(a.epochs_navpred), a.work, gen, a.lambda_theta, a.lambda_c_np, labels)
    heads.navpred.load_state_dict(st_np["model"])
    walls["navpred_s"] = st_np.get("wall", time.time() - t)
    heads.eval()
    t = time.time()
    mode_test = {"separator": a.mode_separator, "min_peak": a.mode_min_peak}
    targets = make_targets(heads, inp, a.work, a.paths, a.seed, tr, a.residual_std, a.residual_scale or None,
                           mode_test=mode_test)
    scale = targets["stats"]["scale"]
    heads.config.residual_scale = scale
    if a.generator_targets == "gt":
        targets = label_targets(inp, targets, labels, a.work, "gt")
    elif a.generator_input == "occupancy":
        targets = label_targets(inp, targets, labels, a.work, "labels", n_per=a.paths)
    walls["targets_s"] = targets.get("wall", time.time() - t)
    heads.train()
    t = time.time()
    st_gen = train_generator(heads, inp, tr, targets, E(a.epochs_generator), a.work, gen, a.lambda_c_gen,
                             scale, gen_input=a.generator_input, velocity=not a.no_velocity,
                             side_p=a.side_conditioning)
    heads.generator.load_state_dict(st_gen["model"])
    walls["generator_s"] = st_gen.get("wall", time.time() - t)
    heads.eval()
    t = time.time()
    val = validate(heads, inp, va, targets, a.lambda_theta, a.lambda_c_np, scale, seed=a.seed, labels=labels,
                   gen_input=a.generator_input, velocity=not a.no_velocity)
    walls["validate_s"] = time.time() - t
    walls["this_run_s"] = time.time() - t0
    walls["training_total_s"] = sum(walls[k] for k in ("load_s", "egress_s", "routes_s", "navpred_s", "targets_s",
                                                       "generator_s", "validate_s"))
    if a.data_wall_s is not None:
        walls["frames_and_cache_s"] = a.data_wall_s
    hists = {"egress": st["hist"], "navpred": st_np["hist"], "generator": st_gen["hist"]}
    meta = default_metadata()
    # The camera and grid the frames were made with (the runtime refuses a navigator set up
    # otherwise); datasets without them keep the defaults.
    cam, grid = ds.manifest.get("camera"), ds.manifest.get("grid")
    if cam and "fx" in cam:
        meta["camera"] = {"width": int(cam["width"]), "height": int(cam["height"]),
                          "hfov_deg": round(math.degrees(2 * math.atan(cam["width"] / 2 / cam["fx"])), 4),
                          "height_m": cam["height_m"], "pitch": cam["pitch_rad"]}
    if grid:
        meta["grid"] = {"rows": int(grid["rows"]), "cols": int(grid["cols"]),
                        "resolution": grid["resolution"], "x_min": grid["x_min"], "y_min": grid["y_min"]}
    standin = ds.encoder.startswith("standin")
    meta["encoder"].update({"identity": ds.encoder, "standin": standin})
    meta["training"] = {
        "trained": True,
        "note": ("trained against the seeded STAND-IN encoder (random ViT-S weights), not Depth Anything V2: "
                 "retrain with `tinynav train --encoder <checkpoint>` for the real one") if standin else
                "trained against the encoder checkpoint named by encoder.identity",
        "dataset": {"frames": ds.n, "train": int(len(tr)), "validation": int(len(va)),
                    "scenes": len(ds.manifest["scenes"]), "seed": ds.manifest["config"]["seed"],
                    "format": ds.manifest["format"]},
        "seed": a.seed,
        "epochs": {"egress": E(a.epochs_egress), "navpred": E(a.epochs_navpred), "generator": E(a.epochs_generator)},
        "loss_weights": {"lambda_theta": a.lambda_theta, "lambda_c_navpred": a.lambda_c_np,
                         "lambda_c_generator": a.lambda_c_gen},
        "posterior_paths_per_frame": a.paths,
        "side_conditioning": a.side_conditioning,
        "posterior_mode_test": mode_test,
        # The route supervision and the residual normalisation (scale = heads.residual_scale).
        "route_labels": {"max_routes": a.max_routes, "stretch": 1.3, "frames_by_route_count": labels["histogram"],
                         "goals": "a third each: label g_t, egress soft arg-max, egress sample (occlusion-clamped on "
                                  "the true map), then the fallback rule",
                         "two_route_share_by_goal_kind": labels.get("two_route_share_by_goal_kind")},
        "residual": dict(targets["stats"], clipped_fraction=targets["clipped"]),
        "feature_precision": ds.manifest.get("encoder_precision") or "cpu f32",
        # How the heads are fed (the Rust navigator reads this and feeds them the same way).
        "inputs": {"generator": a.generator_input, "velocity": not a.no_velocity, "goal": not a.no_goal},
        "ablation": ablation if gen_ablated or a.no_goal else None,
        "final_losses": {k: v[-1] for k, v in hists.items()},
        "loss_history": hists,
        "validation": val,
        "wall_s": walls,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }
    meta["training"]["processes"] = world()[1]
    if world()[0] == 0:
        cfg_out = export(heads, os.path.join(a.out, "heads.safetensors"), os.path.join(a.out, "heads.json"), meta)
        if a.loss_png:
            plot_losses(hists, a.loss_png)
        log(json.dumps({"validation": val, "wall_s": walls, "parameters": cfg_out["parameters"]}, indent=2))
    barrier()
    if world()[1] > 1:
        dist.destroy_process_group()


if __name__ == "__main__":
    main()
