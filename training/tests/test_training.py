"""Loss pieces, the route labels and posterior-mode targets, the B-spline fit, the dataset reader's errors, and a
tiny end-to-end training run on a synthetic dataset (losses fall, the export reloads)."""
import json
import math
import os

import numpy as np
import pytest
import torch
from safetensors.numpy import save_file

from tinynav_training import losses as L
from tinynav_training import routes as R
from tinynav_training.bspline import basis_matrix, decode_residual, encode_residual, greville, straight_line_control_points
from tinynav_training.data import DataError, Dataset
from tinynav_training.export import load
from tinynav_training.train import TrainError, candidate_spread, check_finite, main

G = L.Grid()


def test_raster_sums_to_one_and_equals_prior_at_k0():
    torch.manual_seed(0)
    g = torch.tensor([[4.0, 1.0], [2.0, -2.0]])
    s = torch.linspace(0, 1, 48).view(1, -1, 1)
    prior = s * g.unsqueeze(1)
    gt = prior + torch.stack([torch.zeros(48), 0.8 * torch.sin(math.pi * s[0, :, 0])], -1)
    taus = L.annealed_routes(prior, gt, 4)
    assert len(taus) == 4 and torch.allclose(taus[-1], gt)
    # alpha_0 = 0 is the prior itself.
    t0 = (1 - 0 / 4) * prior + 0 * gt
    assert torch.allclose(L.raster(t0, G), L.raster(prior, G))
    for tau in taus:
        t = L.raster(tau, G)
        assert torch.allclose(t.sum((1, 2)), torch.ones(2), atol=1e-5)
        assert (t >= 0).all()
    # Mass lies along the route: the cell under the route's midpoint beats a far corner.
    t = L.raster(prior, G)
    r, c = G.to_cell(prior[0, 24]).round().long().tolist()
    assert t[0, r, c] > 100 * t[0, 0, 0]


def test_heading_targets_on_a_circle_are_tangent():
    a = torch.linspace(-1.2, 1.2, 200)
    circ = torch.stack([3.0 + 2.0 * torch.cos(a), 2.0 * torch.sin(a)], -1).unsqueeze(0)  # centre (3, 0), r 2
    th = L.tangent_targets(circ, G, samples=200)
    cells = G.centres().view(64, 64, 2)
    # Cells near the circle: the target is perpendicular to the radius.
    rad = cells - torch.tensor([3.0, 0.0])
    dist = rad.norm(dim=-1)
    ang = torch.atan2(rad[..., 1], rad[..., 0])
    near = ((dist - 2.0).abs() < 0.15) & (ang.abs() < 1.1)
    t = th[0].permute(1, 2, 0)
    dot = (t * rad / dist.unsqueeze(-1)).sum(-1)
    assert near.sum() > 50
    assert dot[near].abs().max() < 0.1
    assert torch.allclose(t[near].norm(dim=-1), torch.ones(int(near.sum())), atol=1e-5)
    # Counter-clockwise (increasing angle): at the far point (x = 5, y = 0) it points left (+y).
    r, c = G.to_cell(torch.tensor([5.0, 0.0])).round().long().tolist()
    assert t[r, c, 1] > 0.9


def test_collision_mass_and_coll_on_hand_made_maps():
    occ = torch.zeros(1, 64, 64)
    occ[0, :32] = 1  # the far half is occupied
    logits = torch.zeros(1, 64, 64)
    assert abs(L.collision_mass(logits, occ).item() - 0.5) < 1e-6
    logits[0, 32:] = 50.0  # all mass on the near half
    assert L.collision_mass(logits, occ).item() < 1e-6
    # coll: mean cost along the curve; a costmap that is 1 on the left half (y > 0).
    cost = torch.zeros(1, 64, 64)
    cost[0, :, :32] = 1.0  # column 0 = left
    basis = basis_matrix(8, 32)
    left = straight_line_control_points(torch.tensor([[4.0, 2.0]])).unsqueeze(1)
    right = straight_line_control_points(torch.tensor([[4.0, -2.0]])).unsqueeze(1)
    cl, cr = L.coll(cost, left, G, basis), L.coll(cost, right, G, basis)
    assert cl.item() > 0.85 and cr.item() < 0.15


