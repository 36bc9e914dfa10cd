"""DAC and DDC (docs/protocol.md, "Map terms") over a map's index, one observation at a time,
with ``metrics/map_terms.py``'s floating-point operations in its order.

The index (built once per map, ``engines/fast/map_index.py``) only skips work whose outcome is
known exactly, so every decision equals the reference's plain loops:

- a uniform grid over the map lists per cell the items (areas, lanes) whose bounding box
  overlaps it; a point is only tested against its cell's items. The cell of x is
  ``floor((x − x0)·inv)`` clamped to the grid: monotone in x, so every item whose box holds the
  point is in the point's cell, and the others fail the reference's bounding-box test anyway.
- each ring's edges are listed per horizontal slab of its bounding box (the edges whose y-range
  meets the slab, the slab of y found the same monotone way): an edge whose y-range misses py
  adds no winding and cannot hold the point, so the slab of py holds every edge that matters.
- a fine grid of the drivable areas marks every cell that an edge of any ring passes within
  ``MARGIN_M`` of; every other cell lies wholly inside or wholly outside the union, and its state
  is the reference's answer at its centre, computed on first use and kept. That answer holds for
  every point of the cell: a point at least ``MARGIN_M`` from every edge gets each orientation's
  sign right (its rounding error is below 1e-15 × the map's extent), so the reference's
  winding numbers are the exact ones, which are the same over a cell no boundary enters.
- the nearest centreline segment starts with the chunk of segments nearest by its bounding
  box and skips a chunk whose box is more than ``MARGIN_M`` farther than the best distance so
  far (its segments cannot be nearer, nor equal); ties go to the lower index, as the
  reference's first of equals.
- the lane grid's cells are fine too, and each (cell, lane) entry that no edge of the lane
  comes within ``MARGIN_M`` of is answered once, at the cell centre, for every point of the
  cell (the same argument, lane by lane).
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

OUTSIDE, ON, INSIDE = 0, 1, 2
DAC_OK, DAC_OUTSIDE, DAC_STARTS_OUTSIDE = 0, 1, 2
CELL_UNKNOWN, CELL_MIXED, CELL_IN, CELL_OUT = 0, 1, 2, 3  # fine-grid cell states
MARGIN_M = 1e-4  # a cell an edge passes this close to is tested point by point
CHUNK = 8  # centreline segments per chunk
DIR_MARGIN = 1e-9  # rad: far more than an angle's rounding error

# Rings (drivable-area outer rings and holes, or lane polygons) as flat vertices: ring r owns
# ``vx/vy[lo[r]:hi[r]]`` (``ri[LO, r]``, ``ri[HI, r]``); its bounding box (``rf[BX0..BY1, r]``);
# its slabs ``ri[SLAB0, r] ..`` + ``ri[NSLAB, r]`` of height 1/``rf[INV, r]`` from its y0, slab s
# listing the edges (index of the edge's first vertex) ``edges[elo[s]:elo[s + 1]]``. (Few
# arguments: a call between kernels copies each array's descriptor.)
Rings = namedtuple("Rings", ("vx", "vy", "ri", "rf", "elo", "edges"))
LO, HI, SLAB0, NSLAB = 0, 1, 2, 3
BX0, BX1, BY0, BY1, INV = 0, 1, 2, 3, 4
# A grid of ``nx`` × ``ny`` cells of side 1/``inv`` from (x0, y0); cell (i, j) = i·ny + j lists
# ``items[lo[c]:lo[c + 1]]``.
Grid = namedtuple("Grid", ("x0", "y0", "inv", "nx", "ny", "lo", "items"))
# The fine grid of the drivable areas over [x0, x1] × [y0, y1]: per cell (i·ny + j) its state.
Cells = namedtuple("Cells", ("x0", "y0", "x1", "y1", "inv", "nx", "ny", "state"))
# A map: drivable areas (area a: rings ``ring_lo[a]`` (outer) .. ``ring_hi[a]`` (its holes)),
# lane polygons (lane l: ring l) with centrelines ``cx/cy[c_lo[l]:c_hi[l]]``, their chunks of
# CHUNK segments ``k_lo[l]:k_hi[l]`` with bounding boxes ``kb`` (4, chunks: x0, x1, y0, y1),
# ``dirs`` (3, lanes: the unit mean direction mx, my and δ, the largest angle between it and a
# segment; δ = inf for a lane without a segment of nonzero length) and ``intersection[l]``; a
# grid over each, the areas' fine grid, and per lane-grid entry (cell, lane) its state
# ``lane_flags``: mixed when an edge of the lane passes near the cell, else whether the lane
# holds the cell (unknown until first used).
MapArrays = namedtuple("MapArrays", ("areas", "ring_lo", "ring_hi", "area_grid", "area_cells",
                                     "lanes", "cx", "cy", "c_lo", "c_hi", "k_lo", "k_hi", "kb",
                                     "dirs", "intersection", "lane_grid", "lane_flags"))
# Per observation (−1: none): DAC code, first outside step and corner; DDC (1, 0.5, 0), its
# worst window (m) and first flagged step.
MapResults = namedtuple("MapResults", ("dac_code", "dac_step", "dac_corner", "ddc",
                                       "ddc_against_m", "ddc_first"))


def map_results(m: int) -> MapResults:
    """Result arrays for m observations."""
    i = [np.full(m, -1, dtype=np.int64) for _ in range(3)]
    return MapResults(*i, np.full(m, np.nan), np.full(m, np.nan), np.full(m, -1, np.int64))


# Index construction ------------------------------------------------------------------------
@njit(cache=True, error_model="numpy", inline="always")
def cell_of(v, v0, inv, n):
    """The cell (or slab) of coordinate v: floor((v − v0)·inv) clamped to [0, n − 1]."""
    c = np.floor((v - v0) * inv)  # a float: +inf clamps to n − 1
    if c < 0:
        return 0
    if c > n - 1:
        return n - 1
    return int(c)


@njit(cache=True, error_model="numpy")
def slab_edges(vx, vy, ri, rf, counts, edges, elo, fill):
    """Two passes over every ring's edges: ``fill`` False counts the edges per slab into
    ``counts``; True writes them at ``elo`` (the counts' running sums) into ``edges``."""
    pos = elo.copy() if fill else elo
    for r in range(ri.shape[1]):
        lo, hi, n = ri[LO, r], ri[HI, r], ri[NSLAB, r]
        for i in range(lo, hi):
            j = i + 1 if i + 1 < hi else lo
            s_a = cell_of(min(vy[i], vy[j]), rf[BY0, r], rf[INV, r], n)
            s_b = cell_of(max(vy[i], vy[j]), rf[BY0, r], rf[INV, r], n)
            for s in range(ri[SLAB0, r] + s_a, ri[SLAB0, r] + s_b + 1):
                if fill:
                    edges[pos[s]] = i
                    pos[s] += 1
                else:
                    counts[s] += 1


@njit(cache=True, error_model="numpy")
def grid_items(bx0, bx1, by0, by1, x0, y0, inv, nx, ny, counts, items, lo, fill):
    """Two passes over the items' bounding boxes, as :func:`slab_edges` for grid cells."""
    pos = lo.copy() if fill else lo
    for a in range(bx0.shape[0]):
        i0, i1 = cell_of(bx0[a], x0, inv, nx), cell_of(bx1[a], x0, inv, nx)
        j0, j1 = cell_of(by0[a], y0, inv, ny), cell_of(by1[a], y0, inv, ny)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                c = i * ny + j
                if fill:
                    items[pos[c]] = a
                    pos[c] += 1
                else:
                    counts[c] += 1


@njit(cache=True, error_model="numpy")
def mark_mixed(vx, vy, ri, cells):
    """Mark CELL_MIXED every cell whose centre is within half a diagonal + MARGIN_M (+ 1e-6 m
    for the rounding of this test) of an edge of the rings: the unmarked cells are farther
    than MARGIN_M from every edge."""
    side = 1.0 / cells.inv
    reach = 0.5 * math.sqrt(2.0) * side + MARGIN_M + 1e-6
    for r in range(ri.shape[1]):
        for i in range(ri[LO, r], ri[HI, r]):
            j = i + 1 if i + 1 < ri[HI, r] else ri[LO, r]
            ax, ay, bx, by = vx[i], vy[i], vx[j], vy[j]
            i0 = cell_of(min(ax, bx) - reach, cells.x0, cells.inv, cells.nx)
            i1 = cell_of(max(ax, bx) + reach, cells.x0, cells.inv, cells.nx)
            j0 = cell_of(min(ay, by) - reach, cells.y0, cells.inv, cells.ny)
            j1 = cell_of(max(ay, by) + reach, cells.y0, cells.inv, cells.ny)
            ux, uy = bx - ax, by - ay
            den = ux * ux + uy * uy
            for ci in range(i0, i1 + 1):
                px = cells.x0 + (ci + 0.5) * side
                for cj in range(j0, j1 + 1):
                    py = cells.y0 + (cj + 0.5) * side
                    u = 0.0 if den == 0.0 else min(max(((px - ax) * ux + (py - ay) * uy) / den,
                                                       0.0), 1.0)
                    qx, qy = ax + u * ux - px, ay + u * uy - py
                    if qx * qx + qy * qy <= reach * reach:
                        cells.state[ci * cells.ny + cj] = CELL_MIXED


@njit(cache=True, error_model="numpy")
def mark_entries(vx, vy, ri, x0, y0, inv, nx, ny, glo, items, flags):
    """:func:`mark_mixed` per lane: the entries (cell, r) of the lane grid whose cell an edge
    of ring r comes near are marked CELL_MIXED."""
    side = 1.0 / inv
    reach = 0.5 * math.sqrt(2.0) * side + MARGIN_M + 1e-6
    for r in range(ri.shape[1]):
        for i in range(ri[LO, r], ri[HI, r]):
            j = i + 1 if i + 1 < ri[HI, r] else ri[LO, r]
            ax, ay, bx, by = vx[i], vy[i], vx[j], vy[j]
            i0 = cell_of(min(ax, bx) - reach, x0, inv, nx)
            i1 = cell_of(max(ax, bx) + reach, x0, inv, nx)
            j0 = cell_of(min(ay, by) - reach, y0, inv, ny)
            j1 = cell_of(max(ay, by) + reach, y0, inv, ny)
            ux, uy = bx - ax, by - ay
            den = ux * ux + uy * uy
            for ci in range(i0, i1 + 1):
                px = x0 + (ci + 0.5) * side
                for cj in range(j0, j1 + 1):
                    py = y0 + (cj + 0.5) * side
                    u = 0.0 if den == 0.0 else min(max(((px - ax) * ux + (py - ay) * uy) / den,
                                                       0.0), 1.0)
                    qx, qy = ax + u * ux - px, ay + u * uy - py
                    if qx * qx + qy * qy <= reach * reach:
                        c = ci * ny + cj
                        for t in range(glo[c], glo[c + 1]):
                            if items[t] == r:
                                flags[t] = CELL_MIXED


@njit(cache=True, error_model="numpy")
def chunk_boxes(cx, cy, c_lo, c_hi, k_lo, kb):
    """The bounding box of each lane's chunks of CHUNK centreline segments."""
    for ln in range(c_lo.shape[0]):
        k = k_lo[ln]
        for s in range(c_lo[ln], c_hi[ln] - 1, CHUNK):
            e = min(s + CHUNK, c_hi[ln] - 1)
            kb[0, k], kb[1, k] = np.min(cx[s:e + 1]), np.max(cx[s:e + 1])
            kb[2, k], kb[3, k] = np.min(cy[s:e + 1]), np.max(cy[s:e + 1])
            k += 1


# Point in polygon --------------------------------------------------------------------------
@njit(cache=True, error_model="numpy", inline="always")
def ring_location(vx, vy, ri, rf, elo, edges, r, px, py):
    """``metrics.map_terms.ring_location`` of ring r, over the edges of py's slab (one exit:
    inlined into the loops that call it)."""
    where = OUTSIDE
    if rf[BX0, r] <= px <= rf[BX1, r] and rf[BY0, r] <= py <= rf[BY1, r]:
        s = ri[SLAB0, r] + cell_of(py, rf[BY0, r], rf[INV, r], ri[NSLAB, r])
        lo, hi = ri[LO, r], ri[HI, r]
        wn = 0
        for e in range(elo[s], elo[s + 1]):
            i = edges[e]
            j = i + 1 if i + 1 < hi else lo
            ax, ay, bx, by = vx[i], vy[i], vx[j], vy[j]
            o = (bx - ax) * (py - ay) - (px - ax) * (by - ay)
            if o == 0.0 and min(ax, bx) <= px <= max(ax, bx) and \
                    min(ay, by) <= py <= max(ay, by):
                where = ON
                break
            if ay <= py:
                if by > py and o > 0.0:
                    wn += 1
            elif by <= py and o < 0.0:
                wn -= 1
        if where != ON and wn != 0:
            where = INSIDE
    return where


@njit(cache=True, error_model="numpy")
def drivable_contains(rings, ring_lo, ring_hi, grid, px, py):
    """``metrics.map_terms.drivable_contains``: some area of the point's cell holds it."""
    vx, vy, ri, rf, elo, edges = rings
    x0, y0, inv, nx, ny, glo, items = grid
    c = cell_of(px, x0, inv, nx) * ny + cell_of(py, y0, inv, ny)
    for t in range(glo[c], glo[c + 1]):
        a = items[t]
        if ring_location(vx, vy, ri, rf, elo, edges, ring_lo[a], px, py) == OUTSIDE:
            continue
        held = True
        for h in range(ring_lo[a] + 1, ring_hi[a]):
            if ring_location(vx, vy, ri, rf, elo, edges, h, px, py) == INSIDE:
                held = False
                break
        if held:
            return True
    return False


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
