#!/usr/bin/env python3
"""Median time of scipy.ndimage.distance_transform_edt on 3%-occupied grids (called by benches/ratios.rs)."""
import time

import numpy as np
from scipy import ndimage

rng = np.random.default_rng(0)
for side in (64, 256, 512):
    occ = rng.random((side, side)) < 0.03
    times = []
    for _ in range(15):
        t = time.perf_counter()
        ndimage.distance_transform_edt(~occ)
        times.append((time.perf_counter() - t) * 1e3)
    print(f"| scipy edt {side}x{side} | | {sorted(times)[len(times) // 2]:.3f} | |")
