"""The files of one canonical table (a Parquet file or a folder of Parquet parts;
docs/adapters.md#0-the-canonical-dataset).

Discovery follows ``pyarrow.dataset``: every file under the folder, recursively, except those
whose name (or a folder on the way) starts with ``.`` or ``_`` (hidden files, ``_SUCCESS``,
``_metadata``, temp files). The parts are put in the order of their *content* — the
``(clip_id, t_us)`` key of their first row — never their names (``part-10`` sorts before
``part-2`` by name); ``index`` then checks the ``clip_id`` column of the parts in that order.
Files are opened once per process (:func:`cached_parquet`).
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from data_adapters.canonical.types import SCHEMA_VERSION, SCHEMA_VERSION_KEY
from data_adapters.errors import InputError

IGNORE_PREFIXES = (".", "_")  # pyarrow.dataset's default selector_ignore_prefixes


def table_path(root: Path, name: str, required: bool = True) -> Path | None:
    """The table ``name`` of the dataset at ``root``: ``name.parquet`` or the folder ``name/``;
    both present is an error (either could be the one the user means). An absent table is an
    error when ``required``, else None."""
    present = [p for p in (root / f"{name}.parquet", root / name) if p.exists()]
    if not present and not required:
        return None
    if not present:
        raise InputError(f"missing table '{name}' ({name}.parquet or {name}/)", file=str(root))
    if len(present) == 2:
        raise InputError(f"table '{name}' is both {present[0]} and {present[1]}{os.sep}: keep "
                         f"one of them", file=str(root))
    return present[0]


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


def stat_key(f: Path) -> tuple[str, int, int]:
    """(path, mtime_ns, size): the key of the per-file caches (a rewritten file is read afresh)."""
    st = os.stat(f)
    return str(f), st.st_mtime_ns, st.st_size


def content_key(f: Path) -> tuple:
    """(0, clip_id, t_us) of the file's first row ((1,) for an empty file: it sorts last and
    holds nothing); for a ``map`` table keyed by map_id, (0, map_id, minimum)."""
    return _content_key(*stat_key(f))


@lru_cache(maxsize=1024)
def _content_key(f: str, mtime_ns: int, size: int) -> tuple:  # noqa: ARG001 (cache key)
    pf = _cached_parquet(f, mtime_ns, size)
    names = pf.schema_arrow.names
    cols = [c for c in ("clip_id", "t_us") if c in names] or [c for c in ("map_id",)
                                                              if c in names]
    for g in range(pf.metadata.num_row_groups):
        if pf.metadata.row_group(g).num_rows:
            fast = _key_from_statistics(pf, g, cols)
            if fast is not None:
                return fast
            try:
                first = pf.read_row_group(g, columns=cols).slice(0, 1).to_pylist()[0]
            except (OSError, pa.ArrowException) as exc:
                raise InputError(f"not a readable Parquet file ({exc})", file=f) from None
            cid, t = first.get(cols[0]) if cols else None, first.get("t_us")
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
    return _cached_parquet(*stat_key(Path(path)))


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


READ_VERSIONS = (SCHEMA_VERSION,)  # the navsim_lite.schema_version values this reader reads


def check_schema_version(f: Path, schema: pa.Schema) -> None:
    """A part's ``navsim_lite.schema_version`` must be one this reader reads; a part without
    the key (written by pandas or pyarrow directly) is read as the current version."""
    v = (schema.metadata or {}).get(SCHEMA_VERSION_KEY)
    if v is None or v.decode(errors="replace") in READ_VERSIONS:
        return
    raise InputError(f"schema version '{v.decode(errors='replace'):.40}' is not one this "
                     f"toolkit reads (it reads {', '.join(READ_VERSIONS)}): another version of "
                     f"navsim-lite wrote it; convert the source with this one", file=str(f),
                     field=SCHEMA_VERSION_KEY.decode())
