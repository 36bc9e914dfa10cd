"""Lanelet2 / Autoware maps: a small map the test writes (two lanelets, an intersection area, a
crosswalk) read from local_x/local_y, from lat/lon with map_origin and with a projector yaml;
bad files; the map given to a source with -o map= (docs/adapters.md, "Lanelet2 / Autoware
maps")."""

from __future__ import annotations

import numpy as np
import pytest

from data_adapters.canonical import CanonicalDataset, write_dataset
from data_adapters.errors import InputError
from data_adapters.lanelet2 import read_lanelet2_map
from data_adapters.projection import mgrs_square, tm_inverse, utm, utm_zone
from data_adapters.sources import open_dataset
from navsim_lite.cli import main
from navsim_lite.run.files.inputs import input_files
from tests.fixtures.canonical_data import make_clips
from tests.fixtures.map_data import OSM_NODES, OSM_RELATIONS, OSM_WAYS, osm_text, write_small_osm


def test_small_map_from_local_coordinates(tmp_path):
    m = read_lanelet2_map(write_small_osm(tmp_path / "lanelet2_map.osm"))
    assert m.map_id == "lanelet2_map" and m.file == str(tmp_path / "lanelet2_map.osm")
    assert [ln.element_id for ln in m.lanes] == ["100", "101", "101:reverse"]  # no crosswalk
    assert [a.element_id for a in m.areas] == ["lanelet:100", "lanelet:101",
                                               "intersection_area:16"]
    east, inter, back = m.lanes
    assert not east.is_intersection and inter.is_intersection and back.is_intersection
    # direction = the left way's order; the right way 11 (stored 5 → 4) is turned to match
    np.testing.assert_array_equal(east.left, [[0.0, 1.75], [30.0, 1.75]])
    np.testing.assert_array_equal(east.right, [[0.0, -1.75], [30.0, -1.75]])
    assert east.centerline.shape == (50, 2)
    np.testing.assert_allclose(east.centerline, np.stack([np.linspace(0, 30, 50),
                                                          np.zeros(50)], axis=1), atol=1e-12)
    # one_way=no: the reverse lane runs west with the south bound on its left
    np.testing.assert_allclose(back.centerline[0], [60.0, 0.0])
    np.testing.assert_allclose(back.centerline[-1], [30.0, 0.0])
    np.testing.assert_array_equal(back.left, [[60.0, -1.75], [30.0, -1.75]])
    # drivable areas: each lanelet's polygon, and the intersection ring without its repeat
    np.testing.assert_array_equal(m.areas[0].outer, [[0.0, 1.75], [30.0, 1.75],
                                                     [30.0, -1.75], [0.0, -1.75]])
    np.testing.assert_array_equal(m.areas[2].outer, [[30.0, -5.0], [60.0, -5.0], [60.0, 5.0],
                                                     [30.0, 5.0]])


def test_latlon_with_map_origin_and_projector_files(tmp_path):
    lat0, lon0 = 35.6250, 139.7800  # an origin in Tokyo Bay (UTM 54N, MGRS square 54SUE)
    zone = utm_zone(lon0)
    e0, n0 = utm(lat0, lon0, zone, False)

    def to_latlon(x, y):  # local metres = UTM relative to the origin
        return tm_inverse((e0 + x - 500_000.0) / 0.9996, (n0 + y) / 0.9996, 6.0 * zone - 183)

    osm = write_small_osm(tmp_path / "ll.osm", latlon=to_latlon)
    with pytest.raises(InputError, match="map_origin") as exc:
        read_lanelet2_map(osm)  # lat/lon only and no projection
    assert exc.value.file == str(osm) and exc.value.field == "node 1"
    ds_opts = {"map": str(osm), "map_origin": f"{lat0},{lon0}"}
    from data_adapters.map_option import load_map
    m, _ = load_map(ds_opts)
    np.testing.assert_allclose(m.lanes[0].left, [[0.0, 1.75], [30.0, 1.75]], atol=1e-6)
    # the same nodes with MGRS: x, y within the 100 km square 54SUE
    _, _, es, ns = mgrs_square("54SUE")
    proj = tmp_path / "map_projector_info.yaml"
    proj.write_text("projector_type: MGRS\nvertical_datum: WGS84\nmgrs_grid: 54SUE\n")
    m2, files = load_map({"map": str(osm), "map_projector": str(proj)})
    assert files == [osm, proj]
    np.testing.assert_allclose(m2.lanes[0].left, [[e0 - es, n0 - ns + 1.75],
                                                  [e0 - es + 30.0, n0 - ns + 1.75]], atol=1e-6)


