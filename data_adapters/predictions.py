"""The predictions contract, ``preds.parquet`` (docs/protocol.md#2-predictions): writer and validating reader.

One row per scored observation: ``clip_id``, ``t0_us`` and the ego-frame waypoints
``path_x/path_y`` (Np path waypoints at ``path_spacing_m`` arc-length spacing) and
``speed_x/speed_y`` (Ns speed waypoints at ``t0 + i·speed_dt_s``), all in metres; optional
``model``. File metadata carries ``navsim_lite.speed_dt_s`` and ``navsim_lite.path_spacing_m``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .errors import InputError

SPEED_DT_KEY = b"navsim_lite.speed_dt_s"
PATH_SPACING_KEY = b"navsim_lite.path_spacing_m"
DEFAULT_SPEED_DT_S = 0.1
DEFAULT_PATH_SPACING_M = 1.0
_LISTS = ("path_x", "path_y", "speed_x", "speed_y")
# What can be scored (docs/protocol.md, "Predictions"); the same bounds as metrics.config, which
# this layer does not import (a test keeps them equal).
MAX_WAYPOINT_ABS_M = 1e5  # an ego-frame waypoint 100 km away is not a trajectory
MAX_NUM_SPEED = 600  # Ns
MAX_HORIZON_S = 60.0  # Ns·Δ
MAX_NUM_PATH = 1000  # Np
SPEED_DT_RANGE_S = (0.01, 1.0)  # Δ
PATH_SPACING_RANGE_M = (0.01, 10.0)
ROW_GROUP_ROWS = 4_096  # unit of on-demand waypoint reads (≈ 4 MB of waypoints)


@dataclass
class Predictions:
    """Validated predictions, row order as in the file.

    The keys are held in memory; the waypoints are read back from the file on demand, one
    Parquet row group at a time (:meth:`waypoints`), so scoring memory does not grow with the
    file. ``path`` / ``speed`` load everything: (n, Np, 2) and (n, Ns, 2), ego frame of each
    observation, metres."""

    clip_id: np.ndarray  # object array of str
    t0_us: np.ndarray  # int64
    num_path: int
    num_speed: int
    model: str | None
    speed_dt_s: float
    path_spacing_m: float
    file: str
    _groups: np.ndarray = field(repr=False, default=None)  # first row of each row group
    _cache: dict = field(repr=False, default_factory=dict)  # group -> (px, py, sx, sy)
    identity: tuple | None = None  # (size, mtime_ns, inode) of the file when it was read
    # (clip_id, t0_us) order of the rows: clip codes that sort like the ids (int64), and whether
    # the rows are in that order already (set by the reader; None: unknown)
    clip_codes: np.ndarray | None = field(repr=False, default=None)
    in_key_order: bool | None = None

    def key_order(self) -> np.ndarray:
        """Row indices in (clip_id, t0_us) order (the keys are unique: one order)."""
        n = len(self)
        if self.in_key_order:
            return np.arange(n)
        if self.clip_codes is not None:
            return np.lexsort((self.t0_us, self.clip_codes))
        return np.lexsort((self.t0_us, self.clip_id.astype(str)))

    def __len__(self) -> int:
        return int(self.t0_us.shape[0])

    def waypoints(self, idx) -> tuple[np.ndarray, np.ndarray]:
        """(path (k, Np, 2), speed (k, Ns, 2)) of the rows ``idx`` (any order)."""
        idx = np.asarray(idx, dtype=np.int64)
        path = np.empty((len(idx), self.num_path, 2))
        speed = np.empty((len(idx), self.num_speed, 2))
        rg = np.searchsorted(self._groups, idx, side="right") - 1
        groups = np.unique(rg)
        for g in groups:
            sel = slice(None) if len(groups) == 1 else np.flatnonzero(rg == g)
            px, py, sx, sy = self._group(int(g))
            local = idx[sel] - self._groups[g]
            if local.size and local[-1] - local[0] == local.size - 1 \
                    and (local.size == 1 or bool(np.all(np.diff(local) == 1))):
                local = slice(int(local[0]), int(local[-1]) + 1)  # consecutive rows: no gather
            # x and y are interleaved here, once, while gathering the rows
            path[sel, :, 0], path[sel, :, 1] = px[local], py[local]
            speed[sel, :, 0], speed[sel, :, 1] = sx[local], sy[local]
        return path, speed

    def _group(self, g: int) -> tuple[np.ndarray, ...]:
        """Row group ``g``'s validated (path_x, path_y, speed_x, speed_y), each (rows, k)."""
        if g not in self._cache:
            if len(self._cache) >= 2:  # sequential access needs one group; keep one spare
                self._cache.pop(next(iter(self._cache)))
            self.check_unchanged()
            try:
                tbl = _open(self.file).read_row_group(g, columns=list(_LISTS),
                                                       use_threads=False)
            except (OSError, pa.ArrowException) as exc:
                raise InputError(f"not a readable Parquet file ({exc})", file=self.file) \
                    from None
            self._cache[g] = tuple(waypoint_column(tbl.column(n), n, self.file)
                                   for n in _LISTS)
        return self._cache[g]

    def check_unchanged(self) -> None:
        """Raise :class:`InputError` when the file is no longer the one that was validated
        (size, modification time or inode differ): waypoints are read back on demand, and
        they must come from the file whose keys were read and whose hash was taken."""
        if self.identity is not None and _identity(self.file) != self.identity:
            raise InputError("predictions file changed during the run (size, modification "
                             "time or inode differ from when it was validated); rerun once it "
                             "is final", file=self.file)

    @property
    def path(self) -> np.ndarray:
        return self.waypoints(np.arange(len(self)))[0]

    @property
    def speed(self) -> np.ndarray:
        return self.waypoints(np.arange(len(self)))[1]


