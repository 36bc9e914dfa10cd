"""Hostile MCAP files: decompression bombs, time stamps of another type or range, deeply nested
JSON, garbage jsonschemas and two clip records are errors naming the file and field."""

from __future__ import annotations

import json

import pytest
import zstandard
from mcap.writer import CompressionType

from data_adapters import mcap as M
from data_adapters.errors import InputError
from data_adapters.mcap import container
from tests.adapters.test_adapter_mcap import make_clip
from tests.adapters.test_adapter_mcap_robust import good_pose, json_mcap


def test_whole_file_zstd_bomb_stops_with_an_error(tmp_path, monkeypatch):
    """A real file's first bytes (magic, header), then 64 MiB of zeros: read as empty records one
    by one this took minutes at 3 GB; the inflation bound stops it (lowered here to 1 MiB)."""
    raw = M.write_clip(make_clip("bomb"), tmp_path / "a.mcap").read_bytes()
    data = zstandard.ZstdCompressor().compress(raw[:64] + b"\x00" * (64 << 20))
    p = tmp_path / "bomb.mcap.zstd"
    p.write_bytes(data)
    assert len(data) < 64 << 10
    monkeypatch.setattr(container, "MAX_INFLATE_FLOOR", 1 << 20)
    with pytest.raises(InputError, match="decompression bomb") as e:
        M.read_clip(p)
    assert str(p) in str(e.value)


def test_chunk_declaring_a_huge_size_is_refused_before_decompressing(tmp_path):
    p = json_mcap(tmp_path / "c.mcap", [good_pose(k) for k in range(30)],
                  compression=CompressionType.ZSTD, crcs=False)
    data = bytearray(p.read_bytes())
    tag = b"\x04\x00\x00\x00zstd"
    i = data.index(tag)
    # chunk record: start, end (uint64 each), uncompressed size (uint64), crc (uint32), ...
    size_at = i - 4 - 8
    data[size_at:size_at + 8] = (3 << 30).to_bytes(8, "little")
    p.write_bytes(bytes(data))
    with pytest.raises(InputError, match="decompression bomb"):
        M.read_clip(p)


@pytest.mark.parametrize("stamp", [0.5, "2024-01-01T00:00:00Z", 12345])
def test_timestamp_of_another_type_is_an_error(tmp_path, stamp):
    poses = [good_pose(k) for k in range(5)]
    poses[1]["timestamp"] = stamp
    p = json_mcap(tmp_path / "t.mcap", poses, schema=b'{"type": "object"}')
    with pytest.raises(InputError, match="must be a time stamp object") as e:
        M.read_clip(p)
    assert e.value.field == "timestamp"


def test_timestamp_out_of_int64_range_is_an_error(tmp_path):
    poses = [good_pose(k) for k in range(5)]
    poses[1]["timestamp"] = {"sec": 2**62, "nsec": 0}
    with pytest.raises(InputError, match="out of range"):
        M.read_clip(json_mcap(tmp_path / "t.mcap", poses))


def test_deeply_nested_json_message_is_an_error(tmp_path):
    from mcap.writer import Writer

    deep = b'{"a": ' * 100_000 + b"1" + b"}" * 100_000
    p = tmp_path / "n.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(M.POSE_SCHEMA, "jsonschema", b"{}")
        ch = w.register_channel("/ego/pose", "json", sid)
        w.add_metadata(M.CLIP_RECORD, {"clip_id": "n", "time_offset_ns": "0"})
        for k in range(3):
            w.add_message(ch, k, json.dumps(good_pose(k)).encode(), k)
        w.add_message(ch, 5, deep, 5)
        w.finish()
    with pytest.raises(InputError, match="nested too deeply") as e:
        M.read_clip(p)
    assert str(p) in str(e.value)


def test_garbage_jsonschema_is_an_error(tmp_path):
    p = json_mcap(tmp_path / "g.mcap", [good_pose(k) for k in range(5)],
                  schema=b"this is not a schema")
    with pytest.raises(InputError, match="is not a JSON object"):
        M.read_clip(p)


