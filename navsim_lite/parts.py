"""Part files: the unit in which scoring results travel (docs/runs.md).

A run is split into *parts*, each a group of consecutive clips (clip_id order) of one shard.
A worker scores a part and writes two files atomically (temp + rename)::

    OUT/parts/<run key>/<shard tag>-<k>.failures.parquet   (written first)
    OUT/parts/<run key>/<shard tag>-<k>.scores.parquet
    OUT/parts/<run key>/<shard tag>-<k>.done.json          (written last: marks the part done)

The scores part carries, in its Parquet key-value metadata (``navsim_lite.part``), the run key
(toolkit version, protocol hash, engine, input fingerprints) and its clip list; the done marker
repeats them with the sha256 and size of both part files and what the part read (the inputs'
size/mtime digest). A rerun skips every part whose marker matches and whose files still hash
to it (a corrupted or edited part is rescored); ``merge`` refuses
parts or shard manifests whose run key differs. The final ``scores.parquet`` and
``failures.parquet`` are streamed from the parts in (clip_id, t0_us) order with a fixed
row-group size, so their bytes do not depend on how the run was split.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .errors import RunError
from .results import FAILURES_SCHEMA, SCORES_SCHEMA

PART_META = b"navsim_lite.part"
RUN_META = b"navsim_lite.run"
# Rows per row group of the assembled outputs: fixed, so the bytes are the same for any split.
ROW_GROUP_ROWS = 65536
# Failure rows carry the rollout, the prediction, the expert and every box (~0.5k floats, a few
# KB each): written in groups of 1,024 rows, so assembling buffers a few MB of them, not
# 65,536 rows (hundreds of MB).
FAILURES_ROW_GROUP_ROWS = 1024
RUN_KEY_FIELDS = ("toolkit_version", "protocol_hash", "engine", "preds_sha256",
                  "data_fingerprint", "observations_sha256")


def run_key_id(run_key: dict) -> str:
    """Short stable id of a run key (names the folder its parts live in)."""
    blob = json.dumps(run_key, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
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
        return self.directory / f"{self.name}.scores.parquet"

    @property
    def failures_path(self) -> Path:
        return self.directory / f"{self.name}.failures.parquet"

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
        return pq.read_table(str(path), columns=columns)
    return t.select(columns) if columns is not None else t


def part_meta(path: Path) -> dict | None:
    """:func:`read_part_meta`, from the kept table where there is one."""
    t = _kept(path)
    if t is None:
        return read_part_meta(path)
    try:
        return json.loads((t.schema.metadata or {})[PART_META])
    except (KeyError, ValueError):
        return None


# Part files are intermediate (the assembled outputs are what users read): written without
# dictionary encoding or column statistics (nothing reads them: a part is always read whole),
# snappy-compressed (as cheap as none, half the bytes). The same bytes for any backend.
PART_WRITE_OPTIONS = {"compression": "snappy", "use_dictionary": False,
                      "write_statistics": False}
_EMPTY_PARQUET: dict[bytes, bytes] = {}  # serialized schema -> bytes of a 0-row part file


def parquet_bytes(table: pa.Table) -> bytes:
    """The Parquet file of ``table`` as written for a part (``PART_WRITE_OPTIONS``), in memory,
    so that its sha256 and size come from the bytes written instead of reading the file back.
    A 0-row table (most parts' failures) is encoded once per schema and process."""
    key = table.schema.serialize().to_pybytes() if table.num_rows == 0 else None
    if key is not None and key in _EMPTY_PARQUET:
        return _EMPTY_PARQUET[key]
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, **PART_WRITE_OPTIONS)
    data = sink.getvalue().to_pybytes()
    if key is not None:
        _EMPTY_PARQUET[key] = data
    return data