def write_predictions(
    path: str | os.PathLike,
    clip_id,
    t0_us,
    path_xy: np.ndarray,
    speed_xy: np.ndarray,
    *,
    model: str | None = None,
    speed_dt_s: float = DEFAULT_SPEED_DT_S,
    path_spacing_m: float = DEFAULT_PATH_SPACING_M,
) -> None:
    """Write ``preds.parquet`` atomically (temp file + rename).

    ``path_xy``: (n, Np, 2); ``speed_xy``: (n, Ns, 2); ego frame, metres."""
    path_xy = np.asarray(path_xy, dtype=np.float64)
    speed_xy = np.asarray(speed_xy, dtype=np.float64)
    n = len(t0_us)
    cols = {
        "clip_id": pa.array([str(c) for c in clip_id], pa.string()),
        "t0_us": pa.array(np.asarray(t0_us, dtype=np.int64), pa.int64()),
        "path_x": _list(path_xy[..., 0]),
        "path_y": _list(path_xy[..., 1]),
        "speed_x": _list(speed_xy[..., 0]),
        "speed_y": _list(speed_xy[..., 1]),
    }
    if model is not None:
        cols["model"] = pa.array([model] * n, pa.string())
    meta = {SPEED_DT_KEY: repr(float(speed_dt_s)).encode(),
            PATH_SPACING_KEY: repr(float(path_spacing_m)).encode()}
    schema = pa.schema([pa.field(k, v.type, nullable=k == "model") for k, v in cols.items()],
                       metadata=meta)
    table = pa.Table.from_arrays(list(cols.values()), schema=schema)
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, str(tmp), row_group_size=ROW_GROUP_ROWS, use_dictionary=_STRINGS)
    os.replace(tmp, path)


# Written as required (non-null) columns of non-null values, dictionary-encoded only where
# strings repeat: the reader decodes no definition levels and no dictionary pages (~40 % less
# time than the defaults; any other valid layout reads the same).
_WAYPOINTS = pa.list_(pa.field("element", pa.float64(), nullable=False))
_STRINGS = ["clip_id", "model"]


def _list(a: np.ndarray) -> pa.Array:
    n, k = a.shape
    return pa.ListArray.from_arrays(pa.array(np.arange(0, n * k + 1, k, dtype=np.int32)),
                                    pa.array(a.reshape(-1), pa.float64()), type=_WAYPOINTS)


