"""NC and TTC (docs/protocol.md, "NC" and "TTC"): broad phase, closed-box SAT contacts, the
at-fault rule and the TTC projections, one observation at a time.

The boxes of a track are only interpolated when the track passes the broad phase: its recorded
positions over [t0, t0 + H + max Δt] (with the observations bracketing that span, whose hull
holds every interpolated centre), in the ego frame, padded by both boxes' half-diagonals, must
overlap the axis-aligned hull of the ego's CG path and its TTC projections. The pad carries a
safety margin; every surviving track gets the exact test, so the broad phase changes no result.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .boxes import ego_frame_states, search_left, search_right

KIND_AHEAD = 1
KIND_STOPPED = 2  # a fault kind is the bit set: 3 = ahead+stopped


@njit(cache=True)
def boxes_intersect(ax, ay, ac, as_, al, aw, bx, by, bc, bs, bl, bw):
    """``metrics.geometry.boxes_intersect`` for one pair (closed sets: touching intersects)."""
    dx = bx - ax
    dy = by - ay
    ahl, ahw = 0.5 * al, 0.5 * aw
    bhl, bhw = 0.5 * bl, 0.5 * bw
    cc = abs(ac * bc + as_ * bs)
    cs = abs(ac * bs - as_ * bc)
    if not abs(dx * ac + dy * as_) <= ahl + bhl * cc + bhw * cs:
        return False
    if not abs(-dx * as_ + dy * ac) <= ahw + bhl * cs + bhw * cc:
        return False
    if not abs(dx * bc + dy * bs) <= bhl + ahl * cc + ahw * cs:
        return False
    return abs(-dx * bs + dy * bc) <= bhw + ahl * cs + ahw * cc


@njit(cache=True)
def _near_sweep(T, X, Y, LEN, WID, a0, n, t_lo, t_hi, x0, y0, c0, s0, sx0, sx1, sy0, sy1,
                r_ego):
    """Broad phase for one track: can any of its boxes over [t_lo, t_hi] reach the ego sweep's
    hull [sx0, sx1] × [sy0, sy1] (ego frame)?"""
    j0 = search_right(T, a0, a0 + n, t_lo) - 1
    if j0 < a0:
        j0 = a0
    j1 = search_left(T, a0, a0 + n, t_hi)
    if j1 > a0 + n - 1:
        j1 = a0 + n - 1
    xmin, xmax, ymin, ymax, r = np.inf, -np.inf, np.inf, -np.inf, 0.0
    for g in range(j0, j1 + 1):
        dx = X[g] - x0
        dy = Y[g] - y0
        ex = c0 * dx + s0 * dy
        ey = -s0 * dx + c0 * dy
        xmin = min(xmin, ex)
        xmax = max(xmax, ex)
        ymin = min(ymin, ey)
        ymax = max(ymax, ey)
        r = max(r, math.hypot(0.5 * LEN[g], 0.5 * WID[g]))
    pad = (r_ego + r) * (1.0 + 1e-9) + 1e-6
    return xmin - pad <= sx1 and xmax + pad >= sx0 and ymin - pad <= sy1 and ymax + pad >= sy0


@njit(cache=True, parallel=False)
def nc_ttc(T, X, Y, YAW, LEN, WID, VX, VY, start, cnt, t_first, t_last, gap_us,
           alive, alive_lo, alive_hi, active, t0, x0, y0, yaw0, cg_x, cg_y, yaw, v,
           ego_len, ego_wid, offsets, step_row, ttc_row, ttc_dt, stopped_speed, ttc_min_speed,
           out_i, out_f):
    """NC and TTC of each ``active`` observation o (rollout row o; tracks ``alive[alive_lo[o]:
    alive_hi[o]]`` in track order; ``gap_us``, ``ego_len``, ``ego_wid`` per observation).

    ``offsets``: the box time grid (µs from t0); ``step_row[k]``: its row at step k;
    ``ttc_row[k, d]``: at step k + Δt_d. Writes ``out_i[o]`` = (n_excluded_t0, NC, contact step,
    contact track, contact at fault, fault step, fault track, fault kind, TTC, TTC step, TTC
    Δt index, TTC track) with −1 for "none"; ``out_f`` is unused spare room."""
    K = step_row.shape[0] - 1
    D = ttc_dt.shape[0]
    M = offsets.shape[0]
    t_max = offsets[M - 1]
    for o in prange(t0.shape[0]):
        out_i[o, :] = -1
        if not active[o]:
            continue
        c0, s0 = math.cos(yaw0[o]), math.sin(yaw0[o])
        # Hull of the ego CG over the steps and the longest TTC projection (ego frame).
        sx0, sx1, sy0, sy1 = np.inf, -np.inf, np.inf, -np.inf
        far = ttc_dt[D - 1] if D else 0.0
        for k in range(K + 1):
            ex, ey = cg_x[o, k], cg_y[o, k]
            px = ex + v[o, k] * far * math.cos(yaw[o, k])
            py = ey + v[o, k] * far * math.sin(yaw[o, k])
            sx0 = min(sx0, min(ex, px))
            sx1 = max(sx1, max(ex, px))
            sy0 = min(sy0, min(ey, py))
            sy1 = max(sy1, max(ey, py))
        r_ego = math.hypot(0.5 * ego_len[o], 0.5 * ego_wid[o])
        lo, hi = alive_lo[o], alive_hi[o]
        cand = np.empty(hi - lo, dtype=np.int64)
        C = 0
        for a in range(lo, hi):
            n = alive[a]
            if t_first[n] > t0[o] + t_max or t_last[n] < t0[o]:
                continue
            if _near_sweep(T, X, Y, LEN, WID, start[n], cnt[n], t0[o], t0[o] + t_max,
                           x0[o], y0[o], c0, s0, sx0, sx1, sy0, sy1, r_ego):
                cand[C] = a
                C += 1
        pres = np.zeros((C, M), dtype=np.bool_)
        bx, by, byaw = np.empty((C, M)), np.empty((C, M)), np.empty((C, M))
        bc, bs, bl = np.empty((C, M)), np.empty((C, M)), np.empty((C, M))
        bw, bv = np.empty((C, M)), np.empty((C, M))
        for c in range(C):
            n = alive[cand[c]]
            ego_frame_states(T, X, Y, YAW, LEN, WID, VX, VY, start[n], cnt[n], t0[o], offsets,
                             gap_us[o], x0[o], y0[o], yaw0[o], c0, s0, pres[c], bx[c], by[c],
                             byaw[c], bc[c], bs[c], bl[c], bw[c], bv[c])
        L, W = ego_len[o], ego_wid[o]
        # Tracks touching or overlapping the ego box at t0 are excluded from NC and TTC.
        excluded = np.zeros(C, dtype=np.bool_)
        ignored = np.zeros(C, dtype=np.bool_)
        touched = np.zeros(C, dtype=np.bool_)
        i0 = step_row[0]
        ec, es = math.cos(yaw[o, 0]), math.sin(yaw[o, 0])
        n_excl = 0
        for c in range(C):
            if pres[c, i0] and boxes_intersect(cg_x[o, 0], cg_y[o, 0], ec, es, L, W, bx[c, i0],
                                               by[c, i0], bc[c, i0], bs[c, i0], bl[c, i0],
                                               bw[c, i0]):
                excluded[c] = True
                ignored[c] = True
                n_excl += 1
        nc = 1
        c_step = c_track = c_fault = f_step = f_track = f_kind = -1
        ttc = 1
        t_step = t_d = t_track = -1
        for k in range(1, K + 1):
            i = step_row[k]
            ex, ey = cg_x[o, k], cg_y[o, k]
            ec, es = math.cos(yaw[o, k]), math.sin(yaw[o, k])
            # NC: contacts at step k in track order
            for c in range(C):
                if excluded[c] or not pres[c, i]:
                    continue
                if not boxes_intersect(ex, ey, ec, es, L, W, bx[c, i], by[c, i], bc[c, i],
                                       bs[c, i], bl[c, i], bw[c, i]):
                    continue
                touched[c] = True
                ahead = (bx[c, i] - ex) * ec + (by[c, i] - ey) * es > 0.0
                stopped = bv[c, i] < stopped_speed
                at_fault = ahead or stopped
                if c_step < 0:
                    c_step, c_track, c_fault = k, alive[cand[c]], 1 if at_fault else 0
                if ignored[c]:
                    continue
                if at_fault and nc == 1:
                    nc = 0
                    f_step, f_track = k, alive[cand[c]]
                    f_kind = (KIND_AHEAD if ahead else 0) + (KIND_STOPPED if stopped else 0)
                elif not at_fault:
                    ignored[c] = True
            # TTC: projections along the heading at the current speed
            vk = v[o, k]
            if ttc == 0 or vk < ttc_min_speed:
                continue
            for d in range(D):
                if ttc == 0:
                    break
                j = ttc_row[k, d]
                px, py = ex + vk * ttc_dt[d] * ec, ey + vk * ttc_dt[d] * es
                for c in range(C):
                    if excluded[c] or touched[c] or not pres[c, j]:
                        continue
                    if boxes_intersect(px, py, ec, es, L, W, bx[c, j], by[c, j], bc[c, j],
                                       bs[c, j], bl[c, j], bw[c, j]) \
                            and (bx[c, j] - ex) * ec + (by[c, j] - ey) * es > 0.0:
                        ttc, t_step, t_d, t_track = 0, k, d, alive[cand[c]]
                        break
        r = out_i[o]
        r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7] = (n_excl, nc, c_step, c_track, c_fault,
                                                          f_step, f_track, f_kind)
        r[8], r[9], r[10], r[11] = ttc, t_step, t_d, t_track
