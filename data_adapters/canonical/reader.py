"""The canonical dataset reader (docs/adapters.md#0-the-canonical-dataset).

A dataset is a directory holding four tables, each a Parquet file (``clips.parquet``) or a
directory of Parquet parts (``clips/``): ``clips``, ``vehicle``, ``ego_poses`` and ``obstacles``,
and optionally a ``map`` table (``map_reader``: each map parsed once, on first use).
Opening one checks the schemas and reads the ``clips`` table's clip ids. The first read indexes
the other tables (``index``: every row's clip, checked grouped, sorted and listed); clips are then
read in parts of consecutive clips of at most ``ROWS_PER_READ`` rows, each table's rows of a part
by row ranges (``rows``), every rule checked once per part over whole columns (``checks``).
Memory is bounded by a part and the row groups it touches, on any row-group layout.

Units: metres, radians, m/s; time stamps are int64 microseconds on the clip clock (may be
negative). Poses and boxes are in the clip's world frame: ego poses are the rear-axle point, boxes
are centred on the box centre.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Iterator
from functools import lru_cache
from pathlib import Path

import numpy as np
import pyarrow as pa

from data_adapters.canonical.checks import (
    Problems,
    check_boxes,
    check_columns,
    check_ego,
    check_schema,
    check_track_times,
)
from data_adapters.canonical.files import (
    _cached_parquet,
    cached_parquet,
    check_schema_version,
    check_unique_columns,
    discover,
    stat_key,
    table_path,
)
from data_adapters.canonical.index import TableIndex, table_index
from data_adapters.canonical.map_reader import MapTable
from data_adapters.canonical.rows import Rows, read_rows
from data_adapters.canonical.types import (
    OPTIONAL,
    REQUIRED,
    TABLES,
    Clip,
    CodedStrings,
    EgoPoses,
    Obstacles,
    vehicle_from_row,
)
from data_adapters.errors import InputError
from data_adapters.hashing import update_with_file

ROWS_PER_READ = 1 << 19  # rows (of the four tables) read at once
# Optional columns the protocol never reads (boxes are 2-D; an obstacle's source only names
# where a label came from): a scoring run leaves them unread (docs/adapters.md).
UNSCORED: dict[str, tuple[str, ...]] = {"ego_poses": ("z",),
                                         "obstacles": ("z", "height", "source")}
_EGO_REQ = ("t_us", "x", "y", "yaw")
_OBS_REQ = ("t_us", "x", "y", "yaw", "length", "width")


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
            p = table_path(self.root, name)
            files = discover(p)
            present = None
            for f in files:  # every part must have the table's columns and types
                schema = cached_parquet(f).schema_arrow
                check_unique_columns(f, schema)
                check_schema_version(f, schema)
                opt = check_schema(name, f, schema)
                if present is not None and opt != present:
                    raise InputError(f"optional columns {opt} differ from those of "
                                     f"{files[0]} ({present})", file=str(f))
                present = opt
            self.optional[name] = present
            self.paths[name] = p
            self.files[name] = files
        clips_schema = cached_parquet(self.files["clips"][0]).schema_arrow
        known = {c for c, _ in REQUIRED["clips"] + OPTIONAL["clips"]}
        self.clip_attr_columns = [c for c in clips_schema.names if c not in known]
        self.clip_ids: list[str] = []
        for f in self.files["clips"]:
            try:
                col = cached_parquet(f).read(columns=["clip_id"]).column("clip_id")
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
        self.clip_index = {c: i for i, c in enumerate(self.clip_ids)}  # clip_id → position
        map_path = table_path(self.root, "map", required=False)
        self.maps = None if map_path is None else MapTable(map_path)  # the optional map table
        if self.maps is not None and self.maps.key == "map_id" \
                and "map_id" not in self.optional["clips"]:
            raise InputError("the map table is keyed by map_id but the clips table has no "
                             "map_id column naming each clip's map", file=str(map_path),
                             field="map_id")
        self._indexes: dict[str, tuple[tuple, TableIndex]] = {}
        self._rows: tuple[tuple, np.ndarray] | None = None  # rows per clip, all tables

    def __len__(self) -> int:
        return len(self.clip_ids)

    def leave_unread(self, columns: dict[str, tuple[str, ...]]) -> None:
        """From now on read clips without these optional columns (table -> names; their
        fields come back None), e.g. ``UNSCORED`` for a scoring run. Their files are still
        pinned and fingerprinted whole; the columns' types were checked when the dataset
        was opened."""
        for name, cols in columns.items():
            if name not in ("ego_poses", "obstacles"):
                raise ValueError(f"only egomotion and obstacle columns can be left unread, "
                                 f"not {name}")
            self.optional[name] = [c for c in self.optional[name] if c not in cols]

    def index(self, name: str) -> TableIndex:
        """The checked index of table ``name`` (``index.table_index``), kept while its files
        are unchanged."""
        key = tuple(stat_key(f) for f in self.files[name])
        got = self._indexes.get(name)
        if got is None or got[0] != key:
            got = self._indexes[name] = (key, table_index(self.files[name], self.clip_index,
                                                          name))
        return got[1]

    def check_rows(self) -> None:
        """The ``clip_id`` column of every table (``index``): rows grouped and sorted by
        clip_id across all parts, every clip listed in ``clips``. Raises :class:`InputError`
        naming the file and row; memory is ~64k clip ids, or one larger row group's."""
        for name in ("vehicle", "ego_poses", "obstacles"):
            self.index(name)
        self.map_keys()

    def map_keys(self) -> set[str]:
        """The keys of the ``map`` table, its key column checked (``MapTable.keys``); empty
        without a table."""
        if self.maps is None:
            return set()
        rows, _ = _whole(tuple(stat_key(f) for f in self.files["clips"]),
                         tuple(self.columns("clips")))
        return self.maps.keys(self.clip_ids, rows)

    def input_files(self) -> list[Path]:
        """Every file this dataset reads (for pinning a run's inputs)."""
        return [f for name in TABLES for f in self.files[name]] + self._map_files()

    def _map_files(self) -> list[Path]:
        return [] if self.maps is None else list(self.maps.files)

    def fingerprint(self) -> str:
        """sha256 over every Parquet file's relative path, size and content."""
        h = hashlib.sha256()
        for f in [f for name in TABLES for f in self.files[name]] + self._map_files():
            h.update(str(f.relative_to(self.root)).encode())
            update_with_file(h, f)
        return h.hexdigest()

    def columns(self, name: str) -> list[str]:
        """The columns read from table ``name``: required, the optional ones present and, for
        ``clips``, the extra (attribute) columns."""
        cols = [c for c, _ in REQUIRED[name]] + self.optional[name]
        if name == "clips":
            cols += self.clip_attr_columns
        return cols

    def iter_clips(self, clip_ids: Iterable[str] | None = None) -> Iterator[Clip]:
        """Yield clips in clip_id order: all of them, or those of ``clip_ids`` that the
        dataset lists (others are left out). A part with bad input yields its clips before
        the first bad one, then raises :class:`InputError` naming the file, row and field of
        the first bad value of that clip; a table whose rows are not grouped and sorted by
        clip_id, or name a clip ``clips`` does not list, raises before any clip."""
        if clip_ids is None:
            want = np.arange(len(self.clip_ids), dtype=np.int64)
        else:
            want = np.array(sorted({self.clip_index[c] for c in clip_ids
                                    if c in self.clip_index}), np.int64)
        if not want.size:
            return
        self.check_rows()
        for part in self._parts(want):
            clips, problems = self._read(part)
            yield from clips
            if problems.clip is not None:
                raise problems.error()

    def read_clip(self, clip_id: str) -> Clip:
        """One clip by its id (its row ranges only)."""
        if clip_id not in self.clip_index:
            raise InputError(f"unknown clip '{clip_id}'", file=str(self.root), field="clip_id")
        return next(self.iter_clips([clip_id]))

    def _parts(self, want: np.ndarray) -> list[np.ndarray]:
        """``want`` cut into consecutive runs of at most ``ROWS_PER_READ`` rows over the four
        tables (at least one clip each)."""
        names = ("vehicle", "ego_poses", "obstacles")
        key = tuple(self.index(n) and self._indexes[n][0] for n in names)  # the files' keys
        if self._rows is None or self._rows[0] != key:
            rows = np.ones(len(self.clip_ids), np.int64)  # the clips row
            for name in names:
                idx = self.index(name)
                rows += np.bincount(idx.clip, weights=idx.end - idx.start,
                                    minlength=len(self.clip_ids)).astype(np.int64)
            self._rows = (key, rows)
        cum = np.cumsum(self._rows[1][want])
        out, i = [], 0
        while i < len(want):
            base = cum[i - 1] if i else 0
            j = max(i + 1, int(np.searchsorted(cum, base + ROWS_PER_READ, "right")))
            out.append(want[i:j])
            i = j
        return out

    def _read(self, want: np.ndarray) -> tuple[list[Clip], Problems]:
        """The clips at positions ``want`` up to the first with a problem, and the problems."""
        p = Problems()
        crows = _clip_rows(self, want, p)
        vehicles = _vehicles(self, want, p)
        ego = read_rows("ego_poses", self.files["ego_poses"], self.index("ego_poses"), want,
                        _EGO_REQ + tuple(self.optional["ego_poses"]))
        ego_cols = _ego_columns(p, ego, self.optional["ego_poses"])
        obs = read_rows("obstacles", self.files["obstacles"], self.index("obstacles"), want,
                        [*_OBS_REQ, "track_id", "label_class", *self.optional["obstacles"]])
        obs_cols = _obstacle_columns(p, obs, self.optional["obstacles"])
        stop = len(want) if p.clip is None else int(np.searchsorted(want, p.clip))
        e0, e1 = (np.searchsorted(ego.clip, want, s) for s in ("left", "right"))
        o0, o1 = (np.searchsorted(obs.clip, want, s) for s in ("left", "right"))
        maps = ([None] * stop if self.maps is None else self.maps.clip_maps(
            [self.clip_ids[k] for k in want[:stop]], crows, self.map_keys(), p, want))
        stop = min(stop, len(want) if p.clip is None else int(np.searchsorted(want, p.clip)))
        out = []
        for k in range(stop):
            crow = crows[k]
            veh, issue = vehicles[k]
            out.append(Clip(clip_id=self.clip_ids[want[k]], source=str(crow["source"]),
                            ego=_ego(ego_cols, int(e0[k]), int(e1[k])),
                            obstacles=_obstacles(obs_cols, int(o0[k]), int(o1[k])),
                            vehicle=veh, label_t_min_us=crow.get("label_t_min_us"),
                            label_t_max_us=crow.get("label_t_max_us"),
                            attrs={c: crow.get(c) for c in self.clip_attr_columns},
                            vehicle_issue=issue, map=maps[k]))
        return out, p


