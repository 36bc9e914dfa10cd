"""The recorded ego around each observation (docs/protocol.md, "Frames", "ADE/FDE", "EP"): the
pose and speed at t0, the expert speed waypoints and ADE/FDE (the path ground truth:
:mod:`.path`), and EP's projection onto the recorded path. Kernel forms of
``scene.interp_pose``, ``scene.sample_speeds``, ``scene.ego_future``, ``metrics.displacement``
and ``metrics.progress``, one observation at a time.

Egomotion is flat arrays ``t`` (µs), ``x``, ``y``, ``yaw`` (world, rear axle) and the per-sample
speed ``spd`` (``scene.sample_speeds``); an observation's clip owns rows ``lo[o] : hi[o]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from navsim_lite.engines.fast.kernels.boxes import (
    _to_ego,
    gallop_right,
    search_left,
    search_right,
    wrap,
)
from navsim_lite.engines.fast.kernels.path import path_exact, path_fast

OK, NO_EGO_T0, NO_SPEED = 0, 1, 2  # ego_at_t0 codes
EP_OK, EP_SHORT_H, EP_STILL, EP_STAYED = 0, 1, 2, 3  # ego_progress codes


@njit(cache=True, error_model="numpy")
def pose_between(t, x, y, yaw, j, hi, q):
    """``scene.interp_pose`` at q from row j, the last at or before q (j < hi): position linear,
    yaw on the shortest arc; row j itself when it is the last row (hi − 1)."""
    if j == hi - 1:
        return x[j], y[j], yaw[j]
    w = (q - t[j]) / (t[j + 1] - t[j])
    return (x[j] + w * (x[j + 1] - x[j]), y[j] + w * (y[j + 1] - y[j]),
            yaw[j] + w * wrap(yaw[j + 1] - yaw[j]))


@njit(cache=True, error_model="numpy")
def interp_pose(t, x, y, yaw, lo, hi, q):
    """Rear-axle pose at q (t[lo] ≤ q ≤ t[hi − 1]): :func:`pose_between` of the last row at or
    before q."""
    return pose_between(t, x, y, yaw, search_right(t, lo, hi, q) - 1, hi, q)


@njit(cache=True, error_model="numpy")
def sample_speed(speed, vx, vy, has_speed, has_v, dx, dy, dt_us, n):
    """``scene.sample_speeds`` of one sample of a clip's ``n`` egomotion samples: the recorded
    ``speed`` where finite, else |(vx, vy)| where finite, else the central difference of
    positions, displacement (dx, dy) over dt_us µs (one-sided at the ends; NaN when n < 2).
    Scalars only: a helper taking arrays costs reference counting on every call."""
    v = np.nan
    if has_speed and math.isfinite(speed):
        v = speed
    if has_v and math.isnan(v):
        hv = math.hypot(vx, vy)
        if math.isfinite(hv):
            v = hv
    if math.isnan(v) and n >= 2:
        v = math.hypot(dx, dy) / (dt_us * 1e-6)
    return v


@njit(cache=True, error_model="numpy")
def ego_speeds(t, x, y, speed, vx, vy, has_speed, has_v, lo, out_v):
    """:func:`sample_speed` of every sample of one clip's egomotion into ``out_v`` from row
    ``lo`` (``scene.sample_speeds``)."""
    n = t.shape[0]
    for i in range(n):
        a, b = max(i - 1, 0), min(i + 1, n - 1)
        out_v[lo + i] = sample_speed(speed[i] if has_speed else np.nan,
                                     vx[i] if has_v else np.nan, vy[i] if has_v else np.nan,
                                     has_speed, has_v, x[b] - x[a], y[b] - y[a], t[b] - t[a], n)


@njit(cache=True, error_model="numpy")
def ego_profile(t, x, y, speed, vx, vy, has_speed, has_v, lo, out_v, out_arc):
    """:func:`ego_speeds` and the cumulative world-frame arc length (0 at the first sample)
    of one clip's egomotion, into ``out_v``/``out_arc`` from row ``lo``."""
    ego_speeds(t, x, y, speed, vx, vy, has_speed, has_v, lo, out_v)
    acc = 0.0
    for i in range(t.shape[0]):
        if i:
            acc += math.hypot(x[i] - x[i - 1], y[i] - y[i - 1])
        out_arc[lo + i] = acc


