#!/usr/bin/env python3
"""Writes tests/fixtures/geometry_scipy.safetensors: independent references for the geometry CPU code.

- EDT: scipy.ndimage.distance_transform_edt on seeded random occupancy masks of odd sizes.
  Stored: `edt.<name>.occupied` (u8 mask, rows x cols) and `edt.<name>.sq` (u32 squared distance in
  cells, exact: round(d**2)). scipy measures the distance of each non-zero element to the nearest
  zero, so it is called on `~occupied`.
- Depth median: scipy.ndimage.generic_filter(numpy.nanmedian, size 3, mode "nearest") on seeded
  random depth images with invalid values (NaN, +-Inf, 0, negatives -> NaN before filtering; an
  all-NaN window -> 0). Stored: `median.<name>.depth` (f32, H x W, the raw values) and
  `median.<name>.out`. On the clean case it is also checked against ndimage.median_filter.
- B-spline: scipy.interpolate.BSpline, clamped uniform cubic knots, seeded random control points.
  Stored: `bspline.<name>.ctrl` (f32, n x 2) and `bspline.<name>.samples` (f32, S x 2).

Run: python3 tools/make_geometry_fixtures.py [--check]   (--check: regenerate and compare to the
committed file, exit 1 on a difference). Needs numpy, scipy, safetensors.
"""
import argparse
import os
import sys
import warnings

import numpy as np
from scipy import interpolate, ndimage
from safetensors.numpy import load_file, save_file

OUT = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures", "geometry_scipy.safetensors")


def build():
    rng = np.random.default_rng(20261212)
    t = {}
    for name, (rows, cols, density) in {
        "a": (37, 53, 0.05),
        "b": (64, 64, 0.01),
        "c": (1, 9, 0.3),
        "d": (29, 1, 0.2),
        "e": (101, 67, 0.3),
        "full": (5, 7, 1.0),
    }.items():
        occ = rng.random((rows, cols)) < density
        occ.flat[rng.integers(occ.size)] = True  # scipy needs at least one zero in ~occ
        d = ndimage.distance_transform_edt(~occ)
        t[f"edt.{name}.occupied"] = occ.astype(np.uint8)
        t[f"edt.{name}.sq"] = np.rint(d * d).astype(np.uint32)
    for name, (n, s) in {"n8s32": (8, 32), "n5s9": (5, 9), "n13s17": (13, 17)}.items():
        ctrl = rng.uniform(-3.0, 6.0, size=(n, 2)).astype(np.float32)
        knots = np.concatenate([[0.0] * 3, np.arange(n - 2, dtype=np.float64), [n - 3.0] * 3])
        spline = interpolate.BSpline(knots, ctrl.astype(np.float64), 3, extrapolate=False)
        u = (n - 3) * np.arange(s) / (s - 1)
        t[f"bspline.{name}.ctrl"] = ctrl
        t[f"bspline.{name}.samples"] = spline(u).astype(np.float32)
    mrng = np.random.default_rng(20261215)
    for name, (h, w, bad) in {"a": (23, 37, 0.15), "b": (1, 9, 0.2), "c": (17, 1, 0.3),
                              "clean": (19, 29, 0.0), "holes": (11, 13, 0.7)}.items():
        d = mrng.uniform(0.2, 6.0, size=(h, w)).astype(np.float32)
        mask = mrng.random((h, w)) < bad
        d[mask] = mrng.choice(np.array([np.nan, np.inf, -np.inf, 0.0, -1.5], np.float32), mask.sum())
        x = np.where(np.isfinite(d) & (d > 0), d, np.nan).astype(np.float32)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            m = ndimage.generic_filter(x, np.nanmedian, size=3, mode="nearest")
        m = np.where(np.isnan(m), 0.0, m).astype(np.float32)
        if bad == 0.0:
            assert np.array_equal(m, ndimage.median_filter(d, size=3, mode="nearest"))
        t[f"median.{name}.depth"] = d
        t[f"median.{name}.out"] = m
    return t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    t = build()
    if args.check:
        old = load_file(OUT)
        bad = [k for k in t if k not in old or not np.array_equal(old[k], t[k], equal_nan=True)]
        bad += [k for k in old if k not in t]
        if bad:
            print("fixture differs from regenerated:", bad)
            sys.exit(1)
        print(f"fixture {OUT} reproduced exactly ({len(t)} tensors)")
        return
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    save_file(t, OUT)
    print(f"wrote {OUT} ({len(t)} tensors)")


if __name__ == "__main__":
    main()