def _bad(tmp_path, **edits):
    return write_small_osm(tmp_path / "bad.osm", **edits)


BAD = [
    (lambda: {"relations": {**OSM_RELATIONS, 100: ({"left": 10}, OSM_RELATIONS[100][1])}},
     "relation 100", "one 'right' way"),
    (lambda: {"relations": {**OSM_RELATIONS, 100: ({"left": 10, "right": 99},
                                                   OSM_RELATIONS[100][1])}},
     "relation 100", "way 99 is not in the file"),
    (lambda: {"ways": {**OSM_WAYS, 10: ([1, 77], {})}}, "relation 100", "node 77"),
]


def _text_edit(tmp_path, old: str, new: str):
    p = write_small_osm(tmp_path / "bad.osm")
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new, 1))
    return p


NODE_1 = '<node id="1" lat="" lon=""><tag k="local_x" v="0.0"/><tag k="local_y" v="1.75"/>'
BAD_TEXT = [  # (text replaced, replacement, field, message part)
    # a repeated id would silently replace the first element
    ("</osm>", '<node id="1" lat="" lon=""><tag k="local_x" v="500.0"/><tag k="local_y" '
     'v="9.0"/></node></osm>', "node 1", "node id 1 appears twice"),
    ("</osm>", '<way id="10"><nd ref="4"/><nd ref="6"/></way></osm>', "way 10",
     "way id 10 appears twice"),
    ("</osm>", '<relation id="100"><tag k="type" v="lanelet"/></relation></osm>',
     "relation 100", "relation id 100 appears twice"),
    # a node that is in the file but has no coordinates is not "not in the file"
    (NODE_1, '<node id="1">', "relation 100",
     "way 10 names node 1, which has no coordinates"),
]


@pytest.mark.parametrize("old,new,field,msg", BAD_TEXT)
def test_repeated_ids_and_nodes_without_coordinates(tmp_path, old, new, field, msg):
    p = _text_edit(tmp_path, old, new)
    with pytest.raises(InputError) as exc:
        read_lanelet2_map(p)
    assert exc.value.file == str(p) and exc.value.field == field, str(exc.value)
    assert msg in str(exc.value)


@pytest.mark.parametrize("lat,lon", [(100.5, 139.78), (35.6, 1e308), (-91.0, 0.0)])
def test_latlon_off_the_earth_is_an_error_naming_the_node(tmp_path, lat, lon):
    from data_adapters.projection import origin_projector

    p = write_small_osm(tmp_path / "ll.osm", latlon=lambda x, y: (35.6 + y / 1e5,
                                                                   139.78 + x / 1e5))
    text = p.read_text()
    head, rest = text.split('<node id="4" ', 1)
    rest = rest.split(">", 1)[1]
    p.write_text(f'{head}<node id="4" lat="{lat!r}" lon="{lon!r}">{rest}')
    with pytest.raises(InputError) as exc:
        read_lanelet2_map(p, origin_projector(35.6, 139.78))
    assert exc.value.file == str(p) and exc.value.field == "node 4"
    assert "is not a place on Earth" in str(exc.value)


@pytest.mark.parametrize("edit,field,msg", BAD)
def test_bad_maps_name_file_and_element(tmp_path, edit, field, msg):
    p = _bad(tmp_path, **edit())
    with pytest.raises(InputError) as exc:
        read_lanelet2_map(p)
    assert exc.value.file == str(p) and exc.value.field == field, str(exc.value)
    assert msg in str(exc.value)