def test_coll_is_differentiable():
    cost = torch.rand(2, 64, 64)
    delta = torch.zeros(2, 3, 6, 2, requires_grad=True)
    goal = torch.tensor([[4.0, 0.5], [3.0, -1.0]])
    line = greville(8).float().view(1, 1, -1, 1) * goal.view(-1, 1, 1, 2)
    ctrl = line.expand(-1, 3, -1, -1).clone()
    ctrl[:, :, 1:-1] = ctrl[:, :, 1:-1] + delta
    L.coll(cost, ctrl, G, basis_matrix(8, 32)).sum().backward()
    assert delta.grad is not None and delta.grad.abs().sum() > 0
    assert torch.isfinite(delta.grad).all()


def test_pinned_fit_reproduces_the_spline_it_was_made_from():
    torch.manual_seed(1)
    goal = torch.tensor([[4.5, -1.0], [2.0, 2.5]])
    delta = 0.4 * torch.randn(2, 6, 2)
    ctrl = decode_residual(delta, goal, scale=2.0)
    pts = basis_matrix(8, 32) @ ctrl  # uniform parameter: samples of the curve
    fit = L.fit_pinned_residual(pts, goal, scale=2.0)
    assert (fit - delta).abs().max() < 1e-4
    # The NumPy twin (used by the target workers) agrees.
    fit = L.pinned_fit_matrix(8, 32)
    for k in range(2):
        d = L.fit_pinned_residual_np(pts[k].double().numpy(), goal[k].numpy(), fit, scale=2.0)
        assert np.abs(d - delta[k].numpy()).max() < 1e-4
        assert np.allclose(L.resample_np(pts[k].double().numpy(), 32), L.resample(pts[k:k + 1], 32)[0].numpy(), atol=1e-5)
    # The straight line has a zero residual (Greville prior).
    line = basis_matrix(8, 32) @ straight_line_control_points(goal)
    assert L.fit_pinned_residual(line, goal).abs().max() < 1e-5
    assert encode_residual(straight_line_control_points(goal)).abs().max() < 1e-6


def _clearance(occupied):
    """True clearance (m) of a 64×64 occupied mask, as the dataset stores it."""
    from scipy.ndimage import distance_transform_edt
    c = distance_transform_edt(~occupied) * G.res - 0.5 * G.res
    c[occupied] = -G.res
    return c


def _box(cx, cy, hx, hy):
    p = R.centres(G)
    return ((np.abs(p[:, 0] - cx) < hx) & (np.abs(p[:, 1] - cy) < hy)).reshape(64, 64)


def _mid_lateral(p):
    return float(R.resample(p, 33)[16, 1])


def test_route_labels_find_both_ways_round_a_box_and_one_in_the_open():
    # A 1 m box centred on the line to g_t: one route each side, the shortest first, both ends pinned.
    rs = R.route_set(_clearance(_box(2.5, 0.0, 0.5, 0.5)), (4.5, 0.0), G)
    assert len(rs) == 2
    assert sorted(np.sign([_mid_lateral(r) for r in rs])) == [-1, 1]
    for r in rs:
        assert np.allclose(r[0], 0) and np.allclose(r[-1], (4.5, 0.0))
        assert min(abs(_mid_lateral(r)), 9) > 0.8          # round the box with the robot's clearance
    lens = [np.linalg.norm(np.diff(r, axis=0), axis=1).sum() for r in rs]
    assert lens[0] <= lens[1] + 1e-9 and lens[1] <= 1.3 * lens[0] + 0.2
    # Open floor: a V through a side cell is not another way round anything.
    assert len(R.route_set(np.full((64, 64), 5.0), (4.5, 1.0), G)) == 1
    # A wall with one door: one route, through the door.
    wall = _box(3.0, 0.0, 0.1, 9.0) & ~_box(3.0, 0.0, 0.2, 0.5)
    rs = R.route_set(_clearance(wall), (5.0, 2.0), G)
    assert len(rs) == 1
    at_wall = rs[0][np.argmin(np.abs(rs[0][:, 0] - 3.0))]
    assert abs(at_wall[1]) < 0.5
    # The trainer's fixed-size labels: unused slots repeat the shortest.
    lab, n = R.route_labels(_clearance(_box(2.5, 0.0, 0.5, 0.5)), (4.5, 0.0), G, max_routes=4)
    assert n == 2 and lab.shape == (4, 48, 2) and np.array_equal(lab[2], lab[1]) and np.array_equal(lab[3], lab[1])
    # A goal inside an obstacle is reached at the nearest reachable cell, then the goal itself.
    rs = R.route_set(_clearance(_box(4.5, 0.0, 0.5, 0.5)), (4.5, 0.0), G)
    assert len(rs) >= 1 and np.allclose(rs[0][-1], (4.5, 0.0))