@lru_cache(maxsize=8)
def _whole(keys: tuple, columns: tuple[str, ...]) -> tuple[list[dict], np.ndarray]:
    """The rows of a one-row-per-clip table (its files' stat keys), as dicts, and the first
    row of each file (then the total): read once per process while the files are unchanged."""
    out, starts = [], [0]
    for key in keys:
        pf = _cached_parquet(*key)
        try:
            out += pf.read(columns=list(columns), use_threads=False).to_pylist()
        except (OSError, pa.ArrowException) as exc:
            raise InputError(f"not a readable Parquet file ({exc})", file=key[0]) from None
        starts.append(len(out))
    return out, np.array(starts, np.int64)


def _clip_rows(ds: CanonicalDataset, want: np.ndarray, p: Problems) -> list[dict]:
    """The ``clips`` rows of ``want``, checked: label coverage both set or both null and not
    reversed, a source, a map_id with rows in the map table."""
    keys = tuple(stat_key(f) for f in ds.files["clips"])
    rows, starts = _whole(keys, tuple(ds.columns("clips")))
    crows = [rows[k] for k in want.tolist()]
    map_keys = ds.map_keys() if ds.maps is not None and ds.maps.key == "map_id" else set()
    at = lambda k, msg, field: lambda _: _file_error(  # noqa: E731
        ds.files["clips"], starts, int(want[k]), msg, field)
    rules = [
        (lambda r: (r.get("label_t_min_us") is None) != (r.get("label_t_max_us") is None),
         "label_t_min_us and label_t_max_us must both be set or both null", "label_t_min_us"),
        (lambda r: r.get("label_t_min_us") is not None and r.get("label_t_max_us") is not None
         and r["label_t_max_us"] < r["label_t_min_us"], "label_t_max_us < label_t_min_us",
         "label_t_max_us"),
        (lambda r: r["source"] is None, "null value in a required column", "source"),
        (lambda r: r.get("map_id") is not None and r["map_id"] not in map_keys,
         "the clip names a map_id that has no rows in the map table", "map_id"),
    ]
    for rule, msg, field in rules:
        bad = np.array([bool(rule(r)) for r in crows], bool)
        k = np.flatnonzero(bad)
        p.add(k, want, at(int(k[0]), msg, field) if k.size else None)
    return crows


