"""Compiled loops of the plausibility checks (docs/protocol.md#10-plausibility-checks,
:func:`navsim_lite.plausibility.part_flags`), beside :mod:`navsim_lite.check_kernels`:

- per clip, one pass over the egomotion (:func:`clip_ego_queries`) that gives the recorded
  speed at each observation's t0 and, for the observations the axis checks use, the recorded
  pose at t0 and positions at t0 + iΔ — np.interp's, np.unwrap's and ``scene.sample_speeds``'
  values bit for bit (tested against them in tests/test_trust_plausibility.py), each search
  starting from the previous answer;
- quick decisions of the axis checks (:func:`axis_flags`) and of the speed/acceleration checks
  (:func:`speed_accel_flags`) with libm cos/sin and sqrt(dx² + dy²), which leave every
  observation within ``DECIDE_TOL`` of a threshold (or with a non-finite value) to the exact
  numpy expressions, so the flags are exactly theirs.

No array is assigned to a variable inside a loop here: numba reference-counts each such
assignment, which made an earlier version of the pass 4× slower. Metres, radians, int64 µs.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .engines import kernels as _kernels  # noqa: F401 (chooses the numba cache directory)
from .engines.kernels.ego import sample_speed

_DBL_MAX = 1.7976931348623157e308


@njit(cache=True, inline="always")
def _seek(xp: np.ndarray, j: int, x: float) -> int:
    """The last index with xp[index] <= x (xp[0] <= x), galloping from ``j``."""
    n = xp.size
    if xp[j] <= x:
        lo, probe, step = j, j + 1, 1
        while probe < n and xp[probe] <= x:
            lo = probe
            step *= 2
            probe = lo + step
        hi = min(probe, n)
    else:
        hi, probe, step = j, j - 1, 1
        while probe >= 0 and xp[probe] > x:
            hi = probe
            step *= 2
            probe = hi - step
        lo = max(probe, 0)
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if xp[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True, inline="always")
def _nan_fallback(v: float, slope: float, h1: float, fa: float, fb: float) -> float:
    """np.interp's value when slope·(q − xp[j]) + f[j] is NaN: from the right end, else
    f[j] where both ends are equal."""
    if v == v:
        return v
    v = slope * h1 + fb
    if v != v and fa == fb:
        v = fa
    return v


@njit(cache=True, error_model="numpy")
def clip_ego_queries(t0_us: np.ndarray, full: np.ndarray, offsets: np.ndarray,
                     t_us: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray,
                     sp: np.ndarray, vx: np.ndarray, vy: np.ndarray, has_sp: bool,
                     has_v: bool, v0: np.ndarray, r0: int, x0: np.ndarray, y0: np.ndarray,
                     yaw0: np.ndarray, xw: np.ndarray, yw: np.ndarray) -> int:
    """One clip's egomotion (≥ 1 sample, float64 columns, ``t_us`` increasing) at its
    observations ``t0_us``: the recorded speed (``v0[i]``: np.interp of the nan_to_num'd
    sample speeds) of every observation and, for the observations with ``full`` set, from
    output row ``r0`` on: x, y and unwrapped yaw (np.unwrap's arithmetic) at t0 and x, y at
    t0 + ``offsets`` (µs) — the values np.interp gives, bit for bit. Each search starts from
    the previous answer (the usual t0 increase, and so do the future times). Returns the next
    output row."""
    n = t_us.size
    xp = t_us.astype(np.float64)
    # np.unwrap(yaw): p[k] + cumsum of the corrections (0 where |Δ| < π, the only case there
    # is unless the yaw jumps)
    uyaw = np.empty(n)
    uyaw[0] = yaw[0]
    acc = 0.0
    for k in range(1, n):
        dd = yaw[k] - yaw[k - 1]
        ph = 0.0
        if not abs(dd) < math.pi:
            a = dd - (-math.pi)
            ddmod = a % (2.0 * math.pi) + (-math.pi)  # Python's float % is numpy's mod
            if ddmod == -math.pi and dd > 0:
                ddmod = math.pi
            ph = ddmod - dd
        acc = ph if k == 1 else acc + ph
        uyaw[k] = yaw[k] + acc
    # np.interp's slopes (numpy precomputes them too when there are more queries than samples)
    sx, sy = np.empty(max(n - 1, 0)), np.empty(max(n - 1, 0))
    for k in range(n - 1):
        dx = xp[k + 1] - xp[k]
        sx[k] = (x[k + 1] - x[k]) / dx
        sy[k] = (y[k + 1] - y[k]) / dx
    spd = np.full(n, np.nan)
    t_first, t_last = xp[0], xp[n - 1]
    j = 0
    r = r0
    ns = offsets.size
    for i in range(t0_us.size):
        q = float(t0_us[i])
        # the samples np.interp reads: the end sample outside the span, j (and j + 1) inside
        if q > t_last:
            ja = jb = n - 1
        elif q < t_first:
            ja = jb = 0
        else:
            j = _seek(xp, j, q)
            ja, jb = j, (j if j == n - 1 or xp[j] == q else j + 1)
        for k in range(ja, jb + 1):  # their speeds, once each (NaN: not computed yet)
            if spd[k] == spd[k]:
                continue
            ka, kb = max(k - 1, 0), min(k + 1, n - 1)
            s = sample_speed(sp[k] if has_sp else np.nan, vx[k] if has_v else np.nan,
                             vy[k] if has_v else np.nan, has_sp, has_v, x[kb] - x[ka],
                             y[kb] - y[ka], t_us[kb] - t_us[ka], n)  # then np.nan_to_num
            spd[k] = 0.0 if s != s else (_DBL_MAX if s == np.inf else (
                -_DBL_MAX if s == -np.inf else s))
        if ja == jb:
            v0[i] = spd[ja]
        else:
            slope = (spd[jb] - spd[ja]) / (xp[jb] - xp[ja])
            v0[i] = _nan_fallback(slope * (q - xp[ja]) + spd[ja], slope, q - xp[jb], spd[ja],
                                  spd[jb])
        if not full[i]:
            continue
        if j == n - 1 or xp[j] == q:
            x0[r], y0[r], yaw0[r] = x[j], y[j], uyaw[j]
        else:
            h, h1 = q - xp[j], q - xp[j + 1]
            x0[r] = _nan_fallback(sx[j] * h + x[j], sx[j], h1, x[j], x[j + 1])
            y0[r] = _nan_fallback(sy[j] * h + y[j], sy[j], h1, y[j], y[j + 1])
            syaw = (uyaw[j + 1] - uyaw[j]) / (xp[j + 1] - xp[j])
            yaw0[r] = _nan_fallback(syaw * h + uyaw[j], syaw, h1, uyaw[j], uyaw[j + 1])
        jq, gap = j, 0
        for k in range(ns):
            qq = float(t0_us[i] + offsets[k])
            if qq > t_last:
                xw[r, k], yw[r, k] = x[n - 1], y[n - 1]
                continue
            if qq < t_first:
                xw[r, k], yw[r, k] = x[0], y[0]
                continue
            # jq: the last sample at or before qq. Guess: as many samples on as the previous
            # step (evenly spaced times, samples at a steady rate); else gallop forwards from
            # the previous answer (or from the first sample if the times went back)
            if gap:  # from the guess, step by step (a sample or two off at most, usually)
                lo = min(jq + gap, n - 1)
                while lo + 1 < n and xp[lo + 1] <= qq:
                    lo += 1
                while xp[lo] > qq and lo > jq:
                    lo -= 1
            if not gap or xp[lo] > qq:
                lo = jq if xp[jq] <= qq else 0
                probe, step = lo + 1, 1
                while probe < n and xp[probe] <= qq:
                    lo = probe
                    step *= 2
                    probe = lo + step
                hi = min(probe, n)
                while hi - lo > 1:
                    mid = (lo + hi) >> 1
                    if xp[mid] <= qq:
                        lo = mid
                    else:
                        hi = mid
            gap = lo - jq if lo >= jq else 0
            jq = lo
            if jq == n - 1 or xp[jq] == qq:
                xw[r, k], yw[r, k] = x[jq], y[jq]
                continue
            h = qq - xp[jq]  # np.interp: slope·(q − xp[j]) + f[j], then its NaN fallbacks
            vx_, vy_ = sx[jq] * h + x[jq], sy[jq] * h + y[jq]
            if vx_ != vx_ or vy_ != vy_:
                vx_ = _nan_fallback(vx_, sx[jq], qq - xp[jq + 1], x[jq], x[jq + 1])
                vy_ = _nan_fallback(vy_, sy[jq], qq - xp[jq + 1], y[jq], y[jq + 1])
            xw[r, k] = vx_
            yw[r, k] = vy_
        r += 1
    return r


# Relative slack of the quick decisions: far above the rounding differences between
# this loop (libm cos/sin, sqrt(dx² + dy²), sums in order) and numpy's exact expressions (SVML
# cos/sin, hypot, pairwise means), which are ~1e-15 relative per term.
DECIDE_TOL = 1e-9


@njit(cache=True, error_model="numpy")
def axis_flags(speed_xy: np.ndarray, rows: np.ndarray, xw: np.ndarray, yw: np.ndarray,
               x0: np.ndarray, y0: np.ndarray, yaw0: np.ndarray, gain: float, min_m: float,
               tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The swapped/mirrored flags of the observations ``rows`` (:func:`axis_errors`' distances,
    their row means e, e2: flagged when e2 < gain·e and e − e2 > min_m), decided from a quick
    evaluation where it is clear by ``tol``·(1 + e + e2) metres (either condition clearly
    false, or both clearly true), and ``undecided`` where it is not (or a value is not
    finite): those rows need the exact expressions. Returns (swapped, mirrored, undecided), each (r,) bool."""
    r, ns = rows.size, speed_xy.shape[1]
    swapped = np.zeros(r, dtype=np.bool_)
    mirrored = np.zeros(r, dtype=np.bool_)
    undecided = np.zeros(r, dtype=np.bool_)
    for q in range(r):
        i = rows[q]
        cq, sq = math.cos(yaw0[q]), math.sin(yaw0[q])
        e = es = em = 0.0
        for j in range(ns):
            dx = xw[q, j] - x0[q]
            dy = yw[q, j] - y0[q]
            ex = cq * dx + sq * dy
            ey = -sq * dx + cq * dy
            sx, sy = speed_xy[i, j, 0], speed_xy[i, j, 1]
            e += math.sqrt((sx - ex) ** 2 + (sy - ey) ** 2)
            es += math.sqrt((sy - ex) ** 2 + (sx - ey) ** 2)
            em += math.sqrt((sx - ex) ** 2 + (sy + ey) ** 2)
        e, es, em = e / ns, es / ns, em / ns
        if not (math.isfinite(e) and math.isfinite(es) and math.isfinite(em)):
            undecided[q] = True
            continue
        for k in range(2):
            e2 = es if k == 0 else em
            slack = tol * (1.0 + e + e2)
            a, b = e2 - gain * e, (e - e2) - min_m
            if a > slack or b < -slack:  # clearly not flagged
                continue
            if a < -slack and b > slack:  # clearly flagged
                if k == 0:
                    swapped[q] = True
                else:
                    mirrored[q] = True
            else:
                undecided[q] = True
    return swapped, mirrored, undecided


@njit(cache=True, error_model="numpy")
def speed_accel_flags(speed_xy: np.ndarray, v0: np.ndarray, idx: np.ndarray, win_dt: float,
                      steps: np.ndarray, dt: float, max_speed: float, max_accel: float,
                      tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The speed and acceleration flags of :func:`check_kernels.speed_accel_max`'s values
    (flagged: a step between consecutive speed waypoints / ``dt`` above ``max_speed``; a
    |Δv| / step over the windows ``idx`` above ``max_accel``), decided with sqrt(dx² + dy²)
    for hypot where every value is clear of its threshold by ``tol``·(1 + the magnitudes it
    comes from), else ``undecided`` (also where a value is not finite): those rows need the
    exact loop. Returns (speed, acceleration, undecided), each (n,) bool."""
    n, ns = speed_xy.shape[0], speed_xy.shape[1]
    fast = np.zeros(n, dtype=np.bool_)
    accel = np.zeros(n, dtype=np.bool_)
    undecided = np.zeros(n, dtype=np.bool_)
    w = idx.size - 1
    for i in range(n):
        # numpy's max is NaN when a value is; the flag is then False: left to the exact loop
        above = unsure = False
        px, py = 0.0, 0.0
        for j in range(ns):
            x, y = speed_xy[i, j, 0], speed_xy[i, j, 1]
            s = math.sqrt((x - px) * (x - px) + (y - py) * (y - py)) / dt
            px, py = x, y
            slack = tol * (1.0 + s)
            if s > max_speed + slack:
                above = True
            elif not s < max_speed - slack:  # near the threshold, or NaN
                unsure = True
        if unsure:
            undecided[i] = True
            continue
        fast[i] = above
        if w < 1:
            continue
        above = False
        prev = v0[i]
        for q in range(w):
            a, b = idx[q], idx[q + 1]
            ax = 0.0 if a == 0 else speed_xy[i, a - 1, 0]
            ay = 0.0 if a == 0 else speed_xy[i, a - 1, 1]
            dx, dy = speed_xy[i, b - 1, 0] - ax, speed_xy[i, b - 1, 1] - ay
            v = math.sqrt(dx * dx + dy * dy) / win_dt
            acc = abs(v - prev) / steps[q]
            slack = tol * (1.0 + acc + (v + abs(prev)) / steps[q])
            prev = v
            if acc > max_accel + slack:
                above = True
            elif not acc < max_accel - slack:
                unsure = True
        if unsure:
            undecided[i] = True
        else:
            accel[i] = above
    return fast, accel, undecided
