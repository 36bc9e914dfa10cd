"""Reading the optional ``map`` table of a canonical dataset (docs/adapters.md, "The map
table"): its files and key column are checked when the dataset is opened, its key column is
indexed on the first read (each map's rows together; every key a known clip or a map a clip
names), and each map is parsed on first use, once per dataset, and shared by every clip that
names it (the same :class:`ClipMap` object). While any dataset holds a parsed map, another
dataset over the same unchanged files gets that same object."""

from __future__ import annotations

import weakref
from pathlib import Path

import numpy as np
import pyarrow as pa

from data_adapters.canonical.checks import Problems
from data_adapters.canonical.files import cached_parquet, check_unique_columns, discover, stat_key
from data_adapters.canonical.map_table import check_map_schema, parse_map
from data_adapters.canonical.types import ClipMap
from data_adapters.errors import InputError

# (the map files' stat keys, map key) → the parsed map, while some dataset holds it
_SHARED: weakref.WeakValueDictionary = weakref.WeakValueDictionary()


class MapTable:
    """The ``map`` table (a Parquet file or a folder of parts) of one dataset."""

    def __init__(self, path: Path) -> None:
        self.files = discover(path)
        self.key = None
        self.columns: list[str] = []
        for f in self.files:
            schema = cached_parquet(f).schema_arrow
            check_unique_columns(f, schema)
            key, cols = check_map_schema(str(f), schema)
            if self.key is not None and (key, cols) != (self.key, self.columns):
                raise InputError(f"columns {cols} differ from those of {self.files[0]} "
                                 f"({self.columns})", file=str(f))
            self.key, self.columns = key, cols
        self._ranges: dict[str, list[tuple[int, int, int]]] | None = None  # key → (file, a, b)
        self._keys: set[str] = set()
        self._maps: dict[str, ClipMap] = {}
        self._stat = tuple(stat_key(f) for f in self.files)

    def keys(self, clip_ids: list[str], clip_rows: list[dict]) -> set[str]:
        """The keys with rows (map ids, or clip ids for a table keyed by clip_id), checked
        once: a key's rows are consecutive (across parts in content order), non-null, and
        each key is a clip of the dataset (``clip_id`` keys) or a map some clip names
        (``map_id`` keys; ``clip_rows``: the ``clips`` table's rows)."""
        if self._ranges is None:
            known = set(clip_ids) if self.key == "clip_id" else {
                r.get("map_id") for r in clip_rows} - {None}
            self._ranges = self._index(known)
        return self._keys

    def clip_maps(self, clip_ids: list[str], clip_rows: list[dict], keys: set[str],
                  p: Problems, want: np.ndarray) -> list[ClipMap | None]:
        """The map of each clip (None: no map), parsed on first use; a map with a bad row
        is a problem of the first clip that uses it (``want``: the clips' positions). A
        map_id without rows is left to the ``clips`` row checks."""
        out: list[ClipMap | None] = [None] * len(clip_ids)
        for k, (cid, row) in enumerate(zip(clip_ids, clip_rows)):
            key = cid if self.key == "clip_id" else row.get("map_id")
            if key is None or key not in keys:
                continue
            try:
                out[k] = self.get(key)
            except InputError as exc:
                p.add(np.array([k]), want, lambda _, e=exc: e)
                break
        return out

    def _index(self, known: set[str]) -> dict[str, list[tuple[int, int, int]]]:
        ranges: dict[str, list[tuple[int, int, int]]] = {}
        last = None
        for fi, f in enumerate(self.files):
            try:
                col = cached_parquet(f).read(columns=[self.key]).column(self.key)
            except (OSError, pa.ArrowException) as exc:
                raise InputError(f"not a readable Parquet file ({exc})", file=str(f)) from None
            vals = np.array(col.to_pylist(), dtype=object)
            if vals.size == 0:
                continue
            nulls = np.flatnonzero(vals == None)  # noqa: E711 (object array)
            if nulls.size:
                raise InputError("null value in a required column", file=str(f),
                                 row=int(nulls[0]), field=self.key)
            cut = np.flatnonzero(vals[1:] != vals[:-1]) + 1
            starts = np.concatenate([[0], cut])
            ends = np.concatenate([cut, [vals.size]])
            for a, b in zip(starts.tolist(), ends.tolist()):
                k = str(vals[a])
                if k in ranges and k != last:
                    raise InputError(f"the rows of map '{k}' are not together (they must be "
                                     f"grouped by {self.key})", file=str(f), row=a,
                                     field=self.key)
                if k not in known:
                    what = "clip the clips table does not list" if self.key == "clip_id" \
                        else "map_id no clip names (clips.map_id)"
                    raise InputError(f"map rows for '{k}', a {what}", file=str(f), row=a,
                                     field=self.key)
                ranges.setdefault(k, []).append((fi, a, b))
                last = k
        self._keys = set(ranges)
        return ranges

    def get(self, key: str) -> ClipMap:
        """The parsed map of ``key`` (after :meth:`keys`); InputError naming file, row and
        field for a bad row."""
        m = self._maps.get(key)
        if m is None:
            m = _SHARED.get((self._stat, key))
            if m is None:
                m = self._parse(key)
                _SHARED[(self._stat, key)] = m
            self._maps[key] = m
        return m

    def _parse(self, key: str) -> ClipMap:
        parts, where = [], []
        for fi, a, b in self._ranges[key]:
            parts.append(_read_range(self.files[fi], a, b, self.columns))
            where.append((str(self.files[fi]), a, b - a))
        table = pa.concat_tables(parts, promote_options="permissive") if len(parts) > 1 \
            else parts[0]
        starts = np.cumsum([0] + [n for _, _, n in where])

        def at(i: int) -> tuple[str, int]:
            k = int(np.searchsorted(starts, i, "right")) - 1
            return where[k][0], where[k][1] + i - int(starts[k])

        return parse_map(key, table, at, where[0][0])


def _read_range(f: Path, a: int, b: int, columns: list[str]) -> pa.Table:
    """Rows [a, b) of one file: only the row groups holding them are decoded."""
    pf = cached_parquet(f)
    md = pf.metadata
    ends = np.cumsum([md.row_group(g).num_rows for g in range(md.num_row_groups)])
    g0 = int(np.searchsorted(ends, a, "right"))
    g1 = int(np.searchsorted(ends, b - 1, "right"))
    first = int(ends[g0 - 1]) if g0 else 0
    try:
        t = pf.read_row_groups(list(range(g0, g1 + 1)), columns=columns, use_threads=False)
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"not a readable Parquet file ({exc})", file=str(f)) from None
    return t.slice(a - first, b - a)
