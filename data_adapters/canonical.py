"""The canonical clip form and its Parquet layout (docs/adapters.md#0-the-canonical-dataset).

A dataset is a directory holding four tables, each a Parquet file (``clips.parquet``) or a
directory of Parquet parts (``clips/``): ``clips``, ``vehicle``, ``ego_poses`` and ``obstacles``.
Rows are sorted by ``(clip_id, t_us)``; the reader streams the tables side by side and yields one
:class:`Clip` at a time, so memory is bounded by the largest clip, never the dataset.

Units: metres, radians, m/s; time stamps are int64 microseconds on the clip clock (may be
negative). Poses and boxes are in the clip's world frame: ego poses are the rear-axle point, boxes
are centred on the box centre.
"""

from __future__ import annotations

import hashlib
import os
import weakref
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from .errors import InputError
from .table_files import check_order, check_unique_columns, discover, open_parquet

SCHEMA_VERSION = "1"
SCHEMA_VERSION_KEY = b"navsim_lite.schema_version"
TABLES = ("clips", "vehicle", "ego_poses", "obstacles")

# (name, arrow type) — required then optional, per table.
_STR = pa.string()
_I64 = pa.int64()
_F64 = pa.float64()
REQUIRED: dict[str, list[tuple[str, pa.DataType]]] = {
    "clips": [("clip_id", _STR), ("source", _STR)],
    "vehicle": [
        ("clip_id", _STR),
        ("length", _F64),
        ("width", _F64),
        ("wheelbase", _F64),
        ("rear_axle_to_bbox_center", _F64),
    ],
    "ego_poses": [("clip_id", _STR), ("t_us", _I64), ("x", _F64), ("y", _F64), ("yaw", _F64)],
    "obstacles": [
        ("clip_id", _STR),
        ("t_us", _I64),
        ("track_id", _STR),
        ("label_class", _STR),
        ("x", _F64),
        ("y", _F64),
        ("yaw", _F64),
        ("length", _F64),
        ("width", _F64),
    ],
}
OPTIONAL: dict[str, list[tuple[str, pa.DataType]]] = {
    "clips": [("label_t_min_us", _I64), ("label_t_max_us", _I64)],
    "vehicle": [("height", _F64)],
    "ego_poses": [("z", _F64), ("vx", _F64), ("vy", _F64), ("speed", _F64)],
    "obstacles": [("z", _F64), ("height", _F64), ("vx", _F64), ("vy", _F64), ("source", _STR)],
}
# A recorded ego `speed` is a magnitude (m/s): outside [-EGO_SPEED_NOISE_MPS, MAX_EGO_SPEED_MPS]
# it is bad input (sensor noise around standstill may dip just below 0).
MAX_EGO_SPEED_MPS = 150.0
EGO_SPEED_NOISE_MPS = 0.1


@dataclass(frozen=True)
class VehicleGeometry:
    """Ego vehicle geometry in metres. ``rear_axle_to_bbox_center`` is ℓr, the forward offset of
    the bounding-box centre (which stands in for the centre of gravity) from the rear axle."""

    length: float
    width: float
    wheelbase: float
    rear_axle_to_bbox_center: float
    height: float | None = None


@dataclass
class EgoPoses:
    """Recorded ego rear-axle poses, world frame. Optional columns are ``None`` when absent from
    the table; a null value inside a present column is NaN."""

    t_us: np.ndarray  # int64, strictly increasing
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    z: np.ndarray | None = None
    vx: np.ndarray | None = None  # world frame, m/s
    vy: np.ndarray | None = None
    speed: np.ndarray | None = None  # m/s

    def __len__(self) -> int:
        return int(self.t_us.shape[0])