def read_predictions(path: str | os.PathLike, *, expect_np: int | None = None,
                     expect_ns: int | None = None) -> Predictions:
    """Read and validate ``preds.parquet``.

    Raises :class:`InputError` naming file, row and field for: a missing file or column, an empty
    file, a null key, duplicate ``(clip_id, t0_us)`` keys, list lengths that differ between rows
    (or from ``expect_np``/``expect_ns``), non-finite waypoint values or values farther than
    ``MAX_WAYPOINT_ABS_M`` from the ego, a horizon or Δ or path spacing outside the scored
    bounds (``MAX_NUM_SPEED``, ``MAX_HORIZON_S``, ``MAX_NUM_PATH``, ``SPEED_DT_RANGE_S``,
    ``PATH_SPACING_RANGE_M``)."""
    path = Path(path)
    f = str(path)
    if not path.is_file():
        raise InputError("predictions file does not exist" if not path.exists() else
                         "predictions path is not a file", file=f)
    ident = _identity(f)
    try:
        pf = _open(str(path))
    except Exception as exc:  # pyarrow raises several types for a corrupt file
        raise InputError(f"not a readable Parquet file ({exc})", file=f) from None
    try:
        preds = _read(pf, f, expect_np, expect_ns)
    except (OSError, pa.ArrowException) as exc:  # a corrupt page (e.g. "Corrupt snappy")
        raise InputError(f"not a readable Parquet file ({exc})", file=f) from None
    if _identity(f) != ident:
        raise InputError("predictions file changed while it was being read", file=f)
    preds.identity = ident
    return preds


def _open(f: str) -> pq.ParquetFile:
    """The file for reading its columns whole, in this thread: without pre-buffering (which
    coalesces reads through the I/O thread pool, ~30 % slower for a local file read whole)."""
    return pq.ParquetFile(f, pre_buffer=False)


def _identity(f: str) -> tuple:
    try:
        st = os.stat(f)
    except FileNotFoundError:
        raise InputError("predictions file disappeared during the run", file=f) from None
    return (st.st_size, st.st_mtime_ns, st.st_ino)


