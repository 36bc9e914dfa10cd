"""Argoverse 2 log maps: ``<log>/map/log_map_archive_*.json`` → :class:`ClipMap`
(docs/adapters.md#4-argoverse-2-data_adaptersav2, "Map").

The JSON holds ``drivable_areas`` ({id: {area_boundary: [{x, y, z}, ...]}}, a closed ring) and
``lane_segments`` ({id: {left_lane_boundary, right_lane_boundary: [{x, y, z}, ...] in travel
order, is_intersection, ...}}) in the city frame, which is the clip's world frame (the adapter
keeps ego poses in city coordinates), so no transform is applied; z is dropped. A lane's
centreline is the midline of its two boundaries, each resampled to 50 points equally spaced in
arc length. ``pedestrian_crossings`` are not read (they are not drivable lanes).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from data_adapters.canonical import ClipMap, MapArea, MapLane
from data_adapters.canonical.map_geometry import (
    ElementDefect,
    SourceDefects,
    defect,
    midline,
    polyline_array,
    source_map,
    source_ring,
)
from data_adapters.errors import InputError

MAP_GLOB = "log_map_archive_*.json"


def find_map_file(log_folder: Path) -> Path | None:
    """The log's map file (``map/log_map_archive_*.json``), None when it has none; two is an
    error naming the folder."""
    found = sorted((log_folder / "map").glob(MAP_GLOB))
    if len(found) > 1:
        raise InputError(f"two map files ({found[0].name}, {found[1].name}); expected one",
                         file=str(log_folder / "map"))
    return found[0] if found else None


def read_av2_map(path: Path) -> ClipMap | None:
    """The checked map of one JSON file (None, with a warning, when no drivable area and no
    lane segment is left). Elements with a defect (docs/adapters.md, "Defects in source
    maps") are left out or cleaned, with one warning for the file. InputError naming the file
    and the element's field (``lane_segments.<id>.left_lane_boundary``) where the file is not
    of the format: JSON nested too deeply or with a key repeated in one object, a section or
    element that is not an object, a point without numbers x and y (a string or a boolean
    is not a number), an ``is_intersection`` that is not true or false."""
    where = str(path)
    repeated: list[str] = []
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh, object_pairs_hook=lambda pairs: _object(pairs, repeated))
    except RecursionError:
        raise InputError("cannot read the map JSON (nested too deeply)", file=where) from None
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read the map JSON ({exc})", file=where) from None
    if not isinstance(doc, dict):
        raise InputError("the map JSON is not an object", file=where)
    if repeated:
        k = repeated[0]
        sec = next((f"{s}.{k}" for s in ("drivable_areas", "lane_segments")
                    if isinstance(doc.get(s), dict) and k in doc[s]), k)
        raise InputError(f"the key {k!r} appears twice in one object (JSON would keep only the "
                         f"last: an element lost without a word)", file=where, field=sec)
    defects = SourceDefects(where)
    areas, lanes = [], []
    for eid, el in _section(doc, "drivable_areas", where).items():
        try:
            areas.append(MapArea(eid, source_ring(*_xy(el, "area_boundary", where,
                                                       f"drivable_areas.{eid}"))))
        except ElementDefect as exc:
            defects.add("drivable area", eid, f"area_boundary: {exc}")
    for eid, el in _section(doc, "lane_segments", where).items():
        inter = el.get("is_intersection", False)
        if not isinstance(inter, bool | None):
            raise InputError(f"is_intersection must be true or false, got {inter!r}",
                             file=where, field=f"lane_segments.{eid}.is_intersection")
        try:
            left, right = (_bound(el, side, where, f"lane_segments.{eid}")
                           for side in ("left_lane_boundary", "right_lane_boundary"))
        except ElementDefect as exc:
            defects.add("lane segment", eid, str(exc))
            continue
        lanes.append(MapLane(eid, midline(left, right), left, right, bool(inter)))
    return source_map(path.stem, areas, lanes, defects, where,
                      "the map has no drivable area and no lane segment; the log has no map")


def _bound(el: dict, side: str, where: str, base: str) -> np.ndarray:
    """A lane boundary (k, 2), k ≥ 2; ElementDefect naming the side."""
    try:
        return polyline_array(*_xy(el, side, where, base), "x", "y", defect)
    except ElementDefect as exc:
        raise ElementDefect(f"{side}: {exc}") from None


def _section(doc: dict, key: str, where: str) -> dict[str, dict]:
    """A section's elements by their JSON key (Argoverse 2 repeats it, as a number, in the
    element's ``id``, which is not read); a missing section has none."""
    sec = doc.get(key, {})
    if not isinstance(sec, dict):
        raise InputError(f"'{key}' must be an object of elements by id", file=where, field=key)
    for eid, el in sec.items():
        if not isinstance(el, dict):
            raise InputError("an element must be an object", file=where, field=f"{key}.{eid}")
    return {str(eid): el for eid, el in sec.items()}


def _xy(el: dict, key: str, where: str, base: str) -> tuple[list, list]:
    """The x and y lists of the points of ``el[key]`` (z and any other key ignored).
    ElementDefect when there is no list or it is empty; InputError naming ``base.key``
    for a value that is not a list (an object, a string) or a point that is not an object
    with numbers x and y."""
    pts = el.get(key)
    if pts is not None and not isinstance(pts, list):
        raise InputError(f"must be a list of points, got {type(pts).__name__}", file=where,
                         field=f"{base}.{key}")
    if not pts:
        raise ElementDefect("no list of points (missing, null or empty)")
    try:
        xs, ys = [_number(p["x"]) for p in pts], [_number(p["y"]) for p in pts]
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise InputError(f"a point is not an object with numbers x and y ({exc!r})",
                         file=where, field=f"{base}.{key}") from None
    return xs, ys


def _number(v) -> float:
    """A JSON number as float; TypeError for anything else (a string such as "1.5" or a
    boolean is not a coordinate)."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TypeError(f"{v!r} is not a number")
    return float(v)


def _object(pairs: list[tuple[str, object]], repeated: list[str]) -> dict:
    """``json`` object hook: the object's dict; a repeated key is added to ``repeated``."""
    out: dict = {}
    for k, v in pairs:
        if k in out:
            repeated.append(k)
        out[k] = v
    return out
