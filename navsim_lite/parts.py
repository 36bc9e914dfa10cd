"""Part files: the unit in which scoring results travel (docs/runs.md).

A run is split into *parts*, each a group of consecutive clips (clip_id order) of one shard.
A worker scores a part and writes two files atomically (temp + rename)::

    OUT/parts/<run key>/<shard tag>-<k>.failures.parquet   (written first)
    OUT/parts/<run key>/<shard tag>-<k>.scores.parquet     (written last: marks the part done)

The scores part carries, in its Parquet key-value metadata (``navsim_lite.part``), the run key
(toolkit version, protocol hash, engine, input fingerprints), its clip list and the sha256 of
its failures file. A rerun skips every part whose files exist and match; ``merge`` refuses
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
import pyarrow.parquet as pq

from .errors import RunError
from .results import FAILURES_SCHEMA, SCORES_SCHEMA

PART_META = b"navsim_lite.part"
RUN_META = b"navsim_lite.run"
# Rows per row group of the assembled outputs: fixed, so the bytes are the same for any split.
ROW_GROUP_ROWS = 65536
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


def _atomic_parquet(table: pa.Table, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(table, str(tmp))
    with open(tmp, "rb") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_part(spec: PartSpec, scores: pa.Table, failures: pa.Table, run_key: dict,
               extra: dict | None = None) -> None:
    """Write a part: failures first, then the scores file that marks it complete."""
    spec.directory.mkdir(parents=True, exist_ok=True)
    _atomic_parquet(failures.replace_schema_metadata({}), spec.failures_path)
    meta = {"run": run_key, "part": spec.name, "clip_ids": spec.clip_ids,
            "n_rows": scores.num_rows, "n_failures": failures.num_rows,
            "failures_sha256": file_sha256(spec.failures_path), **(extra or {})}
    scores = scores.replace_schema_metadata({PART_META: json.dumps(meta).encode()})
    _atomic_parquet(scores, spec.scores_path)


def read_part_meta(path: Path) -> dict | None:
    """The metadata of a scores part file, or None when it is missing or unreadable."""
    try:
        meta = pq.read_schema(str(path)).metadata or {}
        return json.loads(meta[PART_META])
    except (OSError, KeyError, ValueError, pa.ArrowException):
        return None


def part_is_done(spec: PartSpec, run_key: dict) -> bool:
    """True when the part's files exist, belong to this run and hold exactly its clips."""
    meta = read_part_meta(spec.scores_path)
    if meta is None or meta.get("run") != run_key or meta.get("clip_ids") != spec.clip_ids:
        return False
    if not spec.failures_path.is_file():
        return False
    return file_sha256(spec.failures_path) == meta.get("failures_sha256")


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


def write_json_atomic(path: Path, obj: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=2, sort_keys=False)
        fh.write("\n")
    os.replace(tmp, path)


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
                found.append((f, json.loads(f.read_text())))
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
            if meta.get("clip_ids") != spec.clip_ids or not part_is_done(spec, m0["run"]):
                raise RunError(f"{spec.scores_path}: part does not match its manifest {f} "
                               f"(clips or failures file differ)")
            for cid in spec.clip_ids:
                if cid in owner:
                    raise RunError(f"clip '{cid}' is in two parts ({owner[cid]} and "
                                   f"{spec.scores_path})")
                owner[cid] = str(spec.scores_path)
            out.parts.append(spec)
    out.parts.sort(key=lambda p: p.clip_ids[0])
    return out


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
        if self.n:
            t = pa.concat_tables(self.buf).combine_chunks()
            self.writer.write_table(t, row_group_size=self.rows)
        self.writer.close()
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        self.writer.close()
        self.tmp.unlink(missing_ok=True)


def iter_part_tables(parts: list[PartSpec], which: str) -> Iterator[pa.Table]:
    for p in parts:
        path = p.scores_path if which == "scores" else p.failures_path
        yield pq.read_table(str(path))


def assemble(parts: list[PartSpec], out_dir: Path, file_meta: dict[bytes, bytes]) -> int:
    """Stream the parts (already sorted, clip-disjoint) into ``scores.parquet`` and
    ``failures.parquet`` under ``out_dir``; memory is bounded by one part plus one row group.
    Returns the number of score rows."""
    n_rows = 0
    last: tuple[str, int] | None = None
    for which, schema in (("scores", SCORES_SCHEMA), ("failures", FAILURES_SCHEMA)):
        w = _FixedRowGroupWriter(out_dir / f"{which}.parquet", schema.with_metadata(file_meta),
                                 ROW_GROUP_ROWS)
        try:
            for p, t in zip(parts, iter_part_tables(parts, which)):
                if which == "scores":
                    if t.num_rows != p.n_obs:
                        raise RunError(f"{p.scores_path}: holds {t.num_rows} rows, expected "
                                       f"{p.n_obs}")
                    keys = list(zip(t.column("clip_id").to_pylist(),
                                    t.column("t0_us").to_pylist()))
                    if last is not None and keys and keys[0] <= last:
                        raise RunError(f"{p.scores_path}: rows out of (clip_id, t0_us) order")
                    if any(b <= a for a, b in zip(keys, keys[1:])):
                        raise RunError(f"{p.scores_path}: rows out of (clip_id, t0_us) order")
                    last = keys[-1] if keys else last
                    n_rows += t.num_rows
                w.write(t.select(schema.names).cast(schema))
        except BaseException:
            w.abort()
            raise
        w.close()
    return n_rows