def _read(pf: pq.ParquetFile, f: str, expect_np: int | None,
          expect_ns: int | None) -> Predictions:
    names = pf.schema_arrow.names
    seen = set()
    for col in names:
        if col in seen:
            raise InputError(f"column '{col}' appears twice", file=f, field=col)
        seen.add(col)
    for col in ("clip_id", "t0_us") + _LISTS:
        if col not in names:
            raise InputError(f"missing required column '{col}'", file=f, field=col)
    n_rows = pf.metadata.num_rows
    if n_rows == 0:
        raise InputError("predictions file has no rows (a run over zero observations)", file=f)
    meta = pf.schema_arrow.metadata or {}
    dt = _meta_float(meta, SPEED_DT_KEY, DEFAULT_SPEED_DT_S, f, SPEED_DT_RANGE_S, "s")
    spacing = _meta_float(meta, PATH_SPACING_KEY, DEFAULT_PATH_SPACING_M, f,
                          PATH_SPACING_RANGE_M, "m")
    keys_cols = ["clip_id", "t0_us"] + (["model"] if "model" in names else [])
    # one row group (the usual file): keys and waypoints in one read
    single = pf.num_row_groups == 1
    table = pf.read(columns=keys_cols + (list(_LISTS) if single else []), use_threads=False)

    cid_col, t_col = key_columns(table, f)
    # one dictionary encoding: a Python string per distinct clip, integer codes that sort
    # like the ids for the duplicate check (no Python object per row)
    cid_arr = cid_col.combine_chunks() if cid_col.num_chunks != 1 else cid_col.chunk(0)
    enc = cid_arr.dictionary_encode()
    distinct = np.array(enc.dictionary.to_pylist(), dtype=object)
    rank = np.empty(len(distinct), dtype=np.int64)
    rank[np.argsort(distinct.astype(str), kind="stable")] = np.arange(len(distinct))
    idx = enc.indices.to_numpy(zero_copy_only=False)
    clip_id = distinct[idx]
    codes = rank[idx]
    t0 = t_col.to_numpy().astype(np.int64)

    # rows already in (clip_id, t0_us) order (the usual file): strictly increasing keys, no
    # duplicate and no sort
    c0, c1, a0, a1 = codes[:-1], codes[1:], t0[:-1], t0[1:]
    in_order = bool(np.all((c1 > c0) | ((c1 == c0) & (a1 > a0))))
    order = np.arange(len(t0)) if in_order else np.lexsort((t0, codes))
    dup = np.zeros(0, np.int64) if in_order else np.flatnonzero(
        (codes[order][1:] == codes[order][:-1]) & (t0[order][1:] == t0[order][:-1]))
    if dup.size:
        a, b = sorted((int(order[dup[0]]), int(order[dup[0] + 1])))
        raise InputError(f"duplicate key (clip_id='{clip_id[b]}', t0_us={t0[b]}); first seen "
                         f"at row {a}", file=f, row=b, field="t0_us")

    # Waypoints: validated one row group at a time, then dropped (read again on demand).
    groups = np.cumsum([0] + [pf.metadata.row_group(i).num_rows
                              for i in range(pf.num_row_groups)])[:-1]
    # The first two groups stay as the waypoint cache (``_group``): the scorer reads them
    # first, and a file of one or two row groups is then never read twice.
    lengths: dict[str, int] = {}
    cache: dict[int, tuple[np.ndarray, ...]] = {}
    for g in range(pf.num_row_groups):
        tbl = table if single else pf.read_row_group(g, columns=list(_LISTS),
                                                      use_threads=False)
        a = {}
        for name in _LISTS:
            try:
                arr = a[name] = waypoint_column(tbl.column(name), name, f)
            except InputError as exc:  # re-anchor the row to the whole file
                row = None if exc.row is None else int(exc.row + groups[g])
                raise InputError(exc.detail, file=f, row=row, field=name) from None
            k = arr.shape[1]
            if not len(arr):  # an empty row group says nothing about the lengths
                continue
            if lengths.setdefault(name, k) != k:
                raise InputError(f"list has length {k}, row 0 has {lengths[name]}", file=f,
                                 row=int(groups[g]), field=name)
        if g < 2:
            cache[g] = tuple(a[name] for name in _LISTS)
    np_, ns = lengths["path_x"], lengths["speed_x"]
    for a, b in (("path_x", "path_y"), ("speed_x", "speed_y")):
        if lengths[a] != lengths[b]:
            raise InputError(f"{a} and {b} have different lengths", file=f, field=b)
    for name, want, got in (("path_x", expect_np, np_), ("speed_x", expect_ns, ns)):
        if want is not None and got != want:
            raise InputError(f"lists have length {got}, expected {want}", file=f, row=0,
                             field=name)
    if ns == 0:
        raise InputError("speed waypoint lists are empty", file=f, row=0, field="speed_x")
    if ns > MAX_NUM_SPEED:
        raise InputError(f"speed waypoint lists have length {ns}; at most {MAX_NUM_SPEED} can "
                         "be scored (docs/protocol.md, Predictions)", file=f, row=0,
                         field="speed_x")
    if ns * round(dt * 1e6) > round(MAX_HORIZON_S * 1e6):
        raise InputError(f"horizon Ns·Δ = {ns} × {dt} s exceeds {MAX_HORIZON_S:g} s "
                         "(docs/protocol.md, Predictions)", file=f, row=0, field="speed_x")
    if np_ > MAX_NUM_PATH:
        raise InputError(f"path waypoint lists have length {np_}; at most {MAX_NUM_PATH} can "
                         "be scored (docs/protocol.md, Predictions)", file=f, row=0,
                         field="path_x")
    if np_ == 0:
        raise InputError("path waypoint lists are empty (Np = 0)", file=f, row=0,
                         field="path_x")
    model = model_of(table, f) if "model" in names else None
    return Predictions(clip_id, t0, np_, ns, model, dt, spacing, f, _groups=groups,
                       _cache=cache, clip_codes=codes, in_key_order=in_order)


def key_columns(table: pa.Table, f: str) -> tuple[pa.ChunkedArray, pa.ChunkedArray]:
    """The (clip_id, t0_us) key columns of a predictions-like table, checked: clip_id strings,
    t0_us integers (µs), no nulls; an InputError naming the file, row and field otherwise."""
    cid_col = table.column("clip_id")
    if pa.types.is_dictionary(cid_col.type):
        cid_col = cid_col.cast(pa.string())
    if not (pa.types.is_string(cid_col.type) or pa.types.is_large_string(cid_col.type)):
        raise InputError(f"clip_id must be a string column, got {cid_col.type}", file=f,
                         field="clip_id")
    t_col = table.column("t0_us")
    if not pa.types.is_integer(t_col.type):
        raise InputError(f"t0_us must be an integer column (µs), got {t_col.type}", file=f,
                         field="t0_us")
    for name, col in (("clip_id", cid_col), ("t0_us", t_col)):
        if col.null_count:
            raise InputError("null key", file=f, row=pc.index(pc.is_null(col), True).as_py(),
                             field=name)
    return cid_col, t_col


