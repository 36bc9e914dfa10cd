"""NC and TTC (docs/protocol.md, "NC" and "TTC"): closed-box SAT contacts, the at-fault rule
and the TTC projections, one observation at a time, on the tracks that pass the broad phase
(:mod:`.broad_phase`).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from navsim_lite.engines.fast.kernels.boxes import track_speed, wrap
from navsim_lite.engines.fast.kernels.broad_phase import (
    J0,
    J1,
    TRACK,
    broad_phase,
    sweep_hull,
    world_hull,
)

KIND_AHEAD = 1
KIND_STOPPED = 2  # a fault kind is the bit set: 3 = ahead+stopped
# rows of nc_ttc's per-candidate scratch: its reach and SAT bounds (``lim``), its flags
# (``flag``), and its boxes at each grid time (``box``: interpolation weight, centre, cos/sin of
# the heading relative to the ego's at t0, length, width)
REACH2, HALF_L, HALF_W = 0, 1, 2
EXCLUDED, IGNORED, TOUCHED = 0, 1, 2
WT, BX, BY, BC, BS, BL, BW = 0, 1, 2, 3, 4, 5, 6

# The kernel's inputs and outputs, grouped (numba takes namedtuples of arrays as arguments).
# Tracks of the call's clips as flat rows (``engines.flat.FlatClips.tracks``): per row time
# (µs), centre, heading, size, velocity; per track its first row and count, first and last
# time, largest half-diagonal, and its world-frame bounding boxes per time bucket of
# ``bucket_us`` (bucket ``b_first`` at slot ``b_slot``).
Tracks = namedtuple("Tracks", ("T", "X", "Y", "YAW", "LEN", "WID", "VX", "VY", "start", "cnt",
                               "t_first", "t_last", "r_track", "b_first", "b_slot", "BX0",
                               "BX1", "BY0", "BY1", "bucket_us"))
# The tracks each observation sees: ``alive[lo[o]:hi[o]]`` in track order, its gap limit (µs).
TrackWindow = namedtuple("TrackWindow", ("alive", "lo", "hi", "gap_us"))
# Per observation: t0 (µs), the t0 pose (world frame), the rollout's CG, cos/sin of its heading
# and its speed per step (ego frame, as the rollout computed them), the ego box's size.
EgoStates = namedtuple("EgoStates", ("t0", "x0", "y0", "yaw0", "cg_x", "cg_y", "cos_yaw",
                                     "sin_yaw", "v", "length", "width"))
# The box time grid (µs from t0, sorted, holds 0), its row at step k (``step_row[k]``) and at
# step k + Δt_d (``ttc_row[k, d]``), the Δt (s), the stopped and TTC minimum speeds (m/s), and
# the ego speed below which no contact is at fault (m/s; −inf: the paper's rule, no such speed).
ContactSettings = namedtuple("ContactSettings", ("offsets", "step_row", "ttc_row", "ttc_dt",
                                                 "stopped_speed", "ttc_min_speed",
                                                 "stopped_ego_speed"))
# Per observation, −1 for "none": tracks excluded at t0, NC (1/0), the first contact (step,
# track, at fault 1/0), the at-fault contact (step, track, kind bits), TTC (1/0) and its hit
# (step, Δt index, track); ``need_rows`` > 0: not decided, more candidates than the scratch
# holds (that many).
ContactResults = namedtuple("ContactResults", (
    "n_excluded", "nc", "contact_step", "contact_track", "contact_at_fault", "fault_step",
    "fault_track", "fault_kind", "ttc", "ttc_step", "ttc_dt_index", "ttc_track", "need_rows"))
def contact_results(m: int) -> ContactResults:
    """Result arrays for m observations."""
    return ContactResults(*(np.full(m, -1, dtype=np.int64) for _ in ContactResults._fields))


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
def _apart(dx, dy, ec, es, half_l, half_w):
    """Is the centre offset (dx, dy) beyond what the first two SAT axes (the ego box's own,
    heading (ec, es)) allow for any box within the track's half-diagonal? Then
    :func:`boxes_intersect` is False (its projections here are computed alike, and its
    bounds are at most ego half-size + half-diagonal; ``half_l``/``half_w`` add a margin far
    above rounding), and the obstacle's heading is not needed."""
    return abs(dx * ec + dy * es) > half_l or abs(-dx * es + dy * ec) > half_w


@njit(cache=True, error_model="numpy")
def _far(dx, dy, ec, es, reach2, half_l, half_w):
    """Is a box centre at offset (dx, dy) from the ego box's (heading ec, es) beyond the reach
    ``reach2`` (squared) or the SAT bounds of :func:`_apart`? Then the boxes cannot touch."""
    return dx * dx + dy * dy > reach2 or _apart(dx, dy, ec, es, half_l, half_w)


