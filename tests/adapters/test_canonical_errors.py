"""Canonical dataset validation errors (docs/adapters.md#0-the-canonical-dataset).

Bad inputs are made by writing a good dataset with ``write_dataset`` and rewriting one table with
pyarrow. Every validation error must be an ``InputError`` whose message names the file and, where
it applies, the (0-based, within its file) row and the field.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from data_adapters.canonical import CanonicalDataset, write_dataset
from data_adapters.errors import InputError
from tests.fixtures.canonical_data import (
    check_error,
    load_all,
    make_clips,
    rewrite,
    rows_of,
    set_value,
)


@pytest.fixture
def good(tmp_path) -> Path:
    root = tmp_path / "data"
    assert write_dataset(root, make_clips()) == 3
    return root




# --------------------------------------------------------------------------------------------
# Validation errors


def test_missing_dataset_dir(tmp_path):
    with pytest.raises(InputError) as exc:
        CanonicalDataset(tmp_path / "nope")
    check_error(exc, tmp_path / "nope")


@pytest.mark.parametrize("name", ["clips", "vehicle", "ego_poses", "obstacles"])
def test_missing_table(good, name):
    (good / f"{name}.parquet").unlink()
    with pytest.raises(InputError) as exc:
        load_all(good)
    msg = check_error(exc, good)
    assert f"'{name}'" in msg


@pytest.mark.parametrize("name,col", [("clips", "source"), ("vehicle", "wheelbase"),
                                      ("ego_poses", "yaw"), ("obstacles", "track_id"),
                                      ("obstacles", "width")])
def test_missing_column(good, name, col):
    p = rewrite(good, name, lambda t: t.drop_columns([col]))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, field=col)


@pytest.mark.parametrize("name,col,typ", [
    ("obstacles", "x", pa.string()),
    ("ego_poses", "x", pa.string()),
    ("ego_poses", "t_us", pa.float64()),
    ("clips", "label_t_min_us", pa.float64()),
    ("vehicle", "length", pa.string()),
])
def test_wrong_dtype(good, name, col, typ):
    def fn(t):
        i = t.schema.get_field_index(col)
        return t.set_column(i, col, pc.cast(t.column(col), typ))
    p = rewrite(good, name, fn)
    with pytest.raises(InputError) as exc:
        load_all(good)
    msg = check_error(exc, p, field=col)
    assert str(typ) in msg


def test_ego_time_not_increasing(good):
    t = pq.read_table(good / "ego_poses.parquet")
    rows = rows_of(t, "c_empty")
    r = rows[2]
    prev = t.column("t_us")[r - 1].as_py()
    p = rewrite(good, "ego_poses", lambda t: set_value(t, "t_us", r, prev - 50_000))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, row=r, field="t_us")


def test_ego_duplicate_time(good):
    t = pq.read_table(good / "ego_poses.parquet")
    r = rows_of(t, "b_novehicle")[1]
    prev = t.column("t_us")[r - 1].as_py()
    p = rewrite(good, "ego_poses", lambda t: set_value(t, "t_us", r, prev))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, row=r, field="t_us")


def _track_rows(t: pa.Table, track: str) -> list[int]:
    return [i for i, tr in enumerate(t.column("track_id").to_pylist()) if tr == track]


def test_obstacle_duplicate_time_within_track(good):
    t = pq.read_table(good / "obstacles.parquet")
    rows = _track_rows(t, "car_1")
    r = rows[3]
    prev = t.column("t_us")[rows[2]].as_py()
    p = rewrite(good, "obstacles", lambda t: set_value(t, "t_us", r, prev))
    with pytest.raises(InputError) as exc:
        load_all(good)
    msg = check_error(exc, p, field="t_us")
    assert exc.value.row in (rows[2], rows[3]), msg
    assert "car_1" in msg


def test_obstacle_time_decreasing_within_track(good):
    """A track whose rows go back in time (file order) is rejected, not silently re-sorted."""
    t = pq.read_table(good / "obstacles.parquet")
    rows = _track_rows(t, "car_1")
    i, j = rows[1], rows[3]
    ti, tj = t.column("t_us")[i].as_py(), t.column("t_us")[j].as_py()

    def swap(t):
        return set_value(set_value(t, "t_us", i, tj), "t_us", j, ti)
    p = rewrite(good, "obstacles", swap)
    with pytest.raises(InputError) as exc:
        load_all(good)
    msg = check_error(exc, p, field="t_us")
    assert exc.value.row is not None and i <= exc.value.row <= j, msg


@pytest.mark.parametrize("col,value", [("length", 0.0), ("width", -1.0), ("length", np.nan)])
def test_nonpositive_box_size(good, col, value):
    r = 4
    p = rewrite(good, "obstacles", lambda t: set_value(t, col, r, value))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, row=r, field=col)


@pytest.mark.parametrize("ghost", ["0_before_all", "a_ghost", "zz_after_all"])
def test_unknown_clip_in_obstacles(good, ghost):
    t = pq.read_table(good / "obstacles.parquet")
    n = t.num_rows

    def fn(t):
        extra = t.slice(0, 2)
        extra = extra.set_column(0, "clip_id", pa.array([ghost] * 2, pa.string()))
        tbl = pa.concat_tables([t, extra])
        return tbl.take(pc.sort_indices(tbl, [("clip_id", "ascending"), ("t_us", "ascending")]))
    p = rewrite(good, "obstacles", fn)
    want_row = {"0_before_all": 0, "a_ghost": n, "zz_after_all": n}[ghost]
    with pytest.raises(InputError) as exc:
        load_all(good)
    msg = check_error(exc, p, row=want_row, field="clip_id")
    assert ghost in msg


def test_unknown_clip_in_vehicle(good):
    p = rewrite(good, "vehicle", lambda t: set_value(t, "clip_id", 1, "bz_unknown"))
    with pytest.raises(InputError) as exc:
        load_all(good)
    msg = check_error(exc, p, row=1, field="clip_id")
    assert "bz_unknown" in msg


def test_unsorted_clips(good):
    p = rewrite(good, "clips", lambda t: t.take([0, 2, 1]))
    with pytest.raises(InputError) as exc:
        CanonicalDataset(good)
    check_error(exc, p, row=2, field="clip_id")


def test_duplicate_clip(good):
    p = rewrite(good, "clips", lambda t: t.take([0, 1, 1, 2]))
    with pytest.raises(InputError) as exc:
        CanonicalDataset(good)
    check_error(exc, p, row=2, field="clip_id")


def test_table_rows_not_grouped_by_clip(good):
    t = pq.read_table(good / "ego_poses.parquet")
    a, b, c = (rows_of(t, x) for x in ("a_full", "b_novehicle", "c_empty"))
    order = a[:3] + b + a[3:] + c  # clip a's rows split around clip b's
    p = rewrite(good, "ego_poses", lambda t: t.take(order))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, row=len(a[:3] + b), field="clip_id")


def test_table_rows_not_grouped_by_clip_message(good):
    """The message must say the rows are out of order, not that a listed clip is unknown."""
    t = pq.read_table(good / "ego_poses.parquet")
    a, b, c = (rows_of(t, x) for x in ("a_full", "b_novehicle", "c_empty"))
    rewrite(good, "ego_poses", lambda t: t.take(a[:3] + b + a[3:] + c))
    with pytest.raises(InputError) as exc:
        load_all(good)
    msg = str(exc.value)
    assert "sorted" in msg, msg
    assert "not listed" not in msg, msg


@pytest.mark.parametrize("name,col,row", [
    ("ego_poses", "x", 7),
    ("ego_poses", "t_us", 3),
    ("obstacles", "yaw", 5),
    ("obstacles", "track_id", 2),
    ("obstacles", "label_class", 6),
])
def test_null_in_required_column(good, name, col, row):
    p = rewrite(good, name, lambda t: set_value(t, col, row, None))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, row=row, field=col)


def test_null_clip_id_in_clips(good):
    p = rewrite(good, "clips", lambda t: set_value(t, "clip_id", 1, None))
    with pytest.raises(InputError) as exc:
        CanonicalDataset(good)
    check_error(exc, p, row=1, field="clip_id")


def test_null_source_in_clips(good):
    """``source`` is a required clips column: a null is an input error, not the string 'None'."""
    p = rewrite(good, "clips", lambda t: set_value(t, "source", 1, None))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, row=1, field="source")


@pytest.mark.parametrize("row", [0, 5, 14])
def test_null_clip_id_in_ego_poses(good, row):
    """A null clip_id in a data table must be reported, never silently drop the rows."""
    p = rewrite(good, "ego_poses", lambda t: set_value(t, "clip_id", row, None))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, row=row, field="clip_id")


def test_non_finite_required_value(good):
    p = rewrite(good, "ego_poses", lambda t: set_value(t, "y", 8, float("inf")))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, row=8, field="y")


@pytest.mark.parametrize("col,value", [("wheelbase", 0.0), ("wheelbase", -2.9),
                                       ("length", 0.0), ("width", -1.0)])
def test_vehicle_nonpositive_geometry(good, col, value):
    p = rewrite(good, "vehicle", lambda t: set_value(t, col, 1, value))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, row=1, field=col)


@pytest.mark.parametrize("null_col", ["label_t_max_us", "label_t_min_us"])
def test_label_coverage_half_set(good, null_col):
    row = 2  # c_empty has both set
    p = rewrite(good, "clips", lambda t: set_value(t, null_col, row, None))
    with pytest.raises(InputError) as exc:
        load_all(good)
    msg = check_error(exc, p, row=row)
    assert exc.value.field in ("label_t_min_us", "label_t_max_us")
    assert "label_t_min_us" in msg and "label_t_max_us" in msg


def test_label_coverage_reversed(good):
    p = rewrite(good, "clips", lambda t: set_value(t, "label_t_max_us", 0, -400_000))
    with pytest.raises(InputError) as exc:
        load_all(good)
    check_error(exc, p, row=0, field="label_t_max_us")


def test_subset_reads_skip_leading_row_groups(tmp_path):
    """A subset read skips the row groups before its first clip (statistics) and gives the
    same clips, and the same error rows, as a full read."""
    from navsim_lite.tools.synthetic import write_synthetic_dataset

    root = tmp_path / "d"
    write_synthetic_dataset(root, scenarios=("straight", "curve", "oncoming"), repeats=2,
                            duration_s=5.0)
    ds = CanonicalDataset(root)
    full = {c.clip_id: c for c in ds.iter_clips()}
    wanted = ds.clip_ids[3:5]
    part = list(ds.iter_clips(clip_ids=wanted))
    assert [c.clip_id for c in part] == wanted
    for c in part:
        ref = full[c.clip_id]
        np.testing.assert_array_equal(c.obstacles.x, ref.obstacles.x)
        np.testing.assert_array_equal(c.ego.t_us, ref.ego.t_us)
    # rows skipped unread still count in error messages: corrupt a later clip's box
    t = pq.read_table(root / "obstacles.parquet")
    rows = [i for i, v in enumerate(t.column("clip_id").to_pylist()) if v == wanted[1]]
    lengths = t.column("length").to_pylist()
    lengths[rows[2]] = -1.0
    t = t.set_column(t.schema.get_field_index("length"), "length", pa.array(lengths))
    pq.write_table(t, root / "obstacles.parquet", row_group_size=50)
    with pytest.raises(InputError) as exc:
        list(CanonicalDataset(root).iter_clips(clip_ids=[wanted[1]]))
    assert exc.value.row == rows[2] and exc.value.field == "length"


@pytest.mark.parametrize("col", ["wheelbase", "rear_axle_to_bbox_center"])
@pytest.mark.parametrize("value", [None, float("nan")])
def test_vehicle_row_with_a_missing_field_skips_the_clip(good, col, value):
    """docs/protocol.md#3-rollout-kinematic-bicycle-pure-pursuit-pid: clips without the geometry are skipped with the reason, never an error that
    stops the run and never scored with made-up numbers."""
    rewrite(good, "vehicle", lambda t: set_value(t, col, 1, value))
    ds = CanonicalDataset(good)
    vrow = pq.read_table(good / "vehicle.parquet").column("clip_id").to_pylist()[1]
    clip = next(c for c in ds.iter_clips() if c.clip_id == vrow)
    assert clip.vehicle is None and clip.vehicle_issue == f"{col} missing"
    from navsim_lite.protocol.scene import vehicle_skip_reason

    assert vehicle_skip_reason(clip) == f"incomplete vehicle metadata ({col} missing)"


@pytest.mark.parametrize("name", ["clips", "vehicle", "ego_poses", "obstacles"])
def test_table_both_as_file_and_folder_is_an_error(good, name):
    """``obstacles.parquet`` and ``obstacles/`` together: the file used to win silently."""
    (good / name).mkdir()
    pq.write_table(pq.read_table(good / f"{name}.parquet"), good / name / "part-0.parquet")
    with pytest.raises(InputError) as exc:
        CanonicalDataset(good)
    msg = check_error(exc, good / f"{name}.parquet")
    assert str(good / name) + "/" in msg and "both" in msg


@pytest.mark.parametrize("name", ["clips", "obstacles"])
def test_unknown_schema_version_is_refused(good, name):
    def to_v9(t: pa.Table) -> pa.Table:
        return t.replace_schema_metadata({b"navsim_lite.schema_version": b"9"})
    p = rewrite(good, name, to_v9)
    with pytest.raises(InputError) as exc:
        CanonicalDataset(good)
    msg = check_error(exc, p, field="navsim_lite.schema_version")
    assert "'9'" in msg and "reads 1" in msg


def test_table_without_a_schema_version_is_read(good):
    """pandas and pyarrow write no navsim_lite key: such a table is read as the current one."""
    rewrite(good, "obstacles", lambda t: t.replace_schema_metadata(None))
    assert len(load_all(good)) == 3


def test_map_table_both_as_file_and_folder_is_an_error(good):
    """The optional map table follows the same rule as the required ones."""
    (good / "map").mkdir()
    (good / "map.parquet").write_bytes(b"")
    with pytest.raises(InputError) as exc:
        CanonicalDataset(good)
    msg = check_error(exc, good / "map.parquet")
    assert str(good / "map") + "/" in msg and "both" in msg