@dataclass
class Obstacles:
    """Recorded obstacle boxes, world frame, one row per (track, observation time)."""

    t_us: np.ndarray  # int64
    track_id: np.ndarray  # object array of str
    label_class: np.ndarray  # object array of str
    x: np.ndarray  # box centre
    y: np.ndarray
    yaw: np.ndarray
    length: np.ndarray  # along the box heading
    width: np.ndarray
    z: np.ndarray | None = None
    height: np.ndarray | None = None
    vx: np.ndarray | None = None  # recorded world-frame velocity, m/s (NaN where null)
    vy: np.ndarray | None = None
    source: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    @staticmethod
    def empty() -> Obstacles:
        f = np.zeros(0, dtype=np.float64)
        s = np.zeros(0, dtype=object)
        return Obstacles(np.zeros(0, dtype=np.int64), s, s.copy(), f, f.copy(), f.copy(),
                         f.copy(), f.copy())


@dataclass
class Clip:
    """One logged clip in canonical form.

    ``label_t_min_us``/``label_t_max_us`` bound the obstacle-label coverage; both ``None`` means the
    clip has no obstacle labels at all ("unknown traffic", never "empty road"). ``vehicle`` is
    ``None`` when the clip has no vehicle metadata. ``attrs`` holds extra ``clips`` columns
    (e.g. a scenario tag) for slicing reports.
    """

    clip_id: str
    source: str
    ego: EgoPoses
    obstacles: Obstacles
    vehicle: VehicleGeometry | None
    label_t_min_us: int | None = None
    label_t_max_us: int | None = None
    attrs: dict[str, Any] = field(default_factory=dict)
    vehicle_issue: str | None = None  # why ``vehicle`` is None although a row exists

    @property
    def has_labels(self) -> bool:
        return self.label_t_min_us is not None and self.label_t_max_us is not None


# --------------------------------------------------------------------------------------------
# Reading


def _table_path(root: Path, name: str) -> Path | None:
    for cand in (root / f"{name}.parquet", root / name):
        if cand.exists():
            return cand
    return None


def _check_schema(name: str, path: Path, schema: pa.Schema) -> list[str]:
    """Check required columns and dtypes; return the optional columns present."""
    for col, typ in REQUIRED[name]:
        if col not in schema.names:
            raise InputError(f"missing required column '{col}' in table '{name}'",
                             file=str(path), field=col)
        _check_type(name, path, col, schema.field(col).type, typ)
    present = []
    for col, typ in OPTIONAL[name]:
        if col in schema.names:
            _check_type(name, path, col, schema.field(col).type, typ)
            present.append(col)
    return present


def _check_type(name: str, path: Path, col: str, got: pa.DataType, want: pa.DataType) -> None:
    if pa.types.is_dictionary(got):
        got = got.value_type
    ok = (
        (pa.types.is_string(want) and (pa.types.is_string(got) or pa.types.is_large_string(got)))
        or (pa.types.is_int64(want) and pa.types.is_integer(got))
        or (pa.types.is_float64(want) and (pa.types.is_floating(got) or pa.types.is_integer(got)))
    )
    if not ok:
        raise InputError(f"column '{col}' of table '{name}' has type {got}, expected {want}",
                         file=str(path), field=col)


def _parquet_file(path: Path) -> pq.ParquetFile:
    """Open each file once per process (parsing a footer costs ~2 ms and parts reread often);
    keyed by size and modification time, so a rewritten file is opened afresh."""
    st = os.stat(path)
    return _open_parquet(str(path), st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=64)
def _open_parquet(path: str, mtime_ns: int, size: int) -> pq.ParquetFile:  # noqa: ARG001
    return open_parquet(Path(path))  # (mtime, size) only key the cache


def _row_group_index(files: list[Path]):
    return _row_group_index_of(tuple((f, os.stat(f).st_mtime_ns, os.stat(f).st_size)
                                     for f in files))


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


