"""The streaming reader of a canonical dataset (docs/adapters.md#0-the-canonical-dataset): the
four tables are read side by side in file order, one record batch at a time, and one
:class:`Clip` is built at a time, so memory is bounded by a batch and the largest clip.

It serves full passes (``iter_clips()``) and every request the part reader
(``canonical_parts``) does not take or finds a problem in: its errors are the reference ones,
naming the file, the row (within that file) and the field of the first bad value."""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from functools import lru_cache
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from .canonical_checks import _check_track_times, _np, _row, _str_codes, _str_col, _tracks_ok_fast
from .canonical_types import (
    EGO_SPEED_NOISE_MPS,
    MAX_EGO_SPEED_MPS,
    TABLES,
    Clip,
    EgoPoses,
    Obstacles,
    VehicleGeometry,
    vehicle_from_row,
)
from .errors import InputError
from .table_files import cached_parquet as _parquet_file


def _files_key(files: list[Path]) -> tuple:
    """(file, mtime_ns, size) of each file: the key of the per-file caches."""
    return tuple((f, st.st_mtime_ns, st.st_size) for f, st in ((f, os.stat(f)) for f in files))


def _row_group_index(files: list[Path]):
    return _row_group_index_of(_files_key(files))


@lru_cache(maxsize=64)
def _row_group_index_of(files: tuple) -> tuple[tuple[Path, tuple, tuple], ...]:
    """Per Parquet file of a table: the min and max clip_id of each row group (None without
    statistics) and the row counts, read once from the footers."""
    out = []
    for f, _, _ in files:
        md = _parquet_file(f).metadata
        col = md.schema.to_arrow_schema().get_field_index("clip_id")
        mins, maxes, sizes = [], [], []
        for g in range(md.num_row_groups):
            rg = md.row_group(g)
            st = rg.column(col).statistics
            ok = st is not None and st.has_min_max and isinstance(st.max, str)
            mins.append(st.min if ok else None)
            maxes.append(st.max if ok else None)
            sizes.append(rg.num_rows)
        out.append((f, tuple(mins), tuple(maxes), tuple(sizes)))
    return tuple(out)


class _TableStream:
    """Sequential reader of one table that yields ``(clip_id, pyarrow.Table)`` groups in file
    order (the parts in content order, see ``table_files``), checking that rows are grouped and
    sorted by clip_id."""

    def __init__(self, name: str, files: list[Path], columns: list[str],
                 start_clip: str | None = None, end_clip: str | None = None) -> None:
        self.name = name
        self.files = files
        self.path = files[0]  # the file of the first row of _buffer (for error messages)
        self.columns = columns
        self.start_clip = start_clip
        self.end_clip = end_clip
        self._batches = self._stream()
        self._pending: list[pa.Table] = []
        self._buffer: pa.Table | None = None
        self._row0 = 0  # row index, within self.path, of the first row in _buffer
        self._last_clip: str | None = None
        self._last_id: str | None = None  # last clip_id of the previous batch
        self._exhausted = False

    def _stream(self, batch_size: int = 65536):
        """Record batches in file order, one row group at a time (no whole-file
        pre-buffering, so memory stays bounded by the largest clip). With ``start_clip`` (and
        ``end_clip``), only the row groups whose clip_id statistics overlap that range are
        read, in one call per file."""
        for f, mins, maxes, sizes in _row_group_index(self.files):
            pf = _parquet_file(f)
            row = 0
            try:
                if self.start_clip is None:  # a full pass: pyarrow's own batched reader
                    for b in pf.iter_batches(batch_size=batch_size, columns=self.columns):
                        yield f, row, b
                        row += b.num_rows
                    continue
                groups = []
                for g, (lo, hi, n) in enumerate(zip(mins, maxes, sizes)):
                    if hi is not None and hi < self.start_clip and not groups:
                        row += n  # skipped unread, still counted for error rows
                        continue
                    if lo is not None and self.end_clip is not None and lo > self.end_clip:
                        break
                    groups.append(g)
                if groups:
                    for b in pf.read_row_groups(groups, columns=self.columns).to_batches(
                            batch_size):
                        yield f, row, b
                        row += b.num_rows
            except (OSError, pa.ArrowException) as exc:
                raise InputError(f"not a readable Parquet file ({exc})", file=str(f)) from None

    def _fill(self) -> bool:
        while self._buffer is None or self._buffer.num_rows == 0:
            try:
                f, row, batch = next(self._batches)
            except StopIteration:
                self._exhausted = True
                return False
            tbl = pa.Table.from_batches([batch])
            col = tbl.column("clip_id")
            if pa.types.is_dictionary(col.type):
                col = col.cast(pa.string())
                tbl = tbl.set_column(0, "clip_id", col)
            self.path, self._row0 = f, row
            if col.null_count:
                i = pc.index(pc.is_null(col), True).as_py()
                raise InputError("null clip_id", file=str(f), row=row + i, field="clip_id")
            n = tbl.num_rows
            if n:  # rows out of clip_id order would be read past: an error, never a skip
                first = col[0].as_py()
                if self._last_id is not None and first < self._last_id:
                    raise InputError(f"rows are not sorted by clip_id (clip '{first}' follows "
                                     f"'{self._last_id}')", file=str(f), row=row,
                                     field="clip_id")
                down = pc.less(col.slice(1), col.slice(0, n - 1)) if n > 1 else None
                if down is not None and pc.any(down).as_py():
                    i = pc.index(down, True).as_py() + 1
                    raise InputError(f"rows are not sorted by clip_id (clip "
                                     f"'{col[i].as_py()}' follows '{col[i - 1].as_py()}')",
                                     file=str(f), row=row + i, field="clip_id")
                self._last_id = col[n - 1].as_py()
            self._buffer = tbl
        return True

    def peek(self) -> str | None:
        if not self._fill():
            return None
        return self._buffer.column("clip_id")[0].as_py()

    def take(self) -> tuple[str, pa.Table, int, Path]:
        """Return the next clip's rows, the index of its first row and the file it starts in."""
        assert self._fill()
        cid = self._buffer.column("clip_id")[0].as_py()
        if self._last_clip is not None and cid <= self._last_clip:
            raise InputError(
                f"rows are not sorted by clip_id (clip '{cid}' follows '{self._last_clip}')",
                file=str(self.path), row=self._row0, field="clip_id")
        parts = []
        start_row, start_file = self._row0, self.path
        while self._fill():
            ids = self._buffer.column("clip_id")
            same = pc.equal(ids, cid)
            n = self._buffer.num_rows
            # rows of this clip are contiguous at the start of the buffer
            first_other = pc.index(same, False).as_py()
            k = n if first_other == -1 else first_other
            parts.append(self._buffer.slice(0, k))
            self._buffer = self._buffer.slice(k)
            self._row0 += k
            if k < n:
                break
        self._last_clip = cid
        return cid, pa.concat_tables(parts), start_row, start_file


