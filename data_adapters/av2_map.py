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
import warnings
from pathlib import Path

from data_adapters.canonical import ClipMap, MapArea, MapLane
from data_adapters.canonical.map_geometry import first_crossing, midline, polyline_array, ring_array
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
    """The checked map of one JSON file (None, with a warning, when it has no drivable area
    and no lane segment). InputError naming the file and the element's field
    (``drivable_areas.<id>.area_boundary``) for bad coordinates, crossing edges, missing keys."""
    where = str(path)
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read the map JSON ({exc})", file=where) from None
    if not isinstance(doc, dict):
        raise InputError("the map JSON is not an object", file=where)
    areas, lanes, fields = [], [], []
    for eid, el in _section(doc, "drivable_areas", where).items():
        f = f"drivable_areas.{eid}.area_boundary"
        x, y = _xy(el, "area_boundary", where, f)
        areas.append(MapArea(str(eid), ring_array(x, y, "x", "y", _fail(where, f))))
        fields.append(f)
    for eid, el in _section(doc, "lane_segments", where).items():
        bounds = []
        for side in ("left_lane_boundary", "right_lane_boundary"):
            f = f"lane_segments.{eid}.{side}"
            x, y = _xy(el, side, where, f)
            bounds.append(polyline_array(x, y, "x", "y", _fail(where, f)))
        inter = el.get("is_intersection", False)
        if not isinstance(inter, bool):
            raise InputError(f"is_intersection must be true or false, got {inter!r}",
                             file=where, field=f"lane_segments.{eid}.is_intersection")
        lanes.append(MapLane(str(eid), midline(*bounds), bounds[0], bounds[1], inter))
        fields.append(f"lane_segments.{eid}.left_lane_boundary")
    hit = first_crossing([a.outer for a in areas] + [ln.polygon() for ln in lanes])
    if hit is not None:
        k, e1, e2, p = hit
        raise InputError(f"the {'ring' if k < len(areas) else 'lane polygon'} crosses itself: "
                         f"edges {e1} and {e2} cross at ({p[0]:.3f}, {p[1]:.3f})", file=where,
                         field=fields[k])
    if not areas and not lanes:
        warnings.warn(f"{where}: the map has no drivable area and no lane segment; the log "
                      f"has no map", UserWarning, stacklevel=2)
        return None
    return ClipMap(path.stem, tuple(areas), tuple(lanes), where)


def _fail(where: str, base: str):
    return lambda msg, field: InputError(msg, file=where, field=base)


def _section(doc: dict, key: str, where: str) -> dict:
    sec = doc.get(key, {})
    if not isinstance(sec, dict):
        raise InputError(f"'{key}' must be an object of elements by id", file=where, field=key)
    for eid, el in sec.items():
        if not isinstance(el, dict):
            raise InputError("an element must be an object", file=where, field=f"{key}.{eid}")
    return sec


def _xy(el: dict, key: str, where: str, field: str) -> tuple[list, list]:
    pts = el.get(key)
    if not isinstance(pts, list):
        raise InputError("missing list of points", file=where, field=field)
    try:
        return [float(p["x"]) for p in pts], [float(p["y"]) for p in pts]
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"a point is not an object with numbers x and y ({exc!r})",
                         file=where, field=field) from None
