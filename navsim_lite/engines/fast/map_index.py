"""A map as flat arrays for the map-term kernels (``kernels/map_grid.py``,
``kernels/map_terms.py``), built once per map object per process (clips sharing a map share its
``ClipMap``, and with it one index), and the local map drawn in failure detail rows (both
engines).

Drivable areas: each area's outer ring then its holes, consecutive rings; lanes: one ring each
(``MapLane.polygon()``: the left boundary, then the right one reversed) and its centreline.
World frame, as the map."""

from __future__ import annotations

import numpy as np

from data_adapters.canonical import ClipMap
from metrics.geometry import to_frame
from navsim_lite.engines.fast.kernels import map_grid as kg

SLAB_EDGES = 4  # edges per slab of a ring, on average
MAX_SLABS = 256  # slabs of one ring at most
CELL_M = 4.0  # grid cell side (m), larger for maps wider than MAX_CELLS cells
MAX_CELLS = 1024  # cells along each side at most
FINE_CELL_M = 1.0  # the drivable areas' fine grid (kernels/map_grid.py), at most
MAX_FINE_CELLS = 4096  # cells along each side
DRAW_RADIUS_M = 80.0  # failure rows draw the rings whose bounding box comes this close
MAX_CACHED = 32  # maps whose index a process keeps (the most recently built)

_CACHE: dict[int, tuple[ClipMap, MapIndex]] = {}  # id(map) → (the map, held; its index)


class MapIndex:
    """``arrays``: the kernels' :class:`kernels.map_grid.MapArrays`; ``n_areas``,
    ``n_lanes``: the map's drivable areas and lane segments."""

    def __init__(self, m: ClipMap) -> None:
        self.map_id = m.map_id
        self.n_areas, self.n_lanes = len(m.areas), len(m.lanes)
        area_rings = [r for a in m.areas for r in (a.outer, *a.holes)]
        per_area = np.array([1 + len(a.holes) for a in m.areas], dtype=np.int64)
        ring_hi = np.cumsum(per_area).astype(np.int64)
        areas = _rings(area_rings)
        lanes = _rings([ln.polygon() for ln in m.lanes])
        n_c = np.array([len(ln.centerline) for ln in m.lanes], dtype=np.int64)
        c_hi = np.cumsum(n_c).astype(np.int64)
        c_lo = c_hi - n_c
        cl = _cat([ln.centerline for ln in m.lanes])
        cx, cy = cl[:, 0].copy(), cl[:, 1].copy()
        n_k = (np.maximum(n_c - 1, 0) + kg.CHUNK - 1) // kg.CHUNK
        k_hi = np.cumsum(n_k).astype(np.int64)
        k_lo = k_hi - n_k
        kb = np.empty((4, int(n_k.sum())))
        kg.chunk_boxes(cx, cy, c_lo, c_hi, k_lo, kb)
        first = ring_hi - per_area
        outer = tuple(areas.rf[row, first] for row in (kg.BX0, kg.BX1, kg.BY0, kg.BY1))
        self.arrays = kg.MapArrays(
            areas, first, ring_hi, _grid(*outer, CELL_M, MAX_CELLS), _cells(areas, *outer),
            lanes, cx, cy, c_lo, c_hi, k_lo, k_hi, kb, _directions(m),
            np.array([ln.is_intersection for ln in m.lanes], dtype=np.bool_),
            *_lane_grid(lanes))

    def local_map(self, x0: float, y0: float, yaw0: float) -> dict[str, list]:
        """``map_areas_x/_y`` (every ring of the drivable areas, outer and holes) and
        ``map_lanes_x/_y`` (lane polygons) whose bounding box comes within
        :data:`DRAW_RADIUS_M` of (x0, y0) in x and in y, in the ego frame of the rear-axle
        pose (x0, y0, yaw0) (``metrics.geometry.to_frame``)."""
        out = {}
        for name, rg in (("areas", self.arrays.areas), ("lanes", self.arrays.lanes)):
            bx0, bx1, by0, by1 = rg.rf[:4]
            near = np.flatnonzero((bx1 >= x0 - DRAW_RADIUS_M) & (bx0 <= x0 + DRAW_RADIUS_M)
                                  & (by1 >= y0 - DRAW_RADIUS_M) & (by0 <= y0 + DRAW_RADIUS_M))
            xs, ys = [], []
            for r in near:
                a, b = rg.ri[kg.LO, r], rg.ri[kg.HI, r]
                ex, ey = to_frame(rg.vx[a:b], rg.vy[a:b], x0, y0, yaw0)
                xs.append(ex.tolist())
                ys.append(ey.tolist())
            out[f"map_{name}_x"], out[f"map_{name}_y"] = xs, ys
        return out


def map_index(m: ClipMap) -> MapIndex:
    """The index of map ``m``, built on first use in this process (the map object is held,
    so its id is not reused while cached)."""
    hit = _CACHE.get(id(m))
    if hit is not None and hit[0] is m:
        return hit[1]
    idx = MapIndex(m)
    if len(_CACHE) >= MAX_CACHED:
        del _CACHE[next(iter(_CACHE))]
    _CACHE[id(m)] = (m, idx)
    return idx


