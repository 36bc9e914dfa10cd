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
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

OUTSIDE, ON, INSIDE = 0, 1, 2
DAC_OK, DAC_OUTSIDE, DAC_STARTS_OUTSIDE = 0, 1, 2

# Rings (drivable-area outer rings and holes, or lane polygons) as flat vertices: ring r owns
# ``vx/vy[lo[r]:hi[r]]``; its bounding box (``bx0, bx1, by0, by1``); its slabs
# ``slab0[r] .. slab0[r] + nslab[r]`` of height 1/``inv[r]`` from ``by0[r]``, slab s listing the
# edges (index of the edge's first vertex) ``edges[elo[s]:elo[s + 1]]``.
Rings = namedtuple("Rings", ("vx", "vy", "lo", "hi", "bx0", "bx1", "by0", "by1", "slab0",
                             "nslab", "inv", "elo", "edges"))
# A grid of ``nx`` × ``ny`` cells of side 1/``inv`` from (x0, y0); cell (i, j) = i·ny + j lists
# ``items[lo[c]:lo[c + 1]]``.
Grid = namedtuple("Grid", ("x0", "y0", "inv", "nx", "ny", "lo", "items"))
# A map: drivable areas (area a: rings ``ring_lo[a]`` (outer) .. ``ring_hi[a]`` (its holes)),
# lane polygons (lane l: ring l) with centrelines ``cx/cy[c_lo[l]:c_hi[l]]`` and
# ``intersection[l]``, and a grid over each.
MapArrays = namedtuple("MapArrays", ("areas", "ring_lo", "ring_hi", "area_grid", "lanes",
                                     "cx", "cy", "c_lo", "c_hi", "intersection", "lane_grid"))
# Per observation (−1: none): DAC code, first outside step and corner; DDC (1, 0.5, 0), its
# worst window (m) and first flagged step.
MapResults = namedtuple("MapResults", ("dac_code", "dac_step", "dac_corner", "ddc",
                                       "ddc_against_m", "ddc_first"))


def map_results(m: int) -> MapResults:
    """Result arrays for m observations."""
    i = [np.full(m, -1, dtype=np.int64) for _ in range(3)]
    return MapResults(*i, np.full(m, np.nan), np.full(m, np.nan), np.full(m, -1, np.int64))


# Index construction ------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def cell_of(v, v0, inv, n):
    """The cell (or slab) of coordinate v: floor((v − v0)·inv) clamped to [0, n − 1]."""
    c = np.floor((v - v0) * inv)  # a float: +inf clamps to n − 1
    if c < 0:
        return 0
    if c > n - 1:
        return n - 1
    return int(c)


@njit(cache=True, error_model="numpy")
def slab_edges(vx, vy, lo, hi, by0, inv, slab0, nslab, counts, edges, elo, fill):
    """Two passes over every ring's edges: ``fill`` False counts the edges per slab into
    ``counts``; True writes them at ``elo`` (the counts' running sums) into ``edges``."""
    pos = elo.copy() if fill else elo
    for r in range(lo.shape[0]):
        for i in range(lo[r], hi[r]):
            j = i + 1 if i + 1 < hi[r] else lo[r]
            s_a = cell_of(min(vy[i], vy[j]), by0[r], inv[r], nslab[r])
            s_b = cell_of(max(vy[i], vy[j]), by0[r], inv[r], nslab[r])
            for s in range(slab0[r] + s_a, slab0[r] + s_b + 1):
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


# Point in polygon --------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def ring_location(rg, r, px, py):
    """``metrics.map_terms.ring_location`` of ring r, over the edges of py's slab."""
    if px < rg.bx0[r] or px > rg.bx1[r] or py < rg.by0[r] or py > rg.by1[r]:
        return OUTSIDE
    s = rg.slab0[r] + cell_of(py, rg.by0[r], rg.inv[r], rg.nslab[r])
    lo, hi = rg.lo[r], rg.hi[r]
    wn = 0
    for e in range(rg.elo[s], rg.elo[s + 1]):
        i = rg.edges[e]
        j = i + 1 if i + 1 < hi else lo
        ax, ay, bx, by = rg.vx[i], rg.vy[i], rg.vx[j], rg.vy[j]
        o = (bx - ax) * (py - ay) - (px - ax) * (by - ay)
        if o == 0.0 and min(ax, bx) <= px <= max(ax, bx) and min(ay, by) <= py <= max(ay, by):
            return ON
        if ay <= py:
            if by > py and o > 0.0:
                wn += 1
        elif by <= py and o < 0.0:
            wn -= 1
    return INSIDE if wn != 0 else OUTSIDE


@njit(cache=True, error_model="numpy")
def drivable_contains(mp, px, py):
    """``metrics.map_terms.drivable_contains``: some area of the point's cell holds it."""
    g = mp.area_grid
    c = cell_of(px, g.x0, g.inv, g.nx) * g.ny + cell_of(py, g.y0, g.inv, g.ny)
    for t in range(g.lo[c], g.lo[c + 1]):
        a = g.items[t]
        if ring_location(mp.areas, mp.ring_lo[a], px, py) == OUTSIDE:
            continue
        held = True
        for h in range(mp.ring_lo[a] + 1, mp.ring_hi[a]):
            if ring_location(mp.areas, h, px, py) == INSIDE:
                held = False
                break
        if held:
            return True
    return False