def stream_clips(ds, clip_ids: Iterable[str] | None = None, resume_after: str | None = None
                 ) -> Iterator[Clip]:
    """Yield clips in clip_id order, streaming all four tables side by side.

    ``clip_ids``, when given, restricts which clips are built (others are read past); the
    clips up to ``resume_after`` are built and checked but not yielded (a full pass taken
    over after they were yielded)."""
    wanted = None if clip_ids is None else set(clip_ids)
    start = min(wanted) if wanted else None
    end = max(wanted) if wanted else None
    streams = {n: _TableStream(n, ds.files[n], ds.columns(n), start, end)
               for n in TABLES}
    known = set(ds.clip_ids)
    for cid in ds.clip_ids:
        if start is not None and cid < start:  # before the wanted range: rows may remain
            for st in streams.values():  # in a partly skipped row group; read past them
                if st.peek() == cid:
                    st.take()
            continue
        groups: dict[str, tuple[pa.Table, int] | None] = {}
        for name in TABLES:
            st = streams[name]
            head = st.peek()
            if head is not None and head < cid:
                what = ("rows are not grouped and sorted by clip_id" if head in known
                        else "is not listed in the clips table")
                raise InputError(f"clip '{head}' {what}", file=str(st.path), row=st._row0,
                                 field="clip_id")
            if head == cid:
                _, tbl, row0, f = st.take()
                groups[name] = (tbl, row0, f)
            else:
                groups[name] = None
        if wanted is not None and cid not in wanted:
            continue
        clip = build_clip(ds, cid, groups)
        if resume_after is None or cid > resume_after:
            yield clip
        if wanted is not None:
            wanted.discard(cid)
            if not wanted:
                return  # nothing more to build: the rest is not read
    for name in ("vehicle", "ego_poses", "obstacles"):
        head = streams[name].peek()
        if head is not None:
            what = "is not listed in the clips table" if head not in known else \
                "rows are not sorted by clip_id"
            raise InputError(f"clip '{head}' {what}", file=str(streams[name].path),
                             row=streams[name]._row0, field="clip_id")