DEFECTS = [  # (edit, what the warning says, lanes left, areas left)
    (lambda: {"ways": {**OSM_WAYS, 10: ([1], {})}},
     "1 drivable area(s) left out: lanelet:100 (left way 10: a lane polyline needs at least 2 "
     "points, got 1). 1 lane segment(s) left out: 100 (left way 10",
     ["101", "101:reverse"], ["lanelet:101", "intersection_area:16"]),
    (lambda: {"nodes": {**OSM_NODES, 1: (float("nan"), 1.75)}},
     "lanelet:100 (left way 10: non-finite coordinate nan at index 0)",
     ["101", "101:reverse"], ["lanelet:101", "intersection_area:16"]),
    # the left bound crosses the right one: edge 0, (0, 1.75) → (15, -4), meets y = -1.75 at
    # x = 15 · 3.5 / 5.75 = 9.130
    (lambda: {"nodes": {**OSM_NODES, 30: (15.0, -4.0)}, "ways": {**OSM_WAYS, 10: ([1, 30, 2], {})}},
     "1 drivable area(s) left out: lanelet:100 (its ring crosses itself (edges 0 and 3 cross "
     "at (9.130, -1.750)) and no repeated vertex or zero-area spike explains it). 1 lane "
     "segment(s) left out: 100 (its polygon crosses itself: edges 0 and 3",
     ["101", "101:reverse"], ["lanelet:101", "intersection_area:16"]),
    (lambda: {"ways": {**OSM_WAYS, 16: ([7, 8, 7], {"type": "intersection_area"})}},
     "1 drivable area(s) left out: intersection_area:16 (a polygon ring needs at least 3 "
     "distinct vertices, got 2)", ["100", "101", "101:reverse"], ["lanelet:100", "lanelet:101"]),
]


@pytest.mark.parametrize("edit,says,lanes,areas", DEFECTS)
def test_elements_with_defects_are_left_out_with_one_warning(tmp_path, edit, says, lanes,
                                                             areas):
    p = _bad(tmp_path, **edit())
    with pytest.warns(UserWarning) as rec:
        m = read_lanelet2_map(p)
    assert len(rec) == 1 and str(rec[0].message).startswith(f"{p}: map elements with defects")
    assert says in str(rec[0].message)
    assert [ln.element_id for ln in m.lanes] == lanes
    assert [a.element_id for a in m.areas] == areas


def test_spiked_intersection_area_is_cleaned_and_converts(tmp_path, capsys):
    # a zero-area spike (45, 5) → (45, -9) → (45, 5) through the area's south edge at y = -5
    nodes = {**OSM_NODES, 25: (45.0, -9.0), 26: (45.0, 5.0)}
    ways = {**OSM_WAYS, 16: ([7, 8, 9, 26, 25, 26, 20, 7], {"type": "intersection_area"})}
    osm = _bad(tmp_path, nodes=nodes, ways=ways)
    with pytest.warns(UserWarning) as rec:
        m = read_lanelet2_map(osm)
    assert len(rec) == 1
    assert "1 drivable area(s) kept, cleaned: intersection_area:16 (its ring crossed itself " \
           "(edges 0 and 3 cross at (45.000, -5.000))" in str(rec[0].message)
    want = [[30.0, -5.0], [60.0, -5.0], [60.0, 5.0], [45.0, 5.0], [30.0, 5.0]]
    np.testing.assert_array_equal(m.areas[2].outer, want)
    write_dataset(tmp_path / "data", make_clips())
    assert main(["convert", str(tmp_path / "data"), "--out", str(tmp_path / "out"),
                 "-o", f"map={osm}"]) == 0
    assert capsys.readouterr().err.count("map elements with defects") == 1
    back = next(CanonicalDataset(tmp_path / "out").iter_clips()).map
    np.testing.assert_array_equal(back.areas[2].outer, want)


def test_unreadable_and_empty_maps(tmp_path):
    p = tmp_path / "broken.osm"
    p.write_text('<osm><node id="1" lat="1" lon="2"></osm>')
    with pytest.raises(InputError, match="not a readable OSM XML file") as exc:
        read_lanelet2_map(p)
    assert exc.value.file == str(p)
    p.write_text('<osm><node id="1" lat="" lon=""><tag k="local_x" v="abc"/>'
                 '<tag k="local_y" v="1"/></node></osm>')
    with pytest.raises(InputError, match="not a number"):
        read_lanelet2_map(p)
    only_crosswalk = {102: OSM_RELATIONS[102]}
    ways = {k: v for k, v in OSM_WAYS.items() if k != 16}
    with pytest.warns(UserWarning, match="no map"):
        assert read_lanelet2_map(_bad(tmp_path, relations=only_crosswalk, ways=ways)) is None


