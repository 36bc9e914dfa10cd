"""Part files: the unit in which scoring results travel (docs/runs.md).

A run is split into *parts*, each a group of consecutive clips (clip_id order) of one shard.
A worker scores a part and writes two files atomically (temp + rename)::

    OUT/parts/<run key>/<shard tag>-<k>.failures.arrow   (written first)
    OUT/parts/<run key>/<shard tag>-<k>.scores.arrow
    OUT/parts/<run key>/<shard tag>-<k>.done.json        (written last: marks the part done)

Part files are Arrow IPC files (compressed buffers: zstd for the failure details, LZ4 for the
scores; intermediate, never read by users: ``partwrite.PART_FORMAT``). The scores part carries,
in its schema metadata (``navsim_lite.part``), the run key (toolkit version, protocol hash,
engine, input fingerprints) and its clip list; the done marker repeats them with the sha256 and
size of both part files, what the part read (the inputs' size/mtime digest) and its plausibility
counts (writing a part: ``partwrite.py``). A rerun skips every part whose marker matches and
whose files still hash to it (a corrupted or edited part is rescored); ``merge`` refuses parts
or shard manifests whose run key differs. The final ``scores.parquet`` and ``failures.parquet``
are streamed from the parts in (clip_id, t0_us) order with a fixed row-group size, so their
bytes do not depend on how the run was split.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from data_adapters.hashing import update_with_file

from .errors import RunError
from .results import FAILURES_SCHEMA, SCORES_SCHEMA

_MOVED = {"manifest_path": "manifests", "write_manifest": "manifests",
          "Collected": "manifests", "collect": "manifests", "write_part": "partwrite",
          "part_bytes": "partwrite", "PART_FORMAT": "partwrite"}


def __getattr__(name: str):
    """Names that moved to :mod:`navsim_lite.manifests` (shard manifests, ``collect``) and
    :mod:`navsim_lite.partwrite` (writing a part), still importable from here."""
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(f"{__package__}.{_MOVED[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

PART_META = b"navsim_lite.part"
PART_SUFFIX = ".arrow"  # part files: Arrow IPC (partwrite.PART_FORMAT)
RUN_META = b"navsim_lite.run"
# Rows per row group of the assembled outputs: fixed, so the bytes are the same for any split.
ROW_GROUP_ROWS = 65536
# Failure rows carry the rollout, the prediction, the expert and every box (~0.5k floats, a few
# KB each): written in groups of 1,024 rows, so assembling buffers a few MB of them, not
# 65,536 rows (hundreds of MB).
FAILURES_ROW_GROUP_ROWS = 1024
# Compression of the assembled outputs (docs/outputs.md, "File format"): the failure details'
# polylines and box lists compress ~6× with zstd (1.9 vs 11.8 MB for 1,160 rows of real
# Argoverse 2 logs) at no more encoding time than snappy; the scores stay snappy (cheaper there).
OUTPUT_COMPRESSION = {"scores": "snappy", "failures": "zstd"}
RUN_KEY_FIELDS = ("toolkit_version", "protocol_hash", "engine", "preds_sha256",
                  "data_fingerprint", "observations_sha256")


def run_key_id(run_key: dict) -> str:
    """Short stable id of a run key (names the folder its parts live in)."""
    blob = json.dumps(run_key, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def file_sha256(path: str | os.PathLike) -> str:
    """sha256 of a file's bytes (``data_adapters.hashing.update_with_file``)."""
    h = hashlib.sha256()
    update_with_file(h, path)
    return h.hexdigest()


