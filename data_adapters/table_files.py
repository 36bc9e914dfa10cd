"""The files of one canonical table (a Parquet file or a folder of Parquet parts;
docs/adapters.md#0-the-canonical-dataset).

Discovery follows ``pyarrow.dataset``: every file under the folder, recursively, except those
whose name (or a folder on the way) starts with ``.`` or ``_`` (hidden files, ``_SUCCESS``,
``_metadata``, temp files). The parts are put in the order of their *content* — the
``(clip_id, t_us)`` key of their first row — never their names (``part-10`` sorts before
``part-2`` by name). :func:`check_order` then scans the ``clip_id`` column of every part in that
order, one record batch at a time, and raises :class:`InputError` naming the file and row of the
first row out of order or naming a clip missing from ``clips``: a row is never skipped.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .errors import InputError

IGNORE_PREFIXES = (".", "_")  # pyarrow.dataset's default selector_ignore_prefixes


def discover(path: Path) -> list[Path]:
    """The data files of a table (a file, or a folder walked like ``pyarrow.dataset``), in
    content order (see :func:`content_key`)."""
    if path.is_file():
        return [path]
    files = []
    for dirpath, dirnames, filenames in os.walk(path):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(IGNORE_PREFIXES))
        files += [Path(dirpath) / f for f in sorted(filenames)
                  if not f.startswith(IGNORE_PREFIXES)]
    if not files:
        raise InputError("table folder holds no data files (names starting with '.' or '_' "
                         "are ignored, as pyarrow.dataset does)", file=str(path))
    return sorted(files, key=lambda f: (content_key(f), str(f)))


def _stat_key(f: Path) -> tuple[str, int, int]:
    st = os.stat(f)
    return str(f), st.st_mtime_ns, st.st_size


def content_key(f: Path) -> tuple:
    """(0, clip_id, t_us) of the file's first row ((1,) for an empty file: it sorts last and
    holds nothing)."""
    return _content_key(*_stat_key(f))


@lru_cache(maxsize=1024)
def _content_key(f: str, mtime_ns: int, size: int) -> tuple:  # noqa: ARG001 (cache key)
    pf = _cached_parquet(f, mtime_ns, size)
    names = pf.schema_arrow.names
    cols = [c for c in ("clip_id", "t_us") if c in names]
    for g in range(pf.metadata.num_row_groups):
        if pf.metadata.row_group(g).num_rows:
            fast = _key_from_statistics(pf, g, cols)
            if fast is not None:
                return fast
            try:
                first = pf.read_row_group(g, columns=cols).slice(0, 1).to_pylist()[0]
            except (OSError, pa.ArrowException) as exc:
                raise InputError(f"not a readable Parquet file ({exc})", file=f) from None
            cid, t = first.get("clip_id"), first.get("t_us")
            return (0, "" if cid is None else str(cid), -(2 ** 63) if t is None else int(t))
    return (1,)


def _key_from_statistics(pf: pq.ParquetFile, g: int, cols: list[str]) -> tuple | None:
    """The first row's key from the footer, when row group ``g`` holds a single clip_id (its
    first t_us is then the group's minimum t_us in a valid, sorted table); else None."""
    md = pf.metadata
    schema = md.schema.to_arrow_schema()
    stats = []
    for c in cols:
        st = md.row_group(g).column(schema.get_field_index(c)).statistics
        if st is None or not st.has_min_max:
            return None
        stats.append(st)
    cid = stats[0]
    if not isinstance(cid.min, str) or cid.min != cid.max:
        return None
    if len(stats) == 1:
        return (0, cid.min, -(2 ** 63))
    return (0, cid.min, int(stats[1].min)) if isinstance(stats[1].min, int) else None


def cached_parquet(path: Path) -> pq.ParquetFile:
    """The file opened once per process (parsing a footer costs ~2 ms and parts reread often);
    keyed by size and modification time, so a rewritten file is opened afresh."""
    return _cached_parquet(*_stat_key(Path(path)))


@lru_cache(maxsize=64)
def _cached_parquet(path: str, mtime_ns: int, size: int) -> pq.ParquetFile:  # noqa: ARG001
    return open_parquet(Path(path))  # (mtime, size) only key the cache


def open_parquet(f: Path) -> pq.ParquetFile:
    """Open a Parquet file, or raise :class:`InputError` naming it (corrupt, not Parquet)."""
    try:
        return pq.ParquetFile(str(f), pre_buffer=False)
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"not a readable Parquet file ({exc})", file=str(f)) from None


def check_unique_columns(f: Path, schema: pa.Schema) -> None:
    seen = set()
    for name in schema.names:
        if name in seen:
            raise InputError(f"column '{name}' appears twice", file=str(f), field=name)
        seen.add(name)


