"""The part reader of a canonical dataset (docs/adapters.md#0-the-canonical-dataset): consecutive
clips read together (a scoring part: whole clips, ~1000 observations).

Per table and file, the row groups of the part's clip range (chosen from the footer's
``clip_id`` statistics as the streaming reader chooses them, by bisection where they are in
order; empty row groups left out) are read in one call, string columns as dictionaries;
columns that the statistics show null in every row, and ``clip_id`` where each row group holds
one clip, are not read but made. Every check the streaming reader makes on these rows is then made once
for the whole part with numpy (rows grouped and sorted by clip_id and listed in ``clips``, no
nulls in required columns, finite values, positive box sizes, ego time stamps strictly
increasing per clip, obstacle rows by time with no track twice at one time stamp, the ego speed
range, one ``clips`` and at most one ``vehicle`` row per clip), and each :class:`Clip` is built
from views of the part's arrays, with the same values and dtypes as the streaming reader's.

This reader never reports bad input itself: when any check fails (or a layout it does not take
turns up) it answers None and the caller reads the request with the streaming reader
(``canonical_stream``), whose errors name the file, row and field of the first bad value.

``track_id`` and ``label_class`` become one sorted names array per part and an int64 code per
row that sorts like the strings; ``string_codes`` answers them for the arrays built here."""

from __future__ import annotations

import os
from bisect import bisect_left, bisect_right
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from .canonical_stream import _files_key, _parquet_file, _row_group_index_of
from .canonical_types import (
    EGO_SPEED_NOISE_MPS,
    MAX_EGO_SPEED_MPS,
    REQUIRED,
    TABLES,
    Clip,
    CodedStrings,
    EgoPoses,
    Obstacles,
    vehicle_from_row,
)
from .errors import InputError

_EGO_REQ = ("x", "y", "yaw")
_OBS_REQ = ("x", "y", "yaw", "length", "width")


class _Decline(Exception):
    """A check failed or the layout is not one this reader takes: use the streaming reader."""


def read_part(ds, wanted: list[str], until: str | None = None, *, start: str | None = None,
              to_end: bool = False) -> list[Clip] | None:
    """The clips ``wanted`` (sorted, distinct, non-empty) of dataset ``ds``, in clip_id order;
    None when the streaming reader must read them (see the module docstring). The rows from
    ``start`` (default ``wanted[0]``) to ``until`` (default ``wanted[-1]``; with ``to_end``, to
    the end of each table) are read and checked."""
    index = ds.clip_index
    if any(c not in index for c in wanted):
        return None
    start = wanted[0] if start is None else start
    end = None if to_end else wanted[-1] if until is None else until
    try:
        tables = {}
        for name in TABLES:
            whole = _whole(ds, name, index) if name in _SMALL_TABLES else None
            tables[name] = whole or _read(ds, name, start, end, index)
        return _build(ds, wanted, index, tables)
    except (_Decline, InputError, OSError, pa.ArrowException):
        return None


@lru_cache(maxsize=64)
def _dict_file(path: str, mtime_ns: int, size: int,  # noqa: ARG001 (cache key)
               strings: tuple[str, ...]) -> tuple[pq.ParquetFile, dict[str, int]]:
    """The file opened to read ``strings`` as dictionaries (from the footer already parsed),
    and the index of each top-level leaf column in its row groups."""
    md = _parquet_file(Path(path)).metadata
    pf = pq.ParquetFile(path, metadata=md, read_dictionary=list(strings), pre_buffer=False)
    return pf, {md.schema.column(i).path: i for i in range(md.num_columns)}


@dataclass(frozen=True)
class _FilePlan:
    """One file of a table, from its footer: per row group the min and max clip_id (None
    without statistics) and the rows; for the non-empty row groups (``keep``) their mins,
    maxes and cumulative rows, and ``monotone`` when they all have statistics and neither the
    mins nor the maxes decrease (then bisection finds the row groups of a clip range). Empty
    row groups (the writer's, for a clip without rows in a table) hold nothing to read."""

    path: Path
    mins: tuple
    maxes: tuple
    sizes: tuple
    keep: tuple
    kmins: tuple
    kmaxes: tuple
    kcum: np.ndarray
    monotone: bool

    def groups(self, start: str, end: str | None) -> list[int]:
        """The non-empty row groups the streaming reader reads for the range [start, end]:
        from the first that may hold a clip >= start to the last whose first clip is <= end
        (None: to the last)."""
        if self.monotone:
            p0 = bisect_left(self.kmaxes, start)
            p1 = len(self.keep) if end is None else bisect_right(self.kmins, end)
            return list(self.keep[p0:max(p0, p1)])
        groups: list[int] = []
        for g, (lo, hi) in enumerate(zip(self.mins, self.maxes)):
            if hi is not None and hi < start and not groups:
                continue
            if lo is not None and end is not None and lo > end:
                break
            groups.append(g)
        return [g for g in groups if self.sizes[g]]


