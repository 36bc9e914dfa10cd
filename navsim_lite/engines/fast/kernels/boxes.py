"""Obstacle boxes at the times the metrics need (docs/protocol.md, "Recorded traffic"), the
kernel form of ``scene.track_state`` (its box) / ``scene.track_speed`` /
``scene.boxes_for_observation``, and the boxes of a failure detail row (:func:`snapshot_boxes`).

Tracks are flat arrays (all observations of all tracks, each track's rows contiguous and sorted
by time): ``T`` (µs), ``X``, ``Y``, ``YAW`` (world frame, box centre), ``LEN``, ``WID``, recorded
velocity ``VX``, ``VY`` (NaN where absent); track n is rows ``start[n] : start[n] + cnt[n]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TWO_PI = 2.0 * np.pi


@njit(cache=True, error_model="numpy")
def wrap(a):
    """``metrics.geometry.wrap_angle``: radians to [-π, π)."""
    return (a + np.pi) % TWO_PI - np.pi


@njit(cache=True, error_model="numpy")
def _to_ego(px, py, x0, y0, c0, s0):
    """World (px, py) into the ego frame at (x0, y0) with heading cos/sin c0, s0
    (``metrics.geometry.to_frame``)."""
    dx = px - x0
    dy = py - y0
    return c0 * dx + s0 * dy, -s0 * dx + c0 * dy


@njit(cache=True, error_model="numpy")
def search_right(t, lo, hi, q):
    """First index i in [lo, hi) with t[i] > q (``np.searchsorted(..., side="right")``)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if t[mid] <= q:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, error_model="numpy")
def search_left(t, lo, hi, q):
    """First index i in [lo, hi) with t[i] >= q (``side="left"``)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if t[mid] < q:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, error_model="numpy")
def seek_right(t, lo, hi, q, hint):
    """``search_right(t, lo, hi, q)``, starting from ``hint`` (the answer for an earlier, usually
    slightly smaller q): a few steps forward, else a binary search."""
    if hint < lo or hint > hi or (hint > lo and t[hint - 1] > q):
        return search_right(t, lo, hi, q)
    for _ in range(4):
        if hint == hi or t[hint] > q:
            return hint
        hint += 1
    return search_right(t, hint, hi, q)


@njit(cache=True, error_model="numpy")
def seek_left(t, lo, hi, q, hint):
    """``search_left(t, lo, hi, q)`` from ``hint``, as :func:`seek_right`."""
    if hint < lo or hint > hi or (hint > lo and t[hint - 1] >= q):
        return search_left(t, lo, hi, q)
    for _ in range(4):
        if hint == hi or t[hint] >= q:
            return hint
        hint += 1
    return search_left(t, hint, hi, q)


@njit(cache=True, error_model="numpy")
def gallop_right(t, lo, hi, q):
    """``search_right(t, lo, hi, q)`` for an answer expected near ``lo`` (queries walking
    forward): steps of 1, 2, 4, ... from lo, then a binary search inside the last step."""
    step = 1
    while lo + step <= hi and t[lo + step - 1] <= q:
        lo += step
        step *= 2
    return search_right(t, lo, min(hi, lo + step), q)


@njit(cache=True, error_model="numpy")
def track_speed(T, X, Y, VX, VY, a0, n, q, j):
    """Obstacle speed (m/s) at ``q`` for the "stopped" rule; track rows a0 .. a0 + n − 1, ``j``
    the row (local index) of the last observation at or before q."""
    if n == 1:
        v = math.hypot(VX[a0], VY[a0])
        return v if math.isfinite(v) else 0.0
    a = a0 + (j if j < n - 2 else n - 2)
    if math.isfinite(VX[a]) and math.isfinite(VY[a]) and math.isfinite(VX[a + 1]) \
            and math.isfinite(VY[a + 1]):
        w = (q - T[a]) / (T[a + 1] - T[a])
        return math.hypot(VX[a] + w * (VX[a + 1] - VX[a]), VY[a] + w * (VY[a + 1] - VY[a]))
    return math.hypot(X[a + 1] - X[a], Y[a + 1] - Y[a]) / ((T[a + 1] - T[a]) * 1e-6)


@njit(cache=True, error_model="numpy")
def track_box(T, X, Y, YAW, LEN, WID, a0, n, q, gap_us):
    """``scene.track_state``'s box (without the speed, which only the "stopped" rule needs:
    :func:`track_speed`) of the track at ``q``: (present, x, y, yaw, length, width), world
    frame; ``present`` False when absent (before the first, after the last observation, or
    strictly inside a gap longer than ``gap_us``). Centre linear, yaw on the shortest arc, size
    from the nearest observation (the earlier on a tie). Scalars out: a helper filling an
    array is not inlined, and then pays a reference count per array and call."""
    j = search_right(T, a0, a0 + n, q) - 1 - a0
    if j < 0 or (j == n - 1 and q > T[a0 + j]):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    g = a0 + j
    if q == T[g]:
        return True, X[g], Y[g], YAW[g], LEN[g], WID[g]
    if T[g + 1] - T[g] > gap_us:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    w = (q - T[g]) / (T[g + 1] - T[g])
    near = g if (q - T[g]) <= (T[g + 1] - q) else g + 1
    return (True, X[g] + w * (X[g + 1] - X[g]), Y[g] + w * (Y[g + 1] - Y[g]),
            YAW[g] + w * wrap(YAW[g + 1] - YAW[g]), LEN[near], WID[near])


@njit(cache=True, error_model="numpy")
def snapshot_boxes(T, X, Y, YAW, LEN, WID, start, cnt, alive, a_lo, a_hi, q, gap_us, pose,
                   offsets, track, box):
    """The boxes present at ``q[f]`` among failure f's tracks ``alive[a_lo[f]:a_hi[f]]`` (in
    track order), in the ego frame of ``pose[f]``: from row ``offsets[f]`` on, ``track`` (the
    track) and ``box`` (x, y, yaw − yaw0, length, width); returns each failure's count."""
    n_out = np.zeros(q.shape[0], dtype=np.int64)
    for f in range(q.shape[0]):
        x0, y0, yaw0 = pose[f, 0], pose[f, 1], pose[f, 2]
        c0, s0 = math.cos(yaw0), math.sin(yaw0)
        k = offsets[f]
        for a in range(a_lo[f], a_hi[f]):
            n = alive[a]
            present, bx, by, byaw, blen, bwid = track_box(T, X, Y, YAW, LEN, WID, start[n],
                                                          cnt[n], q[f], gap_us[f])
            if present:
                dx = bx - x0
                dy = by - y0
                track[k] = n
                box[k, 0] = c0 * dx + s0 * dy
                box[k, 1] = -s0 * dx + c0 * dy
                box[k, 2] = byaw - yaw0
                box[k, 3], box[k, 4] = blen, bwid
                k += 1
        n_out[f] = k - offsets[f]
    return n_out