def assign_shards(clip_obs: list[tuple[str, int]], n: int) -> list[int]:
    """Shard (0..n-1) of each clip of ``clip_obs`` ((clip_id, observations) in clip_id order):
    contiguous runs of clips with about the same number of observations each. Clip i goes to
    shard floor((2·before_i + k_i)·n / (2·total)), i.e. by where its middle observation falls.
    It depends only on the predictions (and observation list) and the dataset's clip order,
    which every machine of a run shares, and it keeps every shard a contiguous clip range, so
    the merge is a concatenation."""
    total = sum(k for _, k in clip_obs)
    if n == 1 or total == 0:
        return [0] * len(clip_obs)
    out, before = [], 0
    for _, k in clip_obs:
        out.append(min(n - 1, (2 * before + k) * n // (2 * total)))
        before += k
    return out


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` with 0 <= i < n."""
    try:
        a, b = text.split("/")
        i, n = int(a), int(b)
    except ValueError:
        raise RunError(f"--shard must look like i/n (e.g. 0/4), got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise RunError(f"--shard {text}: need 0 <= i < n")
    return i, n


def shard_tag(i: int, n: int) -> str:
    return f"s{i:04d}of{n:04d}"


@dataclass
class PartSpec:
    """One part of a run: which clips, and where its files go."""

    name: str
    clip_ids: list[str]
    n_obs: int  # observations (rows) it will hold
    directory: Path

    @property
    def scores_path(self) -> Path:
        return self.directory / f"{self.name}.scores{PART_SUFFIX}"

    @property
    def failures_path(self) -> Path:
        return self.directory / f"{self.name}.failures{PART_SUFFIX}"

    @property
    def done_path(self) -> Path:
        return self.directory / f"{self.name}.done.json"


def plan_parts(clip_obs: list[tuple[str, int]], part_obs: int, directory: Path,
               tag: str) -> list[PartSpec]:
    """Group consecutive clips (already in clip_id order) into parts of at least ``part_obs``
    observations (a clip is never split)."""
    parts: list[PartSpec] = []
    cur: list[str] = []
    n = 0
    for cid, k in clip_obs:
        cur.append(cid)
        n += k
        if n >= part_obs:
            parts.append(PartSpec(f"{tag}-{len(parts):05d}", cur, n, directory))
            cur, n = [], 0
    if cur:
        parts.append(PartSpec(f"{tag}-{len(parts):05d}", cur, n, directory))
    return parts


# Part tables this process wrote, so that a coordinator that scored its parts itself (serial
# backend) assembles them without reading them back. An entry holds the table as written and
# the file's (size, mtime_ns, inode, device) right after the rename; it is used only while
# the file still has exactly those (a rewritten, replaced or edited file is read from disk),
# and dropped once assembled. Bounded: beyond KEEP_PART_BYTES in all, parts are not kept.
KEEP_PART_BYTES = 64 << 20
_KEPT: dict[str, tuple[tuple[int, int, int, int], pa.Table, int]] = {}


def _stat_key(path: Path) -> tuple[int, int, int, int]:
    st = os.stat(path)
    return st.st_size, st.st_mtime_ns, st.st_ino, st.st_dev


def _keep(path: Path, table: pa.Table) -> None:
    _KEPT.pop(str(path), None)
    size = table.get_total_buffer_size()  # cheap (``nbytes`` walks every slice)
    if sum(e[2] for e in _KEPT.values()) + size <= KEEP_PART_BYTES:
        _KEPT[str(path)] = (_stat_key(path), table, size)


def _kept(path: Path) -> pa.Table | None:
    entry = _KEPT.get(str(path))
    if entry is None:
        return None
    try:
        if _stat_key(path) == entry[0]:
            return entry[1]
    except OSError:
        pass
    _KEPT.pop(str(path), None)
    return None


def drop_kept_parts() -> None:
    """Forget every kept part table (the pipeline calls it when a run ends)."""
    _KEPT.clear()


def read_part_table(path: Path, columns: list[str] | None = None) -> pa.Table:
    """A part file's table (``columns`` only, when given): the copy this process kept when it
    wrote the file and the file is unchanged since, else read from disk."""
    t = _kept(path)
    if t is None:
        t = read_part_file(path)
    return t.select(columns) if columns is not None else t


def read_part_file(path: Path) -> pa.Table:
    """The table of a part file on disk (an Arrow IPC file; its schema metadata kept)."""
    with pa.OSFile(str(path)) as fh:
        return pa.ipc.open_file(fh).read_all()


def part_meta(path: Path) -> dict | None:
    """:func:`read_part_meta`, from the kept table where there is one."""
    t = _kept(path)
    if t is None:
        return read_part_meta(path)
    try:
        return json.loads((t.schema.metadata or {})[PART_META])
    except (KeyError, ValueError):
        return None


def read_done_marker(spec: PartSpec) -> dict | None:
    """A part's done marker, or None when it is missing or unreadable."""
    try:
        done = json.loads(spec.done_path.read_text())
    except (OSError, ValueError):
        return None
    return done if isinstance(done, dict) else None


def read_part_meta(path: Path) -> dict | None:
    """The metadata of a scores part file, or None when it is missing or unreadable."""
    try:
        with pa.OSFile(str(path)) as fh:
            meta = pa.ipc.open_file(fh).schema.metadata or {}
        return json.loads(meta[PART_META])
    except (OSError, KeyError, ValueError, pa.ArrowException):
        return None


def part_problem(spec: PartSpec, run_key: dict) -> str | None:
    """Why the part is not a finished part of this run (None when it is): its done marker
    must exist, belong to this run, list exactly its clips, and both part files must still
    have the size and sha256 it records (a corrupted or edited part file does not match)."""
    try:
        done = json.loads(spec.done_path.read_text())
    except FileNotFoundError:
        return "not finished (no done marker)"
    except (OSError, ValueError) as exc:
        return f"unreadable done marker ({exc})"
    if not isinstance(done, dict) or done.get("run") != run_key:
        return "done marker of another run"
    if done.get("clip_ids") != spec.clip_ids:
        return "done marker lists other clips"
    files = done.get("files") if isinstance(done.get("files"), dict) else {}
    for p in (spec.scores_path, spec.failures_path):
        want = files.get(p.name)
        if not isinstance(want, dict) or not p.is_file():
            return f"{p.name} missing"
        if p.stat().st_size != want.get("size") or file_sha256(p) != want.get("sha256"):
            return f"{p.name} does not match the sha256 in its done marker (corrupted?)"
    meta = read_part_meta(spec.scores_path)
    if meta is None or meta.get("run") != run_key or meta.get("clip_ids") != spec.clip_ids:
        return f"{spec.scores_path.name} metadata differs from its done marker"
    return None


def part_is_done(spec: PartSpec, run_key: dict) -> bool:
    """True when :func:`part_problem` finds nothing: the part can be reused as it is."""
    return part_problem(spec, run_key) is None


# Shard manifests and collecting a run's parts: manifests.py

def write_json_atomic(path: Path, obj: dict, fsync: bool = False,
                      indent: int | None = 2) -> None:
    """Strict JSON (no NaN/Infinity: a non-finite float is an error here; callers write null
    with a reason), written to a temp file and renamed; the temp file never survives a
    failure. ``indent=None``: one line (Python's C encoder, ~10× faster than indented output;
    for the machine-read done markers)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        text = json.dumps(obj, indent=indent, sort_keys=False, allow_nan=False)
        with open(tmp, "w") as fh:
            fh.write(text + "\n")
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


# Assembly -------------------------------------------------------------------------------------
_DICT_COLUMNS: dict[bytes, list[str]] = {}


def dictionary_columns(schema: pa.Schema) -> list[str]:
    """Parquet column paths of the string columns of ``schema`` (at the top level and inside
    lists): the assembled outputs dictionary-encode these and only these (docs/outputs.md,
    "File format"): strings repeat (clip ids, reasons, classes), numbers rarely do, and
    dictionary-encoding the float columns costs about half the writing time."""
    schema = schema.remove_metadata()
    key = schema.serialize().to_pybytes()
    if key not in _DICT_COLUMNS:
        sink = pa.BufferOutputStream()
        pq.write_table(schema.empty_table(), sink)
        pf = pq.ParquetFile(pa.BufferReader(sink.getvalue())).schema
        _DICT_COLUMNS[key] = [pf.column(i).path for i in range(len(pf))
                              if pf.column(i).physical_type == "BYTE_ARRAY"]
    return _DICT_COLUMNS[key]


class _FixedRowGroupWriter:
    """Parquet writer that emits row groups of exactly ``rows`` rows (the last may be
    shorter), whatever the sizes of the tables fed to it."""

    def __init__(self, path: Path, schema: pa.Schema, rows: int,
                 compression: str = "snappy") -> None:
        self.path = path
        self.tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        # statistics for the top-level scalar columns (the keys a reader filters on); the
        # failure details' list elements would cost a fifth of the writing time for none
        stats = [f.name for f in schema if not pa.types.is_list(f.type)]
        self.writer = pq.ParquetWriter(str(self.tmp), schema, compression=compression,
                                       use_dictionary=dictionary_columns(schema),
                                       write_statistics=stats)
        self.schema = schema
        self.rows = rows
        self.buf: list[pa.Table] = []
        self.n = 0

    def write(self, table: pa.Table) -> None:
        if table.num_rows == 0:
            return
        self.buf.append(table.replace_schema_metadata(self.schema.metadata))
        self.n += table.num_rows
        while self.n >= self.rows:
            t = pa.concat_tables(self.buf).combine_chunks()
            self.writer.write_table(t.slice(0, self.rows), row_group_size=self.rows)
            rest = t.slice(self.rows)
            self.buf, self.n = ([rest] if rest.num_rows else []), rest.num_rows

    def close(self) -> None:
        """Finish the temp file (the caller renames it with :meth:`commit`)."""
        if self.n:
            t = pa.concat_tables(self.buf).combine_chunks()
            self.writer.write_table(t, row_group_size=self.rows)
            self.buf, self.n = [], 0
        w, self.writer = self.writer, None
        w.close()

    def commit(self) -> None:
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        try:
            if self.writer is not None:
                self.writer.close()
        except Exception:  # noqa: S110 - disk full again: the temp file goes anyway
            pass
        self.tmp.unlink(missing_ok=True)


def iter_part_tables(parts: list[PartSpec], which: str) -> Iterator[pa.Table]:
    for p in parts:
        path = p.scores_path if which == "scores" else p.failures_path
        yield read_part_table(path)
        _KEPT.pop(str(path), None)  # assembled: not needed again


def _in_key_order(t: pa.Table, last: tuple[str, int] | None) -> bool:
    """Whether the rows' (clip_id, t0_us) strictly increase, from ``last`` (the previous
    part's last key) on: vectorised, no Python object per row."""
    n = t.num_rows
    if n == 0:
        return True
    c = t.column("clip_id").combine_chunks()
    t0 = t.column("t0_us").combine_chunks()
    if c.null_count or t0.null_count:
        return False
    if last is not None and (c[0].as_py(), t0[0].as_py()) <= last:
        return False
    if n == 1:
        return True
    c0, c1, a0, a1 = c.slice(0, n - 1), c.slice(1), t0.slice(0, n - 1), t0.slice(1)
    ok = pc.or_(pc.greater(c1, c0), pc.and_(pc.equal(c1, c0), pc.greater(a1, a0)))
    return bool(pc.all(ok).as_py())


def assemble(parts: list[PartSpec], out_dir: Path, file_meta: dict[bytes, bytes]) -> int:
    """Stream the parts (already sorted, clip-disjoint) into ``scores.parquet`` and
    ``failures.parquet`` under ``out_dir``; memory is bounded by one part plus one row group
    (plus, in a serial run, the part tables kept since they were written, ``KEEP_PART_BYTES``).
    Returns the number of score rows."""
    n_rows = 0
    last: tuple[str, int] | None = None
    writers: list[_FixedRowGroupWriter] = []
    try:
        for which, schema in (("scores", SCORES_SCHEMA), ("failures", FAILURES_SCHEMA)):
            w = _FixedRowGroupWriter(out_dir / f"{which}.parquet",
                                     schema.with_metadata(file_meta),
                                     ROW_GROUP_ROWS if which == "scores"
                                     else FAILURES_ROW_GROUP_ROWS,
                                     OUTPUT_COMPRESSION[which])
            writers.append(w)
            for p, t in zip(parts, iter_part_tables(parts, which)):
                if which == "scores":
                    if t.num_rows != p.n_obs:
                        raise RunError(f"{p.scores_path}: holds {t.num_rows} rows, expected "
                                       f"{p.n_obs}")
                    if not _in_key_order(t, last):
                        raise RunError(f"{p.scores_path}: rows out of (clip_id, t0_us) order")
                    if t.num_rows:
                        last = (t.column("clip_id")[-1].as_py(), t.column("t0_us")[-1].as_py())
                    n_rows += t.num_rows
                if t.schema.names != schema.names:
                    t = t.select(schema.names)
                if not t.schema.equals(schema):  # the usual part already has the schema
                    t = t.cast(schema)
                w.write(t)
            w.close()
    except OSError as exc:  # disk full, read-only folder: no output file is left half-written
        for w in writers:
            w.abort()
        raise RunError(f"could not write the outputs in {out_dir}: "
                       f"{exc.strerror or exc} ({exc.filename or 'Parquet writer'}); nothing "
                       f"was written, the parts are kept: free space and rerun") from None
    except BaseException:
        for w in writers:
            w.abort()
        raise
    for w in writers:  # both complete: rename them (the summary is written after these)
        w.commit()
    return n_rows
