"""Physical AI AV as it is really downloaded: an offline-label tree written here in the real
layout (8-column ``egomotion.offline`` at 10 Hz spanning [0, 20 s] with the identity pose at
t = 0 and no velocity; uint64 obstacle stamps; string track ids; the ego's own box labelled as
an obstacle from mid-clip; a label row 3.6 ms past the egomotion end; a clip without an
obstacle member; ``clip_is_valid = false``; a ``splits/`` file; data_collection metadata).

Ego of every clip: straight along +x at 8 m/s from the origin, yaw 0; vehicle 4.42 × 1.92 m,
ℓr = 1.35 m (the real clip's rig centre ≈ (1.35, 0.09)).
"""

from __future__ import annotations

import csv
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from data_adapters.canonical import CanonicalDataset
from data_adapters.errors import InputError
from data_adapters.pai.dataset import PhysicalAIAVDataset
from data_adapters.pai.index import fill_template
from data_adapters.pai.obstacles import OUTSIDE
from navsim_lite.cli import main

CHUNK = 345
A, B, C, D = (f"5f1c0000-0000-4000-8000-00000000000{i}" for i in range(1, 5))
E = "5f1c0000-0000-4000-8000-000000000005"  # chunk 346, whose zips are not downloaded
V = 8.0
EGO_T = np.arange(0, 20_000_001, 100_000, dtype=np.int64)  # 10 Hz, [0, 20 s]
BOX_T = np.arange(0, 20_000_001, 100_000, dtype=np.int64)
GHOST_T = np.arange(8_000_000, 20_000_001, 100_000, dtype=np.int64)  # the ego, from 8 s
PAST_END_US = 20_003_600  # 3.6 ms past the last egomotion sample


def _pq(table: pa.Table) -> bytes:
    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()


def offline_ego(y0: float = 0.0) -> pa.Table:
    n = EGO_T.size
    return pa.table({"timestamp": EGO_T, "qx": np.zeros(n), "qy": np.zeros(n),
                     "qz": np.zeros(n), "qw": np.ones(n), "x": V * EGO_T * 1e-6,
                     "y": np.full(n, y0), "z": np.zeros(n)})


def online_ego(y0: float) -> pa.Table:
    """The online egomotion: 15 columns at 100 Hz (here offset by y0 to tell it apart)."""
    t = np.arange(-1_000_000, 20_500_001, 10_000, dtype=np.int64)
    n = t.size
    z = np.zeros(n)
    return pa.table({"timestamp": t, "x": V * t * 1e-6, "y": np.full(n, y0), "z": z,
                     "qx": z, "qy": z, "qz": z, "qw": np.ones(n), "vx": np.full(n, V),
                     "vy": z, "vz": z, "ax": z, "ay": z, "az": z, "curvature": z})


def obstacle_table(*, ghost: bool = True, huge_stamp: bool = False) -> pa.Table:
    """Boxes in the rig frame at their own time (reference = timestamp), uint64 stamps."""
    rows: dict[str, list] = {k: [] for k in (
        "timestamp_us", "track_id", "label_class", "center_x", "center_y", "center_z",
        "size_x", "size_y", "size_z", "orientation_x", "orientation_y", "orientation_z",
        "orientation_w", "reference_frame", "reference_frame_timestamp_us", "source")}

    def add(tid, cls, t, cx, cy, length):
        for tt in t:
            vals = (int(tt), tid, cls, cx, cy, 0.8, length, 1.9, 1.5, 0.0, 0.0, 0.0, 1.0, "rig",
                    int(tt), "scene:obstacles:autolabels:v2")
            for k, v in zip(rows, vals):
                rows[k].append(v)

    add("a1", "automobile", np.append(BOX_T, PAST_END_US), 15.0, 0.0, 4.5)  # lead, 15 m ahead
    add("p7", "person", BOX_T[::5], 20.0, 6.0, 0.6)  # pedestrian beside the road, 2 Hz
    if ghost:
        # the ego's own box, its centre 0.25 m ahead of the true one (label noise)
        add("ego-17", "automobile", GHOST_T, 1.6, 0.09, 4.42)
    order = np.argsort(rows["timestamp_us"], kind="stable")
    cols = {k: [v[i] for i in order] for k, v in rows.items()}
    if huge_stamp:
        cols["timestamp_us"][3] = 2**63 + 5
    stamps = ("timestamp_us", "reference_frame_timestamp_us")
    cols = {k: pa.array(v, type=pa.uint64() if k in stamps else None)
            for k, v in cols.items()}
    return pa.table(cols)


