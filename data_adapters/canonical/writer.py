"""Writing clips as a canonical dataset (docs/adapters.md#0-the-canonical-dataset): one
Parquet file per table, one row group per clip and table, streamed clip by clip and renamed
into place only when complete."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from data_adapters.canonical.map_table import map_rows, map_schema
from data_adapters.canonical.types import (
    OPTIONAL,
    REQUIRED,
    SCHEMA_VERSION,
    SCHEMA_VERSION_KEY,
    TABLES,
    Clip,
    ClipMap,
)


def _schema(name: str, optional: list[str], extra: list[tuple[str, pa.DataType]] = ()):
    """Required columns are written as required (non-null) Parquet fields: the reader decodes
    no definition levels for them (any other valid layout reads the same)."""
    fields = [pa.field(c, t, nullable=False) for c, t in REQUIRED[name]]
    fields += [pa.field(c, t) for c, t in OPTIONAL[name] if c in optional]
    fields += [pa.field(c, t) for c, t in extra]
    return pa.schema(fields, metadata={SCHEMA_VERSION_KEY: SCHEMA_VERSION.encode()})


_DICTIONARY_TYPES = (pa.string(), pa.int64())
# egomotion time stamps are distinct (a dictionary as large as the column): deltas instead
_DELTA_COLUMNS = {"ego_poses": ["t_us"]}
# LZ4 (raw) decodes ~2× faster than Snappy at about the same size: reading is part of scoring
COMPRESSION = "lz4"  # pyarrow writes it as the LZ4_RAW codec (and reports it as "LZ4")


def _check_required(table: pa.Table, name: str, clip_id: str) -> None:
    """A null in a required column is an error here: the Parquet writer would store a required
    field's null slot as a value."""
    for f in table.schema:
        col = table.column(f.name)
        if not f.nullable and col.null_count:
            row = next(i for i, v in enumerate(col.is_null().to_pylist()) if v)
            raise ValueError(f"clip '{clip_id}': {name}.{f.name} is null at row {row} of the "
                             f"clip; a required column cannot hold nulls")


def _attr_type(v: Any) -> pa.DataType:
    if isinstance(v, bool):
        return pa.bool_()
    if isinstance(v, int):
        return pa.int64()
    if isinstance(v, float):
        return pa.float64()
    return pa.string()


def write_dataset(root: str | os.PathLike, clips: Iterable[Clip]) -> int:
    """Write clips (in increasing clip_id order) as a canonical dataset; returns the clip count.

    Streams: each clip is written as it arrives, one row group per clip and table; only the
    ``clips`` rows are kept until the end (one small row each, so the ``map_id`` column is
    there exactly when some clip has a map). Each distinct map (by ``map_id``) is written once,
    one row group, to the ``map`` table; clips sharing it name it in ``clips.map_id``. Files
    are written under temporary names and renamed at the end, so a failed write leaves no
    dataset that looks complete."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    writers: dict[str, pq.ParquetWriter] = {}
    tmp = {n: root / f".{n}.parquet.tmp" for n in (*TABLES, "map")}
    n = 0
    last = None
    clip_rows: list[dict[str, list]] = []
    clips_schema = None
    maps: dict[str, ClipMap] = {}
    try:
        for clip in clips:
            if last is not None and clip.clip_id <= last:
                raise ValueError(f"clips must be written in increasing clip_id order "
                                 f"('{clip.clip_id}' after '{last}')")
            last = clip.clip_id
            tables = _clip_tables(clip)
            if not writers:
                extra = [(k, _attr_type(v)) for k, v in clip.attrs.items()]
                schemas = {
                    "clips": _schema("clips", ["label_t_min_us", "label_t_max_us"], extra),
                    "vehicle": _schema("vehicle", ["height"]),
                    "ego_poses": _schema("ego_poses", ["z", "vx", "vy", "speed"]),
                    "obstacles": _schema("obstacles", ["z", "height", "vx", "vy", "source"]),
                }
                clips_schema = schemas["clips"]
                for name in TABLES[1:]:  # dictionaries for strings and times (they repeat)
                    delta = _DELTA_COLUMNS.get(name, [])
                    dict_cols = [f.name for f in schemas[name]
                                 if f.type in _DICTIONARY_TYPES and f.name not in delta]
                    writers[name] = pq.ParquetWriter(
                        str(tmp[name]), schemas[name], use_dictionary=dict_cols,
                        column_encoding=dict.fromkeys(delta, "DELTA_BINARY_PACKED"),
                        compression=COMPRESSION)
            for name in TABLES[1:]:
                w = writers[name]
                table = pa.Table.from_pydict(tables[name], schema=w.schema)
                _check_required(table, name, clip.clip_id)
                w.write_table(table)
            clip_rows.append(tables["clips"])
            if clip.map is not None:
                _write_map(clip, maps, writers, tmp["map"])
            n += 1
        if not writers:
            raise ValueError("no clips to write")
        _write_clips(writers, clips_schema, clip_rows, tmp["clips"], bool(maps))
    except BaseException:
        for w in writers.values():
            w.close()
        for p in tmp.values():
            p.unlink(missing_ok=True)
        raise
    for name in writers:
        writers[name].close()
        os.replace(tmp[name], root / f"{name}.parquet")
    if not maps:
        (root / "map.parquet").unlink(missing_ok=True)  # an earlier dataset's map table
    return n


def _write_clips(writers: dict, base: pa.Schema, rows: list[dict[str, list]], path: Path,
                 with_map: bool) -> None:
    """The kept ``clips`` rows, one row group per clip; ``map_id`` only when some clip has
    a map."""
    schema = base if not with_map else base.insert(
        len(REQUIRED["clips"]) + 2, pa.field("map_id", pa.string()))
    w = writers["clips"] = pq.ParquetWriter(
        str(path), schema, use_dictionary=[f.name for f in schema
                                           if f.type in _DICTIONARY_TYPES],
        compression=COMPRESSION)
    for r in rows:
        table = pa.Table.from_pydict(r, schema=w.schema)
        _check_required(table, "clips", r["clip_id"][0])
        w.write_table(table)


def _write_map(clip: Clip, maps: dict[str, ClipMap], writers: dict, path: Path) -> None:
    """The clip's map, once per ``map_id`` (a second, different map under one id is an
    error); the map table's writer opens with the first map."""
    m = clip.map
    seen = maps.get(m.map_id)
    if seen is not None:
        if seen is not m and not _same_map(seen, m):
            raise ValueError(f"clip '{clip.clip_id}': two different maps share map_id "
                             f"'{m.map_id}'")
        return
    maps[m.map_id] = m
    if "map" not in writers:
        writers["map"] = pq.ParquetWriter(str(path), map_schema().with_metadata(
            {SCHEMA_VERSION_KEY: SCHEMA_VERSION.encode()}),
            use_dictionary=["map_id", "kind"], compression=COMPRESSION)
    writers["map"].write_table(pa.Table.from_pydict(map_rows(m), schema=writers["map"].schema))