@njit(cache=True, error_model="numpy")
def _positions(T, X, Y, j0, j1, t0, offsets, gap_us, x0, y0, c0, s0, c, st, G, box):
    """Box centres of candidate c at every grid time t0 + offsets[i] in the ego frame, as
    ``boxes.track_state`` computes them, by one merge walk over the track's rows j0..j1 (those
    bracketing the horizon). st[c, i] becomes 1 (absent) or 2 (centre known; G: the row at or
    before the time, WT: the weight, −1 at an observation time)."""
    j = j0
    for i in range(offsets.shape[0]):
        q = t0 + offsets[i]
        while j < j1 and T[j + 1] <= q:
            j += 1
        if T[j] > q or (j == j1 and q > T[j]) or \
                (q != T[j] and T[j + 1] - T[j] > gap_us):
            st[c, i] = 1
            continue
        if q == T[j]:
            wx, wy = X[j], Y[j]
            box[WT, c, i] = -1.0
        else:
            w = (q - T[j]) / (T[j + 1] - T[j])
            wx = X[j] + w * (X[j + 1] - X[j])
            wy = Y[j] + w * (Y[j + 1] - Y[j])
            box[WT, c, i] = w
        G[c, i] = j
        dx = wx - x0
        dy = wy - y0
        box[BX, c, i] = c0 * dx + s0 * dy
        box[BY, c, i] = -s0 * dx + c0 * dy
        st[c, i] = 2


@njit(cache=True, error_model="numpy")
def _heading_size(T, YAW, LEN, WID, j, w, q):
    """World heading, length and width of a track at ``q``: row j's when ``w`` < 0 (q is that
    observation's time), else between rows j and j + 1 at weight w (heading on the shortest
    arc, size from the nearest row, the earlier on a tie). It returns scalars and is small
    enough for LLVM to inline: a helper that is not inlined pays an atomic reference count
    per array argument and call, here on every box the tests reach."""
    if w < 0.0:
        return YAW[j], LEN[j], WID[j]
    near = j if (q - T[j]) <= (T[j + 1] - q) else j + 1
    return YAW[j] + w * wrap(YAW[j + 1] - YAW[j]), LEN[near], WID[near]



@njit(cache=True, error_model="numpy")
def _fault_kind(ahead, stopped, ego_stopped):
    """The at-fault rule of an NC contact (docs/protocol.md, "NC"): at fault when the obstacle
    is ahead of the ego or stopped, unless ``ego_stopped`` (the stopped-ego-not-at-fault
    variant, section 13: the ego slower than its threshold). Returns the kind bits
    (KIND_AHEAD | KIND_STOPPED; 0: not at fault)."""
    if ego_stopped:
        return 0
    return (KIND_AHEAD if ahead else 0) + (KIND_STOPPED if stopped else 0)


@njit(cache=True, error_model="numpy", inline="always")
def _grids(T, X, Y, r_track, offsets, cand, C, t0, gap_us, x0, y0, c0, s0, L, W, r_ego, lim,
           st, G, box):
    """Each candidate's reach (``lim``: REACH2, the squared centre distance beyond which the
    boxes cannot touch; HALF_L, HALF_W, the ego box's SAT bounds for any box of the track) and
    its box centres at every grid time (:func:`_positions`)."""
    st[:C, :] = 0
    for c in range(C):
        r_obs = r_track[cand[TRACK, c]]
        rr = (r_ego + r_obs) * (1.0 + 1e-9) + 1e-6
        lim[REACH2, c] = rr * rr
        lim[HALF_L, c] = 0.5 * L + r_obs * (1.0 + 1e-9) + 1e-9
        lim[HALF_W, c] = 0.5 * W + r_obs * (1.0 + 1e-9) + 1e-9
    for c in range(C):
        _positions(T, X, Y, cand[J0, c], cand[J1, c], t0, offsets, gap_us, x0, y0, c0, s0, c, st,
                   G, box)