def build_offline_tree(root: Path, *, online: bool = False, huge_stamp: bool = False) -> Path:
    """Clips A (all features, the ego's own box among its labels), B (no obstacle member), C (clip_is_valid = false), D (another
    split) in chunk 345; E in chunk 346, whose zips are absent (a partial download)."""
    root.mkdir(parents=True, exist_ok=True)
    ids = [A, B, C, D, E]
    pq.write_table(pa.table({"clip_id": ids, "chunk": [CHUNK] * 4 + [CHUNK + 1],
                             "split": ["test", "test", "test", "train", "test"],
                             "clip_is_valid": [True, True, False, True, True]}),
                   root / "clip_index.parquet")
    (root / "splits").mkdir()
    pq.write_table(pa.table({"clip_id": [A, D], "split": ["eval", "calib"]}),
                   root / "splits" / "alpamayo.parquet")
    (root / "metadata").mkdir()
    pq.write_table(pa.table({"clip_id": ids, "country": ["US", "DE", "US", "FR", "US"],
                             "month": [1, 2, 3, 4, 5], "hour_of_day": [9, 10, 11, 12, 13],
                             "platform_class": ["hyperion_8.1", "hyperion_8", "hyperion_8.1",
                                                "hyperion_8.1", "hyperion_8"]}),
                   root / "metadata" / "data_collection.parquet")
    ego_zip = root / f"labels/egomotion.offline/egomotion.offline.chunk_{CHUNK:04d}.zip"
    obs_zip = root / f"labels/obstacle.offline/obstacle.offline.chunk_{CHUNK:04d}.zip"
    veh = root / f"calibration/vehicle_dimensions/vehicle_dimensions.chunk_{CHUNK:04d}.parquet"
    for p in (ego_zip, obs_zip, veh):
        p.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(ego_zip, "w", zipfile.ZIP_STORED) as ez:
        for cid in (A, B, C) if online else (A, B, C, D):  # with online: D only online
            ez.writestr(f"{cid}.egomotion.offline.parquet", _pq(offline_ego()))
    if online:
        on_zip = root / f"labels/egomotion/egomotion.chunk_{CHUNK:04d}.zip"
        on_zip.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(on_zip, "w", zipfile.ZIP_STORED) as oz:
            for cid in (A, B, C, D):
                oz.writestr(f"{cid}.egomotion.parquet", _pq(online_ego(0.5)))
    with zipfile.ZipFile(obs_zip, "w", zipfile.ZIP_STORED) as oz:
        for cid in (A, C, D):  # B has no obstacle member
            oz.writestr(f"{cid}.obstacle.offline.parquet",
                        _pq(obstacle_table(ghost=cid == A, huge_stamp=huge_stamp)))
    pq.write_table(pa.table({"clip_id": [A, B, C, D], "length": [4.42] * 4,
                             "width": [1.92] * 4, "height": [1.5] * 4,
                             "rear_axle_to_bbox_center": [1.35] * 4, "wheelbase": [2.85] * 4,
                             "track_width": [1.7] * 4}), veh)
    return root


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    return build_offline_tree(tmp_path_factory.mktemp("pai-offline"))


