"""The canonical ``map`` table: round trip, sharing by map_id, lazy parsing, and every bad row
an InputError naming file, row and field (docs/adapters.md, "The map table")."""

from __future__ import annotations

import dataclasses

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from data_adapters.canonical import CanonicalDataset, ClipMap, MapLane, map_geometry, write_dataset
from data_adapters.canonical.map_geometry import first_crossing, midline, resample
from data_adapters.errors import InputError
from tests.fixtures.canonical_data import check_error, make_clips, rewrite, set_value
from tests.fixtures.map_data import (
    area,
    assert_same_map,
    clips_with_maps,
    rect,
    small_map,
    straight_lane,
)


@pytest.fixture
def data(tmp_path):
    write_dataset(tmp_path, clips_with_maps())
    return tmp_path


def test_round_trip_and_one_object_per_map(data):
    t = pq.read_table(data / "map.parquet")
    assert t.num_rows == 6  # one map for two clips: written once (2 area rings + hole, 3 lanes)
    assert pq.read_table(data / "clips.parquet").column("map_id").to_pylist() == \
        ["town", "town", None]
    a, b, c = CanonicalDataset(data).iter_clips()
    assert_same_map(a.map, small_map())
    assert a.map is b.map and c.map is None
    assert a.map.areas[0].holes[0].shape == (4, 2)
    assert a.map.file == str(data / "map.parquet")
    again = CanonicalDataset(data).read_clip("b_novehicle")  # another dataset, same files
    assert again.map is a.map


def test_no_map_writes_no_table_and_no_column(tmp_path):
    write_dataset(tmp_path, make_clips())
    assert not (tmp_path / "map.parquet").exists()
    assert "map_id" not in pq.read_table(tmp_path / "clips.parquet").column_names
    assert all(c.map is None for c in CanonicalDataset(tmp_path).iter_clips())


def test_maps_are_parsed_lazily(data):
    rewrite(data, "map", lambda t: set_value(t, "polygon_x", 0, [0.0, float("nan"), 1.0, 0.0]))
    ds = CanonicalDataset(data)  # opening reads no map row
    assert ds.read_clip("c_empty").map is None  # a clip without a map parses none
    with pytest.raises(InputError) as exc:
        ds.read_clip("a_full")
    check_error(exc, data / "map.parquet", row=0, field="polygon_x")


def test_same_content_under_one_id_is_written_once_and_different_content_refused(tmp_path):
    a, b, c = make_clips()
    clips = [dataclasses.replace(a, map=small_map()), dataclasses.replace(b, map=small_map()), c]
    write_dataset(tmp_path / "ok", clips)
    assert pq.read_table(tmp_path / "ok" / "map.parquet").num_rows == 6
    other = ClipMap("town", areas=(area("road", 0.0, 0.0, 1.0, 1.0),))
    clips[1] = dataclasses.replace(b, map=other)
    with pytest.raises(ValueError, match="two different maps share map_id 'town'"):
        write_dataset(tmp_path / "bad", clips)


def _ring(t, row, xs, ys):
    return set_value(set_value(t, "polygon_x", row, xs), "polygon_y", row, ys)


