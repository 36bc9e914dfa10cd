"""MCAP adapter: damage and odd shapes are errors naming the file (and chunk, topic, log time,
field), never silent drops or zeros; whole-file compression; skipping bad files on request."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, IndexType, Writer

from data_adapters import VehicleGeometry
from data_adapters import mcap as M
from data_adapters.errors import InputError
from data_adapters.sources import detect_format, open_dataset
from tests.adapters.test_adapter_mcap import assert_same, make_clip

VEH = {M.VEHICLE_RECORD: {"length": "4.5", "width": "1.8", "wheelbase": "2.7",
                          "rear_axle_to_bbox_center": "1.3"}}


def json_mcap(path: Path, poses: list[dict], *, schema: bytes = b"{}", boxes=None,
              metadata=None, index_types=IndexType.ALL, extra=None,
              compression=CompressionType.NONE, crcs=True, chunk_size=1 << 20) -> Path:
    """A JSON MCAP with the given /ego/pose bodies (log time k·0.1 s) and /obstacles bodies."""
    with open(path, "wb") as fh:
        w = Writer(fh, compression=compression, index_types=index_types, enable_crcs=crcs,
                   chunk_size=chunk_size)
        w.start()
        if poses:
            sid = w.register_schema(M.POSE_SCHEMA, "jsonschema", schema)
            ch = w.register_channel("/ego/pose", "json", sid)
        meta = {M.CLIP_RECORD: {"clip_id": "j", "time_offset_ns": "0"}, **VEH}
        for name, rec in (meta if metadata is None else metadata).items():
            w.add_metadata(name, rec)
        for k, body in enumerate(poses):
            w.add_message(ch, k * 100_000_000, json.dumps(body).encode(), k * 100_000_000)
        if boxes:
            oid = w.register_schema(M.SCENE_SCHEMA, "jsonschema", b"{}")
            och = w.register_channel("/obstacles", "json", oid)
            for k, body in enumerate(boxes):
                w.add_message(och, k * 100_000_000, json.dumps(body).encode(), k * 100_000_000)
        for topic, schema_name, body in extra or []:
            xid = w.register_schema(schema_name, "jsonschema", b"{}")
            xch = w.register_channel(topic, "json", xid)
            w.add_message(xch, 0, json.dumps(body).encode(), 0)
        w.finish()
    return path


def good_pose(k: int) -> dict:
    return {"timestamp": {"sec": 0, "nsec": k * 100_000_000}, "frame_id": "world",
            "pose": {"position": {"x": float(k), "y": 0.0, "z": 0.0},
                     "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}


# ---------------------------------------------------------------------------------------------
# Chunks: never a silent drop


def test_unknown_chunk_compression_is_an_error_naming_the_chunk(tmp_path):
    # recorders often write chunks without CRCs: then only the compression field can tell
    p = json_mcap(tmp_path / "c.mcap", [good_pose(k) for k in range(60)],
                  compression=CompressionType.ZSTD, crcs=False, chunk_size=2000)
    data = p.read_bytes()
    assert data.count(b"\x04\x00\x00\x00zstd") > 3  # several chunks
    tag = b"\x04\x00\x00\x00zstd"
    i = data.index(tag, data.index(tag) + 1)  # the second chunk (the first defines channels)
    p.write_bytes(data[:i] + b"\x04\x00\x00\x00brot" + data[i + len(tag):])
    with pytest.raises(InputError, match="unknown chunk compression 'brot'") as e:
        M.read_clip(p)  # the old reader dropped that chunk's poses without a word
    assert str(p) in str(e.value) and "chunk 1" in str(e.value)


def test_chunk_crc_failure_names_the_chunk(tmp_path):
    p = M.write_clip(make_clip(), tmp_path / "c.mcap", compression="none")
    data = bytearray(p.read_bytes())
    i = data.index(b'"frame_id": "world"')
    data[i + 14] = ord("v")  # "world" → "vorld" inside the chunk: only the CRC can tell
    p.write_bytes(bytes(data))
    with pytest.raises(InputError, match="CRC mismatch") as e:
        M.read_clip(p)
    assert str(p) in str(e.value) and "chunk 0" in str(e.value)


def test_zstd_corruption_names_the_file_and_chunk(tmp_path):
    p = M.write_clip(make_clip(), tmp_path / "z.mcap", compression="zstd")
    data = bytearray(p.read_bytes())
    i = data.index(b"\x04\x00\x00\x00zstd") + 8 + 8  # compression string, records length
    for j in range(i + 40, i + 60):
        data[j] ^= 0x5A
    p.write_bytes(bytes(data))
    with pytest.raises(InputError) as e:
        M.read_clip(p)
    msg = str(e.value)
    assert str(p) in msg and "chunk 0" in msg and len(msg.splitlines()) == 1


# ---------------------------------------------------------------------------------------------
# JSON of another shape: an error with topic, log time and field


def test_float_timestamp_is_an_error_not_a_traceback(tmp_path):
    poses = [good_pose(k) for k in range(5)]
    poses[2]["timestamp"] = {"sec": 0.2, "nsec": 0}
    p = json_mcap(tmp_path / "f.mcap", poses)
    with pytest.raises(InputError, match="timestamp.sec' must be an integer") as e:
        M.read_clip(p)
    assert "'/ego/pose'" in str(e.value) and "log time 200000000" in str(e.value)
    assert e.value.field == "timestamp.sec"


def test_null_coordinate_is_an_error_not_zero(tmp_path):
    poses = [good_pose(k) for k in range(5)]
    poses[3]["pose"]["position"]["x"] = None
    with pytest.raises(InputError, match="'pose.position.x' is null") as e:
        M.read_clip(json_mcap(tmp_path / "n.mcap", poses))
    assert "log time 300000000" in str(e.value)


def test_position_at_the_top_level_is_an_error_not_zero(tmp_path):
    poses = [good_pose(k) for k in range(5)]
    poses = [{"timestamp": p["timestamp"], "frame_id": "world", **p["pose"]} for p in poses]
    with pytest.raises(InputError, match="field 'pose' is missing"):
        M.read_clip(json_mcap(tmp_path / "top.mcap", poses))


def test_messages_are_checked_against_their_claimed_schema(tmp_path):
    poses = [good_pose(k) for k in range(3)]
    poses[1]["pose"]["orientation"]["w"] = "1.0"
    schema = json.dumps(M.JSON_SCHEMAS[M.POSE_SCHEMA]).encode()
    with pytest.raises(InputError, match="does not match its schema") as e:
        M.read_clip(json_mcap(tmp_path / "s.mcap", poses, schema=schema))
    assert "pose.orientation.w" in str(e.value) and "got string" in str(e.value)


def test_non_numeric_cube_size_names_the_file(tmp_path):
    ent = {"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "world", "id": "1",
           "cubes": [{"pose": good_pose(0)["pose"], "size": {"x": "big", "y": 2.0, "z": 1.0}}]}
    p = json_mcap(tmp_path / "size.mcap", [good_pose(k) for k in range(3)],
                  boxes=[{"entities": [ent]}])
    with pytest.raises(InputError, match="cubes\\[0\\].size.x' must be a number") as e:
        M.read_clip(p)
    assert str(p) in str(e.value) and "'/obstacles'" in str(e.value)


# ---------------------------------------------------------------------------------------------
# Clip ids and files that are not driving logs


def test_clip_id_without_a_metadata_index(tmp_path):
    p = json_mcap(tmp_path / "stem.mcap", [good_pose(k) for k in range(3)],
                  metadata={M.CLIP_RECORD: {"clip_id": "real-id", "time_offset_ns": "0"}, **VEH},
                  index_types=IndexType.CHUNK | IndexType.MESSAGE)
    from mcap.reader import make_reader
    with open(p, "rb") as fh:
        assert make_reader(fh).get_summary().metadata_indexes == []
    ds = open_dataset(p)
    assert ds.clip_ids == ["real-id"]  # the old reader fell back to the stem 'stem'
    assert ds.read_clip("real-id").clip_id == "real-id"


def test_file_without_driving_topics_says_what_it_holds(tmp_path):
    p = json_mcap(tmp_path / "cam.mcap", [], metadata={}, extra=[
        ("/camera/front", "foxglove.CompressedImage", {"format": "jpeg"}),
        ("/diagnostics", "diagnostic_msgs.DiagnosticArray", {})])
    with pytest.raises(InputError) as e:
        M.read_clip(p)  # the old reader said "missing metadata record 'navsim.clip'"
    msg = str(e.value)
    assert "no driving topics" in msg
    assert "'/camera/front' (foxglove.CompressedImage, json, 1 msgs)" in msg
    assert "'/diagnostics'" in msg and "preset=autoware" in msg and "pose_topic=" in msg


# ---------------------------------------------------------------------------------------------
# Whole-file compression, skipping bad files


def test_zstd_and_lz4_compressed_files(tmp_path):
    import lz4.frame
    import zstandard

    a, b = make_clip("za"), make_clip("lz", seed=2)
    d = tmp_path / "logs"
    raw_a = M.write_clip(a, tmp_path / "a.mcap").read_bytes()
    raw_b = M.write_clip(b, tmp_path / "b.mcap").read_bytes()
    d.mkdir()
    (d / "a.mcap.zstd").write_bytes(zstandard.ZstdCompressor().compress(raw_a))
    (d / "b.mcap.lz4").write_bytes(lz4.frame.compress(raw_b))
    assert detect_format(d / "a.mcap.zstd") == "mcap" and detect_format(d) == "mcap"
    ds = open_dataset(d)
    assert ds.clip_ids == ["lz", "za"]
    ref = {c.clip_id: c for c in (M.read_clip(tmp_path / "a.mcap"),
                                  M.read_clip(tmp_path / "b.mcap"))}
    for clip in ds.iter_clips():
        assert_same(clip, ref[clip.clip_id])
    (d / "c.mcap.zstd").write_bytes(b"\x28\xb5\x2f\xfd" + b"\x00" * 40)  # a broken zstd frame
    with pytest.raises(InputError) as e:
        open_dataset(d)
    assert str(d / "c.mcap.zstd") in str(e.value)


def test_skip_bad_files_lists_each_skipped_file(tmp_path):
    d = tmp_path / "logs"
    M.write_clip(make_clip("good"), d / "good.mcap")
    (d / "junk.mcap").write_bytes(b"not an mcap")
    trunc = M.write_clip(make_clip("cut"), d / "cut.mcap", compression="none")
    trunc.write_bytes(trunc.read_bytes()[:3000])
    with pytest.raises(InputError):  # the default: stop at the first bad file
        open_dataset(d)
    with pytest.warns(UserWarning, match="skipped"):
        ds = open_dataset(d, skip_bad_files=True)
    assert ds.clip_ids == ["good"]
    assert sorted(Path(f).name for f, _ in ds.skipped) == ["cut.mcap", "junk.mcap"]
    assert all(why for _, why in ds.skipped)
    with pytest.raises(ValueError, match="not a boolean"):
        open_dataset(d, skip_bad_files="maybe")
    with pytest.raises(ValueError, match="not a boolean"):
        open_dataset(d, allow_truncated="False!")
    assert open_dataset(d, skip_bad_files="yes", allow_truncated="no").clip_ids == ["good"]


# ---------------------------------------------------------------------------------------------
# convert --to mcap: file names unique and reversible; --skip-bad-files


def test_convert_to_mcap_file_names_are_unique_and_reversible(tmp_path, capsys):
    from data_adapters.canonical import write_dataset
    from navsim_lite.cli import main

    ids = ["a b", "a/b", "a_b", "x" * 250, ".hidden"]
    clips = [make_clip(cid, seed=k) for k, cid in enumerate(sorted(ids))]
    write_dataset(tmp_path / "d", clips)
    out = tmp_path / "m"
    assert main(["convert", "--to", "mcap", str(tmp_path / "d"), "--out", str(out)]) == 0
    assert "wrote 5 clip(s)" in capsys.readouterr().out
    names = sorted(p.name for p in out.iterdir())
    assert len(names) == 5 and all(len(n.encode()) <= 255 for n in names)
    assert not any(n.startswith(".") for n in names)  # never hidden
    back = {M.clip_id_from_file_name(n) for n in names} - {None}
    assert back == {"a b", "a/b", "a_b", ".hidden"}  # the long one carries a hash suffix
    assert sorted(open_dataset(out).clip_ids) == sorted(ids)  # real ids from the records
    assert M.file_name_for("") == "_.mcap" and M.clip_id_from_file_name("_.mcap") == ""
    assert M.file_name_for("x" * 250) != M.file_name_for("x" * 249 + "y")


def test_convert_skip_bad_files(tmp_path, capsys):
    from navsim_lite.cli import main

    d = tmp_path / "logs"
    M.write_clip(make_clip("good"), d / "good.mcap")
    (d / "junk.mcap").write_bytes(b"not an mcap")
    assert main(["convert", str(d), "--out", str(tmp_path / "o1")]) == 2
    assert str(d / "junk.mcap") in capsys.readouterr().err
    assert main(["convert", str(d), "--out", str(tmp_path / "o2"), "--skip-bad-files"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("navsim-lite convert: warning: skipped ")
    assert str(d / "junk.mcap") in err[0] and "truncated or corrupt" in err[0]
    # --strict is understood by the MCAP reader (which stops at the first bad file anyway)...
    (d / "junk.mcap").unlink()
    assert main(["convert", str(d), "--out", str(tmp_path / "o3"), "--strict"]) == 0
    capsys.readouterr()
    # ... and contradicts skipping bad files.
    assert main(["convert", str(d), "--out", str(tmp_path / "o4"), "--strict",
                 "--skip-bad-files"]) == 2
    assert "contradict" in capsys.readouterr().err


def test_only_the_topics_in_use_are_kept(tmp_path):
    from data_adapters.mcap.reader import given_fields
    from data_adapters.mcap.select import read_plan

    debug = {"entities": [{"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "world", "id": "d",
                           "cubes": []}]}
    no_summary = dict(index_types=IndexType.NONE)
    for kind in ("summary", "summary without metadata", "no summary"):
        meta = {M.CLIP_RECORD: {"clip_id": "j", "time_offset_ns": "0"}, **VEH}
        p = json_mcap(tmp_path / f"{kind}.mcap", [good_pose(k) for k in range(3)],
                      extra=[("/debug/scene", M.SCENE_SCHEMA, debug)],
                      metadata={} if kind == "summary without metadata" else meta,
                      **(no_summary if kind == "no summary" else {}))
        if kind == "no summary":  # strip the summary: footer summary_start = 0
            from mcap.reader import make_reader
            with open(p, "rb") as fh:
                assert make_reader(fh).get_summary() is not None
            _drop_summary(p)
            with open(p, "rb") as fh:
                assert make_reader(fh).get_summary() is None
        lay, names = given_fields(None)
        plan = read_plan(str(p), [str(p)], lay, names, "auto", False)
        kept = {plan.scan.channels[c].topic for c in plan.scan.kept()}
        assert plan.ego_topic == "/ego/pose" and plan.box_topic is None
        # with a summary the choice is made first: the debug topic's payloads are never held
        assert kept == ({"/ego/pose", "/debug/scene"} if kind == "no summary"
                        else {"/ego/pose"}), kind


def _drop_summary(p: Path) -> None:
    """Rewrite an MCAP without its summary section (as a recorder that never finished it)."""
    from mcap.records import DataEnd, Footer
    from mcap.stream_reader import StreamReader

    with open(p, "rb") as fh:
        recs = list(StreamReader(fh, emit_chunks=True).records)
    with open(p, "wb") as out:
        from mcap.data_stream import RecordBuilder
        out.write(b"\x89MCAP0\r\n")
        b = RecordBuilder()
        for r in recs:
            r.write(b)
            if isinstance(r, DataEnd):
                break
        Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
        out.write(b.end())
        out.write(b"\x89MCAP0\r\n")


def test_bad_option_values_are_refused_at_opening(tmp_path):
    p = M.write_clip(make_clip(), tmp_path / "a.mcap")
    for opts, what in (({"preset": "ros"}, "unknown MCAP preset"),
                       ({"clip_defaults": "x"}, "clip_defaults must be a JSON object"),
                       ({"vehicle": [4.5]}, r"expected L,W,WB,LR\[,H\]"),
                       ({"world_frame": 3}, "world_frame must be a string"),
                       ({"duplicate_ids": "merge"}, "duplicate_ids")):
        with pytest.raises(ValueError, match=what):
            open_dataset(p, **opts)
    with pytest.raises(InputError, match="vehicle_info file does not exist"):
        open_dataset(p, vehicle_info=str(tmp_path / "none.yaml"))


def test_vehicle_option_has_one_syntax_for_every_reader(tmp_path):
    """For a file that records no vehicle: ``-o vehicle=L,W,WB,LR`` (as the Argoverse 2 reader
    takes it), a JSON list or a JSON object; the error without one shows that syntax."""
    from tests.adapters.test_adapter_mcap import raw_mcap

    p = raw_mcap(tmp_path / "third.mcap", metadata={}, pose_schema=M.TF_SCHEMA,
                 pose_topic="/tf", world="map", box_frame="map")
    with pytest.raises(InputError, match="give -o vehicle=L,W,WB,LR"):
        M.read_clip(p)
    want = VehicleGeometry(4.8, 1.9, 2.9, 1.4)
    for opt in ("4.8,1.9,2.9,1.4", [4.8, 1.9, 2.9, 1.4],
                {"length": 4.8, "width": 1.9, "wheelbase": 2.9, "rear_axle_to_bbox_center": 1.4}):
        ds = open_dataset(p, vehicle=opt)
        assert ds.read_clip(ds.clip_ids[0]).vehicle == want


def test_sqlite_rosbag2_directory_says_how_to_convert(tmp_path):
    d = tmp_path / "bag"
    d.mkdir()
    (d / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  storage_identifier: "
                                     "sqlite3\n")
    (d / "bag_0.db3").write_bytes(b"SQLite format 3\x00")
    with pytest.raises(InputError, match="sqlite3 rosbag2") as e:
        detect_format(d)
    assert "ros2 bag convert" in str(e.value)


def test_damaged_whole_file_compression_with_allow_truncated(tmp_path):
    import lz4.frame
    import zstandard

    raw = M.write_clip(make_clip("z"), tmp_path / "a.mcap").read_bytes()
    for name, data in (("cut.mcap.zstd", zstandard.ZstdCompressor().compress(raw)),
                       ("cut.mcap.lz4", lz4.frame.compress(raw))):
        p = tmp_path / name
        p.write_bytes(data[: len(data) // 2] + b"\xff" * 64)
        with pytest.raises(InputError, match="truncated or corrupt") as e:
            M.read_clip(p)  # never a zstd / lz4 traceback
        assert str(p) in str(e.value)
        try:  # what was readable before the damage, or one clear error
            clip = M.read_clip(p, allow_truncated=True)
            assert len(clip.ego) < 120
        except InputError as exc:
            assert str(p) in str(exc)


def test_an_ego_state_that_is_not_an_object_is_an_error_not_a_traceback(tmp_path):
    # under a permissive schema a /ego/state message may be any JSON value
    poses = [good_pose(k) for k in range(3)]
    p = json_mcap(tmp_path / "s.mcap", poses, extra=[("/ego/state", M.EGO_STATE_SCHEMA, [1, 2])])
    with pytest.raises(InputError, match="is not a JSON object") as exc:
        M.read_clip(p)
    assert exc.value.file == str(p) and exc.value.field == "/ego/state"
    ok = json_mcap(tmp_path / "ok.mcap", poses, extra=[
        ("/ego/state", M.EGO_STATE_SCHEMA, {"t_us": 0, "vx": 2.0, "vy": 0.0, "speed": 2.0,
                                            "unused": {"deep": [1, 2, 3]}})])
    ego = M.read_clip(ok).ego
    assert ego.speed[0] == 2.0 and np.isnan(ego.speed[1:]).all()