def model_of(table: pa.Table, f: str) -> str | None:
    """The one model name of the file (docs/outputs.md: one model per predictions file). A
    non-string column, or two different names, is an error; nulls mean "unnamed" only when
    every row is null."""
    col = table.column("model")
    if pa.types.is_dictionary(col.type):
        col = col.cast(col.type.value_type)
    if not (pa.types.is_string(col.type) or pa.types.is_large_string(col.type)
            or pa.types.is_null(col.type)):
        raise InputError(f"model must be a string column, got {col.type}", file=f,
                         field="model")
    if col.null_count == len(col):
        return None
    if col.null_count:
        raise InputError("model is null on some rows and set on others (one model per "
                         "predictions file, docs/outputs.md)", file=f,
                         row=pc.index(pc.is_null(col), True).as_py(), field="model")
    first = col[0].as_py()
    other = pc.not_equal(col, first)
    if pc.any(other).as_py():
        i = pc.index(other, True).as_py()
        raise InputError(f"two models in one predictions file ('{first}' on row 0, "
                         f"'{col[i].as_py()}' here): score each model's file separately "
                         f"(docs/outputs.md)", file=f, row=i, field="model")
    return first


def _meta_float(meta: dict, key: bytes, default: float, f: str, bounds: tuple[float, float],
                unit: str) -> float:
    if key not in meta:
        return default
    try:
        v = float(meta[key].decode())
    except ValueError:
        raise InputError(f"metadata {key.decode()} is not a number: {meta[key]!r}",
                         file=f) from None
    lo, hi = bounds
    if not lo <= v <= hi:  # NaN fails too
        raise InputError(f"metadata {key.decode()} must lie in [{lo}, {hi}] {unit}, got {v!r} "
                         "(docs/protocol.md, Predictions)", file=f)
    return v


def waypoint_column(col: pa.ChunkedArray, name: str, f: str) -> np.ndarray:
    """(n, k) float64 from a list column, checking equal lengths, no nulls, finite values and
    the ego-frame bound (``MAX_WAYPOINT_ABS_M``)."""
    arr = col.chunk(0) if col.num_chunks == 1 else col.combine_chunks()
    if not (pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type)
            or pa.types.is_fixed_size_list(arr.type)):
        raise InputError(f"expected a list<float64> column, got {arr.type}", file=f, field=name)
    if arr.null_count:
        raise InputError("null list", file=f, row=pc.index(pc.is_null(arr), True).as_py(),
                         field=name)
    vtype = arr.type.value_type
    if not (pa.types.is_floating(vtype) or pa.types.is_integer(vtype)):
        raise InputError(f"expected a list of numbers, got list<{vtype}>", file=f, field=name)
    n = len(arr)
    if pa.types.is_fixed_size_list(arr.type):
        k = arr.type.list_size
        flat = arr.flatten()
    else:  # list lengths from the offsets, values from the child array: no Python per row
        offsets = np.asarray(arr.offsets)
        lengths = np.diff(offsets)
        if n and np.any(lengths != lengths[0]):
            row = int(np.flatnonzero(lengths != lengths[0])[0])
            raise InputError(f"list has length {lengths[row]}, row 0 has {lengths[0]}", file=f,
                             row=row, field=name)
        k = int(lengths[0]) if n else 0
        flat = arr.values.slice(int(offsets[0]), int(offsets[-1] - offsets[0]))
    if flat.null_count:
        i = pc.index(pc.is_null(flat), True).as_py()
        raise InputError("null waypoint value", file=f, row=int(i // max(k, 1)),
                         field=name)
    if flat.type != pa.float64():
        flat = flat.cast(pa.float64())
    values = flat.to_numpy(zero_copy_only=False)
    out = values.reshape(n, k)
    with np.errstate(invalid="ignore"):
        fine = bool(np.all(np.abs(values) <= MAX_WAYPOINT_ABS_M))  # False for NaN and ±inf
    if fine:
        return out
    bad = np.argwhere(~np.isfinite(out))
    if bad.size:
        r, i = bad[0]
        raise InputError(f"non-finite waypoint value {out[r, i]} at index {i}", file=f,
                         row=int(r), field=name)
    bad = np.argwhere(np.abs(out) > MAX_WAYPOINT_ABS_M)
    if bad.size:
        r, i = bad[0]
        raise InputError(f"waypoint value {float(out[r, i])!r} at index {i} is more than "
                         f"{MAX_WAYPOINT_ABS_M:g} m from the ego: not an ego-frame trajectory",
                         file=f, row=int(r), field=name)
    return out
