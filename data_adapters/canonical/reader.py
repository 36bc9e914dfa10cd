"""The canonical dataset reader (docs/adapters.md#0-the-canonical-dataset).

A dataset is a directory holding four tables, each a Parquet file (``clips.parquet``) or a
directory of Parquet parts (``clips/``): ``clips``, ``vehicle``, ``ego_poses`` and ``obstacles``,
and optionally a ``map`` table (``map_reader``: each map parsed once, on first use).
Opening one checks the schemas and reads the ``clips`` table's clip ids. The first read indexes
the other tables (``index``: every row's clip, checked grouped, sorted and listed); clips are then
read in parts of consecutive clips of at most ``ROWS_PER_READ`` rows, each table's rows of a part
by row ranges (``rows``), every rule checked once per part over whole columns (``checks``), and
cut into clips (``part``).
Memory is bounded by a part and the row groups it touches, on any row-group layout.

Units: metres, radians, m/s; time stamps are int64 microseconds on the clip clock (may be
negative). Poses and boxes are in the clip's world frame: ego poses are the rear-axle point, boxes
are centred on the box centre.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa

from data_adapters.canonical.checks import Problems, check_schema
from data_adapters.canonical.files import (
    cached_parquet,
    check_schema_version,
    check_unique_columns,
    discover,
    stat_key,
    table_path,
)
from data_adapters.canonical.index import TableIndex, table_index
from data_adapters.canonical.map_geometry import check_map_frame, map_bounds
from data_adapters.canonical.map_reader import MapTable
from data_adapters.canonical.part import (
    clip_rows,
    ego_columns,
    ego_poses,
    obstacle_columns,
    obstacles,
    vehicles,
    whole_table,
)
from data_adapters.canonical.types import OPTIONAL, REQUIRED, TABLES, Clip, ClipMap, EgoPoses
from data_adapters.errors import InputError
from data_adapters.hashing import update_with_file

ROWS_PER_READ = 1 << 19  # rows (of the four tables) read at once
# Optional columns the protocol never reads (boxes are 2-D; an obstacle's source only names
# where a label came from): a scoring run leaves them unread (docs/adapters.md).
UNSCORED: dict[str, tuple[str, ...]] = {"ego_poses": ("z",),
                                         "obstacles": ("z", "height", "source")}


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
        self._map_bounds: dict[int, np.ndarray] = {}  # id(ClipMap) → its bounding box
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
        rows, _ = whole_table(tuple(stat_key(f) for f in self.files["clips"]),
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

    def describe(self) -> dict:
        """For the run summary's ``inputs.data.reader``: the format and the distinct values
        of the clips' ``source`` column (where the clips came from, e.g. ``av2`` for a
        converted Argoverse 2 log: reports show that source's attribution)."""
        rows, _ = whole_table(tuple(stat_key(f) for f in self.files["clips"]),
                              tuple(self.columns("clips")))
        return {"format": "canonical",
                "sources": sorted({str(r["source"]) for r in rows if r["source"] is not None})}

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

    def _map_id_problem(self) -> str:
        """What is wrong with a clips.map_id that names no map of the map table."""
        if self.maps is None:
            return "the clip names a map_id, but the dataset has no map table"
        if self.maps.key == "clip_id":
            return ("the clip names a map_id, but the map table is keyed by clip_id (each "
                    "clip's own map): leave clips.map_id null, or key the map table by map_id")
        return "the clip names a map_id that has no rows in the map table"

    def _map_overlaps(self, m: ClipMap, ego: EgoPoses, p: Problems, want: np.ndarray,
                      k: int) -> bool:
        """Whether clip ``k``'s ego poses come near its map (a map in another frame is the
        problem of that clip, naming the map file and the clip)."""
        bounds = self._map_bounds.get(id(m))
        if bounds is None:
            bounds = self._map_bounds[id(m)] = map_bounds(m)
        try:
            check_map_frame(m, ego.x, ego.y, bounds)
        except InputError as exc:
            err = InputError(f"clip '{self.clip_ids[want[k]]}': {exc.detail}", file=exc.file,
                             field=self.maps.key)
            p.add(np.array([k]), want, lambda _, e=err: e)
            return False
        return True

    def _read(self, want: np.ndarray) -> tuple[list[Clip], Problems]:
        """The clips at positions ``want`` up to the first with a problem, and the problems."""
        p = Problems()
        by_map_id = self.maps is not None and self.maps.key == "map_id"
        crows = clip_rows(self.files["clips"], self.columns("clips"), want,
                          self.map_keys() if by_map_id else set(), p, self._map_id_problem())
        vehs = vehicles(self.files["vehicle"], self.columns("vehicle"), self.index("vehicle"),
                        self.clip_ids, want, p)
        ego, ego_cols = ego_columns(self.files["ego_poses"], self.index("ego_poses"), want,
                                    self.optional["ego_poses"], p)
        obs, obs_cols = obstacle_columns(self.files["obstacles"], self.index("obstacles"), want,
                                         self.optional["obstacles"], p)
        stop = len(want) if p.clip is None else int(np.searchsorted(want, p.clip))
        e0, e1 = (np.searchsorted(ego.clip, want, s) for s in ("left", "right"))
        o0, o1 = (np.searchsorted(obs.clip, want, s) for s in ("left", "right"))
        maps = ([None] * stop if self.maps is None else self.maps.clip_maps(
            [self.clip_ids[k] for k in want[:stop]], crows, self.map_keys(), p, want))
        stop = min(stop, len(want) if p.clip is None else int(np.searchsorted(want, p.clip)))
        out = []
        for k in range(stop):
            crow = crows[k]
            veh, issue = vehs[k]
            ego_k = ego_poses(ego_cols, int(e0[k]), int(e1[k]))
            if maps[k] is not None and not self._map_overlaps(maps[k], ego_k, p, want, k):
                break
            out.append(Clip(clip_id=self.clip_ids[want[k]], source=str(crow["source"]),
                            ego=ego_k,
                            obstacles=obstacles(obs_cols, int(o0[k]), int(o1[k])),
                            vehicle=veh, label_t_min_us=crow.get("label_t_min_us"),
                            label_t_max_us=crow.get("label_t_max_us"),
                            attrs={c: crow.get(c) for c in self.clip_attr_columns},
                            vehicle_issue=issue, map=maps[k]))
        return out, p