BAD_ROWS = [  # (edit of the map table, row, field, message part)
    (lambda t: set_value(t, "polygon_y", 2, [-10.0, -10.0, 10.0]), 2, "polygon_y",
     "polygon_x has 4 values but polygon_y has 3"),
    (lambda t: set_value(t, "polygon_x", 2, [100.0, float("inf"), 120.0, 100.0]), 2,
     "polygon_x", "non-finite"),
    (lambda t: set_value(t, "polygon_x", 2, None), 2, "polygon_x", "missing"),
    (lambda t: _ring(t, 2, [100.0, 120.0], [0.0, 0.0]), 2, "polygon_x", "at least 3"),
    (lambda t: _ring(t, 2, [100.0, 120.0, 100.0], [0.0, 5.0, 0.0]), 2, "polygon_x",
     "at least 3 distinct vertices, got 2"),
    (lambda t: _ring(t, 2, [100.0, 120.0, 100.0, 120.0], [-10.0, 10.0, 10.0, -10.0]), 2,
     "polygon_x", "edges 0 and 2 cross at (110.000, 0.000)"),
    (lambda t: set_value(t, "ring", 0, 2), 0, "ring", "no outer ring"),
    (lambda t: set_value(t, "ring", 2, -1), 2, "ring", "ring must be 0"),
    (lambda t: set_value(t, "kind", 5, "crosswalk"), 5, "kind", "unknown kind 'crosswalk'"),
    (lambda t: set_value(t, "element_id", 4, "east"), 4, "element_id", "appears twice"),
    (lambda t: set_value(set_value(t, "centerline_x", 3, [0.0]), "centerline_y", 3, [1.0]), 3,
     "centerline_x", "at least 2 points"),
    (lambda t: set_value(t, "right_y", 4, [-1.0, 2.0]), 4, "right_y", "right_x has 5"),
    # beyond ±1e7 m (MAX_MAP_COORD_M): no map frame reaches that far, and squares overflow
    (lambda t: set_value(t, "polygon_x", 2, [100.0, 1e307, 120.0, 100.0]), 2, "polygon_x",
     "coordinate 1e+307 m at index 1 is beyond"),
    (lambda t: set_value(t, "centerline_y", 4, [1.75, 1.75, -2e7, 1.75, 1.75]), 4,
     "centerline_y", "coordinate -2e+07 m at index 2 is beyond"),
    # road's hole (row 1) moved out of road's outer ring: it would remove nothing
    (lambda t: _ring(t, 1, [140.0, 142.0, 142.0, 140.0], [-1.0, -1.0, 1.0, 1.0]), 1,
     "polygon_x", "hole 1 of drivable area 'road' is not inside its outer ring: vertex 0 "
     "(140.000, -1.000) lies outside ring 0"),
    # a twisted lane: the right boundary crosses over to the left side
    (lambda t: set_value(t, "right_y", 3, [-3.5, -3.5, -1.0, 2.0, 2.0]), 3, "left_x",
     "lane polygon"),
]


@pytest.mark.parametrize("edit,row,field,msg", BAD_ROWS)
def test_bad_rows_name_file_row_and_field(data, edit, row, field, msg):
    p = rewrite(data, "map", edit)
    with pytest.raises(InputError) as exc:
        list(CanonicalDataset(data).iter_clips())
    assert msg in check_error(exc, p, row=row, field=field)


def test_bounds_and_holes_at_their_limits_are_accepted(data):
    # exactly 1e7 m is in range; a hole touching its outer ring (closed sets) is inside
    rewrite(data, "map", lambda t: _ring(_ring(t, 2, [100.0, 1e7, 100.0], [-10.0, -10.0, 10.0]),
                                         1, [0.0, 2.0, 2.0, 0.0], [-1.0, -1.0, 1.0, 1.0]))
    m = CanonicalDataset(data).read_clip("a_full").map
    assert m.areas[1].outer[1, 0] == 1e7
    np.testing.assert_array_equal(m.areas[0].holes[0], rect(0.0, -1.0, 2.0, 1.0))


def test_null_ring_is_the_outer_ring(data):
    rewrite(data, "map", lambda t: set_value(t, "ring", 2, None))
    m = CanonicalDataset(data).read_clip("a_full").map
    np.testing.assert_array_equal(m.areas[1].outer, rect(100.0, -10.0, 120.0, 10.0))
    rewrite(data, "map", lambda t: set_value(t, "ring", 0, None))  # road's outer ring: still 0
    assert len(CanonicalDataset(data).read_clip("a_full").map.areas[0].holes) == 1


def test_repeated_closing_vertex_is_dropped(data):
    rewrite(data, "map", lambda t: _ring(t, 2, [100.0, 120.0, 120.0, 100.0, 100.0],
                                         [-10.0, -10.0, 10.0, 10.0, -10.0]))
    m = CanonicalDataset(data).read_clip("a_full").map
    np.testing.assert_array_equal(m.areas[1].outer, rect(100.0, -10.0, 120.0, 10.0))


def test_map_id_without_rows_and_rows_without_clip(data):
    p = rewrite(data, "clips", lambda t: set_value(t, "map_id", 1, "nowhere"))
    with pytest.raises(InputError) as exc:
        list(CanonicalDataset(data).iter_clips())
    assert "no rows" in check_error(exc, p, row=1, field="map_id")
    rewrite(data, "clips", lambda t: set_value(t, "map_id", 1, "town"))
    m = rewrite(data, "map", lambda t: set_value(t, "map_id", 5, "elsewhere"))
    with pytest.raises(InputError) as exc:
        list(CanonicalDataset(data).iter_clips())
    assert "no clip names" in check_error(exc, m, row=5, field="map_id")