def test_map_option_on_a_canonical_dataset(tmp_path):
    # the canonical test clips drive near (100, -20): a map over x 0..60, y -5..5 overlaps
    # (within 50 m of its bounding box); one moved 1 km away does not
    write_dataset(tmp_path / "data", make_clips())
    osm = write_small_osm(tmp_path / "lanelet2_map.osm")
    plain = open_dataset(tmp_path / "data")
    ds = open_dataset(tmp_path / "data", map=str(osm))
    clips = list(ds.iter_clips())
    assert all(c.map is clips[0].map for c in clips) and clips[0].map.map_id == "lanelet2_map"
    assert ds.read_clip("c_empty").map is clips[0].map
    assert ds.fingerprint() != plain.fingerprint()
    assert osm in input_files(ds, tmp_path / "data")
    assert len(ds) == 3 and ds.clip_ids == plain.clip_ids  # the rest is the reader's
    far = {k: (x + 1000.0, y) for k, (x, y) in OSM_NODES.items()}
    write_small_osm(osm, nodes=far)
    with pytest.raises(InputError, match="map in another frame") as exc:
        next(open_dataset(tmp_path / "data", map=str(osm)).iter_clips())
    assert exc.value.file == str(osm)
    with pytest.raises(InputError, match="without map=PATH"):
        open_dataset(tmp_path / "data", map_origin="35,139")


def test_convert_writes_the_map_table(tmp_path, capsys):
    write_dataset(tmp_path / "data", make_clips())
    osm = write_small_osm(tmp_path / "lanelet2_map.osm")
    assert main(["convert", str(tmp_path / "data"), "--out", str(tmp_path / "out"),
                 "-o", f"map={osm}"]) == 0
    assert "map: " in capsys.readouterr().err
    clips = list(CanonicalDataset(tmp_path / "out").iter_clips())
    assert all(c.map is clips[0].map for c in clips)
    assert [ln.element_id for ln in clips[0].map.lanes] == ["100", "101", "101:reverse"]


def test_doctor_says_whether_clips_have_maps(tmp_path, capsys):
    write_dataset(tmp_path / "data", make_clips())
    osm = write_small_osm(tmp_path / "lanelet2_map.osm")
    main(["doctor", "--data", str(tmp_path / "data"), "--skip-self-test"])
    assert "clips with a map: 0 of 3" in capsys.readouterr().out
    main(["doctor", "--data", str(tmp_path / "data"), "--skip-self-test", "-o", f"map={osm}"])
    assert "clips with a map: 3 of 3" in capsys.readouterr().out


def test_multipolygon_intersection_area_with_a_hole(tmp_path):
    # outer ring from two ways (the second stored backwards), one inner way: a 2 × 2 m island
    nodes = {**OSM_NODES, 40: (70.0, -5.0), 41: (90.0, -5.0), 42: (90.0, 5.0), 43: (70.0, 5.0),
             44: (79.0, -1.0), 45: (81.0, -1.0), 46: (81.0, 1.0), 47: (79.0, 1.0)}
    ways = {**OSM_WAYS, 30: ([40, 41, 42], {}), 31: ([40, 43, 42], {}),
            32: ([44, 45, 46, 47, 44], {})}
    rel = {**OSM_RELATIONS, 200: ({"outer": 30, "inner": 32},
                                  {"type": "multipolygon", "subtype": "intersection_area"})}
    text = write_small_osm(tmp_path / "mp.osm", nodes=nodes, ways=ways,
                           relations=rel).read_text()
    # a second outer member (the fixture writes one way per role)
    text = text.replace('<member type="way" role="inner" ref="32"/>',
                        '<member type="way" role="outer" ref="31"/>'
                        '<member type="way" role="inner" ref="32"/>')
    (tmp_path / "mp.osm").write_text(text)
    m = read_lanelet2_map(tmp_path / "mp.osm")
    a = next(a for a in m.areas if a.element_id == "intersection_area:200")
    np.testing.assert_array_equal(a.outer, [[70.0, -5.0], [90.0, -5.0], [90.0, 5.0],
                                            [70.0, 5.0]])
    np.testing.assert_array_equal(a.holes[0], [[79.0, -1.0], [81.0, -1.0], [81.0, 1.0],
                                               [79.0, 1.0]])
    text = text.replace('<member type="way" role="outer" ref="31"/>', "")
    (tmp_path / "mp.osm").write_text(text.replace('ref="30"/>', 'ref="30"/><member type="way" '
                                                  'role="outer" ref="32"/>'))
    with pytest.raises(InputError, match="do not join") as exc:
        read_lanelet2_map(tmp_path / "mp.osm")
    assert exc.value.field == "relation 200"