# DAC ---------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def first_outside(mp, cx, cy, c, s, hl, hw, x0, y0, c0, s0):
    """Index of the first corner (front_left, front_right, rear_left, rear_right) of the box
    at (cx, cy) heading (c, s) (ego frame) outside the drivable area, else −1."""
    for j in range(4):
        a = 1.0 if j < 2 else -1.0
        b = 1.0 if j % 2 == 0 else -1.0
        ox, oy = a * hl, b * hw
        ex = cx + ox * c - oy * s
        ey = cy + ox * s + oy * c
        if not drivable_contains(mp, x0 + c0 * ex - s0 * ey, y0 + s0 * ex + c0 * ey):
            return j
    return -1


@njit(cache=True, error_model="numpy")
def dac(mp, obs, pose, cg_x, cg_y, cos_yaw, sin_yaw, length, width, out):
    """DAC of the observations ``obs`` (rows of the rollout arrays, t0 ``pose`` (x, y, ψ)
    world, box ``length``/``width`` per row): ``out.dac_code`` (DAC_OK, DAC_OUTSIDE with
    step and corner, DAC_STARTS_OUTSIDE)."""
    for f in obs:
        c0, s0 = math.cos(pose[f, 2]), math.sin(pose[f, 2])
        hl, hw = 0.5 * length[f], 0.5 * width[f]
        out.dac_code[f] = DAC_OK
        for k in range(cg_x.shape[1]):
            j = first_outside(mp, cg_x[f, k], cg_y[f, k], cos_yaw[f, k], sin_yaw[f, k], hl, hw,
                              pose[f, 0], pose[f, 1], c0, s0)
            if j >= 0:
                if k == 0:
                    out.dac_code[f] = DAC_STARTS_OUTSIDE
                else:
                    out.dac_code[f], out.dac_step[f], out.dac_corner[f] = DAC_OUTSIDE, k, j
                break


# DDC ---------------------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def against_traffic(mp, px, py, hx, hy, tolerance):
    """``metrics.map_terms.against_traffic`` over the lanes of the point's cell."""
    g = mp.lane_grid
    rg = mp.lanes
    c = cell_of(px, g.x0, g.inv, g.nx) * g.ny + cell_of(py, g.y0, g.inv, g.ny)
    against = False
    for t in range(g.lo[c], g.lo[c + 1]):
        ln = g.items[t]
        if ring_location(rg, ln, px, py) == OUTSIDE:
            continue
        best, dx, dy, found = math.inf, 0.0, 0.0, False
        for i in range(mp.c_lo[ln], mp.c_hi[ln] - 1):
            ax, ay = mp.cx[i], mp.cy[i]
            ux, uy = mp.cx[i + 1] - ax, mp.cy[i + 1] - ay
            den = ux * ux + uy * uy
            if den == 0.0:
                continue
            u = min(max(((px - ax) * ux + (py - ay) * uy) / den, 0.0), 1.0)
            qx, qy = ax + u * ux - px, ay + u * uy - py
            d2 = qx * qx + qy * qy
            if d2 < best:
                best, dx, dy, found = d2, ux, uy, True
        if not found:
            continue
        if math.atan2(abs(dx * hy - dy * hx), dx * hx + dy * hy) <= tolerance:
            return False
        against = against or not mp.intersection[ln]
    return against


@njit(cache=True, error_model="numpy")
def ddc(mp, obs, pose, cg_x, cg_y, cos_yaw, sin_yaw, tolerance, window, full_m, half_m, dist,
        out):
    """DDC of the observations ``obs`` (``metrics.map_terms.ddc``): ``out.ddc``,
    ``out.ddc_against_m``, ``out.ddc_first``; ``dist`` (Ns,) scratch."""
    ns = cg_x.shape[1] - 1
    for f in obs:
        x0, y0 = pose[f, 0], pose[f, 1]
        c0, s0 = math.cos(pose[f, 2]), math.sin(pose[f, 2])
        first = -1
        for k in range(1, ns + 1):
            cx, cy, c, s = cg_x[f, k], cg_y[f, k], cos_yaw[f, k], sin_yaw[f, k]
            px, py = x0 + c0 * cx - s0 * cy, y0 + s0 * cx + c0 * cy
            hx, hy = c0 * c - s0 * s, s0 * c + c0 * s
            dist[k - 1] = 0.0
            if against_traffic(mp, px, py, hx, hy, tolerance):
                ddx, ddy = cx - cg_x[f, k - 1], cy - cg_y[f, k - 1]
                dist[k - 1] = math.sqrt(ddx * ddx + ddy * ddy)
                if first < 0:
                    first = k
        worst = 0.0
        for j in range(max(1, ns - window + 1)):
            sm = 0.0
            for k in range(j, min(ns, j + window)):
                sm += dist[k]
            worst = max(worst, sm)
        out.ddc_against_m[f] = worst
        out.ddc_first[f] = first
        out.ddc[f] = 1.0 if worst <= full_m else 0.5 if worst <= half_m else 0.0
