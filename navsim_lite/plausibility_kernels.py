"""Compiled loops of the plausibility checks (docs/protocol.md#10-plausibility-checks): the
per-waypoint arithmetic of :func:`navsim_lite.plausibility.part_flags` over a whole part in one
pass, without numpy's (n, Ns) temporaries.

Bit-identical to the numpy expressions they replace (tested in tests/test_trust_plausibility.py):
the same IEEE operations in the same order, no fastmath (so no fused multiply-add), and ``hypot``
is the C library's in both numpy and numba. What numpy computes with its own SIMD code
(``cos``, ``sin``, ``arctan2``: SVML on AVX-512) and the row means (numpy's pairwise summation)
stay numpy calls around these kernels. Ego frame of each observation, metres, seconds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .engines import kernels as _kernels  # noqa: F401 (chooses the numba cache directory)


@njit(cache=True, error_model="numpy")
def speed_accel_max(speed_xy: np.ndarray, v0: np.ndarray, idx: np.ndarray, win_dt: float,
                    steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per observation: the largest step between consecutive speed waypoints (from the origin
    S_0 = 0), and the largest |Δv| / step over the windows ``idx`` of the waypoints (origin
    included) with v0 first (NaN where a value is NaN, as numpy's ``max``; -inf when there is
    no window). ``speed_xy`` (n, Ns, 2) m, ``v0`` (n,) m/s, ``win_dt`` s, ``steps`` (w,) s."""
    n, ns = speed_xy.shape[0], speed_xy.shape[1]
    seg_max = np.empty(n)
    acc_max = np.full(n, -np.inf)
    w = idx.size - 1
    for i in range(n):
        best, nan = -np.inf, False
        px, py = 0.0, 0.0
        for j in range(ns):
            x, y = speed_xy[i, j, 0], speed_xy[i, j, 1]
            h = math.hypot(x - px, y - py)
            if h != h:
                nan = True
            elif h > best:
                best = h
            px, py = x, y
        seg_max[i] = np.nan if nan else best
        if w >= 1:
            prev = v0[i]
            best, nan = -np.inf, False
            for q in range(w):
                a, b = idx[q], idx[q + 1]
                ax = 0.0 if a == 0 else speed_xy[i, a - 1, 0]
                ay = 0.0 if a == 0 else speed_xy[i, a - 1, 1]
                v = math.hypot(speed_xy[i, b - 1, 0] - ax, speed_xy[i, b - 1, 1] - ay) / win_dt
                acc = abs(v - prev) / steps[q]
                if acc != acc:
                    nan = True
                elif acc > best:
                    best = acc
                prev = v
            acc_max[i] = np.nan if nan else best
    return seg_max, acc_max


@njit(cache=True, error_model="numpy")
def axis_errors(speed_xy: np.ndarray, rows: np.ndarray, xw: np.ndarray, yw: np.ndarray,
                x0: np.ndarray, y0: np.ndarray, c: np.ndarray,
                s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distances (r, Ns) between the speed waypoints of the observations ``rows`` and the
    recorded future (``xw``, ``yw`` world, rotated into the ego frame at (x0, y0) with
    cos/sin of its yaw ``c``, ``s``): as predicted, with x and y swapped, with y mirrored."""
    r, ns = rows.size, speed_xy.shape[1]
    err = np.empty((r, ns))
    swapped = np.empty((r, ns))
    mirrored = np.empty((r, ns))
    for q in range(r):
        i = rows[q]
        cq, sq, ms = c[q], s[q], -s[q]
        for j in range(ns):
            dx = xw[q, j] - x0[q]
            dy = yw[q, j] - y0[q]
            ex = cq * dx + sq * dy
            ey = ms * dx + cq * dy
            sx, sy = speed_xy[i, j, 0], speed_xy[i, j, 1]
            err[q, j] = math.hypot(sx - ex, sy - ey)
            swapped[q, j] = math.hypot(sy - ex, sx - ey)
            mirrored[q, j] = math.hypot(sx - ex, -sy - ey)
    return err, swapped, mirrored
