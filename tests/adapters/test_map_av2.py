"""Argoverse 2 maps: the JSON reader on small files the tests write, and on the two real logs
in ``../shared/realdata/av2`` (skipped when absent): read with each log, in the poses' frame,
the expert's footprint inside the drivable area on every recorded pose, carried by convert."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest

from data_adapters.av2 import AV2Dataset
from data_adapters.av2_map import read_av2_map
from data_adapters.canonical import CanonicalDataset, write_dataset
from data_adapters.canonical.map_geometry import check_map_frame
from data_adapters.errors import InputError
from navsim_lite.cli import main
from tests.fixtures.canonical_data import make_clips
from tests.fixtures.map_data import AV2_LOGS, REALDATA, assert_same_map

needs_logs = pytest.mark.skipif(len(AV2_LOGS) < 2, reason=f"Argoverse 2 test logs not found "
                                                          f"under {REALDATA / 'av2'}")


def _pts(xy):
    return [{"x": x, "y": y, "z": 0.0} for x, y in xy]


def _doc():
    return {"drivable_areas": {"7": {"id": 7, "area_boundary": _pts(
                [(0, -5), (50, -5), (50, 5), (0, 5), (0, -5)])}},
            "lane_segments": {"11": {"id": 11, "is_intersection": False, "lane_type": "VEHICLE",
                                     "left_lane_boundary": _pts([(0, 2), (30, 2), (50, 2)]),
                                     "right_lane_boundary": _pts([(0, -2), (50, -2)])}},
            "pedestrian_crossings": {}}


def _write(tmp_path, doc, name="log_map_archive_x____PIT_city_1.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def test_json_map_reads_with_midline_centreline(tmp_path):
    m = read_av2_map(_write(tmp_path, _doc()))
    assert m.map_id == "log_map_archive_x____PIT_city_1"
    assert len(m.areas) == 1 and m.areas[0].outer.shape == (4, 2)  # closing vertex dropped
    ln = m.lanes[0]
    assert ln.element_id == "11" and not ln.is_intersection
    assert ln.centerline.shape == (50, 2)
    np.testing.assert_allclose(ln.centerline[:, 0], np.linspace(0, 50, 50))
    np.testing.assert_allclose(ln.centerline[:, 1], 0.0, atol=1e-12)
    np.testing.assert_array_equal(ln.left, [[0, 2], [30, 2], [50, 2]])


@pytest.mark.parametrize("edit,field,msg", [
    (lambda d: d["lane_segments"]["11"]["left_lane_boundary"][0].pop("y"),
     "lane_segments.11.left_lane_boundary", "numbers x and y"),
    (lambda d: d["drivable_areas"]["7"]["area_boundary"][0].update(x="1,5"),
     "drivable_areas.7.area_boundary", "numbers x and y"),
    (lambda d: d["lane_segments"]["11"].update(is_intersection="yes"),
     "lane_segments.11.is_intersection", "true or false"),
    (lambda d: d.update(lane_segments=[]), "lane_segments", "object of elements"),
    # a string that float() would read, a boolean, an int beyond float: not JSON numbers
    (lambda d: d["drivable_areas"]["7"]["area_boundary"][0].update(x="1.5"),
     "drivable_areas.7.area_boundary", "'1.5' is not a number"),
    (lambda d: d["lane_segments"]["11"]["right_lane_boundary"][1].update(y=True),
     "lane_segments.11.right_lane_boundary", "True is not a number"),
    (lambda d: d["lane_segments"]["11"]["left_lane_boundary"][0].update(x=10 ** 400),
     "lane_segments.11.left_lane_boundary", "int too large to convert to float"),
    # not a list (was "no list of points" and the element silently left out)
    (lambda d: d["drivable_areas"]["7"].update(area_boundary={"x": 0, "y": 0}),
     "drivable_areas.7.area_boundary", "must be a list of points, got dict"),
    (lambda d: d["lane_segments"]["11"].update(right_lane_boundary="0,0 50,0"),
     "lane_segments.11.right_lane_boundary", "must be a list of points, got str"),
])
def test_json_not_of_the_format_names_file_and_element(tmp_path, edit, field, msg):
    doc = _doc()
    edit(doc)
    p = _write(tmp_path, doc)
    with pytest.raises(InputError) as exc:
        read_av2_map(p)
    assert exc.value.file == str(p) and exc.value.field == field
    assert msg in str(exc.value)


@pytest.mark.parametrize("text,field,msg", [
    ('{"lane_segments": {"11": {}, "11": {}}}', "lane_segments.11", "'11' appears twice"),
    ('{"drivable_areas": {}, "drivable_areas": {}}', "drivable_areas",
     "'drivable_areas' appears twice"),
    ('{"drivable_areas": {"7": {"area_boundary": ' + "[" * 100_000 + "]" * 100_000 + "}}}",
     None, "nested too deeply"),
])
def test_json_that_would_lose_elements_or_recurse_is_an_error(tmp_path, text, field, msg):
    p = tmp_path / "log_map_archive_x.json"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        read_av2_map(p)
    assert exc.value.file == str(p) and exc.value.field == field
    assert msg in str(exc.value)


@pytest.mark.parametrize("edit,kind,why", [
    (lambda d: d["drivable_areas"]["7"]["area_boundary"][1].update(x=float("nan")),
     "drivable area(s) left out: 7", "non-finite coordinate nan at index 1"),
    (lambda d: d["drivable_areas"]["7"].update(area_boundary=_pts(
        [(0, 0), (1, 1), (1, 1), (0, 0)])), "drivable area(s) left out: 7", "3 distinct"),
    (lambda d: d["drivable_areas"]["7"].update(area_boundary=_pts(
        [(0, 0), (10, 10), (10, 0), (0, 10)])), "drivable area(s) left out: 7",
     "edges 0 and 2 cross at (5.000, 5.000)) and no repeated vertex"),
    (lambda d: d["drivable_areas"]["7"].pop("area_boundary"), "drivable area(s) left out: 7",
     "no list of points"),
    (lambda d: d["lane_segments"]["11"].update(right_lane_boundary=_pts([(0, -2)])),
     "lane segment(s) left out: 11", "right_lane_boundary: a lane polyline needs at least 2"),
    (lambda d: d["lane_segments"]["11"].pop("left_lane_boundary"),
     "lane segment(s) left out: 11", "left_lane_boundary: no list of points"),
    (lambda d: d["lane_segments"]["11"].update(left_lane_boundary=[]),
     "lane segment(s) left out: 11", "left_lane_boundary: no list of points"),
])
def test_element_with_a_defect_is_left_out_with_a_warning(tmp_path, edit, kind, why):
    doc = _doc()
    doc["lane_segments"]["12"] = {"left_lane_boundary": _pts([(0, 6), (50, 6)]),  # kept
                                  "right_lane_boundary": _pts([(0, 3), (50, 3)])}
    doc["drivable_areas"]["9"] = {"area_boundary": _pts([(0, 5), (50, 5), (50, 9)])}  # kept
    edit(doc)
    p = _write(tmp_path, doc)
    with pytest.warns(UserWarning) as rec:
        m = read_av2_map(p)
    assert len(rec) == 1
    text = str(rec[0].message)
    assert text.startswith(f"{p}: map elements with defects: 1 {kind} (") and why in text
    left_out = kind.rsplit(" ", 1)[1]
    assert left_out not in [a.element_id for a in m.areas] + [ln.element_id for ln in m.lanes]
    assert {"9", "12"} <= {a.element_id for a in m.areas} | {ln.element_id for ln in m.lanes}


def _bowtie_doc():
    """A bowtie lane (its boundaries cross at (25, 0)) and a square area with a zero-area
    spike (70, 5) → (70, -8) → (70, 5) poking through its south edge at (70, -5)."""
    doc = _doc()
    doc["lane_segments"]["12"] = {"id": 12, "left_lane_boundary": _pts([(0, 2), (50, -2)]),
                                  "right_lane_boundary": _pts([(0, -2), (50, 2)])}
    doc["drivable_areas"]["8"] = {"id": 8, "area_boundary": _pts(
        [(60, -5), (80, -5), (80, 5), (70, 5), (70, -8), (70, 5), (60, 5), (60, -5)])}
    return doc


def test_bowtie_lane_left_out_and_spiked_area_cleaned(tmp_path):
    p = _write(tmp_path, _bowtie_doc())
    with pytest.warns(UserWarning) as rec:
        m = read_av2_map(p)
    assert len(rec) == 1
    text = str(rec[0].message)
    assert text.startswith(f"{p}: map elements with defects: ")
    assert "1 drivable area(s) kept, cleaned: 8 (its ring crossed itself (edges 0 and 3 " \
           "cross at (70.000, -5.000))" in text
    assert "1 lane segment(s) left out: 12 (its polygon crosses itself: edges 0 and 2 cross " \
           "at (25.000, 0.000))" in text
    assert [ln.element_id for ln in m.lanes] == ["11"]
    assert [a.element_id for a in m.areas] == ["7", "8"]
    np.testing.assert_array_equal(m.areas[1].outer, [[60, -5], [80, -5], [80, 5], [70, 5],
                                                     [60, 5]])


def test_bowtie_map_converts_and_reads_back(tmp_path, capsys):
    # the canonical test clips drive near (100, -20): within 50 m of the map's bounding box
    write_dataset(tmp_path / "data", make_clips())
    p = _write(tmp_path, _bowtie_doc())
    assert main(["convert", str(tmp_path / "data"), "--out", str(tmp_path / "out"),
                 "-o", f"map={p}"]) == 0
    assert capsys.readouterr().err.count(f"warning: {p}: map elements with defects") == 1
    clips = list(CanonicalDataset(tmp_path / "out").iter_clips())
    got = clips[0].map
    assert [ln.element_id for ln in got.lanes] == ["11"]
    np.testing.assert_array_equal(got.areas[1].outer, [[60, -5], [80, -5], [80, 5], [70, 5],
                                                       [60, 5]])


def test_optional_fields_and_extra_keys(tmp_path):
    doc = _doc()
    lane = doc["lane_segments"]["11"]
    lane.pop("is_intersection")
    lane["left_lane_boundary"] = [{"x": p["x"], "y": p["y"]} for p in lane["left_lane_boundary"]]
    lane["a_key_of_a_later_release"] = {"any": [1, 2]}
    doc["lane_segments"]["13"] = {**lane, "is_intersection": None}
    doc["drivable_areas"]["7"]["area_boundary"][0]["extra"] = "ignored"
    del doc["pedestrian_crossings"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = read_av2_map(_write(tmp_path, doc))
    assert [(ln.element_id, ln.is_intersection) for ln in m.lanes] == [("11", False),
                                                                        ("13", False)]
    np.testing.assert_array_equal(m.areas[0].outer, [[0, -5], [50, -5], [50, 5], [0, 5]])


def test_empty_map_is_no_map_with_a_warning(tmp_path):
    p = _write(tmp_path, {"drivable_areas": {}, "lane_segments": {}})
    with pytest.warns(UserWarning, match="no map"):
        assert read_av2_map(p) is None
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(InputError, match="cannot read the map JSON") as exc:
        read_av2_map(tmp_path / "broken.json")
    assert exc.value.file == str(tmp_path / "broken.json")


def test_map_far_from_every_pose_is_another_frame(tmp_path):
    m = read_av2_map(_write(tmp_path, _doc()))
    check_map_frame(m, np.array([-60.0, 99.0]), np.array([0.0, 0.0]))  # 49 m off: overlaps
    with pytest.raises(InputError, match="map in another frame") as exc:
        check_map_frame(m, np.array([5000.0, -101.0]), np.array([0.0, 0.0]))
    assert exc.value.file == m.file


# ------------------------------------------------------------------------------------------
# The real logs


@needs_logs
def test_real_logs_read_their_maps_in_the_pose_frame():
    shapely = pytest.importorskip("shapely")
    ds = AV2Dataset(REALDATA / "av2")
    for clip in ds.iter_clips():
        m = clip.map
        assert m is not None and m.map_id.startswith(f"log_map_archive_{clip.clip_id}")
        assert len(m.areas) >= 5 and len(m.lanes) >= 150
        assert any(ln.is_intersection for ln in m.lanes)
        assert all(ln.centerline.shape == (50, 2) for ln in m.lanes)
        union = shapely.union_all([shapely.Polygon(a.outer, a.holes) for a in m.areas])
        v, e = clip.vehicle, clip.ego
        c, s = np.cos(e.yaw), np.sin(e.yaw)
        cx, cy = e.x + v.rear_axle_to_bbox_center * c, e.y + v.rear_axle_to_bbox_center * s
        for fl, fw in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            px = cx + fl * v.length / 2 * c - fw * v.width / 2 * s
            py = cy + fl * v.length / 2 * s + fw * v.width / 2 * c
            assert shapely.intersects_xy(union, px, py).all(), clip.clip_id
        # and the ego drives with its lanes: at most a few poses in no lane at all
        lanes = shapely.union_all([shapely.Polygon(ln.polygon()) for ln in m.lanes])
        assert shapely.intersects_xy(lanes, e.x, e.y).mean() > 0.95


@needs_logs
def test_shifted_map_is_an_error_naming_the_file(tmp_path):
    log = AV2_LOGS[0]
    dst = tmp_path / "val" / log.name
    (dst / "map").mkdir(parents=True)
    for f in log.glob("*.feather"):
        (dst / f.name).symlink_to(f)
    src_map = next((log / "map").glob("*.json"))
    doc = json.loads(src_map.read_text())
    for el in (*doc["drivable_areas"].values(), *doc["lane_segments"].values()):
        for key in ("area_boundary", "left_lane_boundary", "right_lane_boundary"):
            for p in el.get(key, []):
                p["x"] += 10_000.0  # a UTM-like offset the poses do not have
    (dst / "map" / src_map.name).write_text(json.dumps(doc))
    with pytest.raises(InputError, match="map in another frame") as exc:
        AV2Dataset(tmp_path).read_clip(log.name)
    assert exc.value.file == str(dst / "map" / src_map.name)
    shutil.rmtree(dst / "map")
    assert AV2Dataset(tmp_path).read_clip(log.name).map is None  # no map folder: no map


@needs_logs
def test_convert_carries_the_maps(tmp_path, capsys):
    assert main(["convert", str(REALDATA / "av2"), "--out", str(tmp_path / "c")]) == 0
    assert "maps: 2 of 2" in capsys.readouterr().err
    got = {c.clip_id: c.map for c in CanonicalDataset(tmp_path / "c").iter_clips()}
    for clip in AV2Dataset(REALDATA / "av2").iter_clips():
        assert_same_map(got[clip.clip_id], clip.map)


@needs_logs
def test_real_log_with_a_bowtie_lane_and_a_spiked_area_reads_and_converts(tmp_path, capsys):
    log = AV2_LOGS[0]
    dst = tmp_path / "val" / log.name
    (dst / "map").mkdir(parents=True)
    for f in log.glob("*.feather"):
        (dst / f.name).symlink_to(f)
    src_map = next((log / "map").glob("*.json"))
    doc = json.loads(src_map.read_text())
    ego = AV2Dataset(REALDATA / "av2").read_clip(log.name).ego
    bowtie = _bowtie_doc()  # its two bad elements, moved to the log's first pose
    for key, eid, new in (("lane_segments", "12", "bowtie"), ("drivable_areas", "8", "spiked")):
        el = bowtie[key][eid]
        for pts in (v for v in el.values() if isinstance(v, list)):
            for p in pts:
                p["x"] += float(ego.x[0])
                p["y"] += float(ego.y[0])
        doc[key][new] = el
    (dst / "map" / src_map.name).write_text(json.dumps(doc))
    with pytest.warns(UserWarning) as rec:
        m = AV2Dataset(tmp_path).read_clip(log.name).map
    assert len(rec) == 1
    text = str(rec[0].message)
    assert text.startswith(f"{dst / 'map' / src_map.name}: map elements with defects: 1 "
                           f"drivable area(s) kept, cleaned: spiked (")
    assert "1 lane segment(s) left out: bowtie (" in text
    assert len(m.lanes) == len(doc["lane_segments"]) - 1
    assert [a.element_id for a in m.areas][-1] == "spiked" and len(m.areas[-1].outer) == 5
    assert main(["convert", str(tmp_path), "--out", str(tmp_path / "c")]) == 0
    assert capsys.readouterr().err.count("map elements with defects") == 1
    assert_same_map(next(CanonicalDataset(tmp_path / "c").iter_clips()).map, m)