def _directions(m: ClipMap) -> np.ndarray:
    """(3, lanes): each lane's unit mean direction (of its unit segment directions) and the
    largest angle between it and a segment of nonzero length (inf: no such segment)."""
    out = np.zeros((3, len(m.lanes)))
    out[2] = np.inf
    for i, ln in enumerate(m.lanes):
        d = np.diff(np.asarray(ln.centerline, dtype=np.float64), axis=0)
        n = np.hypot(d[:, 0], d[:, 1])
        d = d[n > 0] / n[n > 0, None]
        mean = d.sum(axis=0)
        norm = float(np.hypot(*mean)) if len(d) else 0.0
        if norm == 0.0:
            continue
        mx, my = mean / norm
        out[0, i], out[1, i] = mx, my
        out[2, i] = float(np.max(np.arctan2(np.abs(mx * d[:, 1] - my * d[:, 0]),
                                            mx * d[:, 0] + my * d[:, 1])))
    return out


def _cat(rings: list[np.ndarray]) -> np.ndarray:
    return np.ascontiguousarray(np.concatenate(rings), dtype=np.float64) if rings else \
        np.zeros((0, 2))


def _rings(rings: list[np.ndarray]) -> kg.Rings:
    """Flat rings with bounding boxes (the vertices' min and max, as the reference's) and
    their edges per slab."""
    n = np.array([len(r) for r in rings], dtype=np.int64)
    hi = np.cumsum(n).astype(np.int64)
    lo = hi - n
    v = _cat(rings)
    vx, vy = v[:, 0].copy(), v[:, 1].copy()
    if len(rings):
        bx0, bx1 = np.minimum.reduceat(vx, lo), np.maximum.reduceat(vx, lo)
        by0, by1 = np.minimum.reduceat(vy, lo), np.maximum.reduceat(vy, lo)
    else:
        bx0 = bx1 = by0 = by1 = np.zeros(0)
    nslab = np.clip(n // SLAB_EDGES, 1, MAX_SLABS).astype(np.int64)
    height = by1 - by0
    inv = np.where(height > 0, nslab / np.where(height > 0, height, 1.0), 0.0)
    slab0 = (np.cumsum(nslab) - nslab).astype(np.int64)
    ri = np.ascontiguousarray(np.stack([lo, hi, slab0, nslab]).reshape(4, len(rings)))
    rf = np.ascontiguousarray(np.stack([bx0, bx1, by0, by1, inv]).reshape(5, len(rings)))
    counts = np.zeros(int(nslab.sum()), dtype=np.int64)
    kg.slab_edges(vx, vy, ri, rf, counts, counts, counts, False)
    elo = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    edges = np.empty(int(elo[-1]), dtype=np.int64)
    kg.slab_edges(vx, vy, ri, rf, counts, edges, elo, True)
    return kg.Rings(vx, vy, ri.astype(np.int64), rf.astype(np.float64), elo, edges)


def _lane_grid(lanes: kg.Rings) -> tuple[kg.Grid, np.ndarray]:
    """The lanes' fine grid and its entries' flags (near an edge of the lane: mixed)."""
    grid = _grid(*lanes.rf[:4], FINE_CELL_M, MAX_FINE_CELLS)
    flags = np.zeros(len(grid.items), np.int8)
    if lanes.ri.shape[1]:
        kg.mark_entries(lanes.vx, lanes.vy, lanes.ri, *grid, flags)
    return grid, flags


def _layout(bx0, bx1, by0, by1, cell_m: float, max_cells: int):
    """(x0, y0, 1 / side, nx, ny) of a grid over the union of the boxes, cells of ``cell_m``
    or larger to stay within ``max_cells`` a side."""
    x0, y0 = float(bx0.min()), float(by0.min())
    wx, wy = float(bx1.max()) - x0, float(by1.max()) - y0
    inv = 1.0 / max(cell_m, wx / max_cells, wy / max_cells)
    return x0, y0, inv, int(wx * inv) + 1, int(wy * inv) + 1


def _cells(areas: kg.Rings, bx0, bx1, by0, by1) -> kg.Cells:
    """The drivable areas' fine grid, the cells near an edge marked mixed."""
    if len(bx0) == 0:
        return kg.Cells(0.0, 0.0, -1.0, -1.0, 1.0, 1, 1, np.zeros(1, np.int8))
    x0, y0, inv, nx, ny = _layout(bx0, bx1, by0, by1, FINE_CELL_M, MAX_FINE_CELLS)
    cells = kg.Cells(x0, y0, x0 + nx / inv, y0 + ny / inv, inv, nx, ny,
                     np.zeros(nx * ny, np.int8))
    kg.mark_mixed(areas.vx, areas.vy, areas.ri, cells)
    return cells


def _grid(bx0, bx1, by0, by1, cell_m: float, max_cells: int) -> kg.Grid:
    """A grid over the items' bounding boxes listing, per cell, the items overlapping it."""
    if len(bx0) == 0:
        return kg.Grid(0.0, 0.0, 0.0, 1, 1, np.zeros(2, np.int64), np.zeros(0, np.int64))
    x0, y0, inv, nx, ny = _layout(bx0, bx1, by0, by1, cell_m, max_cells)
    counts = np.zeros(nx * ny, dtype=np.int64)
    dummy = np.zeros(0, np.int64)
    kg.grid_items(bx0, bx1, by0, by1, x0, y0, inv, nx, ny, counts, dummy, counts, False)
    lo = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    items = np.empty(int(lo[-1]), dtype=np.int64)
    kg.grid_items(bx0, bx1, by0, by1, x0, y0, inv, nx, ny, counts, items, lo, True)
    return kg.Grid(x0, y0, inv, nx, ny, lo, items)
