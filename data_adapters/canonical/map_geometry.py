"""Map element geometry shared by every map reader (docs/adapters.md, "The map table"):
rings and polylines checked into (k, 2) float64 arrays, a vectorised test for rings whose edges
cross, lane centrelines as the midline of the two boundaries, and, for source maps only
(docs/adapters.md, "Defects in source maps"), leaving out or cleaning elements with a defect.

Coordinates are metres in the clip's world frame. A ring is a polygon boundary given by its
vertices in order, the first not repeated at the end (a repeated closing vertex is dropped).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import numpy as np

from data_adapters.canonical.types import ClipMap, MapArea, MapLane
from data_adapters.errors import InputError

FRAME_MARGIN_M = 50.0  # an ego pose this close to the map's bounding box counts as overlap
# |coordinate| bound of a map vertex (metres): 10,000 km, every UTM easting and northing (the
# south's false northing included) lies within it; beyond it a vertex is garbage and its
# squares and cross products lose all precision or overflow
MAX_MAP_COORD_M = 1e7
CENTERLINE_POINTS = 50  # Argoverse 2 convention: each boundary resampled to 50 points
_PAIRS_PER_CHUNK = 1 << 21  # candidate edge pairs tested at once (memory bound)
MAX_EDGE_PAIRS = 500_000_000  # candidate pairs of one crossing test (~15 s; a road map: few)

# A problem found in an element: (message, field); the caller names the file and row.
Fail = Callable[[str, str], Exception]


def ring_array(x: Sequence[float] | np.ndarray | None, y: Sequence[float] | np.ndarray | None,
               fx: str, fy: str, fail: Fail) -> np.ndarray:
    """(k, 2) vertices of a polygon ring from its x and y lists (fields ``fx``, ``fy``): both
    present, of equal length, finite and within ±:data:`MAX_MAP_COORD_M`, k ≥ 3 once a
    repeated closing vertex is dropped."""
    pts = _points(x, y, fx, fy, fail)
    if len(pts) >= 2 and np.array_equal(pts[0], pts[-1]):
        pts = pts[:-1]
    if len(pts) < 3:
        raise fail(f"a polygon ring needs at least 3 distinct vertices, got {len(pts)}", fx)
    return pts


def polyline_array(x: Sequence[float] | np.ndarray | None,
                   y: Sequence[float] | np.ndarray | None, fx: str, fy: str,
                   fail: Fail) -> np.ndarray:
    """(k, 2) points of a polyline (a lane boundary or centreline), k ≥ 2, finite and within
    ±:data:`MAX_MAP_COORD_M`."""
    pts = _points(x, y, fx, fy, fail)
    if len(pts) < 2:
        raise fail(f"a lane polyline needs at least 2 points, got {len(pts)}", fx)
    return pts


def _points(x, y, fx: str, fy: str, fail: Fail) -> np.ndarray:
    if x is None:
        raise fail("missing (null) coordinate list", fx)
    if y is None:
        raise fail("missing (null) coordinate list", fy)
    ax = np.asarray(x, dtype=np.float64).reshape(-1)
    ay = np.asarray(y, dtype=np.float64).reshape(-1)
    if ax.size != ay.size:
        raise fail(f"{fx} has {ax.size} values but {fy} has {ay.size}", fy)
    for a, f in ((ax, fx), (ay, fy)):
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise fail(f"non-finite coordinate {a[bad[0]]} at index {int(bad[0])}", f)
        far = np.flatnonzero(np.abs(a) > MAX_MAP_COORD_M)
        if far.size:
            raise fail(f"coordinate {a[far[0]]:g} m at index {int(far[0])} is beyond "
                       f"±{MAX_MAP_COORD_M:g} m (no map frame reaches that far)", f)
    return np.stack([ax, ay], axis=1)


def first_crossing(rings: Sequence[np.ndarray], file: str | None = None
                   ) -> tuple[int, int, int, np.ndarray] | None:
    """The first ring (index) with two edges that properly cross, with the two edge indices
    and the crossing point; None when every ring is simple (see :func:`crossings`)."""
    hits = crossings(rings, file)
    if not hits:
        return None
    r = min(hits)
    return (r, *hits[r])


def crossings(rings: Sequence[np.ndarray], file: str | None = None
              ) -> dict[int, tuple[int, int, np.ndarray]]:
    """Every ring (index) with two edges that properly cross → its first crossing pair (the
    two edge indices, lowest first, and the crossing point); empty when every ring is simple.

    Edge e of a ring runs from vertex e to vertex e+1 (the last back to vertex 0). Only a
    proper crossing counts (each edge's end points strictly on opposite sides of the other):
    shared vertices, touching and collinear overlap do not (a lane that narrows to a point
    touches itself). All rings are tested in one pass: edges are shifted apart per ring along
    the sweep axis (x or y, whichever pairs fewer edges), sorted by their low end, and only
    pairs whose x and y extents overlap are tested. More than :data:`MAX_EDGE_PAIRS` pairs
    overlapping along the sweep (rings whose long edges all overlap, such as a zigzag across
    the map) is an InputError naming ``file``: the test would not end in reasonable time."""
    if not rings:
        return {}
    n = np.array([len(r) for r in rings], np.int64)
    a = np.concatenate(rings)
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    ring_of = np.repeat(np.arange(len(rings)), n)
    nxt = np.arange(a.shape[0]) + 1
    last = start + n - 1
    nxt[last] = start
    b = a[nxt]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    total, axis, order, count = _best_sweep(lo, hi, ring_of)
    if total > MAX_EDGE_PAIRS:
        raise InputError(f"{total:,} pairs of map edges overlap ({len(rings)} ring(s), "
                         f"{a.shape[0]:,} edges): too many to test for crossings (at most "
                         f"{MAX_EDGE_PAIRS:,}); rings whose long edges all overlap are not a "
                         f"road map", file=file)
    lo_o, hi_o = lo[:, 1 - axis], hi[:, 1 - axis]
    found: list[tuple[np.ndarray, np.ndarray]] = []
    csum = np.cumsum(count)
    i0 = 0
    while i0 < order.size:
        base = csum[i0 - 1] if i0 else 0
        i1 = max(i0 + 1, int(np.searchsorted(csum, base + _PAIRS_PER_CHUNK, "right")))
        cnt = count[i0:i1]
        ii = np.repeat(np.arange(i0, i1), cnt)
        offs = np.arange(ii.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        jj = ii + 1 + offs
        p, q = order[ii], order[jj]
        keep = (lo_o[p] <= hi_o[q]) & (lo_o[q] <= hi_o[p])
        p, q = p[keep], q[keep]
        hit = _proper(a[p], b[p], a[q], b[q])
        if hit.any():
            p, q = p[hit], q[hit]
            found.append((np.minimum(p, q), np.maximum(p, q)))
        i0 = i1
    if not found:
        return {}
    e1 = np.concatenate([f[0] for f in found])
    e2 = np.concatenate([f[1] for f in found])
    k = np.lexsort((e2, e1))  # by global edge index: rings in order, then edges
    e1, e2 = e1[k], e2[k]
    r = ring_of[e1]
    first = np.flatnonzero(np.concatenate([[True], r[1:] != r[:-1]]))
    return {int(r[i]): (int(e1[i] - start[r[i]]), int(e2[i] - start[r[i]]),
                        _intersection(a[e1[i]], b[e1[i]], a[e2[i]], b[e2[i]]))
            for i in first.tolist()}


def _best_sweep(lo: np.ndarray, hi: np.ndarray, ring_of: np.ndarray
                ) -> tuple[int, int, np.ndarray, np.ndarray]:
    """(pairs, axis, edge order, pairs per sorted edge) of the sweep axis (0: x, 1: y) that
    pairs fewer edges: per ring, the edges sorted by their low end along the axis; edge i of
    that order may overlap the next ``count[i]``."""
    best = None
    for axis in (0, 1):
        lo_a, hi_a = lo[:, axis], hi[:, axis]
        span = float(hi_a.max() - lo_a.min()) + 1.0
        shift = ring_of * span - lo_a.min()  # rings never overlap once shifted
        key_lo, key_hi = lo_a + shift, hi_a + shift
        order = np.argsort(key_lo, kind="stable")
        reach = np.searchsorted(key_lo[order], key_hi[order], "right")
        count = np.maximum(reach - np.arange(order.size) - 1, 0)
        total = int(count.sum())
        if best is None or total < best[0]:
            best = (total, axis, order, count)
    return best


def first_outside(points: np.ndarray, ring: np.ndarray) -> int | None:
    """The index of the first of ``points`` (m, 2) outside the closed ``ring`` (k, 2) (the
    boundary belongs to it, as in the map terms: an exact-zero orientation on an edge is on
    the ring, else the winding number decides); None when every point is inside or on it. A
    hole must lie in its area's outer ring: a hole outside removes nothing, so it is a ring
    given to the wrong element. Tested in chunks of points (memory bound)."""
    a, b = ring, np.roll(ring, -1, axis=0)
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    step = max(1, (_PAIRS_PER_CHUNK // 8) // max(len(ring), 1))  # ~10 MB of temporaries
    for i0 in range(0, len(points), step):
        px, py = points[i0:i0 + step, 0:1], points[i0:i0 + step, 1:2]
        o = (bx - ax) * (py - ay) - (px - ax) * (by - ay)
        on = (o == 0.0) & (np.minimum(ax, bx) <= px) & (px <= np.maximum(ax, bx)) \
            & (np.minimum(ay, by) <= py) & (py <= np.maximum(ay, by))
        up = (ay <= py) & (by > py) & (o > 0.0)
        down = (ay > py) & (by <= py) & (o < 0.0)
        out = ~on.any(axis=1) & (up.sum(axis=1) == down.sum(axis=1))
        if out.any():
            return i0 + int(np.argmax(out))
    return None


def _orient(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])


def _proper(a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray) -> np.ndarray:
    d1, d2 = _orient(a1, b1, a2), _orient(a1, b1, b2)
    d3, d4 = _orient(a2, b2, a1), _orient(a2, b2, b1)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def _intersection(a1, b1, a2, b2) -> np.ndarray:
    d1, d2 = b1 - a1, b2 - a2
    den = d1[0] * d2[1] - d1[1] * d2[0]
    t = ((a2[0] - a1[0]) * d2[1] - (a2[1] - a1[1]) * d2[0]) / den
    return a1 + t * d1


def resample(line: np.ndarray, n: int = CENTERLINE_POINTS) -> np.ndarray:
    """``n`` points equally spaced in arc length along a polyline (k, 2), both ends kept. A
    polyline of zero length gives its first point n times."""
    seg = np.hypot(*np.diff(line, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0.0:
        return np.repeat(line[:1], n, axis=0)
    u = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(u, s, line[:, 0]), np.interp(u, s, line[:, 1])], axis=1)


def midline(left: np.ndarray, right: np.ndarray, n: int = CENTERLINE_POINTS) -> np.ndarray:
    """A lane's centreline (n, 2): the mean of its left and right boundaries, each resampled to
    ``n`` points equally spaced in arc length (Argoverse 2's convention; travel order)."""
    return 0.5 * (resample(left, n) + resample(right, n))


def map_bounds(m: ClipMap) -> np.ndarray:
    """[[x_min, y_min], [x_max, y_max]] of every vertex of the map (metres)."""
    pts = [a.outer for a in m.areas] + [ln.left for ln in m.lanes] + [ln.right for ln in m.lanes]
    return np.stack([np.min([p.min(axis=0) for p in pts], axis=0),
                     np.max([p.max(axis=0) for p in pts], axis=0)])


def check_map_frame(m: ClipMap, x: np.ndarray, y: np.ndarray,
                    bounds: np.ndarray | None = None) -> None:
    """InputError naming the map file when no ego pose (x, y; world frame, metres) lies within
    the map's bounding box (``bounds``, else :func:`map_bounds`) inflated by
    :data:`FRAME_MARGIN_M`: the map is in another frame."""
    b = map_bounds(m) if bounds is None else bounds
    lo, hi = b[0] - FRAME_MARGIN_M, b[1] + FRAME_MARGIN_M
    inside = (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])
    if x.size and not inside.any():
        raise InputError(
            f"the map does not overlap the ego poses (map x {b[0, 0]:.1f}..{b[1, 0]:.1f}, "
            f"y {b[0, 1]:.1f}..{b[1, 1]:.1f} m; first ego pose ({x[0]:.1f}, {y[0]:.1f}) m): "
            f"map in another frame?", file=m.file)


# ---- Source maps (Argoverse 2 JSON, Lanelet2 OSM): elements with a defect are left out ------

class ElementDefect(Exception):
    """A defect of one element of a source map (docs/adapters.md, "Defects in source maps"):
    the reader leaves the element out (or keeps a drivable area it can clean)."""


def defect(msg: str, _field: str) -> ElementDefect:
    """The :data:`Fail` of source-map readers: a per-element defect, not an error."""
    return ElementDefect(msg)


def distinct_vertices(ring: np.ndarray) -> int:
    """How many different points a ring (k, 2) has."""
    return int(np.unique(ring, axis=0).shape[0])


def clean_ring(ring: np.ndarray) -> np.ndarray:
    """The ring (k, 2) without what encloses no area: repeated consecutive vertices (the
    closing one too) and zero-area spikes (a vertex whose edges run exactly back along each
    other, as A → S → A), removed until none is left. The enclosed region is unchanged."""
    pts = [tuple(p) for p in ring.tolist()]
    changed = True
    while changed and len(pts) >= 3:
        changed = False
        for i in range(len(pts)):
            p, c, q = pts[i - 1], pts[i], pts[(i + 1) % len(pts)]
            u, v = (c[0] - p[0], c[1] - p[1]), (q[0] - c[0], q[1] - c[1])
            if c == p or (u[0] * v[1] - u[1] * v[0] == 0.0 and u[0] * v[0] + u[1] * v[1] < 0):
                del pts[i]  # a repeat of its predecessor, or the tip of a spike
                changed = True
                break
    return np.array(pts, np.float64).reshape(-1, 2)


class SourceDefects:
    """The elements of one source map file left out or cleaned, reported by :meth:`warn` as
    one warning naming the file, the counts and the first few element ids with the reason."""

    SHOWN = 3  # element ids named per group

    def __init__(self, file: str) -> None:
        self.file = file
        self.groups: dict[tuple[str, str], list[str]] = {}  # (kind, action) → "id (why)"

    def add(self, kind: str, element_id: str, why: str, action: str = "left out") -> None:
        """Record ``kind`` (``lane segment``, ``drivable area``) ``element_id``: ``action``
        (``left out``, ``kept, cleaned``) because of ``why``."""
        self.groups.setdefault((kind, action), []).append(f"{element_id} ({why})")

    def count(self, kind: str, action: str = "left out") -> int:
        return len(self.groups.get((kind, action), []))

    def warn(self, stacklevel: int = 3) -> None:
        """One UserWarning for the whole file (none when every element was read as given)."""
        if not self.groups:
            return
        parts = []
        for (kind, action), items in sorted(self.groups.items()):
            more = f", and {len(items) - self.SHOWN} more" if len(items) > self.SHOWN else ""
            parts.append(f"{len(items)} {kind}(s) {action}: {'; '.join(items[:self.SHOWN])}"
                         f"{more}")
        warnings.warn(f"{self.file}: map elements with defects: {'. '.join(parts)} "
                      f"(docs/adapters.md, \"Defects in source maps\")", UserWarning,
                      stacklevel=stacklevel)


def source_ring(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> np.ndarray:
    """:func:`ring_array` of a source map's ring; ElementDefect where it has non-finite
    coordinates or fewer than 3 distinct vertices."""
    ring = ring_array(x, y, "x", "y", defect)
    n = distinct_vertices(ring)
    if n < 3:
        raise ElementDefect(f"a polygon ring needs at least 3 distinct vertices, got {n}")
    return ring


def settle_crossings(areas: list[MapArea], lanes: list[MapLane], defects: SourceDefects
                     ) -> tuple[list[MapArea], list[MapLane]]:
    """The areas and lanes of a source map without self-crossing rings, each change recorded
    in ``defects``. A lane whose polygon crosses itself is left out (its DDC evidence only).
    A drivable area's crossing ring is cleaned (:func:`clean_ring`) when that makes it
    simple, which keeps the area; otherwise the area is left out (its outer ring) or kept
    without that hole (a hole): a missing area can put the expert outside."""
    rings = [r for a in areas for r in (a.outer, *a.holes)]
    owner = [(i, k) for i, a in enumerate(areas) for k in range(1 + len(a.holes))]
    hits = crossings(rings + [ln.polygon() for ln in lanes], defects.file)
    if not hits:
        return areas, lanes
    bad: dict[int, dict[int, str]] = {}
    lane_out = set()
    for j, (e1, e2, p) in sorted(hits.items()):
        why = f"edges {e1} and {e2} cross at ({p[0]:.3f}, {p[1]:.3f})"
        if j < len(rings):
            bad.setdefault(owner[j][0], {})[owner[j][1]] = why
        else:
            lane_out.add(j - len(rings))
            defects.add("lane segment", lanes[j - len(rings)].element_id,
                        f"its polygon crosses itself: {why}")
    kept = []
    for i, a in enumerate(areas):
        if i not in bad:
            kept.append(a)
            continue
        rs = [a.outer, *a.holes]
        fixed = {k: _cleaned(rs[k]) for k in bad[i]}
        if fixed.get(0, a.outer) is None:
            defects.add("drivable area", a.element_id, f"its ring crosses itself ({bad[i][0]}) "
                        f"and no repeated vertex or zero-area spike explains it")
            continue
        for k, why in sorted(bad[i].items()):
            which = f"hole {k}" if k else "its ring"
            if fixed[k] is None:
                defects.add("drivable area", a.element_id, f"{which} crosses itself ({why}) "
                            f"beyond a clean fix", "kept without that hole")
            else:
                defects.add("drivable area", a.element_id, f"{which} crossed itself ({why}); "
                            f"repeated vertices and zero-area spikes removed", "kept, cleaned")
        holes = tuple(h for h in (fixed.get(k, rs[k]) for k in range(1, len(rs)))
                      if h is not None)
        kept.append(MapArea(a.element_id, fixed.get(0, a.outer), holes))
    return kept, [ln for j, ln in enumerate(lanes) if j not in lane_out]


def _cleaned(ring: np.ndarray) -> np.ndarray | None:
    """The cleaned ring when it is simple with at least 3 distinct vertices, else None."""
    c = clean_ring(ring)
    if len(c) < 3 or distinct_vertices(c) < 3 or crossings([c]):
        return None
    return c


def source_map(map_id: str, areas: list[MapArea], lanes: list[MapLane], defects: SourceDefects,
               where: str, empty: str) -> ClipMap | None:
    """The map a source reader built: crossing rings settled (:func:`settle_crossings`), the
    defects warned once, and None with the warning ``empty`` when nothing is left."""
    areas, lanes = settle_crossings(areas, lanes, defects)
    defects.warn()
    if not areas and not lanes:
        warnings.warn(f"{where}: {empty}", UserWarning, stacklevel=3)
        return None
    return ClipMap(map_id, tuple(areas), tuple(lanes), where)