def _same_map(a: ClipMap, b: ClipMap) -> bool:
    ra, rb = map_rows(a), map_rows(b)
    return all(len(ra[c]) == len(rb[c]) and all(
        (x is None and y is None) or (x is not None and y is not None
                                      and np.array_equal(x, y)) for x, y in zip(ra[c], rb[c]))
        for c in ra if c != "map_id")


def _opt(a: np.ndarray | None, n: int) -> list:
    if a is None:
        return [None] * n
    return [None if not np.isfinite(v) else float(v) for v in a]


def _clip_tables(c: Clip) -> dict[str, dict[str, list]]:
    ne, no = len(c.ego), len(c.obstacles)
    clips = {"clip_id": [c.clip_id], "source": [c.source],
             "label_t_min_us": [c.label_t_min_us], "label_t_max_us": [c.label_t_max_us],
             "map_id": [None if c.map is None else c.map.map_id]}
    for k, v in c.attrs.items():
        clips[k] = [v]
    if c.vehicle is None:
        vehicle = {k: [] for k in ("clip_id", "length", "width", "wheelbase",
                                   "rear_axle_to_bbox_center", "height")}
    else:
        v = c.vehicle
        vehicle = {"clip_id": [c.clip_id], "length": [v.length], "width": [v.width],
                   "wheelbase": [v.wheelbase],
                   "rear_axle_to_bbox_center": [v.rear_axle_to_bbox_center],
                   "height": [v.height]}
    e = c.ego
    ego = {"clip_id": [c.clip_id] * ne, "t_us": e.t_us.astype(np.int64), "x": e.x, "y": e.y,
           "yaw": e.yaw, "z": _opt(e.z, ne), "vx": _opt(e.vx, ne), "vy": _opt(e.vy, ne),
           "speed": _opt(e.speed, ne)}
    o = c.obstacles
    order = np.lexsort((o.track_id.astype(str), o.t_us)) if no else np.zeros(0, dtype=int)
    obst = {"clip_id": [c.clip_id] * no, "t_us": o.t_us[order].astype(np.int64),
            "track_id": [str(s) for s in o.track_id[order]],
            "label_class": [str(s) for s in o.label_class[order]],
            "x": o.x[order], "y": o.y[order], "yaw": o.yaw[order],
            "length": o.length[order], "width": o.width[order],
            "z": _opt(None if o.z is None else o.z[order], no),
            "height": _opt(None if o.height is None else o.height[order], no),
            "vx": _opt(None if o.vx is None else o.vx[order], no),
            "vy": _opt(None if o.vy is None else o.vy[order], no),
            "source": [None] * no if o.source is None else [
                None if s is None else str(s) for s in o.source[order]]}
    return {"clips": clips, "vehicle": vehicle, "ego_poses": ego, "obstacles": obst}
