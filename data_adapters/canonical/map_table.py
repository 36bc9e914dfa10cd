"""The optional ``map`` table of a canonical dataset (docs/adapters.md, "The map table"): its
schema, the rows of a :class:`ClipMap` (writer side) and the checked parse of one map's rows
(reader side).

One row per map element, keyed by ``map_id`` (``clips.map_id`` names each clip's map, so many
clips share one) or by ``clip_id`` (each clip its own map). ``kind`` is ``drivable_area`` (a
polygon ring ``polygon_x/_y``; ``ring`` 0 is the outer ring, 1.. the holes of the area with the
same ``element_id``) or ``lane`` (``centerline_x/_y``, ``left_x/_y``, ``right_x/_y`` in travel
order, ``is_intersection``). Coordinates are metres in the clip's world frame.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pyarrow as pa

from data_adapters.canonical.map_geometry import (
    MAX_MAP_COORD_M,
    first_crossing,
    first_outside,
    polyline_array,
    ring_array,
)
from data_adapters.canonical.types import ClipMap, MapArea, MapLane
from data_adapters.errors import InputError

KINDS = ("drivable_area", "lane")
_LIST = pa.list_(pa.float64())
POLYGON = ("polygon_x", "polygon_y")
LANE_LINES = (("centerline_x", "centerline_y"), ("left_x", "left_y"), ("right_x", "right_y"))
LIST_COLUMNS = POLYGON + tuple(c for pair in LANE_LINES for c in pair)
KEYS = ("map_id", "clip_id")  # a map table has exactly one of them
# (name, type) after the key column; ``ring`` is optional (absent: every area row is ring 0)
COLUMNS: list[tuple[str, pa.DataType]] = [
    ("kind", pa.string()), ("element_id", pa.string()), ("ring", pa.int64()),
    *[(c, _LIST) for c in LIST_COLUMNS], ("is_intersection", pa.bool_())]
REQUIRED_COLUMNS = ("kind", "element_id")


def map_schema(key: str = "map_id") -> pa.Schema:
    """The schema :func:`map_rows` fills (the writer's)."""
    return pa.schema([pa.field(key, pa.string(), nullable=False),
                      pa.field("kind", pa.string(), nullable=False),
                      pa.field("element_id", pa.string(), nullable=False),
                      *[pa.field(c, t) for c, t in COLUMNS[2:]]])


def check_map_schema(path: str, schema: pa.Schema) -> tuple[str, list[str]]:
    """(key column, columns present) of one map-table file; InputError naming the file and
    field for a missing key or required column or a column of the wrong type."""
    keys = [k for k in KEYS if k in schema.names]
    if len(keys) != 1:
        raise InputError("the map table needs exactly one of the columns map_id and clip_id, "
                         f"found {keys or 'neither'}", file=path, field="map_id")
    want = dict([(keys[0], pa.string()), *COLUMNS])
    for c in REQUIRED_COLUMNS:
        if c not in schema.names:
            raise InputError(f"missing required column '{c}' in table 'map'", file=path,
                             field=c)
    present = []
    for c, t in want.items():
        if c not in schema.names:
            continue
        got = schema.field(c).type
        if pa.types.is_dictionary(got):
            got = got.value_type
        ok = {pa.string(): pa.types.is_string(got) or pa.types.is_large_string(got),
              pa.int64(): pa.types.is_integer(got), pa.bool_(): pa.types.is_boolean(got),
              _LIST: (pa.types.is_list(got) or pa.types.is_large_list(got))
              and (pa.types.is_floating(got.value_type)
                   or pa.types.is_integer(got.value_type))}[t]
        if not ok:
            raise InputError(f"column '{c}' of table 'map' has type {got}, expected {t}",
                             file=path, field=c)
        present.append(c)
    return keys[0], present


def map_rows(m: ClipMap) -> dict[str, list]:
    """The map table rows of one map (keyed by ``map_id``): areas (each outer ring then its
    holes), then lanes, in the map's order."""
    cols: dict[str, list] = {c: [] for c in ("map_id", *(n for n, _ in COLUMNS))}

    def row(kind: str, eid: str, ring: int | None, **lists) -> None:
        cols["map_id"].append(m.map_id)
        cols["kind"].append(kind)
        cols["element_id"].append(eid)
        cols["ring"].append(ring)
        for c in LIST_COLUMNS:
            cols[c].append(lists.get(c))
        cols["is_intersection"].append(lists.get("is_intersection"))

    for a in m.areas:
        for k, r in enumerate((a.outer, *a.holes)):
            row("drivable_area", a.element_id, k, polygon_x=r[:, 0], polygon_y=r[:, 1])
    for ln in m.lanes:
        lists = {}
        for (cx, cy), arr in zip(LANE_LINES, (ln.centerline, ln.left, ln.right)):
            lists[cx], lists[cy] = arr[:, 0], arr[:, 1]
        row("lane", ln.element_id, None, is_intersection=bool(ln.is_intersection), **lists)
    return cols


class _Lists:
    """One list<float64> column of a map's rows as flat values, offsets and a valid mask."""

    def __init__(self, col: pa.ChunkedArray | None, n: int) -> None:
        if col is None:
            self.values, self.off, self.valid = np.zeros(0), np.zeros(n + 1, np.int64), \
                np.zeros(n, bool)
            return
        arr = col.combine_chunks()
        if pa.types.is_large_list(arr.type):
            arr = arr.cast(pa.list_(arr.type.value_type))
        self.valid = ~arr.is_null().to_numpy(zero_copy_only=False)
        arr = pa.ListArray.from_arrays(arr.offsets, arr.values.cast(pa.float64()))
        self.off = arr.offsets.to_numpy().astype(np.int64)
        self.values = arr.values.to_numpy(zero_copy_only=False).astype(np.float64)
        self.off -= self.off[0]

    def lengths(self) -> np.ndarray:
        return np.where(self.valid, np.diff(self.off), -1)

    def row(self, i: int) -> np.ndarray | None:
        return self.values[self.off[i]:self.off[i + 1]] if self.valid[i] else None


def parse_map(map_id: str, table: pa.Table, where: Callable[[int], tuple[str, int]],
              file: str) -> ClipMap:
    """The checked :class:`ClipMap` of one map's rows (``table``; ``where(i)`` gives the file
    and row of its row i, for errors). Every problem is an InputError naming file, row and
    field: an unknown kind, a null element id, null, unequal-length, non-finite or out-of-range
    (beyond ±MAX_MAP_COORD_M) coordinate lists, rings of fewer than 3 vertices (a repeated closing vertex is dropped), lane lines of
    fewer than 2 points, a hole without its outer ring or with a vertex outside it, a repeated
    element, crossing edges."""
    n = table.num_rows

    def fail_at(i: int) -> Callable[[str, str], InputError]:
        f, r = where(i)
        return lambda msg, field: InputError(f"map '{map_id}': {msg}", file=f, row=r,
                                             field=field)

    kind = table.column("kind").to_pylist()
    eid = table.column("element_id").to_pylist()
    ring = table.column("ring").to_pylist() if "ring" in table.column_names else [0] * n
    inter = (table.column("is_intersection").to_pylist()
             if "is_intersection" in table.column_names else [None] * n)
    lists = {c: _Lists(table.column(c) if c in table.column_names else None, n)
             for c in LIST_COLUMNS}
    for i in range(n):
        if kind[i] not in KINDS:
            raise fail_at(i)(f"unknown kind {kind[i]!r} (expected {' or '.join(KINDS)})",
                             "kind")
        if eid[i] is None:
            raise fail_at(i)("null element_id", "element_id")
    is_area = np.array([k == "drivable_area" for k in kind], bool)
    _check_lists(lists, is_area, fail_at)
    areas = _areas(lists, np.flatnonzero(is_area), eid, ring, fail_at)
    lanes = _lanes(lists, np.flatnonzero(~is_area), eid, inter, fail_at)
    rings = [r for a, _ in areas for r in (a.outer, *a.holes)]
    rows_of = [i for a, rs in areas for i in rs]
    hit = first_crossing(rings + [ln.polygon() for ln, _ in lanes], file)
    if hit is not None:
        k, e1, e2, p = hit
        i = rows_of[k] if k < len(rings) else lanes[k - len(rings)][1]
        field = "polygon_x" if k < len(rings) else "left_x"
        what = "ring" if k < len(rings) else "lane polygon (left boundary, right reversed)"
        raise fail_at(i)(f"the {what} crosses itself: edges {e1} and {e2} cross at "
                         f"({p[0]:.3f}, {p[1]:.3f})", field)
    return ClipMap(map_id, tuple(a for a, _ in areas), tuple(ln for ln, _ in lanes), file)


def _check_lists(lists: dict[str, _Lists], is_area: np.ndarray, fail_at) -> None:
    """Per row, vectorised: the coordinate lists its kind needs are present, of equal x/y
    length, long enough, finite and within ±MAX_MAP_COORD_M. Rows that may fail are then checked one by one in order
    (a ring of exactly 3 values may be a triangle or 2 vertices and a closing repeat); the
    first that fails raises."""
    n = is_area.size
    maybe = np.zeros(n, bool)
    pairs = [(POLYGON, is_area, 3)] + [(p, ~is_area, 2) for p in LANE_LINES]
    for (cx, cy), rows, need in pairs:
        lx, ly = lists[cx].lengths(), lists[cy].lengths()
        maybe |= rows & ((lx < 0) | (ly < 0) | (lx != ly) | (lx < need + (need == 3)))
        for c in (cx, cy):
            lst = lists[c]
            cs = np.concatenate([[0], np.cumsum(~(np.abs(lst.values) <= MAX_MAP_COORD_M))])
            maybe |= rows & lst.valid & (cs[lst.off[1:]] > cs[lst.off[:-1]])
    for i in np.flatnonzero(maybe).tolist():
        fail = fail_at(i)
        for (cx, cy), _, need in pairs[:1] if is_area[i] else pairs[1:]:
            check = ring_array if need == 3 else polyline_array
            check(lists[cx].row(i), lists[cy].row(i), cx, cy, fail)


class _Points:
    """The (k, 2) points of one x/y list pair per row: views of one stacked array when the
    two lists share their offsets (any table written by this toolkit), else stacked per row."""

    def __init__(self, lists: dict[str, _Lists], cx: str, cy: str) -> None:
        self.x, self.y = lists[cx], lists[cy]
        self.xy = (np.stack([self.x.values, self.y.values], axis=1)
                   if np.array_equal(self.x.off, self.y.off) else None)

    def row(self, i: int) -> np.ndarray:
        if self.xy is not None:
            return self.xy[self.x.off[i]:self.x.off[i + 1]]
        return np.stack([self.x.row(i), self.y.row(i)], axis=1)


def _areas(lists, rows: np.ndarray, eid, ring, fail_at) -> list[tuple[MapArea, list[int]]]:
    """Drivable areas (outer ring and holes by ``ring``; null is 0), each with its rows
    (outer first)."""
    points = _Points(lists, *POLYGON)
    by_id: dict[str, dict[int, int]] = {}
    for i in rows.tolist():
        k = 0 if ring[i] is None else ring[i]  # null, like an absent column: the outer ring
        if k < 0:
            raise fail_at(i)(f"ring must be 0 (outer) or a positive hole number, got {k}",
                             "ring")
        got = by_id.setdefault(eid[i], {})
        if k in got:
            raise fail_at(i)(f"drivable area {eid[i]!r} has ring {k} twice", "ring")
        got[k] = i
    out = []
    for e, rs in by_id.items():
        if 0 not in rs:
            raise fail_at(min(rs.values()))(f"drivable area {e!r} has holes but no outer ring "
                                            f"(ring 0)", "ring")
        order = [rs[k] for k in sorted(rs)]
        r = [_closed(points.row(i)) for i in order]
        for k, i, hole in zip(sorted(rs)[1:], order[1:], r[1:]):
            v = first_outside(hole, r[0])
            if v is not None:
                raise fail_at(i)(f"hole {k} of drivable area {e!r} is not inside its outer "
                                 f"ring: vertex {v} ({hole[v, 0]:.3f}, {hole[v, 1]:.3f}) lies "
                                 f"outside ring 0", "polygon_x")
        out.append((MapArea(e, r[0], tuple(r[1:])), order))
    return out


def _closed(pts: np.ndarray) -> np.ndarray:
    return pts[:-1] if np.array_equal(pts[0], pts[-1]) else pts


def _lanes(lists, rows: np.ndarray, eid, inter, fail_at) -> list[tuple[MapLane, int]]:
    points = [_Points(lists, cx, cy) for cx, cy in LANE_LINES]
    seen: set[str] = set()
    out = []
    for i in rows.tolist():
        if eid[i] in seen:
            raise fail_at(i)(f"lane {eid[i]!r} appears twice", "element_id")
        seen.add(eid[i])
        c, left, right = (p.row(i) for p in points)
        out.append((MapLane(eid[i], c, left, right, bool(inter[i])), i))
    return out


def check_clip_map(m: ClipMap | None) -> ClipMap | None:
    """A map built in Python (``Clip.map`` given to the API) held to the map table's rules:
    the same map with float64 (k, 2) arrays, or InputError naming the map and the element
    (field ``areas[0].outer``, ``areas[0].holes[1]``, ``lanes[2].left``): not a ClipMap, an
    array that is not (k, 2), too few points, a non-finite or out-of-range coordinate, a hole
    outside its outer ring, a ring or lane polygon whose edges cross."""
    if m is None:
        return None
    if not isinstance(m, ClipMap):
        raise InputError(f"Clip.map must be a ClipMap or None, got {type(m).__name__}",
                         field="map")
    areas, lanes, names = [], [], []
    for i, a in enumerate(_py_elements(m, m.areas, "areas", MapArea, "a MapArea")):
        outer = _py_points(m, a.outer, f"areas[{i}].outer", ring_array)
        holes = []
        for k, h in enumerate(_py_elements(m, a.holes, f"areas[{i}].holes", np.ndarray | list | tuple,
                                         "a (k, 2) array")):
            field = f"areas[{i}].holes[{k}]"
            hole = _py_points(m, h, field, ring_array)
            v = first_outside(hole, outer)
            if v is not None:
                raise InputError(f"map '{m.map_id}': hole {k} of drivable area "
                                 f"{a.element_id!r} is not inside its outer ring: vertex {v} "
                                 f"lies outside it", file=m.file, field=field)
            holes.append(hole)
        areas.append(MapArea(a.element_id, outer, tuple(holes)))
        names += [f"areas[{i}].outer", *(f"areas[{i}].holes[{k}]" for k in range(len(holes)))]
    for i, ln in enumerate(_py_elements(m, m.lanes, "lanes", MapLane, "a MapLane")):
        c, left, right = (_py_points(m, getattr(ln, k), f"lanes[{i}].{k}", polyline_array)
                          for k in ("centerline", "left", "right"))
        lanes.append(MapLane(ln.element_id, c, left, right, bool(ln.is_intersection)))
        names.append(f"lanes[{i}].left")
    hit = first_crossing([r for a in areas for r in (a.outer, *a.holes)]
                         + [ln.polygon() for ln in lanes], m.file)
    if hit is not None:
        k, e1, e2, p = hit
        raise InputError(f"map '{m.map_id}': the ring crosses itself: edges {e1} and {e2} "
                         f"cross at ({p[0]:.3f}, {p[1]:.3f})", file=m.file, field=names[k])
    return ClipMap(m.map_id, tuple(areas), tuple(lanes), m.file)


def _py_points(m: ClipMap, arr, field: str, check) -> np.ndarray:
    """``arr`` of the Python-built map ``m`` as checked (k, 2) float64 points (``check``:
    :func:`ring_array` or :func:`polyline_array`); InputError naming ``field``."""
    def fail(msg: str, _f: str) -> InputError:
        return InputError(f"map '{m.map_id}': {msg}", file=m.file, field=field)

    try:
        a = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise fail(f"not an array of numbers ({exc})", field) from None
    if a.ndim != 2 or a.shape[1] != 2:
        raise fail(f"must be a (k, 2) array of x, y points, got shape {a.shape}", field)
    return check(a[:, 0], a[:, 1], field, field, fail)


def _py_elements(m: ClipMap, seq, field: str, kind, what: str) -> list:
    """``seq`` of the Python-built map ``m`` as a list when it is a tuple or list of
    ``kind``; else InputError naming ``field`` (and the element)."""
    items = list(seq) if isinstance(seq, list | tuple) else None
    bad = None if items is None else next(
        (i for i, e in enumerate(items) if not isinstance(e, kind)), None)
    if items is None or bad is not None:
        got = type(seq if items is None else items[bad]).__name__
        where = field if items is None else f"{field}[{bad}]"
        raise InputError(f"map '{m.map_id}': {where} must be "
                         f"{'a tuple' if items is None else what}, got {got}",
                         file=m.file, field=where)
    return items
