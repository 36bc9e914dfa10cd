"""Map element geometry shared by every map reader (docs/adapters.md, "The map table"):
rings and polylines checked into (k, 2) float64 arrays, a vectorised test for rings whose edges
cross, and lane centrelines as the midline of the two boundaries.

Coordinates are metres in the clip's world frame. A ring is a polygon boundary given by its
vertices in order, the first not repeated at the end (a repeated closing vertex is dropped).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from data_adapters.errors import InputError

if TYPE_CHECKING:
    from data_adapters.canonical.types import ClipMap

FRAME_MARGIN_M = 50.0  # an ego pose this close to the map's bounding box counts as overlap
CENTERLINE_POINTS = 50  # Argoverse 2 convention: each boundary resampled to 50 points
_PAIRS_PER_CHUNK = 1 << 21  # candidate edge pairs tested at once (memory bound)

# A problem found in an element: (message, field); the caller names the file and row.
Fail = Callable[[str, str], Exception]


def ring_array(x: Sequence[float] | np.ndarray | None, y: Sequence[float] | np.ndarray | None,
               fx: str, fy: str, fail: Fail) -> np.ndarray:
    """(k, 2) vertices of a polygon ring from its x and y lists (fields ``fx``, ``fy``): both
    present, of equal length, finite, k ≥ 3 once a repeated closing vertex is dropped."""
    pts = _points(x, y, fx, fy, fail)
    if len(pts) >= 2 and np.array_equal(pts[0], pts[-1]):
        pts = pts[:-1]
    if len(pts) < 3:
        raise fail(f"a polygon ring needs at least 3 distinct vertices, got {len(pts)}", fx)
    return pts


def polyline_array(x: Sequence[float] | np.ndarray | None,
                   y: Sequence[float] | np.ndarray | None, fx: str, fy: str,
                   fail: Fail) -> np.ndarray:
    """(k, 2) points of a polyline (a lane boundary or centreline), k ≥ 2, finite."""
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
    return np.stack([ax, ay], axis=1)


def first_crossing(rings: Sequence[np.ndarray]) -> tuple[int, int, int, np.ndarray] | None:
    """The first ring (index) with two edges that properly cross, with the two edge indices
    and the crossing point; None when every ring is simple.

    Edge e of a ring runs from vertex e to vertex e+1 (the last back to vertex 0). Only a
    proper crossing counts (each edge's end points strictly on opposite sides of the other):
    shared vertices, touching and collinear overlap do not (a lane that narrows to a point
    touches itself). All rings are tested in one pass: edges are shifted apart per ring along
    x, sorted by their left end, and only pairs whose x and y extents overlap are tested."""
    if not rings:
        return None
    n = np.array([len(r) for r in rings], np.int64)
    a = np.concatenate(rings)
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    ring_of = np.repeat(np.arange(len(rings)), n)
    nxt = np.arange(a.shape[0]) + 1
    last = start + n - 1
    nxt[last] = start
    b = a[nxt]
    lo_x, hi_x = np.minimum(a[:, 0], b[:, 0]), np.maximum(a[:, 0], b[:, 0])
    span = float(hi_x.max() - lo_x.min()) + 1.0
    shift = ring_of * span - lo_x.min()  # rings never overlap once shifted
    key_lo, key_hi = lo_x + shift, hi_x + shift
    order = np.argsort(key_lo, kind="stable")
    s_lo, s_hi = key_lo[order], key_hi[order]
    reach = np.searchsorted(s_lo, s_hi, "right")  # sorted edges j < reach[i] may overlap i
    count = np.maximum(reach - np.arange(order.size) - 1, 0)
    lo_y, hi_y = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    best = None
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
        keep = (lo_y[p] <= hi_y[q]) & (lo_y[q] <= hi_y[p])
        p, q = p[keep], q[keep]
        hit = _proper(a[p], b[p], a[q], b[q])
        if hit.any():
            p, q = p[hit], q[hit]
            e1, e2 = np.minimum(p, q), np.maximum(p, q)
            k = int(np.lexsort((e2, e1))[0])
            cand = (int(e1[k]), int(e2[k]))
            best = cand if best is None or cand < best else best
        i0 = i1
    if best is None:
        return None
    e1, e2 = best
    r = int(ring_of[e1])
    return r, e1 - int(start[r]), e2 - int(start[r]), _intersection(a[e1], b[e1], a[e2], b[e2])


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
