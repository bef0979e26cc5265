"""Reads a dataset written by `tinynav dataset --features` / `tinynav train` (manifest.json,
shard_XXXXX.safetensors, features_XXXXX.safetensors) into memory, with clear errors for missing
or corrupt shards and for a feature cache made by another encoder."""
import json
import math
import os
from dataclasses import dataclass

import numpy as np
import torch
from safetensors import safe_open
from safetensors.numpy import load_file

FORMAT = "tinynav-dataset/3"
KEYS = ["goal", "velocity", "path", "path_valid", "egress_cell", "egress_target", "egress_kind",
        "local_goal", "local_goal_ray", "occupancy", "costmap", "true_clearance", "scene_seed", "family"]


class DataError(RuntimeError):
    pass


@dataclass
class Camera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    height_m: float
    pitch: float
    forward: float

    def rotation(self):
        """Robot-frame images of camera x (right), y (down), z (forward), as matrix columns."""
        base = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        c, s = math.cos(self.pitch), math.sin(self.pitch)
        ry = torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        return ry @ base

    def patch_geometry(self, gh, gw):
        """Patch centres (gh*gw, 2) in raw pixels, normalised (u, v) in [-1, 1] (gh, gw, 2) and
        ray bearings (gh, gw) — as the runtime's `patch_rays`."""
        pw, ph = self.width / gw, self.height / gh
        r = torch.arange(gh, dtype=torch.float32)
        c = torch.arange(gw, dtype=torch.float32)
        u = ((c + 0.5) * pw).view(1, -1).expand(gh, gw)
        v = ((r + 0.5) * ph).view(-1, 1).expand(gh, gw)
        d = torch.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, torch.ones_like(u)], -1) @ self.rotation().T
        bearing = torch.atan2(d[..., 1], d[..., 0])
        uv = torch.stack([((c + 0.5) / gw * 2 - 1).view(1, -1).expand(gh, gw),
                          ((r + 0.5) / gh * 2 - 1).view(-1, 1).expand(gh, gw)], -1)
        return torch.stack([u, v], -1).view(-1, 2), uv, bearing

    def half_fov(self):
        return max(math.atan(self.cx / self.fx), math.atan((self.width - self.cx) / self.fx))

    def ray_ground(self, px, grid, max_range):
        """Twin of camera::ray_ground_params: (B, 2) pixels -> (B, 2) ground points clamped
        along the bearing to `max_range` and into the window."""
        rot = self.rotation()
        d = torch.stack([(px[:, 0] - self.cx) / self.fx, (px[:, 1] - self.cy) / self.fy,
                         torch.ones_like(px[:, 0])], -1) @ rot.T
        t = torch.tensor([self.forward, 0.0, self.height_m])
        s = torch.where(d[:, 2] < -1e-6, -t[2] / torch.where(d[:, 2] < -1e-6, d[:, 2], -torch.ones_like(d[:, 2])),
                        torch.zeros_like(d[:, 2]))
        p = t[:2] + s.unsqueeze(-1) * d[:, :2]
        r = (p - t[:2]).norm(dim=-1)
        hit = (d[:, 2] < -1e-6) & (r <= max_range)
        h = d[:, :2].norm(dim=-1, keepdim=True).clamp(min=1e-9)
        p = torch.where(hit.unsqueeze(-1), p, t[:2] + max_range * d[:, :2] / h)
        eps = 1e-3
        lo = torch.tensor([grid.x_min + eps, grid.y_min + eps])
        hi = torch.tensor([grid.x_max - eps, grid.y_max - eps])
        v = p - t[:2]
        k = torch.ones_like(r)
        for ax in range(2):
            k = torch.where(p[:, ax] > hi[ax], torch.minimum(k, (hi[ax] - t[ax]) / v[:, ax]), k)
            k = torch.where(p[:, ax] < lo[ax], torch.minimum(k, (lo[ax] - t[ax]) / v[:, ax]), k)
        outside = ((p < lo) | (p > hi)).any(-1)
        clipped = torch.maximum(torch.minimum(t[:2] + k.clamp(min=0).unsqueeze(-1) * v, hi), lo)
        return torch.where(outside.unsqueeze(-1), clipped, p)