def test_posterior_targets_take_each_mode_by_its_mass():
    # Two corridors round a box carrying 70 % and 30 % of the posterior.
    rs = R.route_set(_clearance(_box(2.5, 0.0, 0.5, 0.5)), (4.5, 0.0), G)
    pts = R.centres(G)
    d = [np.sqrt(((pts[:, None] - R.resample(r, 60)[None]) ** 2).sum(-1)).min(1) for r in rs]
    post = (0.7 * np.exp(-d[0] ** 2 / 0.02) + 0.3 * np.exp(-d[1] ** 2 / 0.02)).reshape(64, 64)
    post /= post.sum()
    out, share, mode = R.posterior_modes(post, (4.5, 0.0), G, 16, np.random.default_rng(0))
    assert len(out) == 16 and len(share) == 2
    assert abs(share[0] - 0.7) < 0.1
    side = np.sign([_mid_lateral(p) for p in out])
    first = np.sign(_mid_lateral(rs[0]))
    assert 9 <= (side == first).sum() <= 13 and (side == -first).sum() >= 3
    for p in out:
        assert np.allclose(p[0], 0) and np.allclose(p[-1], (4.5, 0.0))
    # A bent single corridor: every target follows it.
    post = np.full((64, 64), 1e-6)
    post[20:64, 10:14] = 1.0   # rows 20..63 (x 0..4.4 m), cols 10..13 (y ~ +1.9..+2.2 m)
    post[16:22, 10:40] = 1.0   # across at x ~ 4.4..4.8 m
    post /= post.sum()
    out, share, _ = R.posterior_modes(post, (4.6, -0.5), G, 4, np.random.default_rng(0))
    assert len(share) == 1
    for p in out:
        assert (p[:, 1] > 1.5).mean() > 0.4


def test_mixture_targets_and_spread():
    a = torch.stack([torch.linspace(0, 4, 48), torch.full((48,), 1.0)], -1)
    b = torch.stack([torch.linspace(0, 4, 48), torch.full((48,), -1.0)], -1)
    taus = torch.stack([a, b]).unsqueeze(0)
    t = L.mixture_raster(taus, torch.tensor([[0.5, 0.5]]), G)
    assert abs(float(t.sum()) - 1) < 1e-5
    left, right = t[0, :, :32].sum(), t[0, :, 32:].sum()
    assert abs(float(left - right)) < 1e-3
    # Tangents of several routes: the nearest one's direction (+x here for both).
    h = L.tangent_targets(taus, G)
    assert h.shape == (1, 2, 64, 64) and float(h[0, 0].mean()) > 0.99
    # Spread at half the arc length and both sides of the line.
    sp, both = candidate_spread(taus, torch.tensor([[4.0, 0.0]]))
    assert abs(float(sp[0]) - 2.0) < 1e-4 and bool(both[0])


