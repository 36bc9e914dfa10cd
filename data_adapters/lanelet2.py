"""Lanelet2 / Autoware maps (``lanelet2_map.osm``, OSM XML) → :class:`ClipMap`
(docs/adapters.md, "Lanelet2 / Autoware maps"), read with a streaming stdlib parser (expat:
its amplification limit stops entity bombs, external entities are never fetched, and each
finished child of the root is dropped, so memory is that of the nodes, ways and relations).

- Nodes: ``local_x``/``local_y`` tags (Autoware writes them: the map frame) when present, else
  ``lat``/``lon`` projected with the projector given (``-o map_origin=LAT,LON`` or
  ``-o map_projector=map_projector_info.yaml``; :mod:`data_adapters.projection`).
- Lanes: relations ``type=lanelet`` of a vehicle subtype (:data:`LANE_SUBTYPES`; no subtype is
  ``road``, Lanelet2's default), with ``left`` and ``right`` way members. The travel direction is
  the left way's node order; the right way is reversed when it runs the other way. The
  centreline is the midline of the two bounds resampled to 50 points (as Argoverse 2). A lanelet
  tagged ``turn_direction`` or ``intersection_area`` (Autoware tags every intersection lanelet
  so) is an intersection lane. A lanelet tagged ``one_way=no`` is also given reversed (element
  id ``<id>:reverse``), so either direction is with its traffic. Crosswalks, walkways, bicycle
  lanes and other subtypes are not lanes and not drivable.
- Drivable area: each lane's polygon (left bound, then the right bound reversed) and each
  intersection area: a way ``type=intersection_area`` (Autoware's polygon) or a relation
  ``type=multipolygon`` with ``subtype=intersection_area`` (outer ways chained into one ring,
  inner ways as holes).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from data_adapters.canonical import ClipMap, MapArea, MapLane
from data_adapters.canonical.map_geometry import (
    ElementDefect,
    SourceDefects,
    defect,
    first_outside,
    midline,
    polyline_array,
    source_map,
    source_ring,
)
from data_adapters.errors import InputError
from data_adapters.projection import Projector

LANE_SUBTYPES = ("road", "highway", "road_shoulder", "bus_lane", "emergency_lane",
                 "play_street")
INTERSECTION = "intersection_area"


class _Osm:
    """The parts of an OSM file the map needs: node coordinates, ways, relations."""

    def __init__(self) -> None:
        self.nodes: set[str] = set()  # every node id, with coordinates or not
        self.local: dict[str, tuple[float, float]] = {}
        self.latlon: dict[str, tuple[float, float]] = {}
        self.ways: dict[str, tuple[list[str], dict[str, str]]] = {}
        self.relations: dict[str, tuple[list[tuple[str, str, str]], dict[str, str]]] = {}


def _parse(path: Path) -> _Osm:
    where = str(path)
    osm = _Osm()
    root, depth = None, 0
    try:
        for event, el in ET.iterparse(where, events=("start", "end")):
            if event == "start":
                root = el if root is None else root
                depth += 1
                continue
            depth -= 1
            if el.tag == "node":
                _unique(osm.nodes, el, where)
                _node(osm, el, where)
            elif el.tag == "way":
                _unique(osm.ways, el, where)
                osm.ways[el.get("id")] = ([nd.get("ref") for nd in el.iter("nd")], _tags(el))
            elif el.tag == "relation":
                _unique(osm.relations, el, where)
                osm.relations[el.get("id")] = (
                    [(m.get("type"), m.get("ref"), m.get("role")) for m in el.iter("member")],
                    _tags(el))
            if depth == 1:  # a child of the root ended: drop it (memory: the map's data only)
                root.clear()
    except ET.ParseError as exc:
        raise InputError(f"not a readable OSM XML file ({exc})", file=where) from None
    except OSError as exc:
        raise InputError(f"cannot read the map file ({exc})", file=where) from None
    return osm


def _unique(seen, el: ET.Element, where: str) -> None:
    """InputError when the element's id is already in ``seen`` (a set or dict; a set gets it
    added): a repeated id would replace the first element without a word."""
    eid = el.get("id")
    if eid in seen:
        raise InputError(f"{el.tag} id {eid} appears twice", file=where,
                         field=f"{el.tag} {eid}")
    if isinstance(seen, set):
        seen.add(eid)


def _tags(el: ET.Element) -> dict[str, str]:
    return {t.get("k"): t.get("v") for t in el.iter("tag")}


def _node(osm: _Osm, el: ET.Element, where: str) -> None:
    nid, tags = el.get("id"), _tags(el)
    try:
        if "local_x" in tags and "local_y" in tags:
            osm.local[nid] = (float(tags["local_x"]), float(tags["local_y"]))
        elif el.get("lat") is not None and el.get("lon") is not None:
            osm.latlon[nid] = (float(el.get("lat")), float(el.get("lon")))
    except ValueError as exc:
        raise InputError(f"a coordinate is not a number ({exc})", file=where,
                         field=f"node {nid}") from None


def read_lanelet2_map(path: str | Path, projector: Projector | None = None) -> ClipMap | None:
    """The checked map of a Lanelet2 OSM file, in the frame of its ``local_x``/``local_y``
    tags or of ``projector`` (metres). None, with a warning, when no lane and no
    intersection area is left. Elements with a defect (too few points, non-finite
    coordinates, crossing edges: docs/adapters.md, "Defects in source maps") are left out or
    cleaned, with one warning for the file. InputError naming the file and the element
    (``relation 12``) where the file does not hold together: a node without coordinates or
    with a latitude/longitude off the Earth, a repeated node, way or relation id, a missing
    member, way or node, outer ways that do not join."""
    path = Path(path)
    where = str(path)
    osm = _parse(path)
    xy = _coordinates(osm, projector, where)

    def way(wid: str, what: str) -> np.ndarray:
        if wid not in osm.ways:
            raise InputError(f"{what} way {wid} is not in the file", file=where, field=what)
        refs = osm.ways[wid][0]
        missing = [r for r in refs if r not in xy]
        if missing:
            why = ("has no coordinates (no local_x/local_y tags and no lat/lon)"
                   if missing[0] in osm.nodes else "is not in the file")
            raise InputError(f"way {wid} names node {missing[0]}, which {why}",
                             file=where, field=what)
        return np.array([xy[r] for r in refs], np.float64).reshape(-1, 2)

    defects = SourceDefects(where)
    areas: list[MapArea] = []
    lanes: list[MapLane] = []
    for rid, (members, tags) in osm.relations.items():
        kind = tags.get("type")
        if kind == "lanelet" and tags.get("subtype", "road") in LANE_SUBTYPES:
            try:
                new = _lanelet(rid, members, tags, way, where)
            except ElementDefect as exc:
                defects.add("lane segment", rid, str(exc))
                defects.add("drivable area", f"lanelet:{rid}", str(exc))
                continue
            lanes += new
            _add_area(areas, f"lanelet:{rid}", new[0].polygon(), (), defects)
        elif kind == "multipolygon" and tags.get("subtype") == INTERSECTION:
            outer, holes = _multipolygon(rid, members, way, where)
            _add_area(areas, f"{INTERSECTION}:{rid}", outer, holes, defects)
    for wid, (_, tags) in osm.ways.items():
        if tags.get("type") == INTERSECTION:
            _add_area(areas, f"{INTERSECTION}:{wid}", way(wid, f"way {wid}"), (), defects)
    _unique_elements(lanes, areas, where)
    return source_map(path.stem, areas, lanes, defects, where,
                      "the map has no lanelet of a vehicle subtype and no intersection area; "
                      "no map")


def _unique_elements(lanes: list[MapLane], areas: list[MapArea], where: str) -> None:
    """InputError when two lanes or two areas get one element id (a relation ``7:reverse``
    beside lanelet 7's reverse lane; a way and a relation with one id, both intersection
    areas): the map table keeps element ids unique, so the converted map would not read."""
    for what, ids in (("lane", [ln.element_id for ln in lanes]),
                      ("drivable area", [a.element_id for a in areas])):
        seen: set[str] = set()
        for e in ids:
            if e in seen:
                raise InputError(f"two {what}s get the element id {e!r} (ids must be unique "
                                 f"across ways and relations and the ':reverse' lanes of "
                                 f"one_way=no lanelets)", file=where, field=e)
            seen.add(e)


def _add_area(areas: list[MapArea], eid: str, outer: np.ndarray, holes: tuple, defects
              ) -> None:
    """The area (outer ring and hole rings, (k, 2) each) checked as a source ring: left out
    when its outer ring has a defect, kept without a hole that has one or that is not inside
    the outer ring."""
    try:
        ring = source_ring(outer[:, 0], outer[:, 1])
    except ElementDefect as exc:
        defects.add("drivable area", eid, str(exc))
        return
    kept = []
    for k, h in enumerate(holes, 1):
        try:
            hole = source_ring(h[:, 0], h[:, 1])
        except ElementDefect as exc:
            defects.add("drivable area", eid, f"hole {k}: {exc}", "kept without that hole")
            continue
        v = first_outside(hole, ring)
        if v is None:
            kept.append(hole)
        else:
            defects.add("drivable area", eid, f"hole {k}: vertex {v} lies outside the outer "
                        f"ring", "kept without that hole")
    areas.append(MapArea(eid, ring, tuple(kept)))


def _coordinates(osm: _Osm, projector: Projector | None, where: str
                 ) -> dict[str, tuple[float, float]]:
    xy = dict(osm.local)
    if osm.latlon:
        if projector is None:
            nid = next(iter(osm.latlon))
            raise InputError("node has lat/lon but no local_x/local_y: give the projection "
                             "with -o map_origin=LAT,LON or -o map_projector=map_projector_"
                             "info.yaml", file=where, field=f"node {nid}")
        ids = list(osm.latlon)
        ll = np.array([osm.latlon[i] for i in ids], np.float64)
        bad = np.flatnonzero((np.abs(ll[:, 0]) > 90.0) | (np.abs(ll[:, 1]) > 180.0))
        if bad.size:  # (NaN is a non-finite coordinate: the element's defect)
            lat, lon = ll[bad[0]]
            raise InputError(f"latitude {lat:g} / longitude {lon:g} is not a place on Earth "
                             f"(latitude within ±90°, longitude within ±180°)", file=where,
                             field=f"node {ids[bad[0]]}")
        x, y = projector.project(ll[:, 0], ll[:, 1])
        xy.update(zip(ids, zip(x.tolist(), y.tolist())))
    return xy


def _lanelet(rid: str, members, tags: dict[str, str], way, where: str) -> list[MapLane]:
    """The lane of one lanelet relation (and its reverse when ``one_way=no``)."""
    bounds = {}
    for role in ("left", "right"):
        refs = [ref for typ, ref, r in members if r == role and typ == "way"]
        if len(refs) != 1:
            raise InputError(f"a lanelet needs one '{role}' way member, found {len(refs)}",
                             file=where, field=f"relation {rid}")
        pts = way(refs[0], f"relation {rid}")
        try:
            bounds[role] = polyline_array(pts[:, 0], pts[:, 1], "x", "y", defect)
        except ElementDefect as exc:
            raise ElementDefect(f"{role} way {refs[0]}: {exc}") from None
    left, right = bounds["left"], bounds["right"]
    same = np.hypot(*(right[0] - left[0])) + np.hypot(*(right[-1] - left[-1]))
    flipped = np.hypot(*(right[-1] - left[0])) + np.hypot(*(right[0] - left[-1]))
    if flipped < same:
        right = right[::-1]
    inter = "turn_direction" in tags or INTERSECTION in tags
    lane = MapLane(rid, midline(left, right), left, right, inter)
    if tags.get("one_way", "yes") == "no":
        return [lane, MapLane(f"{rid}:reverse", lane.centerline[::-1].copy(), right[::-1].copy(),
                              left[::-1].copy(), inter)]
    return [lane]


def _multipolygon(rid: str, members, way, where: str
                  ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """The outer ring and holes (unchecked points) of a ``type=multipolygon`` area: outer
    ways chained end to end into one ring (each reversed as needed; at each end the first way
    in member order that starts or ends there; ways without nodes add nothing), inner ways
    each a hole. The ways' end points are indexed, so many ways chain in linear time."""
    what = f"relation {rid}"
    outer = [way(ref, what) for typ, ref, r in members if typ == "way" and r == "outer"]
    inner = [way(ref, what) for typ, ref, r in members if typ == "way" and r == "inner"]
    if not outer:
        raise InputError("a multipolygon needs 'outer' way members", file=where, field=what)
    outer = [w for w in outer if len(w)] or [np.zeros((0, 2))]
    at: dict[tuple[float, float], set[int]] = {}  # end point → unused ways ending there
    for i, w in enumerate(outer[1:], 1):
        for p in (w[0], w[-1]):
            at.setdefault((float(p[0]), float(p[1])), set()).add(i)
    pieces, end = [outer[0]], outer[0][-1] if len(outer[0]) else None
    for _ in range(len(outer) - 1):
        key = None if end is None else (float(end[0]), float(end[1]))
        k = min(at.get(key) or (), default=None)
        if k is None:
            raise InputError("the outer ways do not join end to end into one ring",
                             file=where, field=what)
        w = outer[k]
        for p in (w[0], w[-1]):
            at[(float(p[0]), float(p[1]))].discard(k)
        w = w if np.array_equal(w[0], end) else w[::-1]
        pieces.append(w[1:])
        end = w[-1]
    return np.concatenate(pieces), tuple(inner)
