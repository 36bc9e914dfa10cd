"""EP (docs/protocol.md, "EP"): the recorded rear-axle polyline over [t0, t0 + H] in the ego
frame (``scene.ego_future``'s EP reference, also drawn in the failure details) and the
rollout's progress along it, the kernel form of ``metrics.progress`` and of
``metrics.geometry.project_to_polyline``, one observation at a time.

Egomotion as in :mod:`.ego`: flat arrays ``t`` (µs), ``x``, ``y``, ``yaw`` (world, rear axle)
and the cumulative world-frame arc length ``arc``; an observation's clip owns rows
``lo[o] : hi[o]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from navsim_lite.engines.fast.kernels.boxes import _to_ego, search_left, search_right
from navsim_lite.engines.fast.kernels.ego import interp_pose

EP_OK, EP_SHORT_H, EP_STILL, EP_STAYED = 0, 1, 2, 3  # ego_progress codes


@njit(cache=True, error_model="numpy")
def _segment_pts(ax, ay, bx, by, p0, p1):
    """Squared distance from (p0, p1) to the segment a → b, the clamped parameter u and the
    segment's squared length (``metrics.geometry.project_to_polyline``'s arithmetic)."""
    abx = bx - ax
    aby = by - ay
    denom = abx * abx + aby * aby
    apx = p0 - ax
    apy = p1 - ay
    u = (apx * abx + apy * aby) / denom if denom > 0 else 0.0
    if u < 0.0:
        u = 0.0
    elif u > 1.0:
        u = 1.0
    qx = ax + u * abx
    qy = ay + u * aby
    return (qx - p0) * (qx - p0) + (qy - p1) * (qy - p1), u, denom


@njit(cache=True, error_model="numpy")
def _project(px_, py_, cum, n, p0, p1):
    """``metrics.geometry.project_to_polyline``: arc length of the nearest point (first
    minimum) of the polyline (px_, py_)[:n], cumulative arc length ``cum``, to (p0, p1)."""
    best = np.inf
    s_best = 0.0
    u_best = 0.0
    seg_best = 0.0
    for k in range(n - 1):
        d2, u, denom = _segment_pts(px_[k], py_[k], px_[k + 1], py_[k + 1], p0, p1)
        if k == 0 or d2 < best or (math.isnan(d2) and not math.isnan(best)):
            best, s_best, u_best, seg_best = d2, cum[k], u, denom
    return s_best + u_best * math.sqrt(seg_best)


@njit(cache=True, error_model="numpy")
def _point(k, n, g0, x, y, x0, y0, c0, s0, ends):
    """Point k of the EP polyline (ego frame): the t0 and t0 + H positions at its ends
    (``ends``), the recorded samples g0, g0 + 1, ... between them."""
    if k == 0:
        return ends[0], ends[1]
    if k == n - 1:
        return ends[2], ends[3]
    return _to_ego(x[g0 + k - 1], y[g0 + k - 1], x0, y0, c0, s0)


@njit(cache=True, error_model="numpy")
def _ep_rows(t, a, b, t0, t_end):
    """The EP polyline's first recorded sample g0 (the first after t0) and its number of
    points n: t0, the samples strictly inside (t0, t_end), t_end."""
    g0 = search_right(t, a, b, t0)
    return g0, max(search_left(t, a, b, t_end) - g0, 0) + 2


@njit(cache=True, error_model="numpy")
def _ep_ends(t, x, y, yaw, a, b, t0, t_end, x0, y0, c0, s0, ends):
    """The EP polyline's ends (the t0 and t_end positions, ego frame) into ``ends``;
    returns :func:`_ep_rows`."""
    px, py, _ = interp_pose(t, x, y, yaw, a, b, t0)
    ends[0], ends[1] = _to_ego(px, py, x0, y0, c0, s0)
    px, py, _ = interp_pose(t, x, y, yaw, a, b, t_end)
    ends[2], ends[3] = _to_ego(px, py, x0, y0, c0, s0)
    return _ep_rows(t, a, b, t0, t_end)


@njit(cache=True, error_model="numpy")
def ep_sizes(t, lo, hi, t0, horizon_us, out):
    """Points of each observation's EP reference polyline (0: the egomotion ends before
    t0 + H)."""
    for f in range(t0.shape[0]):
        t_end = t0[f] + horizon_us
        out[f] = 0 if t_end > t[hi[f] - 1] else _ep_rows(t, lo[f], hi[f], t0[f], t_end)[1]


@njit(cache=True, error_model="numpy")
def ep_polylines(t, x, y, yaw, lo, hi, t0, pose, horizon_us, offsets, xs, ys):
    """``scene.ego_future``'s EP reference polyline of each observation f (ego frame of
    ``pose[f]``, the pose at t0) into rows ``offsets[f]:offsets[f + 1]`` of ``xs``, ``ys``
    (sized by :func:`ep_sizes`; none where the egomotion ends before t0 + H)."""
    ends = np.empty(4)
    for f in range(t0.shape[0]):
        if offsets[f + 1] == offsets[f]:
            continue
        x0, y0, yaw0 = pose[f, 0], pose[f, 1], pose[f, 2]
        c0, s0 = math.cos(yaw0), math.sin(yaw0)
        g0, n = _ep_ends(t, x, y, yaw, lo[f], hi[f], t0[f], t0[f] + horizon_us, x0, y0, c0,
                         s0, ends)
        for k in range(n):
            xs[offsets[f] + k], ys[offsets[f] + k] = _point(k, n, g0, x, y, x0, y0, c0, s0,
                                                            ends)


@njit(cache=True, error_model="numpy")
def _seg(k, n, g0, x, y, x0, y0, c0, s0, ends, p0, p1):
    ax, ay = _point(k, n, g0, x, y, x0, y0, c0, s0, ends)
    bx, by = _point(k + 1, n, g0, x, y, x0, y0, c0, s0, ends)
    return _segment_pts(ax, ay, bx, by, p0, p1)


@njit(cache=True, error_model="numpy")
def _project_blocks(x, y, arc, g0, n, x0, y0, c0, s0, ends, cum1, box, block, p0, p1):
    """:func:`_project` of the point (p0, p1) onto the EP polyline of n points
    (:func:`_point`; cumulative arc length 0, ``cum1``, then ``cum1`` + the clip's arc length
    from sample g0), without transforming every sample: its middle segments (samples g, g + 1)
    are skipped a block of samples at a time where the block's world-frame bounding box
    (``box``, ``block`` samples each) is farther than a segment already found, with a margin
    far above rounding. Skipped segments cannot be at the minimum distance, so the first
    minimum over the others, scanned in order, is the first minimum. A non-finite point (of a
    non-finite rollout, whose EP is unavailable) gives NaN."""
    if not (math.isfinite(p0) and math.isfinite(p1)):
        return np.nan  # a non-finite rollout: its EP is unavailable (docs/protocol.md)
    qx = x0 + c0 * p0 - s0 * p1  # the point in the world frame, for the bounds only
    qy = y0 + s0 * p0 + c0 * p1
    slack = 1e-9 * (1.0 + abs(x0) + abs(y0) + abs(p0) + abs(p1))
    g_lo, g_hi = g0, g0 + n - 4  # middle segments: samples g, g + 1 for g in [g_lo, g_hi]
    b_lo, b_hi = g_lo // block, g_hi // block
    thr = min(_seg(0, n, g0, x, y, x0, y0, c0, s0, ends, p0, p1)[0],
              _seg(n - 2, n, g0, x, y, x0, y0, c0, s0, ends, p0, p1)[0])
    near, near_d = -1, np.inf
    for b in range(b_lo, b_hi + 1):
        dx = max(box[0, b] - qx, 0.0, qx - box[1, b])
        dy = max(box[2, b] - qy, 0.0, qy - box[3, b])
        if dx * dx + dy * dy < near_d:
            near, near_d = b, dx * dx + dy * dy
    if near >= 0:  # the nearest block's segments bound the minimum from above
        for g in range(max(g_lo, near * block), min(g_hi, near * block + block - 1) + 1):
            thr = min(thr, _seg(g - g0 + 1, n, g0, x, y, x0, y0, c0, s0, ends, p0, p1)[0])
    reach = math.sqrt(thr) + slack
    best, s_best, u_best, seg_best = _better(0, n, g0, x, y, x0, y0, c0, s0, ends, arc, cum1,
                                             p0, p1, np.inf, 0.0, 0.0, 0.0)
    for b in range(b_lo, b_hi + 1):
        dx = max(box[0, b] - qx, 0.0, qx - box[1, b])
        dy = max(box[2, b] - qy, 0.0, qy - box[3, b])
        if math.sqrt(dx * dx + dy * dy) > reach:
            continue
        for g in range(max(g_lo, b * block), min(g_hi, b * block + block - 1) + 1):
            best, s_best, u_best, seg_best = _better(g - g0 + 1, n, g0, x, y, x0, y0, c0, s0,
                                                     ends, arc, cum1, p0, p1, best, s_best,
                                                     u_best, seg_best)
    if n >= 3:
        best, s_best, u_best, seg_best = _better(n - 2, n, g0, x, y, x0, y0, c0, s0, ends, arc,
                                                 cum1, p0, p1, best, s_best, u_best, seg_best)
    return s_best + u_best * math.sqrt(seg_best)


@njit(cache=True, error_model="numpy")
def _better(k, n, g0, x, y, x0, y0, c0, s0, ends, arc, cum1, p0, p1, best, s_best, u_best,
            seg_best):
    """Segment k replaces the best so far (d², arc length at its start, u, squared length)
    when strictly nearer."""
    d2, u, denom = _seg(k, n, g0, x, y, x0, y0, c0, s0, ends, p0, p1)
    if d2 < best:
        cum = 0.0 if k == 0 else (cum1 if k == 1 else cum1 + (arc[g0 + k - 1] - arc[g0]))
        return d2, cum, u, denom
    return best, s_best, u_best, seg_best


@njit(cache=True, error_model="numpy")
def _exact_polyline(x, y, g0, n, x0, y0, c0, s0, ends):
    """The EP polyline in the ego frame and its cumulative arc length, every piece summed as
    written (for a reference length within 1e-6 m of the "did not move" bound)."""
    px_, py_, cum = np.empty(n), np.empty(n), np.empty(n)
    cum[0] = 0.0
    for k in range(n):
        px_[k], py_[k] = _point(k, n, g0, x, y, x0, y0, c0, s0, ends)
        if k:
            cum[k] = cum[k - 1] + math.hypot(px_[k] - px_[k - 1], py_[k] - py_[k - 1])
    return px_, py_, cum


@njit(cache=True, error_model="numpy")
def ego_progress(t, x, y, yaw, arc, box, block, lo, hi, active, t0, pose, horizon_us,
                 rear_x, rear_y, first, min_length, min_motion, out_code, out):
    """EP per observation: the recorded rear-axle polyline [t0, samples strictly inside,
    t0 + H] (ego frame), the projections of the rollout's rear axle at step ``first`` (1: the
    paper, 0: the origin) and at the last step; ``out`` (m, 3) = (EP, progress m, reference
    length m); ``out_code``: EP_OK, EP_SHORT_H, EP_STILL (length < ``min_length``) or
    EP_STAYED (``metrics.progress.recorded_motion_m`` < ``min_motion``; 0: never).
    ``arc``: cumulative world-frame arc length of the egomotion samples; ``box`` (4, ·): the
    world-frame bounding boxes of its blocks of ``block`` samples (:func:`_project_blocks`).

    The polyline's arc length takes its end pieces exactly and the samples between them from
    ``arc`` (a rigid transform keeps lengths; ~1e-12 m)."""
    K = rear_x.shape[1] - 1
    ends = np.empty(4)
    for o in range(t0.shape[0]):
        out[o, :] = np.nan
        if not active[o]:
            continue
        a, b = lo[o], hi[o]
        t_end = t0[o] + horizon_us
        if t_end > t[b - 1]:
            out_code[o] = EP_SHORT_H
            continue
        x0, y0, yaw0 = pose[o, 0], pose[o, 1], pose[o, 2]
        c0, s0 = math.cos(yaw0), math.sin(yaw0)
        g0, n = _ep_ends(t, x, y, yaw, a, b, t0[o], t_end, x0, y0, c0, s0, ends)
        p1x, p1y = _point(1, n, g0, x, y, x0, y0, c0, s0, ends)
        cum1 = math.hypot(p1x - ends[0], p1y - ends[1])
        length = cum1
        if n >= 3:
            qx, qy = _point(n - 2, n, g0, x, y, x0, y0, c0, s0, ends)
            cum_last = cum1 if n == 3 else cum1 + (arc[g0 + n - 3] - arc[g0])
            length = cum_last + math.hypot(ends[2] - qx, ends[3] - qy)
        near = abs(length - min_length) <= 1e-6  # decide "did not move" exactly as written
        if near:
            length = _exact_polyline(x, y, g0, n, x0, y0, c0, s0, ends)[2][n - 1]
        out[o, 2] = length
        if length < min_length:
            out_code[o] = EP_STILL
            continue
        if math.hypot(ends[2] - ends[0], ends[3] - ends[1]) < min_motion:
            out_code[o] = EP_STAYED
            continue
        pa_x, pa_y = rear_x[o, first], rear_y[o, first]
        pb_x, pb_y = rear_x[o, K], rear_y[o, K]
        if near:
            px_, py_, cum = _exact_polyline(x, y, g0, n, x0, y0, c0, s0, ends)
            s_a = _project(px_, py_, cum, n, pa_x, pa_y)
            s_b = _project(px_, py_, cum, n, pb_x, pb_y)
        else:
            s_a = _project_blocks(x, y, arc, g0, n, x0, y0, c0, s0, ends, cum1, box, block,
                                  pa_x, pa_y)
            s_b = _project_blocks(x, y, arc, g0, n, x0, y0, c0, s0, ends, cum1, box, block,
                                  pb_x, pb_y)
        d = s_b - s_a
        progress = d if d > 0.0 else 0.0
        r = progress / length
        r = r if r > 0.0 else 0.0
        out[o, 0] = r if r < 1.0 else 1.0
        out[o, 1] = progress
        out_code[o] = EP_OK