def _vehicles(ds: CanonicalDataset, want: np.ndarray, p: Problems) -> list[tuple]:
    """(geometry or None, why None) of each clip of ``want``; a clip with two vehicle rows, or
    a present but impossible value, is a problem."""
    idx = ds.index("vehicle")
    keys = tuple(stat_key(f) for f in ds.files["vehicle"])
    rows, starts = _whole(keys, tuple(ds.columns("vehicle")))
    r0, r1 = idx.runs(want)
    counts = np.cumsum(np.concatenate([[0], idx.end - idx.start]))
    n_rows = (counts[r1] - counts[r0]).tolist()
    files, first = idx.file.tolist(), idx.start.tolist()
    out: list[tuple] = []
    twice, bad, errors = [], [], {}
    for k, (a, n) in enumerate(zip(r0.tolist(), n_rows)):
        if n == 0:
            out.append((None, None))
            continue
        f, row = files[a], first[a]
        path = str(ds.files["vehicle"][f])
        if n != 1:
            twice.append(k)
            errors[("twice", k)] = InputError(
                f"clip '{ds.clip_ids[want[k]]}' has {n} vehicle rows", file=path, row=row,
                field="clip_id")
            out.append((None, None))
            continue
        try:
            out.append(vehicle_from_row(rows[int(starts[f]) + row], path, row))
        except InputError as exc:
            bad.append(k)
            errors[("value", k)] = exc
            out.append((None, None))
    for kind, ks in (("twice", twice), ("value", bad)):
        ks = np.array(ks, np.int64)
        p.add(ks, want, (lambda _, e=errors[(kind, int(ks[0]))]: e) if ks.size else None)
    return out