def test_map_option_on_mcap_files(tmp_path, capsys):
    pytest.importorskip("mcap")
    write_dataset(tmp_path / "data", make_clips())
    osm = write_small_osm(tmp_path / "lanelet2_map.osm")
    assert main(["convert", str(tmp_path / "data"), "--to", "mcap", "--out",
                 str(tmp_path / "logs"), "-o", f"map={osm}"]) == 0
    assert "MCAP files carry no map" in capsys.readouterr().err
    ds = open_dataset(tmp_path / "logs", map=str(osm))
    clips = list(ds.iter_clips())
    assert len(clips) == 3 and all(c.map is clips[0].map for c in clips)
    assert osm in input_files(ds, tmp_path / "logs")


def test_multipolygon_hole_with_a_defect_is_dropped_and_the_area_kept(tmp_path):
    nodes = {**OSM_NODES, 40: (70.0, -5.0), 41: (90.0, -5.0), 42: (90.0, 5.0), 43: (70.0, 5.0),
             44: (79.0, -1.0), 45: (81.0, -1.0)}
    ways = {**OSM_WAYS, 30: ([40, 41, 42, 43, 40], {}), 32: ([44, 45, 44], {})}
    rel = {**OSM_RELATIONS, 200: ({"outer": 30, "inner": 32},
                                  {"type": "multipolygon", "subtype": "intersection_area"})}
    p = write_small_osm(tmp_path / "mp.osm", nodes=nodes, ways=ways, relations=rel)
    with pytest.warns(UserWarning) as rec:
        m = read_lanelet2_map(p)
    assert len(rec) == 1
    assert "1 drivable area(s) kept without that hole: intersection_area:200 (hole 1: a " \
           "polygon ring needs at least 3 distinct vertices, got 2)" in str(rec[0].message)
    a = next(a for a in m.areas if a.element_id == "intersection_area:200")
    assert a.holes == () and a.outer.shape == (4, 2)


def test_hole_outside_its_area_and_far_nodes_are_defects(tmp_path):
    # the inner way lies east of the outer ring: it would remove nothing, so it is dropped
    nodes = {**OSM_NODES, 40: (70.0, -5.0), 41: (90.0, -5.0), 42: (90.0, 5.0), 43: (70.0, 5.0),
             44: (99.0, -1.0), 45: (101.0, -1.0), 46: (101.0, 1.0), 47: (99.0, 1.0),
             1: (1e307, 1.75)}  # lanelet 100's left way starts 1e307 m away: beyond ±1e7 m
    ways = {**OSM_WAYS, 30: ([40, 41, 42, 43, 40], {}), 32: ([44, 45, 46, 47, 44], {})}
    rel = {**OSM_RELATIONS, 200: ({"outer": 30, "inner": 32},
                                  {"type": "multipolygon", "subtype": "intersection_area"})}
    p = write_small_osm(tmp_path / "mp.osm", nodes=nodes, ways=ways, relations=rel)
    with pytest.warns(UserWarning) as rec:
        m = read_lanelet2_map(p)
    msg = str(rec[-1].message)
    assert "intersection_area:200 (hole 1: vertex 0 lies outside the outer ring)" in msg
    assert "100 (left way 10: coordinate 1e+307 m at index 0 is beyond" in msg
    a = next(a for a in m.areas if a.element_id == "intersection_area:200")
    assert a.holes == ()
    assert [ln.element_id for ln in m.lanes] == ["101", "101:reverse"]


def test_empty_repeated_and_boolean_map_options_are_errors(tmp_path, capsys):
    from data_adapters.map_option import load_map
    from data_adapters.projection import parse_origin
    from data_adapters.sources import parse_options

    osm = write_small_osm(tmp_path / "lanelet2_map.osm")
    for opts, field in (({"map": ""}, "map"), ({"map": str(osm), "map_projector": " "},
                                                "map_projector")):
        with pytest.raises(InputError, match="is empty: give the file") as exc:
            load_map(opts)  # "" is the current directory, not a file the user named
        assert exc.value.field == field
    with pytest.raises(InputError, match="map_origin must be LAT,LON"):
        parse_origin([True, False])  # -o map_origin=[true,false] is not (1°, 0°)
    with pytest.raises(InputError, match="reader option 'map' is given twice"):
        parse_options([f"map={osm}", "map=other.osm"])  # the last would win without a word
    write_dataset(tmp_path / "data", make_clips())
    assert main(["doctor", "--data", str(tmp_path / "data"), "--skip-self-test", "-o",
                 f"map={osm}", "-o", f"map={osm}"]) == 2
    err = capsys.readouterr().err
    assert "reader option 'map' is given twice" in err and "Traceback" not in err


