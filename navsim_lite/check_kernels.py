"""Compiled loops of the run's checks: the per-waypoint arithmetic of the plausibility checks
(docs/protocol.md#10-plausibility-checks, :func:`navsim_lite.plausibility.part_flags`) over a
whole part in one pass, without numpy's (n, Ns) temporaries, and the cheap bound of the ego
self-detection rule (:mod:`navsim_lite.selfdetect`) over a clip's obstacle rows.

Bit-identical to the numpy expressions they replace (tested in tests/test_trust_plausibility.py
and tests/test_selfdetect.py): the same IEEE operations in the same order, no fastmath (so no
fused multiply-add), and ``hypot`` is the C library's in both numpy and numba. What numpy
computes with its own SIMD code (``cos``, ``sin``, ``arctan2``: SVML on AVX-512) and the row
means (numpy's pairwise summation) stay numpy calls around these kernels. Metres, seconds,
int64 µs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .engines import kernels as _kernels  # noqa: F401 (chooses the numba cache directory)
from .engines.kernels.boxes import search_right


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


# Slack of the self-detection prefilter: far above any rounding difference between this loop
# and numpy's (libm vs SVML cos/sin, ~1e-16 relative), so it never drops a row that numpy's
# bound would keep.
NEAR_EGO_SLACK_M = 1e-3


@njit(cache=True, error_model="numpy")
def any_near_ego(t: np.ndarray, ex: np.ndarray, ey: np.ndarray, eyaw: np.ndarray, lr: float,
                 t_us: np.ndarray, x: np.ndarray, y: np.ndarray, radius: float) -> bool:
    """Whether any obstacle row (box centre ``x``, ``y`` world at ``t_us``) inside the
    egomotion span [t[0], t[-1]] may lie within ``radius`` of the ego box centre at its time:
    the bound of ``selfdetect._close_rows`` (distance to the centre at the latest ego sample at
    or before it ≤ radius + |Δp| + ℓr·|Δyaw| of that sample's interval), with
    ``NEAR_EGO_SLACK_M`` more. A superset test: when it says no, no row is close; when it says
    yes, the numpy rule decides. Rows in time order are the fast case (one search per sample)."""
    n = t.size
    if n == 0:
        return False
    t0, t1 = t[0], t[n - 1]
    a = -1
    cx = cy = bound = 0.0
    for i in range(t_us.size):
        q = t_us[i]
        if q < t0 or q > t1:
            continue
        if a < 0 or t[a] > q or (a < n - 1 and t[a + 1] <= q):
            a = search_right(t, 0, n, q) - 1  # the last sample at or before q
            cx = ex[a] + lr * math.cos(eyaw[a])
            cy = ey[a] + lr * math.sin(eyaw[a])
            reach = 0.0
            if a < n - 1:
                d = (eyaw[a + 1] - eyaw[a] + math.pi) % (2.0 * math.pi) - math.pi
                reach = math.hypot(ex[a + 1] - ex[a], ey[a + 1] - ey[a]) + lr * abs(d)
            bound = radius + reach + NEAR_EGO_SLACK_M
        dx = x[i] - cx
        dy = y[i] - cy
        if dx * dx + dy * dy <= bound * bound:
            return True
    return False
