"""A map as flat arrays for the map-term kernels (``kernels/map_terms.py``), built once per map
object per process (clips sharing a map share its ``ClipMap``, and with it one index), and the
local map drawn in failure detail rows (both engines).

Drivable areas: each area's outer ring then its holes, consecutive rings; lanes: one ring each
(``MapLane.polygon()``: the left boundary, then the right one reversed) and its centreline.
World frame, as the map."""

from __future__ import annotations

import numpy as np

from data_adapters.canonical import ClipMap
from metrics.geometry import to_frame
from navsim_lite.engines.fast.kernels import map_terms as km

SLAB_EDGES = 4  # edges per slab of a ring, on average
MAX_SLABS = 256  # slabs of one ring at most
CELL_M = 8.0  # grid cell side (m), larger for maps wider than MAX_CELLS cells
MAX_CELLS = 1024  # cells along each side at most
DRAW_RADIUS_M = 80.0  # failure rows draw the rings whose bounding box comes this close
MAX_CACHED = 32  # maps whose index a process keeps (the most recently built)

_CACHE: dict[int, tuple[ClipMap, MapIndex]] = {}  # id(map) → (the map, held; its index)


class MapIndex:
    """``arrays``: the kernels' :class:`kernels.map_terms.MapArrays`; ``n_areas``,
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
        cl = _cat([ln.centerline for ln in m.lanes])
        first = ring_hi - per_area
        self.arrays = km.MapArrays(
            areas, first, ring_hi,
            _grid(areas.bx0[first], areas.bx1[first], areas.by0[first], areas.by1[first]),
            lanes, cl[:, 0].copy(), cl[:, 1].copy(), c_hi - n_c, c_hi,
            np.array([ln.is_intersection for ln in m.lanes], dtype=np.bool_),
            _grid(lanes.bx0, lanes.bx1, lanes.by0, lanes.by1))

    def local_map(self, x0: float, y0: float, yaw0: float) -> dict[str, list]:
        """``map_areas_x/_y`` (every ring of the drivable areas, outer and holes) and
        ``map_lanes_x/_y`` (lane polygons) whose bounding box comes within
        :data:`DRAW_RADIUS_M` of (x0, y0) in x and in y, in the ego frame of the rear-axle
        pose (x0, y0, yaw0) (``metrics.geometry.to_frame``)."""
        out = {}
        for name, rg in (("areas", self.arrays.areas), ("lanes", self.arrays.lanes)):
            near = np.flatnonzero((rg.bx1 >= x0 - DRAW_RADIUS_M) & (rg.bx0 <= x0 + DRAW_RADIUS_M)
                                  & (rg.by1 >= y0 - DRAW_RADIUS_M)
                                  & (rg.by0 <= y0 + DRAW_RADIUS_M))
            xs, ys = [], []
            for r in near:
                a, b = rg.lo[r], rg.hi[r]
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


def _cat(rings: list[np.ndarray]) -> np.ndarray:
    return np.ascontiguousarray(np.concatenate(rings), dtype=np.float64) if rings else \
        np.zeros((0, 2))


def _rings(rings: list[np.ndarray]) -> km.Rings:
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
    counts = np.zeros(int(nslab.sum()), dtype=np.int64)
    km.slab_edges(vx, vy, lo, hi, by0, inv, slab0, nslab, counts, counts, counts, False)
    elo = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    edges = np.empty(int(elo[-1]), dtype=np.int64)
    km.slab_edges(vx, vy, lo, hi, by0, inv, slab0, nslab, counts, edges, elo, True)
    return km.Rings(vx, vy, lo, hi, bx0, bx1, by0, by1, slab0, nslab, inv, elo, edges)


def _grid(bx0, bx1, by0, by1) -> km.Grid:
    """A grid over the items' bounding boxes listing, per cell, the items overlapping it."""
    if len(bx0) == 0:
        return km.Grid(0.0, 0.0, 0.0, 1, 1, np.zeros(2, np.int64), np.zeros(0, np.int64))
    x0, y0 = float(bx0.min()), float(by0.min())
    wx, wy = float(bx1.max()) - x0, float(by1.max()) - y0
    cell = max(CELL_M, wx / MAX_CELLS, wy / MAX_CELLS)
    inv = 1.0 / cell
    nx, ny = int(wx * inv) + 1, int(wy * inv) + 1
    counts = np.zeros(nx * ny, dtype=np.int64)
    dummy = np.zeros(0, np.int64)
    km.grid_items(bx0, bx1, by0, by1, x0, y0, inv, nx, ny, counts, dummy, counts, False)
    lo = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    items = np.empty(int(lo[-1]), dtype=np.int64)
    km.grid_items(bx0, bx1, by0, by1, x0, y0, inv, nx, ny, counts, items, lo, True)
    return km.Grid(x0, y0, inv, nx, ny, lo, items)