def _write_synced(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (a temp name) and fsync it: its bytes are on disk before any
    rename makes them visible under a part's name."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


def write_part(spec: PartSpec, scores: pa.Table, failures: pa.Table, run_key: dict,
               extra: dict | None = None) -> None:
    """Write a part: failures, scores, then the done marker with both files' hashes.

    Durability (docs/runs.md, "Resume"): both files are encoded in memory and hashed there;
    each is written to a temp file and fsynced, then renamed into place (failures first);
    only then is the done marker written (temp + rename). So a done marker never names a
    file whose bytes were not on disk first. The marker itself is not fsynced: losing it in a
    crash only makes the rerun rescore that part, and a torn or empty marker is unreadable,
    which :func:`part_problem` treats the same way; every reuse re-hashes both files anyway.
    Two fsyncs per part, no file read back."""
    spec.directory.mkdir(parents=True, exist_ok=True)
    spec.done_path.unlink(missing_ok=True)  # a part being rewritten is not done
    failures = failures.replace_schema_metadata({})
    fbytes = parquet_bytes(failures)
    fsha = hashlib.sha256(fbytes).hexdigest()
    meta = {"run": run_key, "part": spec.name, "clip_ids": spec.clip_ids,
            "n_rows": scores.num_rows, "n_failures": failures.num_rows,
            "failures_sha256": fsha, **(extra or {})}
    scores = scores.replace_schema_metadata({PART_META: json.dumps(meta).encode()})
    sbytes = parquet_bytes(scores)
    files = [(spec.failures_path, fbytes, failures), (spec.scores_path, sbytes, scores)]
    tmps = [p.with_name(f".{p.name}.{os.getpid()}.tmp") for p, _, _ in files]
    try:
        for tmp, (_, data, _) in zip(tmps, files):
            _write_synced(tmp, data)
        for tmp, (path, _, _) in zip(tmps, files):
            os.replace(tmp, path)
    except BaseException:
        for tmp in tmps:
            tmp.unlink(missing_ok=True)
        raise
    for path, _, table in files:
        _keep(path, table)
    done = {**meta, "files": {
        spec.scores_path.name: {"sha256": hashlib.sha256(sbytes).hexdigest(),
                                "size": len(sbytes)},
        spec.failures_path.name: {"sha256": fsha, "size": len(fbytes)}}}
    write_json_atomic(spec.done_path, done)


def read_part_meta(path: Path) -> dict | None:
    """The metadata of a scores part file, or None when it is missing or unreadable."""
    try:
        meta = pq.read_schema(str(path)).metadata or {}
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


# Shard manifests ------------------------------------------------------------------------------
def manifest_path(directory: Path, i: int, n: int) -> Path:
    return directory / f"{shard_tag(i, n)}.manifest.json"


def write_manifest(directory: Path, i: int, n: int, run_key: dict, parts: list[PartSpec],
                   info: dict) -> Path:
    """Written when every part of shard i/n is done: what ``merge`` needs to check it."""
    path = manifest_path(directory, i, n)
    obj = {"shard": [i, n], "run": run_key,
           "parts": [{"name": p.name, "clip_ids": p.clip_ids, "n_rows": p.n_obs}
                     for p in parts], **info}
    write_json_atomic(path, obj)
    return path


def write_json_atomic(path: Path, obj: dict, fsync: bool = False) -> None:
    """Strict JSON (no NaN/Infinity: a non-finite float is an error here; callers write null
    with a reason), written to a temp file and renamed; the temp file never survives a
    failure."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        text = json.dumps(obj, indent=2, sort_keys=False, allow_nan=False)
        with open(tmp, "w") as fh:
            fh.write(text + "\n")
            if fsync:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@dataclass
class Collected:
    """Parts of a complete run, gathered from one or more directories."""

    run_key: dict
    n_shards: int
    manifests: list[dict]
    parts: list[PartSpec] = field(default_factory=list)


def _describe_diff(a: dict, b: dict) -> str:
    keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return ", ".join(f"{k} {a.get(k)!r} vs {b.get(k)!r}" for k in keys)


def collect(dirs: Iterable[str | os.PathLike]) -> Collected:
    """Find the shard manifests under each directory (a run's OUT, its ``parts/`` folder or a
    run-key folder) and check they form one complete run: same run key, shards 0..n-1 each
    exactly once, every part present with matching metadata, no clip twice."""
    found: list[tuple[Path, dict]] = []
    for d in dirs:
        d = Path(d)
        if not d.is_dir():
            raise RunError(f"{d}: not a directory")
        files = sorted(d.glob("*.manifest.json")) or sorted(d.glob("*/*.manifest.json")) \
            or sorted(d.glob("parts/*/*.manifest.json"))
        if not files:
            raise RunError(f"{d}: no shard manifest found (was `navsim-lite score` run with "
                           f"--out {d}, and did it finish?)")
        for f in files:
            try:
                found.append((f, _check_manifest(f, json.loads(f.read_text()))))
            except (OSError, ValueError) as exc:
                raise RunError(f"{f}: unreadable shard manifest ({exc})") from None
    seen: dict[str, Path] = {}
    uniq: list[tuple[Path, dict]] = []
    for f, m in found:  # the same manifest reached through two paths counts once
        real = str(f.resolve())
        if real not in seen:
            seen[real] = f
            uniq.append((f, m))
    f0, m0 = uniq[0]
    for f, m in uniq[1:]:
        if m["run"] != m0["run"]:
            raise RunError(f"{f} and {f0} belong to different runs (settings or inputs differ: "
                           f"{_describe_diff(m['run'], m0['run'])}); refusing to merge (a "
                           f"stale run in the same folder? remove its parts/<run key> folder)")
        if m["shard"][1] != m0["shard"][1]:
            raise RunError(f"{f} is shard {m['shard'][0]}/{m['shard'][1]} but {f0} is shard "
                           f"{m0['shard'][0]}/{m0['shard'][1]}: shard counts differ")
    n = int(m0["shard"][1])
    by_shard: dict[int, Path] = {}
    for f, m in uniq:
        i = int(m["shard"][0])
        if i in by_shard:
            raise RunError(f"shard {i}/{n} appears twice ({by_shard[i]} and {f})")
        by_shard[i] = f
    missing = [i for i in range(n) if i not in by_shard]
    if missing:
        raise RunError(f"incomplete run: shard(s) {', '.join(f'{i}/{n}' for i in missing)} "
                       f"missing (have {', '.join(f'{i}/{n}' for i in sorted(by_shard))})")
    out = Collected(m0["run"], n, [m for _, m in sorted(uniq, key=lambda x: x[1]["shard"][0])])
    owner: dict[str, str] = {}
    for f, m in uniq:
        for p in m["parts"]:
            spec = PartSpec(p["name"], list(p["clip_ids"]), int(p["n_rows"]), f.parent)
            meta = read_part_meta(spec.scores_path)
            if meta is None:
                raise RunError(f"{spec.scores_path}: part listed in {f} is missing or "
                               f"unreadable")
            if meta.get("run") != m0["run"]:
                raise RunError(f"{spec.scores_path}: part was scored with different settings "
                               f"or inputs ({_describe_diff(meta.get('run') or {}, m0['run'])});"
                               f" refusing to merge")
            why = "clips differ" if meta.get("clip_ids") != spec.clip_ids else \
                part_problem(spec, m0["run"])
            if why:
                raise RunError(f"{spec.scores_path}: part does not match its manifest {f} "
                               f"({why}); rerun that shard to rescore it")
            for cid in spec.clip_ids:
                if cid in owner:
                    raise RunError(f"clip '{cid}' is in two parts ({owner[cid]} and "
                                   f"{spec.scores_path})")
                owner[cid] = str(spec.scores_path)
            out.parts.append(spec)
    out.parts.sort(key=lambda p: p.clip_ids[0])
    return out


def _check_manifest(f: Path, m) -> dict:
    """The fields ``merge`` relies on, with their types; else a one-line RunError."""
    def bad(what: str) -> RunError:
        return RunError(f"{f}: not a shard manifest of navsim-lite ({what}); was it edited? "
                        f"rerun that shard to rewrite it")

    if not isinstance(m, dict):
        raise bad(f"a JSON {type(m).__name__}, expected an object")
    for key, typ in (("shard", list), ("run", dict), ("parts", list), ("protocol", dict),
                     ("inputs", dict), ("engine", str)):
        if not isinstance(m.get(key), typ):
            raise bad(f"field '{key}' missing or not a {typ.__name__}")
    sh = m["shard"]
    if len(sh) != 2 or not all(isinstance(x, int) and not isinstance(x, bool) for x in sh) \
            or not 0 <= sh[0] < sh[1]:
        raise bad(f"field 'shard' is {sh!r}, expected [i, n] with 0 <= i < n")
    for j, p in enumerate(m["parts"]):
        if not (isinstance(p, dict) and isinstance(p.get("name"), str)
                and "/" not in p["name"] and isinstance(p.get("clip_ids"), list)
                and p["clip_ids"] and isinstance(p.get("n_rows"), int)):
            raise bad(f"parts[{j}] lacks name, clip_ids or n_rows")
    return m


# Assembly -------------------------------------------------------------------------------------
class _FixedRowGroupWriter:
    """Parquet writer that emits row groups of exactly ``rows`` rows (the last may be
    shorter), whatever the sizes of the tables fed to it."""

    def __init__(self, path: Path, schema: pa.Schema, rows: int) -> None:
        self.path = path
        self.tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        self.writer = pq.ParquetWriter(str(self.tmp), schema)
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
                                     else FAILURES_ROW_GROUP_ROWS)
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