def table_plan(files: list[Path]) -> tuple[tuple[_FilePlan, ...], int]:
    """The footer summary of a table's files (kept while they are unchanged) and its rows."""
    return _table_plan(_files_key(files))


@lru_cache(maxsize=64)
def _table_plan(key: tuple) -> tuple[tuple[_FilePlan, ...], int]:
    out = []
    for f, mins, maxes, sizes in _row_group_index_of(key):
        keep = tuple(g for g, n in enumerate(sizes) if n)
        kmins, kmaxes = tuple(mins[g] for g in keep), tuple(maxes[g] for g in keep)
        monotone = not any(v is None for v in kmins + kmaxes) and \
            all(a <= b for a, b in zip(kmins, kmins[1:])) and \
            all(a <= b for a, b in zip(kmaxes, kmaxes[1:]))
        kcum = np.concatenate([[0], np.cumsum([sizes[g] for g in keep], dtype=np.int64)])
        out.append(_FilePlan(f, mins, maxes, sizes, keep, kmins, kmaxes, kcum, monotone))
    return tuple(out), sum(int(p.kcum[-1]) for p in out)


class _Table:
    """One table's rows of the part: the Arrow table of the columns read, each row's clip
    position and the columns left unread because the footer shows them all null."""

    def __init__(self, tbl: pa.Table | None, clip: np.ndarray, nulls: set[str],
                 rows: list[dict] | None = None) -> None:
        self.tbl = tbl
        self.clip = clip  # int64 position of each row's clip_id in the clips table
        self.n = len(clip)
        self.nulls = nulls
        self._rows = rows

    def bounds(self, want: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First and end row of each wanted clip position (equal when it has no row)."""
        return (np.searchsorted(self.clip, want, "left"),
                np.searchsorted(self.clip, want, "right"))

    def rows(self) -> list[dict]:
        """The rows as Python dicts (small tables only)."""
        if self._rows is None:
            self._rows = [] if self.tbl is None else self.tbl.to_pylist()
        return self._rows


# The one-row-per-clip tables, read whole once per process while small (their row groups are a
# few rows each, so reading a part's row groups costs more than keeping the whole table).
_SMALL_TABLES = ("clips", "vehicle")
_SMALL_ROWS = 1 << 16
_WHOLE: dict[tuple, _Table | None] = {}


def _whole(ds, name: str, index: dict[str, int]) -> _Table | None:
    """All rows of the small table ``name`` (checked once: sorted by clip_id, every clip
    listed in ``clips``), kept while its files and the ``clips`` files are unchanged; None when
    it is not small. Declines when a check fails."""
    key = [name, tuple(ds.columns(name))]
    for n in (name, "clips"):
        for f in ds.files[n]:
            st = os.stat(f)
            if n == name and _parquet_file(f).metadata.num_rows > _SMALL_ROWS:
                return None
            key.append((str(f), st.st_mtime_ns, st.st_size))
    key = tuple(key)
    if key not in _WHOLE:
        if len(_WHOLE) >= 8:
            _WHOLE.pop(next(iter(_WHOLE)))
        try:
            first, last = ds.clip_ids[0], ds.clip_ids[-1]
            t = _read(ds, name, first, last, index, whole=True)
            t.rows()
            _WHOLE[key] = t
        except _Decline:
            _WHOLE[key] = None
    t = _WHOLE[key]
    if t is None:
        raise _Decline
    return t


def _read(ds, name: str, start: str, end: str | None, index: dict[str, int],
          whole: bool = False) -> _Table:
    """The part's rows of table ``name``. From the footer statistics of the row groups read:
    a column null in every row is not read (the streaming reader's NaN or None is made), and
    when each row group holds a single clip_id, that column is not read either."""
    strings = tuple(c for c, t in REQUIRED[name] if t == pa.string())
    if name == "obstacles" and "source" in ds.optional[name]:
        strings += ("source",)
    optional = ds.optional[name] if name in ("ego_poses", "obstacles") else []
    reads, nulls, single, runs = [], set(optional), True, []
    for fp in table_plan(ds.files[name])[0]:
        mins, maxes, sizes = fp.mins, fp.maxes, fp.sizes
        groups = list(fp.keep) if whole else fp.groups(start, end)
        if not groups:
            continue
        st = os.stat(fp.path)
        pf, leaf = _dict_file(str(fp.path), st.st_mtime_ns, st.st_size, strings)
        md = pf.metadata
        for g in groups:
            rg = md.row_group(g)
            nulls = {c for c in nulls if _null_count(rg, leaf.get(c)) == sizes[g]}
            single = single and mins[g] is not None and mins[g] == maxes[g] and \
                _null_count(rg, leaf.get("clip_id")) == 0
            runs.append((mins[g], sizes[g]))
        reads.append((pf, groups))
    if not reads:
        return _Table(None, np.zeros(0, np.int64), set())
    cols = [c for c in ds.columns(name) if c not in nulls and (c != "clip_id" or not single)]
    pieces = [pf.read_row_groups(groups, columns=cols, use_threads=False)
              for pf, groups in reads]
    tbl = pieces[0] if len(pieces) == 1 else pa.concat_tables(pieces)
    if single:
        pos = np.array([index.get(c, -1) for c, _ in runs], np.int64)
        if pos.size and pos.min() < 0:
            raise _Decline  # an orphan row group
        clip, a = _empty(sum(n for _, n in runs), np.int64), 0
        for k, (_, n) in zip(pos, runs):
            clip[a:a + n] = k
            a += n
    else:
        clip = _clip_positions(tbl.column("clip_id"), index)
    if clip.size > 1 and bool(np.any(clip[1:] < clip[:-1])):
        raise _Decline  # rows not grouped and sorted by clip_id
    return _Table(tbl, clip, nulls)


def _null_count(rg, i: int | None) -> int | None:
    """The null count of leaf column ``i`` in row group ``rg`` from its statistics (None when
    not recorded)."""
    st = None if i is None else rg.column(i).statistics
    return st.null_count if st is not None and st.has_null_count else None


def _clip_positions(col: pa.ChunkedArray, index: dict[str, int]) -> np.ndarray:
    """Each row's clip position; declines on a null or a clip_id not listed in ``clips``."""
    if col.null_count:
        raise _Decline
    out, a = _empty(len(col), np.int64), 0
    for ch in col.chunks:
        if not pa.types.is_dictionary(ch.type):
            ch = ch.dictionary_encode()
        remap = np.array([index.get(v, -1) for v in ch.dictionary.to_pylist()], np.int64)
        if len(ch):
            np.take(remap, ch.indices.to_numpy(), out=out[a:a + len(ch)], mode="wrap")
        a += len(ch)
    if out.size and out.min() < 0:
        raise _Decline  # an orphan row
    return out


def _empty(n: int, dtype) -> np.ndarray:
    """A writeable array in Arrow's memory pool, which keeps freed memory for reuse: a fresh
    numpy allocation of a part-sized column costs more in page faults than filling it."""
    dtype = np.dtype(dtype)
    return np.frombuffer(pa.allocate_buffer(max(n, 1) * dtype.itemsize), dtype, n)


def _numpy(col: pa.ChunkedArray, dtype) -> np.ndarray:
    """The column as a writeable numpy array of ``dtype`` with the streaming reader's values
    (``to_numpy``, then ``astype``): a view of the buffer the Parquet reader just filled when
    that is one null-free chunk of ``dtype`` in mutable memory (it belongs to this read
    alone), else a converted copy."""
    dtype = np.dtype(dtype)
    if col.num_chunks == 1:
        ch = col.chunk(0)
        if not ch.null_count and len(ch) and ch.type == pa.from_numpy_dtype(dtype):
            buf = ch.buffers()[1]
            if buf is not None and buf.is_mutable:
                return np.frombuffer(buf, dtype, len(ch), ch.offset * dtype.itemsize)
    return _copy(col, dtype)


def _copy(col: pa.ChunkedArray, dtype) -> np.ndarray:
    """The column as a new writeable numpy array of ``dtype``, converted chunk by chunk as the
    streaming reader converts the whole column (``to_numpy``, then ``astype``)."""
    out, a = _empty(len(col), dtype), 0
    for ch in col.chunks:
        out[a:a + len(ch)] = ch.to_numpy(zero_copy_only=False)
        a += len(ch)
    return out


def _strings(t: _Table, col: str, nullable: bool = False
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A string column of the part as (sorted names + [None], the sorted names, int64 code per
    row): one Python object per distinct string of the part; the codes sort like the strings,
    a null (when ``nullable``) is the code of the None. ``names.take(codes)`` are the values."""
    if col in t.nulls:  # null in every row (never a required column)
        return np.array([None], dtype=object), np.zeros(0, object), np.zeros(t.n, np.int64)
    arr = t.tbl.column(col)
    if arr.null_count and not nullable:
        raise _Decline
    chunks = [ch if pa.types.is_dictionary(ch.type) else ch.dictionary_encode()
              for ch in arr.chunks]
    local = [ch.dictionary.to_pylist() for ch in chunks]  # a few strings per row group
    names = sorted({v for d in local for v in d})  # code point order, as Arrow sorts
    rank = {v: i for i, v in enumerate(names)}
    codes, a = _empty(len(arr), np.int64), 0
    for ch, d in zip(chunks, local):
        if len(ch):
            remap = np.array([rank[v] for v in d] + [len(names)], np.int64)  # + null
            idx = ch.indices.fill_null(len(d)) if ch.null_count else ch.indices
            np.take(remap, idx.to_numpy(), out=codes[a:a + len(ch)], mode="wrap")
        a += len(ch)
    names = np.array(names + [None], dtype=object)
    return names, names[:-1], codes


def _ints(t: _Table, col: str) -> np.ndarray:
    arr = None if col in t.nulls else t.tbl.column(col)
    if arr is None or arr.null_count or not pa.types.is_integer(arr.type):
        raise _Decline
    return _numpy(arr, np.int64)  # as the streaming reader converts it


def _floats(t: _Table, col: str, required: bool) -> np.ndarray:
    """A float column as the streaming reader converts it (float64, NaN where null)."""
    if col in t.nulls:
        if required:
            raise _Decline
        out = _empty(t.n, np.float64)
        out.fill(np.nan)
        return out
    arr = t.tbl.column(col)
    if required and arr.null_count:
        raise _Decline
    out = _numpy(arr if arr.type == pa.float64() else arr.cast(pa.float64()), np.float64)
    if required and out.size and not np.isfinite(np.add.reduce(out)) and \
            not bool(np.isfinite(out).all()):  # (a sum is NaN or infinite where a value is)
        raise _Decline
    return out


def _build(ds, wanted: list[str], index: dict[str, int], tables: dict[str, _Table]
           ) -> list[Clip]:
    want = np.array([index[c] for c in wanted], np.int64)
    clips, vehicle, ego, obs = (tables[n] for n in TABLES)
    c0, c1 = clips.bounds(want)
    if np.any(c1 - c0 != 1):
        raise _Decline  # a clip listed twice
    v0, v1 = vehicle.bounds(want)
    if np.any(v1 - v0 > 1):
        raise _Decline  # a clip with two vehicle rows
    crows = clips.rows()
    vrows = vehicle.rows() if np.any(v1 > v0) else []
    e0, e1 = ego.bounds(want)
    ego_cols = _ego_columns(ds, ego)
    o0, o1 = obs.bounds(want)
    obs_cols = _obstacle_columns(ds, obs)
    vfile = str(ds.files["vehicle"][0])
    out = []
    for k, cid in enumerate(wanted):
        crow = crows[c0[k]]
        lo, hi = crow.get("label_t_min_us"), crow.get("label_t_max_us")
        if (lo is None) != (hi is None) or (lo is not None and hi < lo) or \
                crow["source"] is None:
            raise _Decline
        attrs = {c: crow.get(c) for c in ds.clip_attr_columns}
        veh, issue = (None, None) if v1[k] == v0[k] else \
            vehicle_from_row(vrows[v0[k]], vfile, None)  # a bad value declines
        out.append(Clip(clip_id=cid, source=str(crow["source"]),
                        ego=_ego(ego_cols, int(e0[k]), int(e1[k])),
                        obstacles=_obstacles(obs_cols, int(o0[k]), int(o1[k])),
                        vehicle=veh, label_t_min_us=lo, label_t_max_us=hi, attrs=attrs,
                        vehicle_issue=issue))
    return out


def _ego_columns(ds, ego: _Table) -> dict[str, np.ndarray]:
    if ego.n == 0:
        return {}
    cols = {"t_us": _ints(ego, "t_us")}
    with np.errstate(over="ignore", invalid="ignore"):  # (the finiteness sums)
        for c in _EGO_REQ + tuple(ds.optional["ego_poses"]):
            cols[c] = _floats(ego, c, c in _EGO_REQ)
    t, same = cols["t_us"], ego.clip[1:] == ego.clip[:-1]
    if not bool(np.all((t[1:] > t[:-1]) | ~same)):
        raise _Decline  # egomotion time stamps not strictly increasing
    sp = cols.get("speed")
    if sp is not None:  # a magnitude; NaN (null) means "not recorded"
        ok = (sp >= -EGO_SPEED_NOISE_MPS) & (sp <= MAX_EGO_SPEED_MPS)
        if bool(np.any(~np.isnan(sp) & ~ok)):
            raise _Decline
    return cols


def _ego(cols: dict[str, np.ndarray], a: int, b: int) -> EgoPoses:
    if a == b:
        f = np.zeros(0)
        return EgoPoses(np.zeros(0, dtype=np.int64), f, f.copy(), f.copy())
    s = slice(a, b)
    opt = {c: cols[c][s] for c in ("z", "vx", "vy", "speed") if c in cols}
    return EgoPoses(t_us=cols["t_us"][s], x=cols["x"][s], y=cols["y"][s], yaw=cols["yaw"][s],
                    **opt)


def _obstacle_columns(ds, obs: _Table) -> dict:
    if obs.n == 0:
        return {}
    cols: dict = {"t_us": _ints(obs, "t_us")}
    with np.errstate(over="ignore", invalid="ignore"):  # (the finiteness sums)
        for c in _OBS_REQ + tuple(c for c in ds.optional["obstacles"] if c != "source"):
            cols[c] = _floats(obs, c, c in _OBS_REQ)
    if not (cols["length"].min() > 0 and cols["width"].min() > 0):  # (False for a NaN)
        raise _Decline
    cols["track_id"] = _strings(obs, "track_id")
    cols["label_class"] = _strings(obs, "label_class")
    if "source" in ds.optional["obstacles"]:
        cols["source"] = _strings(obs, "source", nullable=True)
    _check_track_times(cols["t_us"], cols["track_id"][2], obs.clip)
    return cols


def _check_track_times(t: np.ndarray, track: np.ndarray, clip: np.ndarray) -> None:
    """Decline unless, within each clip, rows are by time and no track has two rows at one
    time stamp (together: every track's time stamps strictly increase)."""
    if t.size < 2:
        return
    same = clip[1:] == clip[:-1]
    if bool(np.any(same & (t[1:] < t[:-1]))):
        raise _Decline  # rows out of time order within a clip
    tie = same & (t[1:] == t[:-1])
    if not bool(np.any(tie & (track[1:] <= track[:-1]))):
        return  # rows at one time stamp in track order (as written): all distinct
    key = np.lexsort((track, t, clip))
    k_clip, k_t, k_tr = clip[key], t[key], track[key]
    dup = (k_clip[1:] == k_clip[:-1]) & (k_t[1:] == k_t[:-1]) & (k_tr[1:] == k_tr[:-1])
    if bool(np.any(dup)):
        raise _Decline


def _obstacles(cols: dict, a: int, b: int) -> Obstacles:
    """One clip's obstacles: views of the part's numeric arrays; the strings as
    :class:`CodedStrings` (the part's sorted names, the clip's codes), an object array only
    when read."""
    if a == b:
        return Obstacles.empty()
    s = slice(a, b)
    _, tsorted, codes = cols["track_id"]
    _, lsorted, lcodes = cols["label_class"]
    opt = {c: cols[c][s] for c in ("z", "height", "vx", "vy") if c in cols}
    if "source" in cols:
        snames, _, scodes = cols["source"]
        opt["source"] = np.empty(b - a, dtype=object) if len(snames) == 1 else \
            snames.take(scodes[s])  # all null: None everywhere
    return Obstacles(t_us=cols["t_us"][s], track_id=CodedStrings(tsorted, codes[s]),
                     label_class=CodedStrings(lsorted, lcodes[s]), x=cols["x"][s],
                     y=cols["y"][s], yaw=cols["yaw"][s], length=cols["length"][s],
                     width=cols["width"][s], **opt)