def build_clip(ds, cid: str, groups: dict[str, tuple[pa.Table, int, Path] | None]) -> Clip:
    """One clip from its rows of each table (``(table, first row in its file or -1, file)``,
    None when the table has no row of it), checked column by column."""
    clips_tbl, crow, cfile = groups["clips"]
    cfile = str(cfile)
    if clips_tbl.num_rows != 1:
        raise InputError(f"clip '{cid}' appears {clips_tbl.num_rows} times",
                         file=cfile, row=crow, field="clip_id")
    crow_d = clips_tbl.to_pylist()[0]
    lo, hi = crow_d.get("label_t_min_us"), crow_d.get("label_t_max_us")
    if (lo is None) != (hi is None):
        raise InputError("label_t_min_us and label_t_max_us must both be set or both null",
                         file=cfile, row=crow, field="label_t_min_us")
    if lo is not None and hi < lo:
        raise InputError("label_t_max_us < label_t_min_us",
                         file=cfile, row=crow, field="label_t_max_us")
    if crow_d["source"] is None:
        raise InputError("null value in a required column", file=cfile,
                         row=crow, field="source")
    attrs = {c: crow_d.get(c) for c in ds.clip_attr_columns}
    vehicle, vehicle_issue = _vehicle(cid, groups["vehicle"])
    ego = _ego(ds, cid, groups["ego_poses"])
    obstacles = _obstacles(ds, cid, groups["obstacles"])
    return Clip(clip_id=cid, source=str(crow_d["source"]), ego=ego, obstacles=obstacles,
                vehicle=vehicle, label_t_min_us=lo, label_t_max_us=hi, attrs=attrs,
                vehicle_issue=vehicle_issue)

def _vehicle(cid: str, group) -> tuple[VehicleGeometry | None, str | None]:
    if group is None:
        return None, None
    tbl, row0, path = group
    path = str(path)
    if tbl.num_rows != 1:
        raise InputError(f"clip '{cid}' has {tbl.num_rows} vehicle rows", file=path,
                         row=row0, field="clip_id")
    return vehicle_from_row(tbl.to_pylist()[0], path, None if row0 < 0 else row0)

def _ego(ds, cid: str, group) -> EgoPoses:
    if group is None:
        f = np.zeros(0)
        return EgoPoses(np.zeros(0, dtype=np.int64), f, f.copy(), f.copy())
    tbl, row0, path = group
    path = str(path)
    cols = {c: _np(tbl, c, path, row0, required=(c in ("t_us", "x", "y", "yaw")))
            for c in ["t_us", "x", "y", "yaw"] + ds.optional["ego_poses"]}
    t = cols["t_us"]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise InputError("egomotion time stamps are not strictly increasing",
                         file=path, row=_row(row0, bad[0] + 1), field="t_us")
    sp = cols.get("speed")
    if sp is not None:  # a magnitude; NaN (null) means "not recorded"
        ok = (sp >= -EGO_SPEED_NOISE_MPS) & (sp <= MAX_EGO_SPEED_MPS)
        bad = np.flatnonzero(~np.isnan(sp) & ~ok)
        if bad.size:
            raise InputError(f"ego speed {float(sp[bad[0]])!r} m/s is outside "
                             f"[-{EGO_SPEED_NOISE_MPS:g}, {MAX_EGO_SPEED_MPS:g}] (a speed "
                             f"magnitude, docs/adapters.md)", file=path,
                             row=_row(row0, bad[0]), field="speed")
    return EgoPoses(t_us=t, x=cols["x"], y=cols["y"], yaw=cols["yaw"], z=cols.get("z"),
                    vx=cols.get("vx"), vy=cols.get("vy"), speed=cols.get("speed"))

def _obstacles(ds, cid: str, group) -> Obstacles:
    if group is None:
        return Obstacles.empty()
    tbl, row0, path = group
    path = str(path)
    req = ["t_us", "x", "y", "yaw", "length", "width"]
    cols = {c: _np(tbl, c, path, row0, required=c in req)
            for c in req + [c for c in ds.optional["obstacles"] if c != "source"]}
    for key in ("length", "width"):
        bad = np.flatnonzero(~(cols[key] > 0))
        if bad.size:
            raise InputError(f"box {key} must be positive, got {cols[key][bad[0]]}",
                             file=path, row=_row(row0, bad[0]), field=key)
    track = _str_codes(tbl, "track_id", path, row0)
    cls = _str_codes(tbl, "label_class", path, row0)
    if not _tracks_ok_fast(cols["t_us"], track.codes):  # find the first bad row
        _check_track_times(cols["t_us"], track.codes, track.values(), path, row0)
    src = _str_col(tbl, "source", path, row0, nullable=True) \
        if "source" in ds.optional["obstacles"] else None
    obs = Obstacles(t_us=cols["t_us"], track_id=track, label_class=cls, x=cols["x"],
                    y=cols["y"], yaw=cols["yaw"], length=cols["length"],
                    width=cols["width"], z=cols.get("z"), height=cols.get("height"),
                    vx=cols.get("vx"), vy=cols.get("vy"), source=src)
    return obs