@pytest.fixture(scope="module")
def converted(tree, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("canon") / "data"
    assert main(["convert", "--from", "physical-ai-av", str(tree), "--out", str(out)]) == 0
    return out


def test_default_conversion_of_an_offline_download(tree, converted):
    """No options: offline egomotion, invalid and absent clips counted, the bad row dropped."""
    ds = PhysicalAIAVDataset(tree)
    # C is not valid, E's chunk is not here: both counted
    assert ds.clip_ids == [A, B, D]
    assert ds.selection == {"in_index": 5, "invalid": 1, "not_in_split": 0,
                            "not_in_clip_list": 0, "missing_chunk": 1, "no_egomotion": 0}
    assert ds.missing_chunks == [CHUNK + 1]
    canon = CanonicalDataset(converted)
    clips = {c.clip_id: c for c in canon.iter_clips()}
    a = clips[A]
    assert a.attrs["egomotion"] == "egomotion.offline"
    assert a.attrs["velocity_frame"] == "none"  # the offline egomotion has no velocity
    assert ds.read_clip(A).ego.vx is None and np.isnan(a.ego.vx).all()  # null in Parquet
    np.testing.assert_array_equal(a.ego.t_us, EGO_T)
    np.testing.assert_allclose(a.ego.x, V * EGO_T * 1e-6)
    # the row 3.6 ms past the egomotion end is dropped and counted; the clip goes on
    assert a.attrs["labels_dropped"] == 1
    assert a.attrs["labels_dropped_reason"] == f"{OUTSIDE}: 1"
    assert len(a.obstacles) == BOX_T.size + BOX_T[::5].size + GHOST_T.size
    assert (a.label_t_min_us, a.label_t_max_us) == (0, 20_000_000)  # over kept rows
    assert set(a.obstacles.track_id) == {"a1", "p7", "ego-17"}
    # lifted with the ego pose at each box's time: the lead is 15 m ahead of the rear axle
    lead = a.obstacles.track_id == "a1"
    np.testing.assert_allclose(a.obstacles.x[lead], V * a.obstacles.t_us[lead] * 1e-6 + 15.0)
    # B: no obstacle member → no labels (never an empty road)
    assert not clips[B].has_labels and clips[B].attrs["labels_dropped"] == 0
    # data_collection attrs
    assert (a.attrs["country"], a.attrs["platform_class"]) == ("US", "hyperion_8.1")
    assert (clips[D].attrs["country"], clips[B].attrs["platform_class"]) == ("FR", "hyperion_8")


def test_strict_makes_the_bad_row_an_error(tree, tmp_path, capsys):
    with pytest.raises(InputError) as e:
        PhysicalAIAVDataset(tree, strict=True).read_clip(A)
    msg = str(e.value)
    assert f"obstacle.offline.chunk_0345.zip!{A}.obstacle.offline.parquet" in msg
    assert "field 'reference_frame_timestamp_us'" in msg and f"{PAST_END_US}" in msg
    assert "outside the egomotion span [0, 20000000]" in msg
    assert main(["convert", str(tree), "--out", str(tmp_path / "c"), "--strict"]) == 2
    assert "field 'reference_frame_timestamp_us'" in capsys.readouterr().err
    assert not (tmp_path / "c" / "clips.parquet").exists()


def test_scores_with_no_options_and_removes_the_ego_self_detection(tree, converted, tmp_path,
                                                                   capsys):
    obs = tmp_path / "obs.parquet"
    assert main(["observations", str(converted), "--out", str(obs)]) == 0
    from data_adapters.predictions import write_predictions
    from navsim_lite.tools.baselines import predict_clip

    canon = CanonicalDataset(converted)
    keys = pq.read_table(obs).to_pylist()
    cids, ts, ps, ss = [], [], [], []
    for clip in canon.iter_clips():
        t0 = np.array([k["t0_us"] for k in keys if k["clip_id"] == clip.clip_id], np.int64)
        t, p, s = predict_clip(clip, "expert", t0)
        cids += [clip.clip_id] * t.size
        ts.append(t)
        ps.append(p)
        ss.append(s)
    preds = tmp_path / "expert.parquet"
    write_predictions(preds, cids, np.concatenate(ts), np.concatenate(ps), np.concatenate(ss),
                      model="expert")
    for data, name in ((converted, "canon"), (tree, "pai")):  # converted, and straight
        out = tmp_path / name
        assert main(["score", str(preds), "--data", str(data), "--out", str(out),
                     "--quiet"]) == 0
        s = json.loads((out / "summary.json").read_text())
        # the observations default (--labels ignore) lists the clip without labels too
        assert s["self_detections"] == {"tracks_removed": 1, "clips_affected": 1,
                                        "clips_checked": 3}
        assert s["self_detection_tracks"] == {A: ["ego-17"]}
        if name == "pai":  # the selection is in the summary
            assert s["inputs"]["data"]["reader"] == {
                "format": "physical-ai-av", "egomotion": "auto", "selected": 3,
                "in_index": 5, "invalid": 1,
                "not_in_split": 0, "not_in_clip_list": 0, "missing_chunk": 1,
                "no_egomotion": 0}
        assert s["nc"] == 100.0 and s["ttc"] == 100.0
        rows = pq.read_table(out / "scores.parquet").to_pylist()
        assert {r["self_detections_removed"] for r in rows if r["clip_id"] == A} == {1}
        assert {r["self_detections_removed"] for r in rows if r["clip_id"] == D} == {0}
        assert main(["verify", str(out), "--inputs"]) == 0  # the counts recompute from rows
    capsys.readouterr()  # slicing by a data_collection attribute
    assert main(["report", str(tmp_path / "canon"), "--by", "country", "--data",
                 str(converted), "--table", "five"]) == 0
    text = capsys.readouterr().out
    assert "US" in text and "FR" in text
    a, b = (pq.read_table(tmp_path / n / "scores.parquet").replace_schema_metadata(None)
            for n in ("canon", "pai"))
    assert a.equals(b)
    # without the rule the ego's own box would be an at-fault contact of the expert
    from metrics.config import DEFAULT
    from navsim_lite.run.pipeline import score

    res = score(preds, converted, tmp_path / "off",
                base_config=DEFAULT.replace(self_detection_min_obs=10**9))
    assert res.summary["nc"] < 100.0
    rows = pq.read_table(tmp_path / "off" / "scores.parquet").to_pylist()
    assert {r["nc_fault_track"] for r in rows if r["nc"] == 0.0} == {"ego-17"}
    # doctor has its own section for it
    capsys.readouterr()
    main(["doctor", "--data", str(converted), "--skip-self-test", "--workers", "1"])
    out = capsys.readouterr().out
    assert "ego self-detections" in out
    assert "1 track(s) removed on 1 of 3 clip(s)" in out and "ego-17" in out
    assert (f"label rows dropped by the reader: in 2 of 3 clip(s), e.g. {A}: reference time "
            f"outside the egomotion span: 1") in out


def test_subsets(tree, tmp_path, capsys):
    assert PhysicalAIAVDataset(tree, split="test").clip_ids == [A, B]  # C invalid, E absent
    ds = PhysicalAIAVDataset(tree, split="test")
    assert ds.selection["not_in_split"] == 1 and ds.selection["invalid"] == 1
    assert PhysicalAIAVDataset(tree, split="test", include_invalid=True).clip_ids == [A, B, C]
    assert PhysicalAIAVDataset(tree, splits="alpamayo").clip_ids == [A, D]
    assert PhysicalAIAVDataset(tree, splits="alpamayo", split="calib").clip_ids == [D]
    with pytest.raises(InputError, match="no split file 'nope' .have: alpamayo"):
        PhysicalAIAVDataset(tree, splits="nope")
    txt = tmp_path / "list.txt"
    txt.write_text(f"# evaluation list\n{B}\n\n{C}\n{E}\n")
    ds = PhysicalAIAVDataset(tree, clips=str(txt))
    assert ds.clip_ids == [B]
    assert ds.selection["not_in_clip_list"] == 2 and ds.selection["invalid"] == 1
    assert ds.selection["missing_chunk"] == 1
    plist = tmp_path / "list.parquet"
    pq.write_table(pa.table({"clip_id": [D, A]}), plist)
    assert PhysicalAIAVDataset(tree, clips=str(plist)).clip_ids == [A, D]
    pq.write_table(pa.table({"clip_id": [D, "not-a-clip"]}), plist)
    with pytest.raises(InputError, match="clip 'not-a-clip' is not in clip_index") as e:
        PhysicalAIAVDataset(tree, clips=str(plist))
    assert "row 1" in str(e.value)
    # through the command line: one option
    out = tmp_path / "sub"
    assert main(["convert", str(tree), "--out", str(out), "-o", f"clips={txt}"]) == 0
    assert CanonicalDataset(out).clip_ids == [B]
    err = capsys.readouterr().err  # the conversion report
    assert ("1 of 5 clip(s) of the index selected (left out: invalid: 1, not in clip list: 2, "
            "missing chunk: 1)") in err
    assert "egomotion read: egomotion.offline (1 clip(s))" in err
    assert main(["convert", str(tree), "--out", str(tmp_path / "x"), "-o",
                 "include_invalid=maybe"]) == 2  # booleans are parsed strictly


def test_offline_preferred_over_online_and_per_clip_fallback(tmp_path):
    root = build_offline_tree(tmp_path / "both", online=True)
    ds = PhysicalAIAVDataset(root)
    a, d = ds.read_clip(A), ds.read_clip(D)
    assert a.attrs["egomotion"] == "egomotion.offline" and np.all(a.ego.y == 0.0)
    # D is only in the online zip: read from there (100 Hz, with velocity)
    assert d.attrs["egomotion"] == "egomotion" and np.all(d.ego.y == 0.5)
    assert d.attrs["velocity_frame"] in ("world", "world (assumed)")
    forced = PhysicalAIAVDataset(root, egomotion="egomotion").read_clip(A)
    assert forced.attrs["egomotion"] == "egomotion" and forced.ego.t_us[0] == -1_000_000
    # forced to the offline egomotion, D has none: left out with that reason (strict: an error)
    only_offline = PhysicalAIAVDataset(root, egomotion="egomotion.offline")
    assert D not in only_offline.clip_ids and only_offline.no_egomotion == [D]
    with pytest.raises(InputError, match=f"{D}.egomotion.offline.parquet"):
        PhysicalAIAVDataset(root, egomotion="egomotion.offline", strict=True)


def test_uint64_stamp_beyond_int64_is_an_error_not_a_wrap(tmp_path):
    root = build_offline_tree(tmp_path / "big", huge_stamp=True)
    with pytest.raises(InputError, match="does not fit int64") as e:
        PhysicalAIAVDataset(root).read_clip(A)
    assert "row 3" in str(e.value) and "field 'timestamp_us'" in str(e.value)


@pytest.mark.parametrize("template", ["labels/x.chunk_{chunk_id.__class__}.zip",
                                      "labels/x.chunk_{foo}.zip", "labels/x.chunk_{0}.zip",
                                      "labels/x.chunk_{chunk_id!r}.zip", "labels/{.zip"])
def test_features_csv_template_knows_only_its_own_fields(tmp_path, template):
    root = build_offline_tree(tmp_path / "t")
    with open(root / "features.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["feature", "directory", "chunk_path", "clip_files_in_zip"])
        w.writerow(["obstacle.offline", "labels", "labels/o.chunk_{chunk_id:04d}.zip",
                    json.dumps({"obstacle.offline": "{clip_id}.obstacle.offline.parquet"})])
        w.writerow(["egomotion.offline", "labels", template,
                    json.dumps({"egomotion.offline": "{clip_id}.egomotion.offline.parquet"})])
    with pytest.raises(InputError, match="only {chunk_id}") as e:
        PhysicalAIAVDataset(root)
    assert "features.csv" in str(e.value) and "row 1" in str(e.value)
    assert "field 'chunk_path'" in str(e.value)


def test_fill_template():
    assert fill_template("a/b.chunk_{chunk_id:04d}.zip", chunk_id=7) == "a/b.chunk_0007.zip"
    assert fill_template("{chunk_id}-{{x}}", chunk_id=12) == "12-{x}"
    assert fill_template("{clip_id}.egomotion.parquet", clip_id="u-1") == "u-1.egomotion.parquet"


def test_per_clip_files_are_reported_as_not_read(tmp_path):
    from data_adapters.sources import detect_format

    d = tmp_path / "ncore" / f"pai_{A}"
    d.mkdir(parents=True)
    pq.write_table(offline_ego(), d / f"{A}.egomotion.offline.parquet")
    with pytest.raises(InputError, match="per-clip Physical AI AV files .* not read"):
        detect_format(tmp_path / "ncore")


def test_each_unusable_row_is_dropped_under_its_reason():
    from data_adapters import _rigid
    from data_adapters.pai.obstacles import (
        DUPLICATE,
        FRAME,
        NULL,
        SIZE,
        ZERO_QUAT,
        read_obstacle_table,
    )

    tbl = obstacle_table(ghost=False)
    cols = {k: tbl.column(k).to_pylist() for k in tbl.column_names}
    cols["track_id"][0] = None                     # null
    cols["center_y"][1] = float("nan")             # non-finite
    cols["reference_frame"][2] = "lidar"           # other frame
    for k in "xyzw":
        cols[f"orientation_{k}"][3] = 0.0          # zero quaternion
    cols["size_y"][4] = -1.0                       # non-positive size
    cols["size_x"][5] = float("nan")               # null/non-finite wins over size
    for k in cols:                                 # row 7 repeats row 6
        cols[k][7] = cols[k][6]
    bad = pa.table({k: pa.array(v, type=tbl.schema.field(k).type) for k, v in cols.items()})
    track = _rigid.PoseTrack(EGO_T, np.stack([V * EGO_T * 1e-6, 0 * EGO_T, 0 * EGO_T], 1),
                             np.tile([0.0, 0.0, 0.0, 1.0], (EGO_T.size, 1)))
    obs, span, dropped = read_obstacle_table(bad, "x.parquet", track)
    assert dropped == {NULL: 3, FRAME: 1, ZERO_QUAT: 1, SIZE: 1, DUPLICATE: 1, OUTSIDE: 1}
    assert len(obs) == tbl.num_rows - 8
    with pytest.raises(InputError, match="null value") as e:
        read_obstacle_table(bad, "x.parquet", track, strict=True)
    assert "row 0" in str(e.value) and "field 'track_id'" in str(e.value)


def test_clip_in_neither_egomotion_zip_names_both(tmp_path):
    root = build_offline_tree(tmp_path / "t")
    z = root / f"labels/egomotion.offline/egomotion.offline.chunk_{CHUNK:04d}.zip"
    with zipfile.ZipFile(z) as src:
        members = {n: src.read(n) for n in src.namelist() if not n.startswith(D)}
    with zipfile.ZipFile(z, "w", zipfile.ZIP_STORED) as dst:
        for n, data in members.items():
            dst.writestr(n, data)
    assert PhysicalAIAVDataset(root).no_egomotion == [D]  # left out, the others read
    with pytest.raises(InputError) as e:
        PhysicalAIAVDataset(root, strict=True)
    msg = str(e.value)
    assert f"clip '{D}' has no egomotion" in msg
    assert f"egomotion.offline.chunk_{CHUNK:04d}.zip ({D}.egomotion.offline.parquet)" in msg
    assert "egomotion.chunk_0345.zip" in msg
