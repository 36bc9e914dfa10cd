"""DAC and DDC (docs/protocol.md, "Map terms") over a map's index (:mod:`.map_grid`), one
observation at a time, with ``metrics/map_terms.py``'s floating-point operations in its order,
so every decision equals the reference's:

- the nearest centreline segment starts with the chunk of segments nearest by its bounding
  box and skips a chunk whose box is more than ``MARGIN_M`` farther than the best distance so
  far (its segments cannot be nearer, nor equal); ties go to the lower index, as the
  reference's first of equals.
- a lane whose centreline segments all lie within δ of its mean direction m (δ measured once,
  ``dirs``) is with traffic when m · h ≥ cos(τ − δ − 2·DIR_MARGIN) + 1e-12, and against when
  m · h < cos(τ + δ + 2·DIR_MARGIN) − 1e-12 (τ the tolerance, h the unit heading), whichever
  segment is nearest: the angle to m is then below τ − δ − 2·DIR_MARGIN (above τ + δ + …),
  angles obey the triangle inequality, and an angle computed as the reference does errs by a
  few 1e-16 rad. Only in between is the nearest segment searched.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from navsim_lite.engines.fast.kernels.map_grid import (
    CELL_IN,
    CELL_MIXED,
    CELL_OUT,
    CELL_UNKNOWN,
    CHUNK,
    MARGIN_M,
    OUTSIDE,
    cell_of,
    drivable_contains,
    ring_location,
)

DAC_OK, DAC_OUTSIDE, DAC_STARTS_OUTSIDE = 0, 1, 2
DIR_MARGIN = 1e-9  # rad: far more than an angle's rounding error

# Per observation (−1: none): DAC code, first outside step and corner; DDC (1, 0.5, 0), its
# worst window (m) and first flagged step.
MapResults = namedtuple("MapResults", ("dac_code", "dac_step", "dac_corner", "ddc",
                                       "ddc_against_m", "ddc_first"))


def map_results(m: int) -> MapResults:
    """Result arrays for m observations."""
    i = [np.full(m, -1, dtype=np.int64) for _ in range(3)]
    return MapResults(*i, np.full(m, np.nan), np.full(m, np.nan), np.full(m, -1, np.int64))


# DAC ---------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def dac(mp, obs, pose, cg_x, cg_y, cos_yaw, sin_yaw, length, width, out):
    """DAC of the observations ``obs`` (rows of the rollout arrays, t0 ``pose`` (x, y, ψ)
    world, box ``length``/``width`` per row): ``out.dac_code`` (DAC_OK, DAC_OUTSIDE with
    step and corner, DAC_STARTS_OUTSIDE). Corners in the order front_left, front_right,
    rear_left, rear_right; a corner's fine-grid cell answers when it lies wholly inside or
    outside (:func:`drivable_contains` at its centre, kept), else the corner itself is tested."""
    rings, ring_lo, ring_hi, grid = mp.areas, mp.ring_lo, mp.ring_hi, mp.area_grid
    gx0, gy0, gx1, gy1, ginv, gnx, gny, state = mp.area_cells
    side = 1.0 / ginv
    for f in obs:
        x0, y0 = pose[f, 0], pose[f, 1]
        c0, s0 = math.cos(pose[f, 2]), math.sin(pose[f, 2])
        hl, hw = 0.5 * length[f], 0.5 * width[f]
        out.dac_code[f] = DAC_OK
        for k in range(cg_x.shape[1]):
            cx, cy, c, s = cg_x[f, k], cg_y[f, k], cos_yaw[f, k], sin_yaw[f, k]
            bad = -1
            for j in range(4):
                a = 1.0 if j < 2 else -1.0
                b = 1.0 if j % 2 == 0 else -1.0
                ox, oy = a * hl, b * hw
                ex = cx + ox * c - oy * s
                ey = cy + ox * s + oy * c
                px, py = x0 + c0 * ex - s0 * ey, y0 + s0 * ex + c0 * ey
                st = CELL_MIXED
                if gx0 <= px <= gx1 and gy0 <= py <= gy1:
                    i, jj = cell_of(px, gx0, ginv, gnx), cell_of(py, gy0, ginv, gny)
                    st = state[i * gny + jj]
                    if st == CELL_UNKNOWN:
                        held = drivable_contains(rings, ring_lo, ring_hi, grid,
                                                 gx0 + (i + 0.5) * side, gy0 + (jj + 0.5) * side)
                        st = state[i * gny + jj] = CELL_IN if held else CELL_OUT
                if st == CELL_MIXED:
                    held = drivable_contains(rings, ring_lo, ring_hi, grid, px, py)
                else:
                    held = st == CELL_IN
                if not held:
                    bad = j
                    break
            if bad >= 0:
                if k == 0:
                    out.dac_code[f] = DAC_STARTS_OUTSIDE
                else:
                    out.dac_code[f], out.dac_step[f], out.dac_corner[f] = DAC_OUTSIDE, k, bad
                break


# DDC ---------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def clear_directions(dirs, tolerance):
    """(2, lanes): the dot products m · h at or above which a lane is surely with traffic and
    below which it is surely against (module docstring); ±inf where no heading is clear."""
    out = np.empty((2, dirs.shape[1]))
    for r in range(dirs.shape[1]):
        lo = tolerance - dirs[2, r] - 2.0 * DIR_MARGIN
        hi = tolerance + dirs[2, r] + 2.0 * DIR_MARGIN
        out[0, r] = math.cos(lo) + 1e-12 if lo >= 0.0 else math.inf
        out[1, r] = math.cos(hi) - 1e-12 if hi <= math.pi else -math.inf
    return out


@njit(cache=True, error_model="numpy")
def ddc(mp, obs, pose, cg_x, cg_y, cos_yaw, sin_yaw, tolerance, window, full_m, half_m, dist,
        out):
    """DDC of the observations ``obs`` (``metrics.map_terms.ddc``): ``out.ddc``,
    ``out.ddc_against_m``, ``out.ddc_first``; ``dist`` (Ns,) scratch.

    Against traffic (``metrics.map_terms.against_traffic``) at each step's CG over the lanes of
    its grid cell, with the ring test (:func:`ring_location`) and the nearest centreline
    segment written out in the loop: this runs for every step, and a call would pass every
    array with its reference counting. A lane clearly with or against the heading (its
    ``dirs``) needs no nearest segment. The nearest segment: the chunk of CHUNK segments
    nearest by its box first, then the others unless their box is more than MARGIN_M farther
    than the best so far; least squared distance, ties to the lower index (the reference's
    first of equals)."""
    vx, vy, ri, rf, elo, edges = mp.lanes
    lx0, ly0, linv, lnx, lny, glo, items = mp.lane_grid
    flags = mp.lane_flags
    lside = 1.0 / linv
    lx1, ly1 = lx0 + lnx * lside, ly0 + lny * lside
    ci = cj = 0
    cx, cy, c_lo, c_hi, k_lo, k_hi, kb = mp.cx, mp.cy, mp.c_lo, mp.c_hi, mp.k_lo, mp.k_hi, mp.kb
    inter, dirs = mp.intersection, mp.dirs
    clear = clear_directions(dirs, tolerance)
    ns = cg_x.shape[1] - 1
    for f in obs:
        x0, y0 = pose[f, 0], pose[f, 1]
        c0, s0 = math.cos(pose[f, 2]), math.sin(pose[f, 2])
        first = -1
        for step_k in range(1, ns + 1):
            gx, gy = cg_x[f, step_k], cg_y[f, step_k]
            c, s = cos_yaw[f, step_k], sin_yaw[f, step_k]
            px, py = x0 + c0 * gx - s0 * gy, y0 + s0 * gx + c0 * gy
            hx, hy = c0 * c - s0 * s, s0 * c + c0 * s
            against = False
            lo_t = hi_t = 0
            if lx0 <= px <= lx1 and ly0 <= py <= ly1:  # else in no lane's box
                ci, cj = cell_of(px, lx0, linv, lnx), cell_of(py, ly0, linv, lny)
                lo_t, hi_t = glo[ci * lny + cj], glo[ci * lny + cj + 1]
            for t in range(lo_t, hi_t):
                r = items[t]
                flag = flags[t]
                if flag == CELL_OUT:
                    continue
                if flag != CELL_IN:  # the ring test at the point, or once at the cell centre
                    qx, qy = px, py
                    if flag == CELL_UNKNOWN:
                        qx, qy = lx0 + (ci + 0.5) * lside, ly0 + (cj + 0.5) * lside
                    held = ring_location(vx, vy, ri, rf, elo, edges, r, qx, qy) != OUTSIDE
                    if flag == CELL_UNKNOWN:
                        flags[t] = CELL_IN if held else CELL_OUT
                    if not held:
                        continue
                dot = dirs[0, r] * hx + dirs[1, r] * hy
                if dot >= clear[0, r]:
                    against = False
                    break
                if dot < clear[1, r]:
                    against = against or not inter[r]
                    continue
                near, gap = k_lo[r], math.inf
                for k in range(k_lo[r], k_hi[r]):
                    ex = max(kb[0, k] - px, 0.0, px - kb[1, k])
                    ey = max(kb[2, k] - py, 0.0, py - kb[3, k])
                    g = math.sqrt(ex * ex + ey * ey)
                    if g < gap:
                        near, gap = k, g
                best, best_i, dx, dy = math.inf, -1, 0.0, 0.0
                for step in range(k_hi[r] - k_lo[r] + 1):
                    k = near if step == 0 else k_lo[r] + step - 1
                    if step > 0:
                        if k == near:
                            continue
                        ex = max(kb[0, k] - px, 0.0, px - kb[1, k])
                        ey = max(kb[2, k] - py, 0.0, py - kb[3, k])
                        if math.sqrt(ex * ex + ey * ey) > math.sqrt(best) + MARGIN_M:
                            continue
                    seg0 = c_lo[r] + (k - k_lo[r]) * CHUNK
                    for i in range(seg0, min(seg0 + CHUNK, c_hi[r] - 1)):
                        ax, ay = cx[i], cy[i]
                        ux, uy = cx[i + 1] - ax, cy[i + 1] - ay
                        den = ux * ux + uy * uy
                        if den == 0.0:
                            continue
                        u = min(max(((px - ax) * ux + (py - ay) * uy) / den, 0.0), 1.0)
                        qx, qy = ax + u * ux - px, ay + u * uy - py
                        d2 = qx * qx + qy * qy
                        if d2 < best or (d2 == best and i < best_i):
                            best, best_i, dx, dy = d2, i, ux, uy
                if best_i < 0:
                    continue
                if math.atan2(abs(dx * hy - dy * hx), dx * hx + dy * hy) <= tolerance:
                    against = False
                    break
                against = against or not inter[r]

            dist[step_k - 1] = 0.0
            if against:
                ddx, ddy = gx - cg_x[f, step_k - 1], gy - cg_y[f, step_k - 1]
                dist[step_k - 1] = math.sqrt(ddx * ddx + ddy * ddy)
                if first < 0:
                    first = step_k
        worst = 0.0
        for j in range(max(1, ns - window + 1)):
            sm = 0.0
            for k in range(j, min(ns, j + window)):
                sm += dist[k]
            worst = max(worst, sm)
        out.ddc_against_m[f] = worst
        out.ddc_first[f] = first
        out.ddc[f] = 1.0 if worst <= full_m else 0.5 if worst <= half_m else 0.0