def _file_error(files: list[Path], starts: np.ndarray, row: int, msg: str,
                field: str) -> InputError:
    f = int(np.searchsorted(starts, row, "right")) - 1
    return InputError(msg, file=str(files[f]), row=row - int(starts[f]), field=field)


def _ego_columns(p: Problems, ego: Rows, optional: list[str]) -> dict[str, np.ndarray]:
    cols = {"t_us": ego.column("t_us", np.int64)}
    for c in _EGO_REQ[1:] + tuple(optional):
        cols[c] = ego.column(c, np.float64)
    check_columns(p, ego, cols, _EGO_REQ)
    check_ego(p, ego, cols)
    return cols


def _ego(cols: dict[str, np.ndarray], a: int, b: int) -> EgoPoses:
    if a == b:
        f = np.zeros(0)
        return EgoPoses(np.zeros(0, dtype=np.int64), f, f.copy(), f.copy())
    s = slice(a, b)
    opt = {c: cols[c][s] for c in ("z", "vx", "vy", "speed") if c in cols}
    return EgoPoses(t_us=cols["t_us"][s], x=cols["x"][s], y=cols["y"][s], yaw=cols["yaw"][s],
                    **opt)


def _obstacle_columns(p: Problems, obs: Rows, optional: list[str]) -> dict:
    cols: dict = {"t_us": obs.column("t_us", np.int64)}
    for c in _OBS_REQ[1:] + tuple(c for c in optional if c != "source"):
        cols[c] = obs.column(c, np.float64)
    check_columns(p, obs, cols, _OBS_REQ)
    check_boxes(p, obs, cols)
    for c in ("track_id", "label_class"):
        cols[c] = obs.strings(c)
        p.add(obs.nulls(c), obs.clip, lambda i, c=c: InputError(
            "null value in a required column", file=obs.where(i)[0], row=obs.where(i)[1],
            field=c))
    check_track_times(p, obs, cols["t_us"], cols["track_id"][1], cols["track_id"][0])
    if "source" in optional:
        names, codes = obs.strings("source")
        cols["source"] = (np.append(names, None).astype(object), codes)
    return cols


def _obstacles(cols: dict, a: int, b: int) -> Obstacles:
    """One clip's obstacles: views of the part's numeric arrays; the strings as
    :class:`CodedStrings` (the part's sorted names, the clip's codes), an object array only
    when read."""
    if a == b:
        return Obstacles.empty()
    s = slice(a, b)
    tnames, tcodes = cols["track_id"]
    lnames, lcodes = cols["label_class"]
    opt = {c: cols[c][s] for c in ("z", "height", "vx", "vy") if c in cols}
    if "source" in cols:
        snames, scodes = cols["source"]
        opt["source"] = snames.take(scodes[s])  # (code -1: the None at the end)
    return Obstacles(t_us=cols["t_us"][s], track_id=CodedStrings(tnames, tcodes[s]),
                     label_class=CodedStrings(lnames, lcodes[s]), x=cols["x"][s],
                     y=cols["y"][s], yaw=cols["yaw"][s], length=cols["length"][s],
                     width=cols["width"][s], **opt)