def test_rows_of_a_map_must_be_together(tmp_path):
    a, b, c = make_clips()
    write_dataset(tmp_path, [dataclasses.replace(a, map=small_map("m1")),
                             dataclasses.replace(b, map=small_map("m2")), c])
    p = rewrite(tmp_path, "map", lambda t: set_value(t, "map_id", 1, "m2"))
    with pytest.raises(InputError) as exc:
        list(CanonicalDataset(tmp_path).iter_clips())
    assert "not together" in check_error(exc, p, row=2, field="map_id")


def _keyed_by_clip(t: pa.Table, clip: str) -> pa.Table:
    return t.drop_columns([c for c in ("map_id", "clip_id") if c in t.column_names]).add_column(0, "clip_id", pa.array([clip] * t.num_rows))


def test_table_keyed_by_clip_id(tmp_path):
    write_dataset(tmp_path, clips_with_maps())
    rewrite(tmp_path, "clips", lambda t: t.drop_columns(["map_id"]))
    rewrite(tmp_path, "map", lambda t: _keyed_by_clip(t, "b_novehicle"))
    a, b, c = CanonicalDataset(tmp_path).iter_clips()
    assert a.map is None and c.map is None  # no rows: no map
    assert b.map.map_id == "b_novehicle"
    assert_same_map(dataclasses.replace(b.map, map_id="town"), small_map())
    p = rewrite(tmp_path, "map", lambda t: _keyed_by_clip(t, "zz_unknown"))
    with pytest.raises(InputError) as exc:
        list(CanonicalDataset(tmp_path).iter_clips())
    assert "clips table does not list" in check_error(exc, p, row=0, field="clip_id")


def test_map_table_as_a_folder_of_parts(tmp_path):
    a, b, c = make_clips()
    write_dataset(tmp_path, [dataclasses.replace(a, map=small_map("m1")),
                             dataclasses.replace(b, map=small_map("m2")), c])
    t = pq.read_table(tmp_path / "map.parquet")
    (tmp_path / "map.parquet").unlink()
    (tmp_path / "map").mkdir()
    pq.write_table(t.slice(6), tmp_path / "map" / "part-0.parquet")  # m2 (sorts first by name)
    pq.write_table(t.slice(0, 6), tmp_path / "map" / "part-1.parquet")
    got = list(CanonicalDataset(tmp_path).iter_clips())
    assert [x.map.map_id for x in got[:2]] == ["m1", "m2"]
    assert got[1].map.file == str(tmp_path / "map" / "part-0.parquet")


def test_map_keyed_by_map_id_needs_the_clips_column(data):
    rewrite(data, "clips", lambda t: t.drop_columns(["map_id"]))
    with pytest.raises(InputError) as exc:
        CanonicalDataset(data)
    check_error(exc, data / "map.parquet", field="map_id")


# ------------------------------------------------------------------------------------------
# Geometry


def test_crossings_found_in_the_right_ring_among_many(monkeypatch):
    rng = np.random.default_rng(0)
    rings = [rect(x, y, x + 3.0, y + 40.0) for x, y in rng.uniform(0, 1000, (3000, 2))]
    assert first_crossing(rings) is None  # overlapping rings are not crossings
    rings[1234] = np.array([[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 2.0]]) + 500.0
    monkeypatch.setattr(map_geometry, "_PAIRS_PER_CHUNK", 97)  # many chunks
    k, e1, e2, p = first_crossing(rings)
    assert (k, e1, e2) == (1234, 0, 2)
    np.testing.assert_allclose(p, [501.0, 501.0])


def test_touching_is_not_crossing():
    # a lane that starts at a point (left and right boundaries share their first point)
    ln = MapLane("merge", np.zeros((2, 2)), np.array([[0.0, 0.0], [10.0, 2.0]]),
                 np.array([[0.0, 0.0], [10.0, -2.0]]))
    bow_touch = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 2.0],
                          [1.0, 1.0]])  # two triangles meeting at (1, 1)
    assert first_crossing([ln.polygon(), bow_touch]) is None


def test_midline_resamples_by_arc_length():
    left = np.array([[0.0, 1.0], [9.0, 1.0], [10.0, 1.0]])  # uneven points
    right = np.array([[0.0, -1.0], [10.0, -1.0]])
    c = midline(left, right, 11)
    np.testing.assert_allclose(c, np.stack([np.arange(11.0), np.zeros(11)], axis=1))
    r = resample(np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]), 3)  # length 7: 0, 3.5, 7
    np.testing.assert_allclose(r, [[0.0, 0.0], [3.0, 0.5], [3.0, 4.0]])


