"""The canonical clip form and its Parquet layout (docs/adapters.md#0-the-canonical-dataset).

A dataset is a directory holding four tables, each a Parquet file (``clips.parquet``) or a
directory of Parquet parts (``clips/``): ``clips``, ``vehicle``, ``ego_poses`` and ``obstacles``.
Rows are sorted by ``(clip_id, t_us)``. :class:`CanonicalDataset` reads clips in parts of
consecutive clips (``canonical_parts``; a scoring part is one), streaming the tables from a part
that holds bad input on (``canonical_stream``), so memory is bounded by a part or a record
batch, never the dataset.

This module is the public face: the types and schemas live in ``canonical_types``, the column
checks in ``canonical_checks``; everything is importable from here.

Units: metres, radians, m/s; time stamps are int64 microseconds on the clip clock (may be
negative). Poses and boxes are in the clip's world frame: ego poses are the rear-axle point, boxes
are centred on the box centre.
"""

from __future__ import annotations

import hashlib
import os
from bisect import bisect_left, bisect_right
from collections.abc import Iterable, Iterator
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds

from .canonical_checks import (  # noqa: F401 (re-exported)
    _check_schema,
    _check_track_times,
    _check_type,
    _np,
    _row,
    _str_codes,
    _str_col,
    _tracks_ok_fast,
)
from .canonical_parts import read_part, table_plan
from .canonical_stream import (  # noqa: F401 (re-exported)
    _parquet_file,
    _row_group_index,
    _row_group_index_of,
    _TableStream,
    build_clip,
    stream_clips,
)
from .canonical_types import (  # noqa: F401 (re-exported)
    EGO_SPEED_NOISE_MPS,
    MAX_EGO_SPEED_MPS,
    OPTIONAL,
    REQUIRED,
    SCHEMA_VERSION,
    SCHEMA_VERSION_KEY,
    TABLES,
    VEHICLE_FIELDS,
    Clip,
    CodedStrings,
    EgoPoses,
    Obstacles,
    VehicleGeometry,
    string_codes,
    track_codes,
    vehicle_from_row,
)
from .errors import InputError
from .hashing import update_with_file
from .table_files import check_order, check_unique_columns, discover

__all__ = ["CanonicalDataset", "Clip", "EgoPoses", "EGO_SPEED_NOISE_MPS", "MAX_EGO_SPEED_MPS",
           "Obstacles", "OPTIONAL", "REQUIRED", "SCHEMA_VERSION", "SCHEMA_VERSION_KEY", "TABLES",
           "CodedStrings", "UNSCORED", "VEHICLE_FIELDS", "VehicleGeometry", "string_codes", "track_codes",
           "vehicle_from_row"]


ROWS_PER_READ = 1 << 19  # rows (of the four tables) read at once by iter_clips
# Optional columns the protocol never reads (boxes are 2-D; an obstacle's source only names
# where a label came from): a scoring run leaves them unread (docs/adapters.md).
UNSCORED: dict[str, tuple[str, ...]] = {"ego_poses": ("z",),
                                         "obstacles": ("z", "height", "source")}


def _reads(ds: CanonicalDataset, wanted: list[str]) -> list[list[str]] | None:
    """``wanted`` cut into consecutive runs whose row groups (from the footer statistics)
    hold at most ``ROWS_PER_READ`` rows (a run has at least one clip); None when the tables
    hold more rows than that and a row group has no clip_id statistics or they are out of
    order (then the stream reads the request)."""
    plans = [table_plan(ds.files[name]) for name in TABLES]
    if sum(rows for _, rows in plans) <= ROWS_PER_READ:
        return [wanted]
    files = [fp for table, _ in plans for fp in table]
    if not all(fp.monotone for fp in files):
        return None

    def rows(a: str, b: str) -> int:
        n = 0
        for fp in files:  # the row groups from the first ending at or after a to the last
            lo, hi = bisect_left(fp.kmaxes, a), bisect_right(fp.kmins, b)  # starting by b
            n += int(fp.kcum[hi] - fp.kcum[lo]) if hi > lo else 0
        return n

    out, i = [], 0
    while i < len(wanted):
        lo, hi = i, len(wanted) - 1  # the last j with rows(wanted[i], wanted[j]) in budget
        while lo < hi:
            mid = (lo + hi + 1) // 2
            lo, hi = (mid, hi) if rows(wanted[i], wanted[mid]) <= ROWS_PER_READ else \
                (lo, mid - 1)
        out.append(wanted[i:lo + 1])
        i = lo + 1
    return out


def _table_path(root: Path, name: str) -> Path | None:
    for cand in (root / f"{name}.parquet", root / name):
        if cand.exists():
            return cand
    return None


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
        self.clip_index = {c: i for i, c in enumerate(self.clip_ids)}  # clip_id → position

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
        """Yield clips in clip_id order: all of them, or those of ``clip_ids`` (the others in
        their range are read past).

        Clips are read in parts of at most about ``ROWS_PER_READ`` rows (one part for a
        scoring part): per table, the row groups of a part's clips in one call, checked column
        by column for the whole part, every row up to the next part's first clip included
        (``canonical_parts``). From a part holding a problem on, all four tables are streamed
        side by side, one record batch at a time (``canonical_stream``), which raises
        :class:`InputError` naming the file, row and field of the first bad value after
        yielding the clips before it."""
        if clip_ids is None:
            yield from self._full_pass()
            return
        wanted = sorted(set(clip_ids))
        reads = _reads(self, wanted) if wanted else None
        if reads is None:
            yield from stream_clips(self, wanted)
            return
        for k, read in enumerate(reads):
            until = reads[k + 1][0] if k + 1 < len(reads) else None  # no row unread between
            clips = read_part(self, read, until)
            if clips is None:  # the stream reports the problem, from here on
                yield from stream_clips(self, [c for r in reads[k:] for c in r])
                return
            yield from clips

    def _full_pass(self) -> Iterator[Clip]:
        """Every clip, read in parts as ``iter_clips(clip_ids=...)`` reads, the first from the
        first row of each table and the last to its last row, so that every row is checked;
        from a part with a problem on, the stream (which checks and skips the clips already
        yielded), so errors and laziness are those of a streaming pass."""
        reads = _reads(self, self.clip_ids) if self.clip_ids else None
        if reads is None:
            yield from stream_clips(self, None)
            return
        last = None
        for k, read in enumerate(reads):
            end = k + 1 == len(reads)
            clips = read_part(self, read, None if end else reads[k + 1][0],
                              start="" if k == 0 else None, to_end=end)
            if clips is None:
                yield from stream_clips(self, None, resume_after=last)
                return
            for clip in clips:
                yield clip
                last = clip.clip_id

    def read_clip(self, clip_id: str) -> Clip:
        """Read a single clip by filtering each table (random access)."""
        if clip_id not in set(self.clip_ids):
            raise InputError(f"unknown clip '{clip_id}'", file=str(self.root), field="clip_id")
        groups = {}
        for name in TABLES:
            dset = ds.dataset([str(f) for f in self.files[name]], format="parquet")
            tbl = dset.to_table(columns=self.columns(name),
                                filter=pc.field("clip_id") == clip_id)
            groups[name] = (tbl, -1, self.paths[name]) if tbl.num_rows else None
        return build_clip(self, clip_id, groups)