class CanonicalDataset:
    """A canonical dataset directory, opened and schema-checked; clips are read lazily."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError("dataset directory does not exist", file=str(self.root))
        self.paths: dict[str, Path] = {}
        self.files: dict[str, list[Path]] = {}  # the parts of each table, in content order
        self.optional: dict[str, list[str]] = {}
        for name in TABLES:
            p = _table_path(self.root, name)
            if p is None:
                raise InputError(f"missing table '{name}' ({name}.parquet or {name}/)",
                                 file=str(self.root))
            files = discover(p)
            present = None
            for f in files:  # every part must have the table's columns and types
                schema = _parquet_file(f).schema_arrow
                check_unique_columns(f, schema)
                opt = _check_schema(name, f, schema)
                if present is not None and opt != present:
                    raise InputError(f"optional columns {opt} differ from those of "
                                     f"{files[0]} ({present})", file=str(f))
                present = opt
            self.optional[name] = present
            self.paths[name] = p
            self.files[name] = files
        clips_schema = _parquet_file(self.files["clips"][0]).schema_arrow
        known = {c for c, _ in REQUIRED["clips"] + OPTIONAL["clips"]}
        self.clip_attr_columns = [c for c in clips_schema.names if c not in known]
        self.clip_ids: list[str] = []
        for f in self.files["clips"]:
            try:
                col = _parquet_file(f).read(columns=["clip_id"]).column("clip_id")
            except (OSError, pa.ArrowException) as exc:
                raise InputError(f"not a readable Parquet file ({exc})", file=str(f)) from None
            ids = col.to_pylist()
            for i, cid in enumerate(ids):
                if cid is None:
                    raise InputError("null clip_id", file=str(f), row=i, field="clip_id")
                if self.clip_ids and cid <= self.clip_ids[-1]:
                    raise InputError(
                        f"clips are not sorted by clip_id or repeat ('{cid}' after "
                        f"'{self.clip_ids[-1]}')", file=str(f), row=i, field="clip_id")
                self.clip_ids.append(str(cid))

    def __len__(self) -> int:
        return len(self.clip_ids)

    def check_rows(self) -> None:
        """One streaming pass over the ``clip_id`` column of every table: rows grouped and
        sorted by clip_id across all parts, every clip listed in ``clips``. Raises
        :class:`InputError` naming the file and row; memory is one record batch."""
        known = pa.array(self.clip_ids, pa.string())
        for name in ("vehicle", "ego_poses", "obstacles"):
            check_order(self.files[name], known, name)

    def input_files(self) -> list[Path]:
        """Every file this dataset reads (for pinning a run's inputs)."""
        return [f for name in TABLES for f in self.files[name]]

    def fingerprint(self) -> str:
        """sha256 over every Parquet file's relative path, size and content."""
        h = hashlib.sha256()
        for name in TABLES:
            for f in self.files[name]:
                h.update(str(f.relative_to(self.root)).encode())
                with open(f, "rb") as fh:
                    for chunk in iter(lambda: fh.read(1 << 20), b""):
                        h.update(chunk)
        return h.hexdigest()

    def _columns(self, name: str) -> list[str]:
        cols = [c for c, _ in REQUIRED[name]] + self.optional[name]
        if name == "clips":
            cols += self.clip_attr_columns
        return cols

    def iter_clips(self, clip_ids: Iterable[str] | None = None) -> Iterator[Clip]:
        """Yield clips in clip_id order, streaming all four tables side by side.

        ``clip_ids``, when given, restricts which clips are built (others are read past)."""
        wanted = None if clip_ids is None else set(clip_ids)
        start = min(wanted) if wanted else None
        end = max(wanted) if wanted else None
        streams = {n: _TableStream(n, self.files[n], self._columns(n), start, end)
                   for n in TABLES}
        known = set(self.clip_ids)
        for cid in self.clip_ids:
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
            yield self._build(cid, groups)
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

    def read_clip(self, clip_id: str) -> Clip:
        """Read a single clip by filtering each table (random access)."""
        if clip_id not in set(self.clip_ids):
            raise InputError(f"unknown clip '{clip_id}'", file=str(self.root), field="clip_id")
        groups = {}
        for name in TABLES:
            dset = ds.dataset([str(f) for f in self.files[name]], format="parquet")
            tbl = dset.to_table(columns=self._columns(name),
                                filter=pc.field("clip_id") == clip_id)
            groups[name] = (tbl, -1, self.paths[name]) if tbl.num_rows else None
        return self._build(clip_id, groups)

    # ----------------------------------------------------------------------------------------
    def _build(self, cid: str, groups: dict[str, tuple[pa.Table, int, Path] | None]) -> Clip:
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
        attrs = {c: crow_d.get(c) for c in self.clip_attr_columns}
        vehicle, vehicle_issue = self._vehicle(cid, groups["vehicle"])
        ego = self._ego(cid, groups["ego_poses"])
        obstacles = self._obstacles(cid, groups["obstacles"])
        return Clip(clip_id=cid, source=str(crow_d["source"]), ego=ego, obstacles=obstacles,
                    vehicle=vehicle, label_t_min_us=lo, label_t_max_us=hi, attrs=attrs,
                    vehicle_issue=vehicle_issue)

    def _vehicle(self, cid: str, group) -> tuple[VehicleGeometry | None, str | None]:
        if group is None:
            return None, None
        tbl, row0, path = group
        path = str(path)
        if tbl.num_rows != 1:
            raise InputError(f"clip '{cid}' has {tbl.num_rows} vehicle rows", file=path,
                             row=row0, field="clip_id")
        return vehicle_from_row(tbl.to_pylist()[0], path, None if row0 < 0 else row0)

    def _ego(self, cid: str, group) -> EgoPoses:
        if group is None:
            f = np.zeros(0)
            return EgoPoses(np.zeros(0, dtype=np.int64), f, f.copy(), f.copy())
        tbl, row0, path = group
        path = str(path)
        cols = {c: _np(tbl, c, path, row0, required=(c in ("t_us", "x", "y", "yaw")))
                for c in ["t_us", "x", "y", "yaw"] + self.optional["ego_poses"]}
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

    def _obstacles(self, cid: str, group) -> Obstacles:
        if group is None:
            return Obstacles.empty()
        tbl, row0, path = group
        path = str(path)
        req = ["t_us", "x", "y", "yaw", "length", "width"]
        cols = {c: _np(tbl, c, path, row0, required=c in req)
                for c in req + [c for c in self.optional["obstacles"] if c != "source"]}
        for key in ("length", "width"):
            bad = np.flatnonzero(~(cols[key] > 0))
            if bad.size:
                raise InputError(f"box {key} must be positive, got {cols[key][bad[0]]}",
                                 file=path, row=_row(row0, bad[0]), field=key)
        track, track_enc = _str_codes(tbl, "track_id", path, row0)
        cls, cls_enc = _str_codes(tbl, "label_class", path, row0)
        codes = track_enc[1]
        if not _tracks_ok_fast(cols["t_us"], codes):  # find the first bad row
            _check_track_times(cols["t_us"], codes, track, path, row0)
        src = _str_col(tbl, "source", path, row0, nullable=True) \
            if "source" in self.optional["obstacles"] else None
        obs = Obstacles(t_us=cols["t_us"], track_id=track, label_class=cls, x=cols["x"],
                        y=cols["y"], yaw=cols["yaw"], length=cols["length"],
                        width=cols["width"], z=cols.get("z"), height=cols.get("height"),
                        vx=cols.get("vx"), vy=cols.get("vy"), source=src)
        _keep_codes(track, track_enc)
        _keep_codes(cls, cls_enc)
        return obs


def _tracks_ok_fast(t: np.ndarray, codes: np.ndarray) -> bool:
    """True when the rows are sorted by t_us and no track has two rows at one time stamp,
    which together mean every track's time stamps strictly increase: one sort of an int64
    key (time offset × tracks + track code) instead of a two-key lexsort. False means "look
    closer" (:func:`_check_track_times` finds and reports the first bad row)."""
    n = len(t)
    if n < 2:
        return True
    if np.any(t[1:] < t[:-1]):
        return False
    k = int(codes.max()) + 1
    span = int(t[-1]) - int(t[0])
    if span >= (1 << 62) // k:  # the key would overflow int64
        return False
    key = (t - t[0]) * k + codes
    key.sort(kind="stable")
    return not bool(np.any(key[1:] == key[:-1]))


def _check_track_times(t: np.ndarray, codes: np.ndarray, track: np.ndarray, path: str,
                       row0: int) -> None:
    """Raise :class:`InputError` at the first row whose track's time stamps do not strictly
    increase (rows in (track, time) order), else at the first row out of t_us order."""
    order = np.lexsort((t, codes))
    ts, tr = t[order], track[order]
    same = codes[order][1:] == codes[order][:-1]
    bad = np.flatnonzero(same & (np.diff(ts) <= 0))
    if bad.size:
        raise InputError(
            f"time stamps of track '{tr[bad[0] + 1]}' are not strictly increasing",
            file=path, row=_row(row0, order[bad[0] + 1]), field="t_us")
    bad = np.flatnonzero(np.diff(t) < 0)
    if bad.size:
        raise InputError("rows are not sorted by t_us within the clip", file=path,
                         row=_row(row0, bad[0] + 1), field="t_us")


VEHICLE_FIELDS = ("length", "width", "wheelbase", "rear_axle_to_bbox_center")


def vehicle_from_row(d: dict, file: str, row: int | None
                     ) -> tuple[VehicleGeometry | None, str | None]:
    """Vehicle geometry from one metadata row (any source).

    A required field that is null or NaN means the clip has no usable vehicle metadata: the
    result is ``(None, reason)`` and the scorer skips the clip with that reason (docs/protocol.md#3-rollout-kinematic-bicycle-pure-pursuit-pid).
    A present but impossible value (infinite, or a non-positive length, width or wheelbase) is
    bad input: :class:`InputError` naming the file, row and field."""
    missing = [k for k in VEHICLE_FIELDS
               if d.get(k) is None or (isinstance(d[k], float) and np.isnan(d[k]))]
    if missing:
        return None, f"{', '.join(missing)} missing"
    for key in VEHICLE_FIELDS:
        v = float(d[key])
        positive = key != "rear_axle_to_bbox_center"
        if not np.isfinite(v) or (positive and v <= 0):
            what = "a positive finite number" if positive else "finite"
            raise InputError(f"vehicle {key} must be {what}, got {v}", file=file, row=row,
                             field=key)
    h = d.get("height")
    return VehicleGeometry(float(d["length"]), float(d["width"]), float(d["wheelbase"]),
                           float(d["rear_axle_to_bbox_center"]),
                           None if h is None or not np.isfinite(h) else float(h)), None


def track_codes(track_id: np.ndarray) -> np.ndarray:
    """Integer codes of track ids that sort like the ids themselves (int64, one per row)."""
    enc = pa.array(track_id, type=pa.string()).dictionary_encode()
    names = np.array(enc.dictionary.to_pylist(), dtype=object)
    rank = np.empty(len(names), dtype=np.int64)
    rank[np.argsort(names.astype(str), kind="stable")] = np.arange(len(names))
    return rank[enc.indices.to_numpy(zero_copy_only=False)]


# Sorted codes of the string arrays the canonical reader built (``track_id``, ``label_class``),
# computed while the strings were still dictionary-encoded Arrow: keyed by the array's id,
# checked to be that very array (a weak reference) and dropped when the array goes. Kept
# outside ``Obstacles`` so that its fields stay exactly the public ones.
_KEPT_CODES: dict[int, tuple[weakref.ref, tuple[np.ndarray, np.ndarray]]] = {}


def _keep_codes(values: np.ndarray, enc: tuple[np.ndarray, np.ndarray]) -> None:
    key = id(values)
    _KEPT_CODES[key] = (weakref.ref(values), enc)
    weakref.finalize(values, _KEPT_CODES.pop, key, None)


def string_codes(obstacles: Obstacles, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(sorted distinct values, int64 code of each row in them) of ``obstacles.track_id`` or
    ``.label_class``: the codes sort like the strings (``track_codes``). Taken from what the
    canonical reader kept when the attribute is still the array it built, else computed."""
    values = getattr(obstacles, name)
    kept = _KEPT_CODES.get(id(values))
    if kept is not None and kept[0]() is values and len(kept[1][1]) == len(values):
        return kept[1]
    return _sorted_codes(values)


def _sorted_codes(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sorted distinct strings, code of each value in them), by one dictionary encoding."""
    enc = pa.array(values, type=pa.string()).dictionary_encode()
    return _ranked(enc)


def _ranked(enc: pa.DictionaryArray) -> tuple[np.ndarray, np.ndarray]:
    names = np.array(enc.dictionary.to_pylist(), dtype=object)
    order = np.argsort(names.astype(str), kind="stable")
    rank = np.empty(len(names), dtype=np.int64)
    rank[order] = np.arange(len(names))
    return names[order], rank[enc.indices.to_numpy(zero_copy_only=False)]


def _row(row0: int, i: int) -> int | None:
    return None if row0 < 0 else int(row0 + i)


def _np(tbl: pa.Table, col: str, path: str, row0: int, required: bool) -> np.ndarray:
    arr = tbl.column(col)
    if arr.null_count and required:
        i = pc.index(pc.is_null(arr), True).as_py()
        raise InputError("null value in a required column", file=path, row=_row(row0, i),
                         field=col)
    if col == "t_us":
        return arr.to_numpy().astype(np.int64)
    out = arr.cast(pa.float64()).to_numpy(zero_copy_only=False).astype(np.float64)
    if required:
        bad = np.flatnonzero(~np.isfinite(out))
        if bad.size:
            raise InputError(f"non-finite value {out[bad[0]]}", file=path,
                             row=_row(row0, bad[0]), field=col)
    return out


def _str_col(tbl: pa.Table, col: str, path: str, row0: int, nullable: bool = False) -> np.ndarray:
    """A string column as an object array (None where null, when ``nullable``), from one
    dictionary encoding: one Python object per distinct string, not per row."""
    arr = tbl.column(col)
    if pa.types.is_dictionary(arr.type):
        arr = arr.cast(pa.string())
    if arr.null_count and not nullable:
        i = pc.index(pc.is_null(arr), True).as_py()
        raise InputError("null value in a required column", file=path, row=_row(row0, i),
                         field=col)
    arr = arr.combine_chunks() if arr.num_chunks != 1 else arr.chunk(0)
    enc = arr.dictionary_encode()
    names = np.array(enc.dictionary.to_pylist() + [None], dtype=object)
    idx = enc.indices.fill_null(len(names) - 1) if enc.null_count else enc.indices
    return names[idx.to_numpy(zero_copy_only=False)]


def _str_codes(tbl: pa.Table, col: str, path: str, row0: int
               ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """A required string column as an object array plus its sorted codes (``string_codes``),
    built from one dictionary encoding: each distinct string becomes one Python object, shared
    by its rows (no Python object per row)."""
    arr = tbl.column(col)
    if arr.null_count:
        i = pc.index(pc.is_null(arr), True).as_py()
        raise InputError("null value in a required column", file=path, row=_row(row0, i),
                         field=col)
    if pa.types.is_dictionary(arr.type):
        arr = arr.cast(pa.string())
    arr = arr.combine_chunks() if arr.num_chunks != 1 else arr.chunk(0)
    names, codes = _ranked(arr.dictionary_encode())
    return names[codes], (names, codes)