@njit(cache=True, error_model="numpy")
def nc_ttc(tracks, window, ego, settings, active, cap_rows, out):
    """NC and TTC of each ``active`` observation o (rollout row o), into ``out`` (a
    :class:`ContactResults` from :func:`contact_results`: −1 where not active), one
    observation after the other (the scratch and the row hints are shared), in four steps:
    the hull of the ego's sweep, the broad phase (:mod:`.broad_phase`), the candidates' box
    centres at all grid times at once (:func:`_grids`), then step by step the NC contacts and
    the TTC projections (a box's heading and size only where a test finds the centres within
    both half-diagonals, plus a margin).

    The tuples' fields are bound once, the per-observation steps are inlined and take plain
    arrays, and the decisions stay in this loop body: numba pays an atomic reference count per
    array on every call of a helper it does not inline and on every array bound in an inlined
    one, which in the per-box tests costs 10–20 % of this kernel (docs/performance.md, "No
    reference counts in hot loops")."""
    T, X, Y, YAW, LEN, WID, VX, VY = tracks.T, tracks.X, tracks.Y, tracks.YAW, tracks.LEN, \
        tracks.WID, tracks.VX, tracks.VY
    start, cnt, t_first, t_last = tracks.start, tracks.cnt, tracks.t_first, tracks.t_last
    r_track, b_first, b_slot, bucket_us = tracks.r_track, tracks.b_first, tracks.b_slot, \
        tracks.bucket_us
    BX0, BX1, BY0, BY1 = tracks.BX0, tracks.BX1, tracks.BY0, tracks.BY1
    alive, alive_lo, alive_hi, gap_us = window.alive, window.lo, window.hi, window.gap_us
    t0, x0, y0, yaw0, ego_len, ego_wid = ego.t0, ego.x0, ego.y0, ego.yaw0, ego.length, \
        ego.width
    cg_x, cg_y, cos_yaw, sin_yaw, v = ego.cg_x, ego.cg_y, ego.cos_yaw, ego.sin_yaw, ego.v
    offsets, step_row, ttc_row, ttc_dt = settings.offsets, settings.step_row, \
        settings.ttc_row, settings.ttc_dt
    stopped_speed, ttc_min_speed = settings.stopped_speed, settings.ttc_min_speed
    stopped_ego_speed = settings.stopped_ego_speed
    n_excluded, nc_out, contact_step, contact_track = out.n_excluded, out.nc, \
        out.contact_step, out.contact_track
    contact_at_fault, fault_step, fault_track, fault_kind = out.contact_at_fault, \
        out.fault_step, out.fault_track, out.fault_kind
    ttc_out, ttc_step, ttc_dt_index, ttc_track, need_rows = out.ttc, out.ttc_step, \
        out.ttc_dt_index, out.ttc_track, out.need_rows
    K = step_row.shape[0] - 1
    D = ttc_dt.shape[0]
    M = offsets.shape[0]
    t_min, t_max = offsets[0], offsets[M - 1]  # the grid is sorted and holds 0
    dt_lo, dt_hi = 0.0, 0.0
    for d in range(D):
        dt_lo = min(dt_lo, ttc_dt[d])
        dt_hi = max(dt_hi, ttc_dt[d])
    # scratch, sized for the most tracks any observation has; row hints per alive slot
    width = 0
    for o in range(t0.shape[0]):
        width = max(width, alive_hi[o] - alive_lo[o])
    cand = np.empty((3, width), dtype=np.int64)
    # per-candidate scratch (candidates × grid rows) for at most ``cap_rows`` candidates: an
    # observation with more gets ``need_rows`` (its count) for a call with room for them
    cap = max(1, min(width, cap_rows))
    lim, flag = np.empty((3, cap)), np.empty((3, cap), dtype=np.bool_)
    st, G = np.zeros((cap, M), dtype=np.int8), np.empty((cap, M), dtype=np.int64)
    box = np.empty((7, cap, M))
    # their rows by name (views bound once: a view made per observation counts references)
    reach, half_l, half_w = lim[REACH2], lim[HALF_L], lim[HALF_W]
    excluded, ignored, touched = flag[EXCLUDED], flag[IGNORED], flag[TOUCHED]
    wt, bx, by, bc, bs, bl, bw = box[WT], box[BX], box[BY], box[BC], box[BS], box[BL], box[BW]
    hints = np.full((2, alive.shape[0]), -1, dtype=np.int64)
    for o in range(t0.shape[0]):  # in order: the scratch and the row hints are shared
        if not active[o]:
            continue
        c0, s0 = math.cos(yaw0[o]), math.sin(yaw0[o])
        # 1. the hull of the ego's sweep (ego frame) and its world-frame box
        sx0, sx1, sy0, sy1 = sweep_hull(cg_x, cg_y, cos_yaw, sin_yaw, v, o, K, dt_lo, dt_hi)
        wx0, wx1, wy0, wy1 = world_hull(x0[o], y0[o], c0, s0, sx0, sx1, sy0, sy1)
        L, W = ego_len[o], ego_wid[o]
        r_ego = math.hypot(0.5 * L, 0.5 * W)
        slack = 1e-9 * (abs(x0[o]) + abs(y0[o]) + (sx1 - sx0) + (sy1 - sy0)) + 1e-6
        # 2. the tracks that can reach it
        C = broad_phase(T, X, Y, start, cnt, t_first, t_last, r_track, b_first, b_slot,
                         bucket_us, BX0, BX1, BY0, BY1, alive, alive_lo[o], alive_hi[o], hints,
                         cand, t0[o] + t_min, t0[o] + t_max, x0[o], y0[o], c0, s0,
                         (sx0, sx1, sy0, sy1), (wx0, wx1, wy0, wy1), r_ego, slack)
        if C > cap:
            need_rows[o] = C
            continue
        # 3. their box centres at every grid time
        _grids(T, X, Y, r_track, offsets, cand, C, t0[o], gap_us[o], x0[o], y0[o], c0, s0, L, W,
               r_ego, lim, st, G, box)
        # 4. NC and TTC, step by step
        flag[:, :C] = False
        n_excl = 0
        nc = 1
        c_step = c_track = c_fault = f_step = f_track = f_kind = -1
        ttc = 1
        t_step = t_d = t_track = -1
        for k in range(K + 1):
            if nc == 0 and ttc == 0:
                break  # both decided, with their first contact: later steps change nothing
            i = step_row[k]
            q = t0[o] + offsets[i]
            ex, ey = cg_x[o, k], cg_y[o, k]
            ec, es = cos_yaw[o, k], sin_yaw[o, k]
            # k = 0: tracks touching or overlapping the ego box at t0 are excluded;
            # k ≥ 1: NC contacts in track order.
            for c in range(C):
                if excluded[c] or st[c, i] == 1 or _far(bx[c, i] - ex, by[c, i] - ey, ec, es,
                                                        reach[c], half_l[c], half_w[c]):
                    continue
                if st[c, i] == 2:  # this box's heading and size, once
                    yw, bl[c, i], bw[c, i] = _heading_size(T, YAW, LEN, WID, G[c, i], wt[c, i],
                                                           q)
                    bc[c, i], bs[c, i] = math.cos(yw - yaw0[o]), math.sin(yw - yaw0[o])
                    st[c, i] = 3
                if not boxes_intersect(ex, ey, ec, es, L, W, bx[c, i], by[c, i], bc[c, i],
                                       bs[c, i], bl[c, i], bw[c, i]):
                    continue
                if k == 0:
                    excluded[c] = True
                    n_excl += 1
                    continue
                touched[c] = True
                n = cand[TRACK, c]
                ahead = (bx[c, i] - ex) * ec + (by[c, i] - ey) * es > 0.0
                stopped = track_speed(T, X, Y, VX, VY, start[n], cnt[n], q,
                                      G[c, i] - start[n]) < stopped_speed
                kind = _fault_kind(ahead, stopped, v[o, k] < stopped_ego_speed)
                at_fault = kind != 0
                if c_step < 0:
                    c_step, c_track, c_fault = k, n, 1 if at_fault else 0
                if ignored[c]:
                    continue
                if at_fault and nc == 1:
                    nc = 0
                    f_step, f_track = k, n
                    f_kind = kind
                elif not at_fault:
                    ignored[c] = True
            # TTC: projections along the heading at the current speed
            vk = v[o, k]
            if k == 0 or ttc == 0 or vk < ttc_min_speed:
                continue
            for d in range(D):
                if ttc == 0:
                    break
                if ttc_dt[d] == 0.0 and math.isfinite(vk):
                    # the box tested at Δt = 0 is the NC test of this step: a candidate it
                    # hits was marked touched just above, and touched candidates are skipped
                    continue
                j = ttc_row[k, d]
                qd = t0[o] + offsets[j]
                px, py = ex + vk * ttc_dt[d] * ec, ey + vk * ttc_dt[d] * es
                for c in range(C):
                    if excluded[c] or touched[c] or st[c, j] == 1 or \
                            _far(bx[c, j] - px, by[c, j] - py, ec, es, reach[c], half_l[c],
                                 half_w[c]):
                        continue
                    if st[c, j] == 2:
                        yw, bl[c, j], bw[c, j] = _heading_size(T, YAW, LEN, WID, G[c, j],
                                                               wt[c, j], qd)
                        bc[c, j], bs[c, j] = math.cos(yw - yaw0[o]), math.sin(yw - yaw0[o])
                        st[c, j] = 3
                    if boxes_intersect(px, py, ec, es, L, W, bx[c, j], by[c, j], bc[c, j],
                                       bs[c, j], bl[c, j], bw[c, j]) \
                            and (bx[c, j] - ex) * ec + (by[c, j] - ey) * es > 0.0:
                        ttc, t_step, t_d, t_track = 0, k, d, cand[TRACK, c]
                        break
        n_excluded[o], nc_out[o], contact_step[o], contact_track[o] = n_excl, nc, c_step, \
            c_track
        contact_at_fault[o], fault_step[o], fault_track[o], fault_kind[o] = c_fault, f_step, \
            f_track, f_kind
        ttc_out[o], ttc_step[o], ttc_dt_index[o], ttc_track[o] = ttc, t_step, t_d, t_track
        need_rows[o] = 0