def soft_argmax_pixel(logits, pixels, gh, gw):
    """Twin of local_goal::soft_argmax_pixel: (B, gh*gw) logits -> (B,) arg-max, (B, 2) pixel."""
    b = logits.shape[0]
    best = logits.argmax(-1)
    r0, c0 = best // gw, best % gw
    z = logits.view(b, gh, gw)
    m = torch.gather(logits, 1, best.unsqueeze(1)).squeeze(1)
    wsum = torch.zeros(b)
    acc = torch.zeros(b, 2)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            r, c = r0 + dr, c0 + dc
            ok = (r >= 0) & (r < gh) & (c >= 0) & (c < gw)
            rr, cc = r.clamp(0, gh - 1), c.clamp(0, gw - 1)
            w = torch.exp(z[torch.arange(b), rr, cc] - m) * ok
            wsum = wsum + w
            acc = acc + w.unsqueeze(-1) * pixels[rr * gw + cc]
    return best, acc / wsum.unsqueeze(-1)


class Dataset:
    """All frames of a dataset folder in memory (tokens as f16)."""

    def __init__(self, folder, need_features=True, expect_encoder=None):
        mpath = os.path.join(folder, "manifest.json")
        if not os.path.exists(mpath):
            raise DataError(f"{folder}: no manifest.json (export the frames first)")
        with open(mpath) as f:
            self.manifest = json.load(f)
        if self.manifest.get("format") != FORMAT:
            raise DataError(f"{mpath}: format {self.manifest.get('format')!r}, expected {FORMAT!r}")
        cam = self.manifest["camera"]
        self.camera = Camera(int(cam["width"]), int(cam["height"]), cam["fx"], cam["fy"], cam["cx"], cam["cy"],
                             cam["height_m"], cam["pitch_rad"], cam["forward_offset_m"])
        self.patch_grid = tuple(self.manifest["config"]["patch_grid"])
        self.encoder = self.manifest.get("encoder")
        if expect_encoder is not None and self.encoder != expect_encoder:
            raise DataError(f"{folder}: feature cache made by encoder {self.encoder!r}, expected {expect_encoder!r}")
        parts = {k: [] for k in KEYS}
        tokens = []
        for name, n in self.manifest["shards"]:
            path = os.path.join(folder, name)
            try:
                t = load_file(path)
            except Exception as e:  # missing, truncated or not safetensors
                raise DataError(f"{path}: cannot read shard ({e}); rerun the export to remake it") from e
            for k in KEYS:
                if k not in t:
                    raise DataError(f"{path}: tensor {k!r} missing")
                if t[k].shape[0] != n:
                    raise DataError(f"{path}: {k} has {t[k].shape[0]} frames, manifest says {n}")
                parts[k].append(t[k])
            if need_features:
                fpath = os.path.join(folder, name.replace("shard_", "features_"))
                try:
                    with safe_open(fpath, "np") as f:
                        meta = f.metadata() or {}
                        tok = f.get_tensor("tokens")
                except Exception as e:
                    raise DataError(f"{fpath}: cannot read feature cache ({e}); rerun the export") from e
                if meta.get("encoder") != self.encoder:
                    raise DataError(f"{fpath}: made by encoder {meta.get('encoder')!r}, the manifest says {self.encoder!r}")
                if tok.shape[0] != n:
                    raise DataError(f"{fpath}: {tok.shape[0]} frames, manifest says {n}")
                tokens.append(tok)
        self.t = {k: torch.from_numpy(np.concatenate(v).astype(np.int64 if v[0].dtype in (np.uint64,) else v[0].dtype))
                  for k, v in parts.items()}
        self.tokens = torch.from_numpy(np.concatenate(tokens)) if need_features else None
        self.n = int(self.t["goal"].shape[0])
        self.t["true_clearance"] = self.t["true_clearance"].float()
        for k in ("goal", "velocity", "path", "local_goal", "costmap", "egress_target", "true_clearance"):
            if not torch.isfinite(self.t[k]).all():
                raise DataError(f"{folder}: non-finite values in {k}")

    def split(self, val_every=10):
        """Train / validation frame indices: every `val_every`-th training scene is held out."""
        seeds = self.t["scene_seed"]
        uniq = torch.unique(seeds)
        val_seeds = uniq[torch.arange(len(uniq)) % val_every == val_every - 1]
        is_val = torch.isin(seeds, val_seeds)
        return torch.nonzero(~is_val).squeeze(1), torch.nonzero(is_val).squeeze(1)