def _write_synthetic(folder, n=96, seed=0, encoder="standin-vits14-seed0", break_shard=None):
    """A dataset folder in the export format with learnable synthetic structure: the egress target
    is the patch whose token carries a marker; the path bends by the sign of the goal's y."""
    rng = np.random.default_rng(seed)
    os.makedirs(folder, exist_ok=True)
    gh, gw, shard = 9, 16, 48
    shards = []
    for si, start in enumerate(range(0, n, shard)):
        m = min(shard, n - start)
        tokens = rng.standard_normal((m, gh, gw, 384)).astype(np.float16) * 0.1
        cell = np.stack([rng.integers(5, 9, m), rng.integers(0, gw, m)], 1).astype(np.int32)
        tokens[np.arange(m), cell[:, 0], cell[:, 1], :8] = 3.0
        target = np.zeros((m, gh, gw), np.float32)
        target[np.arange(m), cell[:, 0], cell[:, 1]] = 1.0
        goal = np.stack([rng.uniform(3, 9, m), rng.uniform(-3, 3, m)], 1).astype(np.float32)
        g_t = np.stack([rng.uniform(2, 5, m), rng.uniform(-1.5, 1.5, m)], 1).astype(np.float32)
        s = np.linspace(0, 1, 61)[None, :, None]
        path = (s * np.concatenate([g_t * 1.2], 1)[:, None, :]).astype(np.float32)
        path[:, :, 1] += (np.sign(goal[:, 1:2]) * 0.6 * np.sin(np.pi * s[..., 0])).astype(np.float32)
        occ = np.ones((m, 64, 64), np.uint8)
        occ[:, :10, :10] = 2
        clear = np.broadcast_to(_clearance(occ[0] == 2), (m, 64, 64)).astype(np.float16)
        t = {
            "goal": goal, "velocity": rng.uniform(0, 0.5, (m, 2)).astype(np.float32), "path": path,
            "path_valid": np.full(m, 61, np.int32), "egress_cell": cell, "egress_target": target,
            "egress_kind": np.zeros(m, np.uint8), "local_goal": g_t, "local_goal_ray": g_t,
            "occupancy": occ, "true_clearance": clear, "costmap": rng.uniform(0, 1, (m, 64, 64)).astype(np.float32),
            "scene_seed": (np.arange(start, start + m) // 8).astype(np.uint64), "family": np.zeros(m, np.uint8),
            "egress_pixel": np.zeros((m, 2), np.float32), "pose": np.zeros((m, 3), np.float32),
        }
        name = f"shard_{si:05d}.safetensors"
        save_file(t, os.path.join(folder, name), metadata={"first_frame": str(start)})
        save_file({"tokens": tokens}, os.path.join(folder, f"features_{si:05d}.safetensors"),
                  metadata={"encoder": encoder})
        shards.append([name, m])
    if break_shard is not None:
        p = os.path.join(folder, shards[break_shard][0])
        with open(p, "rb") as f:
            b = f.read()
        with open(p, "wb") as f:
            f.write(b[: len(b) // 2])
    manifest = {
        "format": "tinynav-dataset/3", "frames": n, "shards": shards, "encoder": encoder,
        "scenes": [["home", i] for i in range(n // 8)],
        "config": {"patch_grid": [gh, gw], "seed": seed},
        "camera": {"width": 640, "height": 360, "fx": 476.6, "fy": 476.6, "cx": 320, "cy": 180,
                   "height_m": 0.45, "pitch_rad": 0.0, "forward_offset_m": 0.0},
    }
    with open(os.path.join(folder, "manifest.json"), "w") as f:
        json.dump(manifest, f)
    return folder


def test_dataset_errors_are_clear(tmp_path):
    with pytest.raises(DataError, match="no manifest"):
        Dataset(str(tmp_path / "none"))
    bad = _write_synthetic(str(tmp_path / "trunc"), break_shard=1)
    with pytest.raises(DataError, match="cannot read shard"):
        Dataset(bad)
    ok = _write_synthetic(str(tmp_path / "ok"))
    os.remove(os.path.join(ok, "features_00001.safetensors"))
    with pytest.raises(DataError, match="feature cache"):
        Dataset(ok)
    other = _write_synthetic(str(tmp_path / "other"))
    with pytest.raises(DataError, match="made by encoder"):
        Dataset(other, expect_encoder="fnv64-0123456789abcdef")
    # A cache written by another encoder than the manifest names.
    mixed = _write_synthetic(str(tmp_path / "mixed"))
    save_file({"tokens": np.zeros((48, 9, 16, 384), np.float16)}, os.path.join(mixed, "features_00001.safetensors"),
              metadata={"encoder": "fnv64-ffffffffffffffff"})
    with pytest.raises(DataError, match="made by encoder"):
        Dataset(mixed)


def test_nan_loss_stops_with_a_clear_error():
    with pytest.raises(TrainError, match="finished phases are kept"):
        check_finite("navpred", torch.tensor(float("nan")))


def test_tiny_end_to_end_run_learns_and_exports(tmp_path):
    data = _write_synthetic(str(tmp_path / "data"), n=96)
    work, out = str(tmp_path / "work"), str(tmp_path / "out")
    args = ["--data", data, "--work", work, "--out", out, "--epochs-egress", "6", "--epochs-navpred", "3",
            "--epochs-generator", "6", "--paths", "2", "--threads", "2"]
    main(args)
    st = {k: torch.load(os.path.join(work, f"{k}.pt"), weights_only=False) for k in ("egress", "navpred", "generator")}
    for k, s in st.items():
        assert s["hist"][-1] < s["hist"][0], f"{k} loss did not fall: {s['hist']}"
    cfg = json.load(open(os.path.join(out, "heads.json")))
    assert cfg["training"]["trained"] and cfg["encoder"]["standin"]
    assert "STAND-IN" in cfg["training"]["note"]
    # The residual scale comes from the targets' statistics and is recorded with them.
    res = cfg["training"]["residual"]
    assert cfg["heads"]["residual_scale"] == res["scale"] > 0
    assert abs(res["rms_m"] / res["scale"] - res["target_std"]) < 1e-6 or res["scale"] == 0.05
    heads = load(os.path.join(out, "heads.safetensors"), os.path.join(out, "heads.json"))
    ref = torch.load(os.path.join(work, "egress.pt"), weights_only=False)["model"]
    for k, v in ref.items():
        assert torch.equal(heads.egress.state_dict()[k], v)
    # Resuming a finished run redoes nothing and gives the same weights.
    before = open(os.path.join(out, "heads.safetensors"), "rb").read()
    main(args)
    assert open(os.path.join(out, "heads.safetensors"), "rb").read() == before
    # The work folder belongs to this data: another dataset is refused.
    other = _write_synthetic(str(tmp_path / "data2"), n=48, encoder="fnv64-0000000000000001")
    with pytest.raises(SystemExit, match="use another --work"):
        main(["--data", other, "--work", work, "--out", out])


def test_ablations_retrain_only_the_generator_and_record_their_inputs(tmp_path):
    data = _write_synthetic(str(tmp_path / "data"), n=96)
    base, out = str(tmp_path / "base"), str(tmp_path / "out")
    common = ["--data", data, "--epochs-egress", "2", "--epochs-navpred", "1", "--epochs-generator", "3",
              "--paths", "2", "--threads", "2"]
    main(common + ["--work", base, "--out", out])
    assert json.load(open(os.path.join(out, "heads.json")))["training"]["ablation"] is None
    for flags, inputs, targets in [
        (["--generator-targets", "gt"], {"generator": "posterior", "velocity": True, "goal": True}, "gt"),
        (["--generator-input", "occupancy"], {"generator": "occupancy", "velocity": True, "goal": True}, "posterior"),
        (["--no-velocity"], {"generator": "posterior", "velocity": False, "goal": True}, "posterior"),
    ]:
        work, aout = str(tmp_path / f"w{len(flags)}{flags[-1]}"), str(tmp_path / f"o{len(flags)}{flags[-1]}")
        main(common + ["--work", work, "--out", aout, "--from-work", base] + flags)
        cfg = json.load(open(os.path.join(aout, "heads.json")))
        assert cfg["training"]["inputs"] == inputs
        assert cfg["training"]["ablation"]["generator_targets"] == targets
        # Egress and navigation predictor are the base run's; the generator is retrained.
        a = load(os.path.join(aout, "heads.safetensors"), os.path.join(aout, "heads.json"))
        b = load(os.path.join(out, "heads.safetensors"), os.path.join(out, "heads.json"))
        for part in ("egress", "navpred"):
            for k, v in getattr(b, part).state_dict().items():
                assert torch.equal(getattr(a, part).state_dict()[k], v), f"{flags}: {part}.{k} changed"
        assert any(not torch.equal(a.generator.state_dict()[k], v) for k, v in b.generator.state_dict().items())
    # No-goal exploration: only the egress head is retrained, on zeroed goal inputs.
    ng, ngo = str(tmp_path / "ng"), str(tmp_path / "ngo")
    main(common + ["--work", ng, "--out", ngo, "--from-work", base, "--no-goal"])
    cfg = json.load(open(os.path.join(ngo, "heads.json")))
    assert cfg["training"]["inputs"] == {"generator": "posterior", "velocity": True, "goal": False}
    a = load(os.path.join(ngo, "heads.safetensors"), os.path.join(ngo, "heads.json"))
    for part in ("navpred", "generator"):
        for k, v in getattr(b, part).state_dict().items():
            assert torch.equal(getattr(a, part).state_dict()[k], v), f"no-goal: {part}.{k} changed"
    assert any(not torch.equal(a.egress.state_dict()[k], v) for k, v in b.egress.state_dict().items())
    # The ground-truth targets reproduce each frame's route: decoded, they lie on the path.
    gt = torch.load(os.path.join(str(tmp_path / "w2gt"), "targets_gt.pt"), weights_only=False)
    assert gt["delta"].shape == (96, 1, 6, 2) and gt["clipped"] < 0.05
    with pytest.raises(SystemExit, match="has no"):
        main(common + ["--work", str(tmp_path / "x"), "--out", aout, "--from-work", str(tmp_path / "nothing")])


def test_torchrun_two_processes_match_one(tmp_path):
    """The same tiny run in one process and as 2 gloo ranks under torchrun: every phase's loss
    history agrees within 1e-5 relative (the N-rank step is the one-process step on the whole
    batch up to float summation order: the same batches and noise on every rank, each rank's slice
    weighted by its share, gradients summed), and both export heads."""
    import subprocess
    import sys

    data = _write_synthetic(str(tmp_path / "data"), n=96)
    common = ["--data", data, "--epochs-egress", "3", "--epochs-navpred", "2", "--epochs-generator", "3",
              "--paths", "2", "--threads", "1"]
    one_w, one_o = str(tmp_path / "w1"), str(tmp_path / "o1")
    main(common + ["--work", one_w, "--out", one_o])
    two_w, two_o = str(tmp_path / "w2"), str(tmp_path / "o2")
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                        "-m", "tinynav_training.train"] + common + ["--work", two_w, "--out", two_o],
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    worst = 0.0
    for k in ("egress", "navpred", "generator"):
        h1 = torch.load(os.path.join(one_w, f"{k}.pt"), weights_only=False)["hist"]
        h2 = torch.load(os.path.join(two_w, f"{k}.pt"), weights_only=False)["hist"]
        assert len(h1) == len(h2)
        for a, b in zip(h1, h2):
            worst = max(worst, abs(a - b) / max(abs(a), 1e-12))
    print(f"torchrun 2 ranks vs 1 process: worst relative loss difference {worst:.2e}")
    assert worst <= 1e-5, worst
    j1 = json.load(open(os.path.join(one_o, "heads.json")))
    j2 = json.load(open(os.path.join(two_o, "heads.json")))
    assert (j1["training"]["processes"], j2["training"]["processes"]) == (1, 2)


def test_side_halves_and_target_sides_follow_the_runtime_split():
    """`side_halves` is the batch twin of `navigator::sides::side_posterior` (cells within half a
    cell of the line in both halves, each half scaled to the posterior's mass, a half under 2 % is
    no way), `target_sides` the side of a target's middle."""
    import torch
    from tinynav_training.losses import Grid
    from tinynav_training.train import side_halves, target_sides
    g = Grid()
    c = g.centres()
    gen = torch.Generator().manual_seed(3)
    p = torch.rand(3, 64, 64, generator=gen)
    p[2].view(-1)[c[:, 1] > -0.1] = 0.0  # frame 2: nothing left of (or on) the line to (4, 0)
    p = p / p.flatten(1).sum(-1).view(-1, 1, 1)
    goal = torch.tensor([[4.0, 0.0], [3.0, 3.0], [4.0, 0.0]])
    side = torch.tensor([1.0, -1.0, 1.0])
    h, ok = side_halves(p, goal, g, side)
    assert ok.tolist() == [True, True, False]
    assert torch.allclose(h[:2].flatten(1).sum(-1), torch.ones(2), atol=1e-5)
    dirv = goal / goal.norm(dim=-1, keepdim=True)
    lat = side.view(-1, 1) * (dirv[:, :1] * c[:, 1] - dirv[:, 1:] * c[:, 0])
    for b in range(2):
        kept = h[b].flatten() > 0
        assert bool((lat[b][kept] > -0.05 - 1e-6).all()) and bool((lat[b][~kept] <= -0.05 + 1e-6).all())
    d = torch.zeros(1, 3, 12)
    d[0, 0, [5, 7]] = 0.5  # control points 3-4 left of the line
    d[0, 1, [5, 7]] = -0.5
    d[0, 2, [5, 7]] = 0.01  # within 5 cm: both
    assert target_sides(d, goal[:1], 1.0).tolist() == [[1.0, -1.0, 0.0]]