def test_elements_outside_the_map_do_not_accumulate(tmp_path):
    """A wide file of elements the reader does not use (200,000 ``<x/>``, 800 kB) is read in
    bounded memory: each finished child of the root is dropped (it held ~16 MB, 20× the
    file)."""
    import tracemalloc

    p = tmp_path / "junk.osm"
    text = write_small_osm(tmp_path / "small.osm").read_text()
    p.write_text(text.replace("</osm>", "<x/>" * 200_000 + "</osm>"))
    tracemalloc.start()
    try:
        m = read_lanelet2_map(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert [ln.element_id for ln in m.lanes] == ["100", "101", "101:reverse"]
    assert peak < 4e6, peak


@pytest.mark.parametrize("extra,field", [
    # relation "101:reverse" beside the reverse lane of one_way=no lanelet 101
    ('<relation id="101:reverse"><member type="way" role="left" ref="12"/><member type="way" '
     'role="right" ref="13"/><tag k="type" v="lanelet"/></relation>', "101:reverse"),
    # a multipolygon relation 16 beside the intersection-area way 16 (separate id spaces)
    ('<relation id="16"><member type="way" role="outer" ref="16"/><tag k="type" '
     'v="multipolygon"/><tag k="subtype" v="intersection_area"/></relation>',
     "intersection_area:16"),
])
def test_element_ids_that_collide_are_an_error(tmp_path, extra, field):
    p = _text_edit(tmp_path, "</osm>", extra + "</osm>")
    with pytest.raises(InputError, match="get the element id") as exc:
        read_lanelet2_map(p)
    assert exc.value.file == str(p) and exc.value.field == field


def _chained_area(tmp_path, n: int, empty_way: bool = False):
    """An intersection area over x 0..n, y 0..1 whose outer ring is n + 1 ways given out of
    order (the bottom edge in n one-metre ways, every other one stored backwards, then the
    top): it chains to the rectangle's 2n + 2 vertices."""
    nodes = {**OSM_NODES, **{1000 + i: (float(i), 0.0) for i in range(n + 1)},
             **{9000000 + i: (float(i), 1.0) for i in (0, n)}}
    ways = dict(OSM_WAYS)
    order = np.random.default_rng(0).permutation(n)
    for k, i in enumerate(order):
        a, b = 1000 + int(i), 1001 + int(i)
        ways[50000 + k] = ([a, b] if i % 2 else [b, a], {})
    ways[49999] = ([1000 + n, 9000000 + n, 9000000, 1000], {})
    if empty_way:
        ways[49998] = ([], {})
    text = osm_text(nodes, ways, {})
    members = "".join(f'<member type="way" role="outer" ref="{w}"/>'
                      for w in [49999, *range(50000, 50000 + n)] + ([49998] if empty_way else []))
    p = tmp_path / "chain.osm"
    p.write_text(text.replace("</osm>", f'<relation id="300">{members}<tag k="type" '
                              f'v="multipolygon"/><tag k="subtype" v="intersection_area"/>'
                              f'</relation></osm>'))
    return p


def test_many_outer_ways_chain_in_linear_time(tmp_path):
    import time

    n = 5000  # pairing each way by a scan of the rest took over a minute
    p = _chained_area(tmp_path, n)
    t = time.perf_counter()
    m = read_lanelet2_map(p)
    took = time.perf_counter() - t
    a = next(a for a in m.areas if a.element_id == "intersection_area:300")
    assert a.outer.shape == (n + 3, 2)  # 2 top corners + n + 1 bottom points
    np.testing.assert_array_equal(a.outer[:3], [[n, 0.0], [n, 1.0], [0.0, 1.0]])
    np.testing.assert_array_equal(a.outer[3:, 0], np.arange(n + 0.0))
    assert took < 10.0, took


def test_an_outer_way_without_nodes_adds_nothing(tmp_path):
    m = read_lanelet2_map(_chained_area(tmp_path, 3, empty_way=True))
    a = next(a for a in m.areas if a.element_id == "intersection_area:300")
    np.testing.assert_array_equal(a.outer, [[3.0, 0.0], [3.0, 1.0], [0.0, 1.0], [0.0, 0.0],
                                            [1.0, 0.0], [2.0, 0.0]])
