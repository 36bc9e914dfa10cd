"""The recorded ego around each observation (docs/protocol.md, "Frames", "ADE/FDE"): the pose
and speed at t0, the expert speed waypoints and ADE/FDE (the path ground truth: :mod:`.path`;
EP's projection onto the recorded path: :mod:`.progress`). Kernel forms of
``scene.interp_pose``, ``scene.sample_speeds``, ``scene.ego_future`` and
``metrics.displacement``, one observation at a time.

Egomotion is flat arrays ``t`` (µs), ``x``, ``y``, ``yaw`` (world, rear axle) and the per-sample
speed ``spd`` (``scene.sample_speeds``); an observation's clip owns rows ``lo[o] : hi[o]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from navsim_lite.engines.fast.kernels.boxes import _to_ego, gallop_right, search_right, wrap
from navsim_lite.engines.fast.kernels.path import path_exact, path_fast

OK, NO_EGO_T0, NO_SPEED = 0, 1, 2  # ego_at_t0 codes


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