def test_lane_builder_is_left_of_travel():
    ln = straight_lane("n", (0.0, 0.0), np.pi / 2, 10.0, width=4.0)
    np.testing.assert_allclose(ln.left[0], [-2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ln.right[-1], [2.0, 10.0], atol=1e-12)


def test_first_outside_on_a_concave_ring_in_chunks(monkeypatch):
    # a U: x 0..3, y 0..3 without the notch x 1..2, y 1..3 (closed set: its edges are inside)
    u = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [2.0, 3.0], [2.0, 1.0], [1.0, 1.0],
                  [1.0, 3.0], [0.0, 3.0]])
    pts = np.array([[0.5, 2.5], [2.0, 2.0], [1.0, 1.0], [2.5, 0.5], [1.5, 2.0], [4.0, 0.0]])
    monkeypatch.setattr(map_geometry, "_PAIRS_PER_CHUNK", 8 * 8 * 2)  # two points a chunk
    assert map_geometry.first_outside(pts, u) == 4  # (1.5, 2) lies in the notch
    assert map_geometry.first_outside(pts[:4], u) is None  # inside, on edges, on a vertex
    assert map_geometry.first_outside(pts[5:], u) == 0


def _zigzag(n: int, diagonal: bool) -> np.ndarray:
    """A ring of n long edges across 1 km, 1 cm apart (along y, or along the diagonal), closed
    around the outside: every edge overlaps every other along x."""
    t = np.arange(n) * 0.01
    x = np.where(np.arange(n) % 2 == 0, 0.0, 1000.0)
    z = np.stack([x, t + (x if diagonal else 0.0)], axis=1)
    return np.concatenate([z, [[1001.0, z[-1, 1]], [1001.0, -1.0], [-1.0, -1.0]]])


def test_crossings_sweep_the_axis_with_fewer_pairs_and_refuse_too_many(monkeypatch):
    monkeypatch.setattr(map_geometry, "MAX_EDGE_PAIRS", 50_000)  # x would pair 2e8
    z = _zigzag(20_000, diagonal=False)
    assert first_crossing([z]) is None  # swept along y: a few pairs per edge
    z[101] = [1000.0, z[99, 1] - 0.005]  # edge 100 now runs back below edge 99 ...
    k, e1, e2, _ = first_crossing([z])  # ... and crosses edge 98 (0 → 1000 at 0.98 m)
    assert (k, e1, e2) == (0, 98, 100)
    with pytest.raises(InputError, match="pairs of map edges overlap") as exc:
        first_crossing([_zigzag(1000, diagonal=True)], "m.parquet")  # both axes pair all
    assert exc.value.file == "m.parquet"


def _shift_x(t: pa.Table, dx: float) -> pa.Table:
    for col in ("polygon_x", "centerline_x", "left_x", "right_x"):
        vals = [None if v is None else [x + dx for x in v] for v in t.column(col).to_pylist()]
        t = t.set_column(t.schema.get_field_index(col), col,
                         pa.array(vals, t.schema.field(col).type))
    return t


def test_map_table_in_another_frame_is_refused_naming_the_clip(data):
    # every vertex 1,000 km east: no ego pose comes near it (a map in another frame), as
    # -o map= and the Argoverse 2 reader refuse; the clip before the first using it reads
    m = rewrite(data, "map", lambda t: _shift_x(t, 1e6))
    ds = CanonicalDataset(data)
    with pytest.raises(InputError) as exc:
        list(ds.iter_clips())
    msg = check_error(exc, m, field="map_id")
    assert "clip 'a_full'" in msg and "does not overlap the ego poses" in msg
    assert ds.read_clip("c_empty").map is None  # a clip without a map is unaffected
    rewrite(data, "map", lambda t: _shift_x(t, -1e6))  # back: reads again
    assert all(c.map is not None for c in CanonicalDataset(data).iter_clips()
               if c.clip_id != "c_empty")


def test_map_id_beside_a_map_table_keyed_by_clip_id_or_without_a_table(data):
    rewrite(data, "map", lambda t: _keyed_by_clip(t, "b_novehicle"))
    with pytest.raises(InputError) as exc:
        list(CanonicalDataset(data).iter_clips())
    msg = check_error(exc, data / "clips.parquet", row=0, field="map_id")
    assert "the map table is keyed by clip_id" in msg and "no rows" not in msg
    (data / "map.parquet").unlink()
    with pytest.raises(InputError) as exc:
        list(CanonicalDataset(data).iter_clips())
    assert "the dataset has no map table" in check_error(exc, data / "clips.parquet", row=0,
                                                         field="map_id")
