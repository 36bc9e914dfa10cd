"""The broad phase of NC and TTC (:mod:`.contacts`), one observation at a time.

The boxes of a track are only interpolated when the track passes the broad phase: its recorded
positions over [t0, t0 + H + max Δt] (with the observations bracketing that span, whose hull
holds every interpolated centre), in the ego frame, padded by both boxes' half-diagonals, must
overlap the axis-aligned hull of the ego's CG path and its TTC projections. A first test, on
the world-frame boxes of the track's time buckets, skips most tracks without a search. The pads
carry a safety margin; every surviving track gets the exact test, so the broad phase changes
no result.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from navsim_lite.engines.fast.kernels.boxes import seek_left, seek_right

TRACK, J0, J1 = 0, 1, 2  # rows of the candidates: the track, its rows bracketing the grid


@njit(cache=True, error_model="numpy")
def boxes_near(BX0, BX1, BY0, BY1, b0, b1, wx0, wx1, wy0, wy1, pad):
    """Does any world-frame bounding box b0..b1, padded, overlap [wx0, wx1] × [wy0, wy1]?"""
    for b in range(b0, b1 + 1):
        if BX0[b] - pad <= wx1 and BX1[b] + pad >= wx0 and BY0[b] - pad <= wy1 \
                and BY1[b] + pad >= wy0:
            return True
    return False


@njit(cache=True, error_model="numpy")
def near_sweep(X, Y, j0, j1, r_obs, x0, y0, c0, s0, sx0, sx1, sy0, sy1, r_ego):
    """Broad phase for one track: can any of its boxes between rows j0 and j1 (those bracketing
    the grid's span; half-diagonal at most ``r_obs``) reach the ego sweep's hull
    [sx0, sx1] × [sy0, sy1] (ego frame)?"""
    xmin, xmax, ymin, ymax = np.inf, -np.inf, np.inf, -np.inf
    for g in range(j0, j1 + 1):
        dx = X[g] - x0
        dy = Y[g] - y0
        ex = c0 * dx + s0 * dy
        ey = -s0 * dx + c0 * dy
        xmin = min(xmin, ex)
        xmax = max(xmax, ex)
        ymin = min(ymin, ey)
        ymax = max(ymax, ey)
    pad = (r_ego + r_obs) * (1.0 + 1e-9) + 1e-6
    return xmin - pad <= sx1 and xmax + pad >= sx0 and ymin - pad <= sy1 and ymax + pad >= sy0


@njit(cache=True, error_model="numpy", inline="always")
def sweep_hull(cg_x, cg_y, cos_yaw, sin_yaw, v, o, K, dt_lo, dt_hi):
    """The axis-aligned hull (x0, x1, y0, y1; ego frame) of observation o's CG over steps
    0..K and its TTC projections (which lie between those at Δt ``dt_lo`` and ``dt_hi``)."""
    sx0, sx1, sy0, sy1 = np.inf, -np.inf, np.inf, -np.inf
    for k in range(K + 1):
        ex, ey = cg_x[o, k], cg_y[o, k]
        ck, sk = cos_yaw[o, k], sin_yaw[o, k]
        for dt in (dt_lo, dt_hi):
            px = ex + v[o, k] * dt * ck
            py = ey + v[o, k] * dt * sk
            sx0 = min(sx0, min(ex, px))
            sx1 = max(sx1, max(ex, px))
            sy0 = min(sy0, min(ey, py))
            sy1 = max(sy1, max(ey, py))
    return sx0, sx1, sy0, sy1


@njit(cache=True, error_model="numpy")
def world_hull(x0, y0, c0, s0, sx0, sx1, sy0, sy1):
    """The world-frame bounding box (x0, x1, y0, y1) of the ego-frame box [sx0, sx1] ×
    [sy0, sy1] of the pose (x0, y0; cos, sin c0, s0): its corners' box."""
    wx0, wx1, wy0, wy1 = np.inf, -np.inf, np.inf, -np.inf
    for hx in (sx0, sx1):
        for hy in (sy0, sy1):
            wx = x0 + c0 * hx - s0 * hy
            wy = y0 + s0 * hx + c0 * hy
            wx0, wx1 = min(wx0, wx), max(wx1, wx)
            wy0, wy1 = min(wy0, wy), max(wy1, wy)
    return wx0, wx1, wy0, wy1


@njit(cache=True, error_model="numpy", inline="always")
def broad_phase(T, X, Y, start, cnt, t_first, t_last, r_track, b_first, b_slot, bucket_us,
                 BX0, BX1, BY0, BY1, alive, a_lo, a_hi, hints, cand, q_lo, q_hi, x0, y0, c0, s0,
                 sweep, world, r_ego, slack):
    """The candidates of one observation into ``cand`` (TRACK, J0, J1: the track and its rows
    bracketing [q_lo, q_hi]), in track order; returns their number. A track is one when it
    has labels in [q_lo, q_hi], one of its time-bucket boxes there comes near the ``world``
    box (x0, x1, y0, y1) of the ``sweep`` (ego frame, :func:`sweep_hull`), and
    :func:`near_sweep`. ``hints`` (2, alive): each slot's rows at the last observation."""
    sx0, sx1, sy0, sy1 = sweep
    wx0, wx1, wy0, wy1 = world
    C = 0
    for a in range(a_lo, a_hi):
        n = alive[a]
        if t_first[n] > q_hi or t_last[n] < q_lo:
            continue
        # the track's time buckets over [q_lo, q_hi] hold every centre it can have there
        b0 = b_slot[n] + max(q_lo // bucket_us - b_first[n], 0)
        b1 = b_slot[n] + min(q_hi // bucket_us, t_last[n] // bucket_us) - b_first[n]
        pad = (r_ego + r_track[n]) * (1.0 + 1e-9) + slack
        if not boxes_near(BX0, BX1, BY0, BY1, b0, b1, wx0, wx1, wy0, wy1, pad):
            continue
        a0, a1 = start[n], start[n] + cnt[n]
        r0 = seek_right(T, a0, a1, q_lo, hints[0, a])
        r1 = seek_left(T, a0, a1, q_hi, hints[1, a])
        hints[0, a], hints[1, a] = r0, r1
        j0 = max(r0 - 1, a0)  # the rows bracketing [q_lo, q_hi]
        j1 = min(r1, a1 - 1)
        if near_sweep(X, Y, j0, j1, r_track[n], x0, y0, c0, s0, sx0, sx1, sy0, sy1, r_ego):
            cand[TRACK, C], cand[J0, C], cand[J1, C] = n, j0, j1
            C += 1
    return C