def check_order(files: list[Path], known: set[str] | pa.Array, table: str) -> None:
    """Scan the ``clip_id`` column of ``files`` (in this order) batch by batch: rows must be
    grouped and sorted by clip_id across the whole table, and every clip_id must be listed in
    ``clips``. Raises :class:`InputError` naming the file and row (0-based within the file).

    Files whose row groups each hold a single clip_id (footer statistics) are checked from the
    footer; the others are read as dictionary-encoded batches and checked with numpy, the
    messages coming from a closer look at a batch only where it holds a problem."""
    value_set = known if isinstance(known, pa.Array) else pa.array(sorted(known), pa.string())
    known_ids = set(value_set.to_pylist())
    index = {c: i for i, c in enumerate(sorted(known_ids))}  # string order = position order
    prev: tuple[str, Path, int] | None = None  # last clip_id seen, its file and row
    for f in files:
        key = _stat_key(Path(f))
        pf = _cached_parquet(*key)
        row0 = 0
        single = _single_clip_groups_of(*key)
        if single is not None:  # one clip per row group (write_dataset): statistics suffice
            for cid, n in single:
                if prev is not None and cid < prev[0]:
                    raise InputError(
                        f"rows are not sorted by clip_id: clip '{cid}' follows '{prev[0]}' "
                        f"(row {prev[2]} of {prev[1]}) in table '{table}'", file=str(f),
                        row=row0, field="clip_id")
                if cid not in known_ids:
                    raise InputError(f"clip '{cid}' of table '{table}' is not listed in the "
                                     f"clips table", file=str(f), row=row0, field="clip_id")
                prev = (cid, f, row0 + n - 1)
                row0 += n
            continue
        try:
            dict_pf = pq.ParquetFile(str(f), metadata=pf.metadata, read_dictionary=["clip_id"],
                                     pre_buffer=False)
            for batch in dict_pf.iter_batches(batch_size=65536, columns=["clip_id"]):
                ids = batch.column(0)
                n = len(ids)
                if n == 0:
                    continue
                last = _in_order(ids, index, None if prev is None else index.get(prev[0]))
                if last is None:  # a problem in this batch (or an odd type): look closer
                    _check_batch(ids, f, row0, prev, value_set, table)
                    last = ids[n - 1].as_py()
                prev = (last, f, row0 + n - 1)
                row0 += n
        except (OSError, pa.ArrowException) as exc:
            raise InputError(f"not a readable Parquet file ({exc})", file=str(f)) from None


def _in_order(ids: pa.Array, index: dict[str, int], prev: int | None) -> str | None:
    """The batch's last clip_id when its rows are non-null, listed, sorted and not before
    ``prev`` (a position in ``index``); None when any of that fails or is not shown cheaply."""
    if ids.null_count or not pa.types.is_dictionary(ids.type):
        return None
    names = ids.dictionary.to_pylist()
    remap = np.array([index.get(v, -1) for v in names], np.int64)
    pos = remap.take(ids.indices.to_numpy(), mode="wrap")
    if pos.min() < 0 or (prev is not None and pos[0] < prev) or \
            bool(np.any(pos[1:] < pos[:-1])):
        return None
    return names[ids.indices[len(ids) - 1].as_py()]


def _check_batch(ids: pa.Array, f: Path, row0: int, prev: tuple[str, Path, int] | None,
                 value_set: pa.Array, table: str) -> None:
    """Raise :class:`InputError` at the first problem of a batch of clip ids (a null, a clip
    before the previous one, a clip not listed in ``clips``), if any."""
    if pa.types.is_dictionary(ids.type):
        ids = ids.cast(pa.string())
    n = len(ids)
    if ids.null_count:
        i = pc.index(pc.is_null(ids), True).as_py()
        raise InputError("null clip_id", file=str(f), row=row0 + i, field="clip_id")
    first = ids[0].as_py()
    if prev is not None and first < prev[0]:
        raise InputError(
            f"rows are not sorted by clip_id: clip '{first}' follows '{prev[0]}' "
            f"(row {prev[2]} of {prev[1]}) in table '{table}'", file=str(f),
            row=row0, field="clip_id")
    if n > 1:
        down = pc.less(ids.slice(1), ids.slice(0, n - 1))
        if pc.any(down).as_py():
            i = pc.index(down, True).as_py() + 1
            raise InputError(
                f"rows are not sorted by clip_id: clip '{ids[i].as_py()}' follows "
                f"'{ids[i - 1].as_py()}' in table '{table}'", file=str(f),
                row=row0 + i, field="clip_id")
    listed = pc.is_in(ids, value_set=value_set)
    if not pc.all(listed).as_py():
        i = pc.index(listed, False).as_py()
        raise InputError(f"clip '{ids[i].as_py()}' of table '{table}' is not "
                         f"listed in the clips table", file=str(f), row=row0 + i,
                         field="clip_id")


@lru_cache(maxsize=1024)
def _single_clip_groups_of(f: str, mtime_ns: int, size: int  # noqa: ARG001 (cache key)
                           ) -> tuple[tuple[str, int], ...] | None:
    groups = _single_clip_groups(_cached_parquet(f, mtime_ns, size))
    return None if groups is None else tuple(groups)


def _single_clip_groups(pf: pq.ParquetFile) -> list[tuple[str, int]] | None:
    """[(clip_id, rows)] per non-empty row group when the footer statistics show a single
    clip_id in every row group (min == max, no nulls), else None (scan the column)."""
    md = pf.metadata
    try:
        col = md.schema.to_arrow_schema().get_field_index("clip_id")
    except (OSError, pa.ArrowException):
        return None
    out = []
    for g in range(md.num_row_groups):
        rg = md.row_group(g)
        if rg.num_rows == 0:
            continue
        st = rg.column(col).statistics
        if (st is None or not st.has_min_max or not isinstance(st.min, str)
                or st.min != st.max or (st.has_null_count and st.null_count)
                or not st.has_null_count):
            return None
        out.append((st.min, rg.num_rows))
    return out