def test_two_clip_records_in_one_file_are_an_error(tmp_path):
    from mcap.writer import Writer

    from tests.adapters.test_adapter_mcap_robust import VEH

    p = tmp_path / "two.mcap"
    with open(p, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema(M.POSE_SCHEMA, "jsonschema", b"{}")
        ch = w.register_channel("/ego/pose", "json", sid)
        w.add_metadata(M.CLIP_RECORD, {"clip_id": "a", "time_offset_ns": "0"})
        w.add_metadata(M.CLIP_RECORD, {"clip_id": "b", "time_offset_ns": "0"})
        for name, rec in VEH.items():
            w.add_metadata(name, rec)
        for k in range(5):
            w.add_message(ch, k * 100_000_000, json.dumps(good_pose(k)).encode(),
                          k * 100_000_000)
        w.finish()
    with pytest.raises(InputError, match="2 'navsim.clip' metadata records"):
        M.read_clip(p)
    with pytest.raises(InputError, match="2 'navsim.clip' metadata records"):
        container.read_metadata(str(p))




def test_chunk_whose_zstd_frame_is_larger_than_it_declares_is_not_inflated(tmp_path):
    """A chunk declaring a small uncompressed size but holding a huge zstd frame: reading stops
    one byte past the declared size (an error), never inflating the frame."""
    p = json_mcap(tmp_path / "c.mcap", [good_pose(k) for k in range(30)],
                  compression=CompressionType.ZSTD, crcs=False)
    data = bytearray(p.read_bytes())
    tag = b"\x04\x00\x00\x00zstd"
    i = data.index(tag)
    records_len_at = i + len(tag)
    n = int.from_bytes(data[records_len_at:records_len_at + 8], "little")
    frame = zstandard.ZstdCompressor().compress(b"\x00" * (256 << 20))  # 256 MiB of zeros
    body = bytes(data[:records_len_at]) + len(frame).to_bytes(8, "little") + frame
    rest = bytes(data[records_len_at + 8 + n:])
    # the chunk record's own length (the 8 bytes after its opcode) grows by the size change
    op = data.rindex(b"\x06", 0, i - 20)  # the chunk opcode before its fields
    old_len = int.from_bytes(data[op + 1:op + 9], "little")
    new_len = old_len + len(frame) - n
    body = body[:op + 1] + new_len.to_bytes(8, "little") + body[op + 9:]
    p.write_bytes(body + rest)
    with pytest.raises(InputError, match=r"decompressed to \d+ bytes, the chunk says") as e:
        M.read_clip(p)
    got = int(str(e.value).split("decompressed to ")[1].split()[0])
    assert got < 1 << 20, got  # stopped past the declared size: the 256 MiB frame never inflated


def _offset_mcap(path, offset: str):
    from tests.adapters.test_adapter_mcap_robust import VEH
    return json_mcap(path, [good_pose(k) for k in range(5)],
                     metadata={M.CLIP_RECORD: {"clip_id": "o", "time_offset_ns": offset}, **VEH})


@pytest.mark.parametrize("offset", [str(2**70), str(-(2**70)), str(2**63)])
def test_time_offset_out_of_int64_is_an_error_naming_the_field(tmp_path, offset):
    with pytest.raises(InputError, match="out of the int64 range") as e:
        M.read_clip(_offset_mcap(tmp_path / "o.mcap", offset))
    assert e.value.field == "navsim.clip.time_offset_ns"
    assert str(tmp_path / "o.mcap") in str(e.value)


def test_time_offset_that_wraps_the_message_times_is_an_error(tmp_path):
    """-2⁶³ fits int64, but a message at 0.1 s minus it does not: the µs times would wrap."""
    with pytest.raises(InputError, match="out of the int64 range") as e:
        M.read_clip(_offset_mcap(tmp_path / "o.mcap", str(-(2**63))))
    assert e.value.field == "navsim.clip.time_offset_ns"


def test_label_span_out_of_int64_is_an_error(tmp_path):
    from tests.adapters.test_adapter_mcap_robust import VEH
    rec = {"clip_id": "o", "time_offset_ns": "0", "labels": "present",
           "label_t_min_us": "0", "label_t_max_us": str(2**64)}
    p = json_mcap(tmp_path / "l.mcap", [good_pose(k) for k in range(5)],
                  metadata={M.CLIP_RECORD: rec, **VEH})
    with pytest.raises(InputError, match="out of the int64 range") as e:
        M.read_clip(p)
    assert e.value.field == "navsim.clip.label_t_max_us"


def test_json_number_beyond_the_float_range_is_an_error(tmp_path):
    poses = [good_pose(k) for k in range(5)]
    poses[2]["pose"]["position"]["x"] = 10**400
    with pytest.raises(InputError, match="out of range") as e:
        M.read_clip(json_mcap(tmp_path / "f.mcap", poses))
    assert e.value.field == "pose.position.x"


def test_unknown_schema_version_in_the_clip_record_is_refused(tmp_path):
    from tests.adapters.test_adapter_mcap_robust import VEH
    rec = {"clip_id": "v", "time_offset_ns": "0", "schema_version": "9"}
    p = json_mcap(tmp_path / "v.mcap", [good_pose(k) for k in range(5)],
                  metadata={M.CLIP_RECORD: rec, **VEH})
    with pytest.raises(InputError, match="'9' is not one this toolkit reads .it reads 1") as e:
        M.read_clip(p)
    assert e.value.field == "navsim.clip.schema_version"