@njit(cache=True, error_model="numpy")
def ego_at_t0(t, x, y, yaw, spd, lo, hi, t0, out_pose, out_code):
    """Pose (x0, y0, yaw0) and recorded speed at t0 for each observation into ``out_pose``
    (m, 4); ``out_code``: OK, NO_EGO_T0 (egomotion does not cover t0) or NO_SPEED."""
    for o in range(t0.shape[0]):
        a, b, q = lo[o], hi[o], t0[o]
        if b <= a or q < t[a] or q > t[b - 1]:
            out_code[o] = NO_EGO_T0
            continue
        j = search_right(t, a, b, q) - 1
        px, py, pyaw = pose_between(t, x, y, yaw, j, b, q)
        if j == b - 1:
            v = spd[j]
        else:
            w = (q - t[j]) / (t[j + 1] - t[j])
            v = spd[j] + w * (spd[j + 1] - spd[j])
        out_pose[o, 0], out_pose[o, 1], out_pose[o, 2], out_pose[o, 3] = px, py, pyaw, v
        out_code[o] = OK if math.isfinite(v) else NO_SPEED


@njit(cache=True, error_model="numpy")
def _future(t, x, y, yaw, first, b, t0, x0, y0, c0, s0, dt_us, out, o):
    """``scene.ego_future``'s expert speed waypoints: the recorded rear axle at t0 + iΔ,
    i = 1..Ns, in the ego frame of (x0, y0; cos, sin c0, s0), into ``out[o]`` (Ns, 2);
    ``first``: the first row after t0 (the egomotion reaches t0 + Ns·Δ)."""
    j = first - 1  # the row at or before each step's time, walking forward
    for i in range(1, out.shape[1] + 1):
        q = t0 + i * dt_us
        j = gallop_right(t, j, b, q) - 1
        px, py, _ = pose_between(t, x, y, yaw, j, b, q)
        out[o, i - 1, 0], out[o, i - 1, 1] = _to_ego(px, py, x0, y0, c0, s0)


@njit(cache=True, error_model="numpy")
def recorded_future(t, x, y, yaw, lo, hi, t0, pose, dt_us, out, out_ok):
    """The expert speed waypoints (:func:`_future`) of each observation into ``out`` (m, Ns, 2)
    (NaN, ``out_ok`` False, where the egomotion does not reach t0 + Ns·Δ); ``pose``: the pose
    at t0 (:func:`ego_at_t0`), the egomotion covering t0."""
    ns = out.shape[1]
    for o in range(t0.shape[0]):
        a, b = lo[o], hi[o]
        out_ok[o] = b > a and t0[o] + ns * dt_us <= t[b - 1]
        if not out_ok[o]:
            out[o, :, :] = np.nan
            continue
        x0, y0, yaw0 = pose[o, 0], pose[o, 1], pose[o, 2]
        _future(t, x, y, yaw, search_right(t, a, b, t0[o]), b, t0[o], x0, y0, math.cos(yaw0),
                math.sin(yaw0), dt_us, out, o)


@njit(cache=True, error_model="numpy")
def displacement(t, x, y, yaw, arc, lo, hi, active, t0, pose, dt_us, speed_wps, path_wps,
                 num_path, spacing_m, out):
    """ADE/FDE of the speed waypoints against the recorded rear axle at t0 + iΔ
    (:func:`_future`; NaN when the egomotion does not reach t0 + H) and of the path waypoints
    against the path ground truth (:mod:`.path`). ``arc``: cumulative world-frame arc length
    of the egomotion samples. ``out`` (m, 4)."""
    ns = speed_wps.shape[1]
    fut = np.empty((1, ns, 2))
    for o in range(t0.shape[0]):
        out[o, :] = np.nan
        if not active[o]:
            continue
        a, b = lo[o], hi[o]
        x0, y0, yaw0 = pose[o, 0], pose[o, 1], pose[o, 2]
        c0, s0 = math.cos(yaw0), math.sin(yaw0)
        first = search_right(t, a, b, t0[o])
        if t0[o] + ns * dt_us <= t[b - 1]:
            _future(t, x, y, yaw, first, b, t0[o], x0, y0, c0, s0, dt_us, fut, 0)
            acc = 0.0
            err = 0.0
            for i in range(ns):
                err = math.hypot(speed_wps[o, i, 0] - fut[0, i, 0],
                                 speed_wps[o, i, 1] - fut[0, i, 1])
                acc += err
            out[o, 0], out[o, 1] = acc / ns, err
        if not path_fast(x, y, arc, first, b, x0, y0, c0, s0, num_path, spacing_m,
                         path_wps[o], out[o]):
            path_exact(x, y, first, b, x0, y0, c0, s0, num_path, spacing_m, path_wps[o],
                       out[o])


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
