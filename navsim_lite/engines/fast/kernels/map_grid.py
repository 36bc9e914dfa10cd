"""The per-map index's kernels (docs/protocol.md, "Map terms"): the grids, slabs and fine cells
that ``engines/fast/map_index.py`` builds once per map, and the point-in-polygon test over
them (``metrics/map_terms.py``'s floating-point operations in its order). The decisions on
top of them, DAC and DDC, are :mod:`.map_terms`.

The index only skips work whose outcome is known exactly, so every answer equals the
reference's plain loops:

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
- the lane grid's cells are fine too, and each (cell, lane) entry that no edge of the lane
  comes within ``MARGIN_M`` of is answered once, at the cell centre, for every point of the
  cell (the same argument, lane by lane).
- the centrelines are cut into chunks of ``CHUNK`` segments with their bounding boxes, for the
  nearest-segment search of :mod:`.map_terms`.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

OUTSIDE, ON, INSIDE = 0, 1, 2
CELL_UNKNOWN, CELL_MIXED, CELL_IN, CELL_OUT = 0, 1, 2, 3  # fine-grid cell states
MARGIN_M = 1e-4  # a cell an edge passes this close to is tested point by point
CHUNK = 8  # centreline segments per chunk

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
