"""Scoring run: predictions + dataset → ``scores.parquet``, ``failures.parquet``,
``summary.json`` (docs/outputs.md, docs/runs.md).

The coordinator streams the dataset clip by clip, groups clips into *parts* and hands each part
to a backend (serial, process pool, Ray); a worker scores its part and writes it as files
(``parts.py``). The final outputs are assembled from the part files in (clip_id, t0_us) order,
so they are byte-identical for any backend, worker count, shard split and resume history."""

from __future__ import annotations

import json
import os
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from data_adapters.errors import InputError
from data_adapters.predictions import Predictions, read_predictions
from metrics.config import DEFAULT, PROTOCOL_NAME, ProtocolConfig
from metrics.pdms import aggregate

from . import __version__, inputs, plausibility
from . import coverage as cov
from .backends import Backend, get_backend
from .engines import get_engine
from .errors import RunError
from .obslist import ObservationList, _runs, read_observations  # noqa: F401 (re-exported)
from .outdir import check_out_dir, refuse_dataset_folder
from .outlock import OutLock
from .parts import (
    RUN_META,
    Collected,
    PartSpec,
    assemble,
    assign_shards,
    drop_kept_parts,
    file_sha256,
    part_is_done,
    part_meta,
    plan_parts,
    read_part_table,
    run_key_id,
    shard_tag,
    write_json_atomic,
    write_manifest,
    write_part,
)
from .protocol_lock import resolve_protocol
from .results import (
    FAILURES_SCHEMA,
    METRIC_COLUMNS,
    REASON_COLUMNS,
    SCORES_SCHEMA,
    SELF_DETECTIONS_COLUMN,
)
from .selfdetect import count_removed, remove_self_detections, removed_by_clip, set_removed_column

__all__ = ["open_dataset", "config_for", "file_sha256", "RunResult", "check_keys", "score",
           "summarize", "finalize", "write_json_atomic", "MISSING_REASON", "DEFAULT_PART_OBS"]

MISSING_REASON = cov.SKIP_REASON  # skip_reason of a listed observation without a prediction
# why a summary figure with valid values is null (docs/outputs.md)
NON_FINITE_REASON = "an infinite value among the valid rows: the mean is not a finite number"
DEFAULT_PART_OBS = 1000  # observations per part (whole clips; a clip is never split); the fast
# engine batches a part's clips, and 1,000 is where the batching stops paying (~15 % over 500)


def open_dataset(path: str | os.PathLike, fmt: str = "auto", options: dict | None = None):
    """Open a dataset for reading clips (canonical Parquet, MCAP or Physical AI AV), with the
    adapter's reader ``options`` (see docs/adapters.md)."""
    from data_adapters.sources import open_dataset as _open

    try:
        return _open(path, fmt, **(options or {}))
    except InputError:
        raise
    except (OSError, pa.ArrowException) as exc:  # a corrupt or unreadable file
        raise InputError(f"unreadable dataset ({type(exc).__name__}: {exc})",
                         file=str(getattr(exc, "filename", None) or path)) from None
    except (TypeError, ValueError) as exc:  # an option or format the reader does not know
        raise RunError(f"bad reader option or format for {path}: {exc}") from exc


def config_for(preds: Predictions, base: ProtocolConfig = DEFAULT) -> ProtocolConfig:
    """Protocol settings for these predictions: Np, Ns, Δ and the path spacing come from the
    predictions file (per-dataset settings); everything else from ``base``."""
    return base.replace(num_path=int(preds.num_path), num_speed=int(preds.num_speed),
                        speed_dt_s=float(preds.speed_dt_s),
                        path_spacing_m=float(preds.path_spacing_m))


def config_from_dict(d: dict) -> ProtocolConfig:
    """The ProtocolConfig recorded in a summary's ``protocol``."""
    d = dict(d)
    if "ttc_offsets_s" in d:
        d["ttc_offsets_s"] = tuple(d["ttc_offsets_s"])
    try:
        return ProtocolConfig(**d)
    except TypeError as exc:
        raise RunError(f"protocol settings not understood by navsim-lite {__version__}: "
                       f"{exc}") from None


@dataclass
class RunResult:
    out_dir: Path
    summary: dict | None  # None for one shard of a sharded run (merge assembles the outputs)
    manifest: Path | None = None
    stats: dict = field(default_factory=dict)


def check_keys(preds: Predictions, clip_ids: list[str]) -> None:
    """Every prediction row must name a clip of the dataset."""
    known = set(clip_ids)
    for i, cid in enumerate(preds.clip_id):
        if cid not in known:
            raise InputError(f"clip_id '{cid}' is not in the dataset", file=preds.file, row=i,
                             field="clip_id")


def _examples(items, k: int = 3) -> str:
    items = sorted(items)
    s = ", ".join(f"'{c}'" for c in items[:k])
    return s + (", …" if len(items) > k else "")


def check_coverage(preds: Predictions, clip_ids: list[str], data_path) -> None:
    """A predictions file that names none of the dataset's clips is an error on its own (the
    usual cause: the wrong dataset, or clip ids renamed by a converter)."""
    have = {str(c) for c in preds.clip_id}
    if not have & set(clip_ids):
        raise RunError(f"predictions file {preds.file} covers none of the {len(clip_ids)} "
                       f"clip(s) of {data_path}: it names {_examples(have)}, the dataset has "
                       f"{_examples(clip_ids)}")


# Worker side ----------------------------------------------------------------------------------
@dataclass
class ClipWork:
    clip_id: str  # the worker reads the clip itself
    t0_us: np.ndarray
    path_xy: np.ndarray
    speed_xy: np.ndarray
    missing_t0_us: np.ndarray  # listed observations without a prediction


@dataclass
class PartTask:
    spec: PartSpec
    clips: list[ClipWork]
    model: str | None
    run_key: dict
    fail_clip: str | None = None  # test hook: raise while scoring this clip
    missing_policy: str = "skip"  # listed observations without a prediction: skip or fail


_WORKER: dict = {}


def init_worker(engine: str, config: ProtocolConfig, data: tuple | None = None) -> None:
    """Once per worker: build the engine and open the dataset ``data`` = (path, format,
    reader options); each worker reads the clips of its own parts, so reading scales with the
    workers instead of being one coordinator's serial pass."""
    _WORKER["engine"] = get_engine(engine, config)
    _WORKER["config"] = config
    if data is not None:
        _WORKER["data"] = open_dataset(*data[:3])
        _WORKER["pins"] = data[3] if len(data) > 3 else None


def score_part(task: PartTask) -> dict:
    """Score one part and write its files; returns a small result record (errors as data, with
    the clip being scored)."""
    t = time.perf_counter()
    cid = None
    try:
        eng = _WORKER["engine"]
        timer = getattr(eng, "timer", None)
        before = dict(timer.totals) if timer is not None else {}
        t_read = time.perf_counter()
        clips = {c.clip_id: c for c in _WORKER["data"].iter_clips(
            clip_ids=[w.clip_id for w in task.clips])}
        pins = _WORKER.get("pins")
        if pins:  # the clips must come from the files the coordinator hashed
            inputs.check_snapshot(pins, "during the run")
        read_s = time.perf_counter() - t_read
        # ego self-detections leave every clip here, before any engine sees it
        removed = {}
        for c in list(clips):
            clips[c], removed[c] = remove_self_detections(clips[c], _WORKER["config"])
        for w in task.clips:
            if w.clip_id not in clips:
                raise RunError(f"clip '{w.clip_id}' could not be read from the dataset")
            if task.fail_clip == w.clip_id:
                cid = w.clip_id
                raise RuntimeError(f"injected failure (NAVSIM_LITE_FAIL_CLIP={cid})")
        jobs = [(clips[w.clip_id], w.t0_us, w.path_xy, w.speed_xy) for w in task.clips
                if w.t0_us.size]
        results = _score_jobs(eng, jobs, task.model)
        checks = plausibility.part_counts(jobs, _WORKER.get("config") or eng.config)
        tables: list[pa.Table] = []
        failures: list[pa.Table] = []
        k = 0
        for w in task.clips:
            cid = w.clip_id
            if w.t0_us.size:
                r, f = results[k]
                k += 1
                r = r.cast(SCORES_SCHEMA)
                failures.append(f.table if hasattr(f, "table")  # fast engine: already Arrow
                                else pa.Table.from_pylist(list(f), schema=FAILURES_SCHEMA))
            else:
                r = SCORES_SCHEMA.empty_table()
            if w.missing_t0_us.size:
                miss = pa.Table.from_pylist(
                    [cov.missing_row(cid, int(t0), task.model, task.missing_policy)
                     for t0 in w.missing_t0_us], schema=SCORES_SCHEMA)
                r = pa.concat_tables([r, miss]).sort_by("t0_us")
            tables.append(set_removed_column(r, removed.get(cid)))
        cid = None
        scores = pa.concat_tables(tables) if tables else SCORES_SCHEMA.empty_table()
        fails = pa.concat_tables(failures) if failures else FAILURES_SCHEMA.empty_table()
        dt = time.perf_counter() - t
        stages = {} if timer is None else {
            k: v - before.get(k, 0.0) for k, v in timer.totals.items()}
        found = {c: ids for c, ids in sorted(removed.items()) if ids}
        extra = {"score_s": round(dt, 6), "self_detections": found,
                 "inputs_read": None if not pins else inputs.digest(pins),
                 "plausibility": checks}
        write_part(task.spec, scores, fails, task.run_key, extra=extra)
        return {"part": task.spec.name, "n_rows": scores.num_rows, "score_s": dt,
                "read_s": read_s, "stages": stages, "error": None}
    except Exception as exc:
        msg = str(exc) if isinstance(exc, (InputError, RunError)) else \
            f"{type(exc).__name__}: {exc}"
        return {"part": task.spec.name, "n_rows": 0, "score_s": time.perf_counter() - t,
                "error": msg, "clip_id": cid or getattr(exc, "clip_id", None),
                "input_error": isinstance(exc, InputError),
                "traceback": traceback.format_exc()}


def _score_jobs(eng, jobs, model):
    """All clips of a part in one engine call where the engine batches (``score_clips``); if
    that fails, clip by clip so the error names its clip."""
    if not jobs:
        return []
    if hasattr(eng, "score_clips"):
        try:
            return eng.score_clips(jobs, model)
        except Exception:
            pass  # find the clip that fails
    out = []
    for clip, *arrays in jobs:
        try:
            out.append(eng.score_clip(clip, *arrays, model))
        except Exception as exc:
            exc.clip_id = clip.clip_id
            raise
    return out


# Coordinator ----------------------------------------------------------------------------------
def score(preds_path: str | os.PathLike, data_path: str | os.PathLike,
          out_dir: str | os.PathLike, *, engine: str = "fast",
          base_config: ProtocolConfig = DEFAULT, data_format: str = "auto",
          data_options: dict | None = None, command: list[str] | None = None, progress=None,
          backend: str | Backend = "serial", workers: int | None = None,
          ray_address: str | None = None, shard: tuple[int, int] = (0, 1),
          part_obs: int = DEFAULT_PART_OBS,
          observations: str | os.PathLike | None = None, protocol_from_preds: bool = False,
          missing: str = "error", strict: bool = False, overwrite: bool = False) -> RunResult:
    """Score a predictions file against a dataset (or one shard of it) and write the outputs.

    Resumable: parts already written by an earlier run with the same settings and inputs are
    reused. With ``shard=(i, n)``, n > 1, only shard i's parts and its manifest are written;
    ``merge`` assembles the outputs. ``progress``: a callable taking a count of observations,
    optionally with ``start(total, initial)``.

    One run per ``out_dir`` at a time (``outlock``); the inputs are pinned (``inputs``).

    Trust (docs/protocol.md#8-protocol-lock and the sections after it): the predictions must
    follow ``base_config``'s Ns, Δ, Np and spacing unless ``protocol_from_preds``; listed
    observations without a prediction are an error unless ``missing`` is "fail" or "skip";
    with ``strict`` a plausibility check above its threshold is an error; an ``out_dir``
    holding another run (or the dataset) is refused unless ``overwrite``."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RunError(f"--out {out} is a file, not a folder")
    if not overwrite:
        refuse_dataset_folder(out, data_path)  # before the lock writes into it
    tag = None if shard[1] == 1 else shard_tag(*shard)
    with OutLock(out, tag, command):
        try:
            return _score(preds_path, data_path, out, engine=engine, base_config=base_config,
                          data_format=data_format, data_options=data_options,
                          command=command, progress=progress, backend=backend,
                          workers=workers, ray_address=ray_address, shard=shard,
                          part_obs=part_obs, observations=observations,
                          protocol_from_preds=protocol_from_preds, missing=missing,
                          strict=strict, overwrite=overwrite)
        finally:
            drop_kept_parts()  # what this run kept for assembling is not needed any more


def _score(preds_path, data_path, out: Path, *, engine, base_config, data_format,
           data_options, command, progress, backend, workers, ray_address, shard, part_obs,
           observations, protocol_from_preds, missing, strict, overwrite) -> RunResult:
    timings: dict[str, float] = {}
    t = time.perf_counter()
    missing_mode = cov.check_policy(missing)
    preds = read_predictions(preds_path)
    config = resolve_protocol(preds, base_config, from_preds=protocol_from_preds)
    data = open_dataset(data_path, data_format, data_options)
    check_rows = getattr(data, "check_rows", None)
    if check_rows is not None:  # rows out of order or orphan rows: an error, never a skip
        check_rows()
    check_coverage(preds, data.clip_ids, data_path)
    check_keys(preds, data.clip_ids)
    pins = inputs.snapshot(inputs.input_files(data, data_path, exclude=out))
    pins[preds.file] = list(preds.identity)  # checked by every part like the data files
    fingerprint = data.fingerprint()
    inputs.check_snapshot(pins, "while it was being hashed")
    preds_sha = file_sha256(preds_path)
    preds.check_unchanged()
    if observations is None:
        observations = cov.implied_observations(data_path)
    obs = None if observations is None else read_observations(observations, data.clip_ids,
                                                              fingerprint)
    timings["load_predictions_s"] = time.perf_counter() - t

    # per clip: prediction rows (sorted by t0) and listed observations without one
    order = np.lexsort((preds.t0_us, preds.clip_id.astype(str)))
    cids = preds.clip_id[order]
    rows: dict[str, np.ndarray] = {str(cids[a]): order[a:b] for a, b in _runs(cids)}
    missing: dict[str, np.ndarray] = {}
    n_not_listed = 0
    if obs is not None:
        kept: dict[str, np.ndarray] = {}
        for cid in sorted(set(rows) | set(obs.keys)):
            idx = rows.get(cid, np.zeros(0, np.int64))
            listed = obs.keys.get(cid, np.zeros(0, np.int64))
            inlist = np.isin(preds.t0_us[idx], listed)
            n_not_listed += int((~inlist).sum())
            if inlist.any():
                kept[cid] = idx[inlist]
            m = np.setdiff1d(listed, preds.t0_us[idx])
            if m.size:
                missing[cid] = m
        if not kept:
            raise RunError(f"predictions file {preds.file} covers none of the {obs.n} "
                           f"observation(s) listed in {obs.file}")
        rows = kept
        cov.check_missing(missing, obs.n, obs.file, preds.file, policy=missing_mode)
    n_shards = shard[1]
    empty = np.zeros(0, np.int64)
    clip_obs = [(c, len(rows.get(c, empty)) + len(missing.get(c, empty)))
                for c in data.clip_ids if c in rows or c in missing]
    clip_obs = [co for co, s in zip(clip_obs, assign_shards(clip_obs, n_shards))
                if s == shard[0]]

    run_key = {"toolkit_version": __version__, "protocol_hash": config.hash(),
               "engine": engine, "preds_sha256": preds_sha, "data_fingerprint": fingerprint,
               "observations_sha256": None if obs is None else obs.sha256}
    if obs is not None:
        run_key["missing"] = missing_mode  # skip and fail write different rows
    check_out_dir(out, run_key, data_path, overwrite)
    # never leave an older run's results beside this run's parts (a shard run too: a
    # summary in OUT must not look current once OUT holds other parts)
    clear_outputs(out)
    pdir = out / "parts" / run_key_id(run_key)
    specs = plan_parts(clip_obs, max(1, int(part_obs)), pdir, shard_tag(*shard))
    done = [p for p in specs if part_is_done(p, run_key)]
    done_names = {p.name for p in done}
    todo = [p for p in specs if p.name not in done_names]
    total = sum(p.n_obs for p in specs)
    if progress is not None and hasattr(progress, "start"):
        progress.start(total, sum(p.n_obs for p in done))
    update = getattr(progress, "update", progress)

    fail_clip = os.environ.get("NAVSIM_LITE_FAIL_CLIP") or None
    read_s = [0.0]

    def tasks():
        for p in todo:
            work = []
            for cid in p.clip_ids:
                idx = rows.get(cid, empty)
                path_xy, speed_xy = preds.waypoints(idx)  # read back one row group at a time
                work.append(ClipWork(cid, preds.t0_us[idx], path_xy, speed_xy,
                                     missing.get(cid, empty)))
            yield PartTask(p, work, preds.model, run_key, fail_clip,
                           "skip" if missing_mode == "error" else missing_mode)

    errors: list[dict] = []
    score_cpu = 0.0
    stages: Counter[str] = Counter()
    t_score = time.perf_counter()
    be = backend if isinstance(backend, Backend) else get_backend(
        backend, workers, ray_address=ray_address)
    if todo:
        pdir.mkdir(parents=True, exist_ok=True)
        with be:
            data_spec = (str(data_path), data_format, data_options, pins)
            for res in be.map_unordered(score_part, tasks(), init_worker,
                                        (engine, config, data_spec)):
                score_cpu += res["score_s"]
                read_s[0] += res.get("read_s", 0.0)
                stages.update(res.get("stages") or {})
                if res["error"] is not None:
                    errors.append(res)
                elif update is not None:
                    update(res["n_rows"])
    timings["read_clips_s"] = read_s[0]  # summed over workers
    timings["score_s"] = time.perf_counter() - t_score  # wall, incl. reading clips
    timings["score_cpu_s"] = score_cpu
    if stages:
        timings["engine_stages_s"] = {k: round(v, 6) for k, v in sorted(stages.items())}
    if errors:
        errors.sort(key=lambda e: e["part"])
        e = errors[0]
        where = f"clip '{e['clip_id']}'" if e.get("clip_id") else f"part {e['part']}"
        then = ("fix that input, then rerun the same command (the finished parts are reused "
                "where the inputs did not change)" if e.get("input_error") else
                "rerun the same command to resume")
        raise RunError(f"{len(errors)} of {len(todo)} part(s) failed; first: {where}: "
                       f"{e['error']}; the other parts are kept in {pdir}; {then}")
    # the outputs are assembled from parts scored from exactly the hashed inputs
    inputs.check_snapshot(pins, "during the run")
    preds.check_unchanged()
    stats = {"parts": len(specs), "parts_reused": len(done), "parts_scored": len(todo),
             "observations": total, **be.describe()}
    info = {"engine": engine, "model": preds.model,
            "inputs": {"preds": {"path": str(preds_path), "sha256": preds_sha,
                                 "n_rows": len(preds)},
                       "data": {"path": str(data_path), "fingerprint": fingerprint,
                                **_reader_notes(data)}},
            "observations": None if obs is None else {
                "path": obs.file, "sha256": obs.sha256, "n_listed": obs.n},
            "n_not_listed": n_not_listed, "protocol": config.as_dict(),
            "command": command, "stats": stats,
            "timings_s": {k: (round(v, 6) if isinstance(v, float) else v)
                          for k, v in timings.items()}}
    pdir.mkdir(parents=True, exist_ok=True)  # an empty shard writes its manifest too
    manifest = write_manifest(pdir, shard[0], n_shards, run_key, specs, info)
    if n_shards > 1:
        return RunResult(out, None, manifest, stats)
    t = time.perf_counter()
    summary = finalize(Collected(run_key, 1, [info], specs), out, command=command,
                       timings=timings)
    summary["timings_s"]["assemble_s"] = round(time.perf_counter() - t, 6)
    _rate_of_this_invocation(summary, total - sum(p.n_obs for p in done))
    if strict and plausibility.strict_failure(summary.get("plausibility")):
        clear_outputs(out)  # no summary: the parts are kept, a rerun without --strict reuses them
        raise RunError(plausibility.strict_failure(summary.get("plausibility")))
    write_summary(out, summary)
    return RunResult(out, summary, manifest, stats)


def _reader_notes(data) -> dict:
    """What the data adapter assumed (e.g. Argoverse 2: the vehicle default, skipped logs), for
    the summary's ``inputs.data.reader``; empty for sources that assume nothing."""
    describe = getattr(data, "describe", None)
    return {"reader": describe()} if describe is not None else {}




def _rate_of_this_invocation(summary: dict, n_now: int) -> None:
    """``observations_per_s`` over the observations this invocation scored (a resume reuses
    parts; dividing every observation by the short rerun would overstate the rate)."""
    tm = summary.get("timings_s") or {}
    wall = tm.get("score_s")
    tm["observations_scored_now"] = int(n_now)
    tm["observations_per_s"] = round(n_now / wall, 6) if wall and n_now else None


OUTPUT_FILES = ("summary.json", "scores.parquet", "failures.parquet")


def write_summary(out: Path, summary: dict) -> None:
    """Write ``summary.json`` last (its presence marks a finished run). When that fails (disk
    full), the assembled Parquet files go too: no scores.parquet without its summary."""
    try:
        write_json_atomic(out / "summary.json", summary)
    except OSError as exc:
        clear_outputs(out)
        raise RunError(f"could not write {out / 'summary.json'}: {exc.strerror or exc}; the "
                       f"outputs were removed, the parts are kept: free space and rerun") \
            from None


def clear_outputs(out: Path) -> None:
    """Remove a previous run's final outputs (summary first: its presence marks a finished run),
    so a failing rerun cannot leave them looking current. Parts are kept for resuming."""
    for f in OUTPUT_FILES:
        (out / f).unlink(missing_ok=True)


_SUMMARY_COLUMNS = ("clip_id", SELF_DETECTIONS_COLUMN, "skip_reason", *METRIC_COLUMNS,
                    "nc_reason", "ttc_reason", "ep_reason", "comfort_reason", "pdms_reason",
                    "speed_de_reason", "path_de_reason", "nc_fault_kind")


def finalize(run: Collected, out: Path, *, command: list[str] | None,
             timings: dict[str, float]) -> dict:
    """Summary from the parts' rows (checked before anything is written), then the assembled
    ``scores.parquet``/``failures.parquet``; returns the summary (caller writes it last)."""
    first = run.manifests[0]
    config = config_from_dict(first["protocol"])
    if config.hash() != run.run_key["protocol_hash"]:
        raise RunError("protocol settings in the manifest do not match its protocol hash")
    cols = [read_part_table(p.scores_path, columns=list(_SUMMARY_COLUMNS)) for p in run.parts]
    if not cols or sum(c.num_rows for c in cols) == 0:
        raise RunError("zero observations were scored")
    table = pa.concat_tables(cols)
    skips = Counter(r for r in table.column("skip_reason").to_pylist() if r is not None)
    if sum(v for k, v in skips.items() if k != MISSING_REASON) == table.num_rows - \
            skips.get(MISSING_REASON, 0):
        why = ", ".join(f"{r}: {c}" for r, c in sorted(skips.items()))
        raise RunError(f"zero observations could be scored: all {table.num_rows} were "
                       f"skipped ({why})")
    summary = summarize(table, config)
    n_failed_missing = int(pc.sum(pc.equal(table.column("nc_fault_kind"),
                                           cov.FAILED_REASON).cast(pa.int64())).as_py() or 0)
    del table, cols
    n_missing = skips.get(MISSING_REASON, 0)
    obs = first.get("observations")
    expected = expected_rows(first)
    if expected is not None and summary["n_observations"] != expected:
        raise RunError(f"the parts hold {summary['n_observations']} rows but the run has "
                       f"{expected} observations: a part is missing or was edited")
    summary.update({
        "engine": first["engine"],
        "inputs": first["inputs"],
        "observations": None if obs is None else {
            **obs, "n_missing": n_missing,
            "n_not_listed": sum(m.get("n_not_listed", 0) for m in run.manifests)},
        "n_missing": n_missing,
        "command": command,
        "model": first["model"],
        "self_detection_tracks": removed_by_clip(part_meta(p.scores_path) for p in run.parts),
        "coverage": cov.coverage_block(None if obs is None else obs.get("n_listed"),
                                       n_missing + n_failed_missing,
                                       run.run_key.get("missing")),
        "plausibility": plausibility.merge_counts(
            [(part_meta(p.scores_path) or {}).get("plausibility") for p in run.parts]),
    })
    out.mkdir(parents=True, exist_ok=True)
    meta = {b"navsim_lite.version": __version__.encode(),
            b"navsim_lite.protocol_hash": summary["protocol_hash"].encode(),
            RUN_META: json.dumps(run.run_key, sort_keys=True).encode(),
            EXPECTED_ROWS_META: str(summary["n_observations"]).encode()}
    t = time.perf_counter()
    assemble(run.parts, out, meta)
    timings = dict(timings)
    timings["write_s"] = time.perf_counter() - t
    n = summary["n_observations"]
    wall = timings.get("score_s")
    if wall:
        timings["observations_per_s"] = n / wall
    summary["timings_s"] = {k: (round(v, 6) if isinstance(v, float) else v)
                            for k, v in timings.items()}
    return summary


EXPECTED_ROWS_META = b"navsim_lite.n_observations"


def expected_rows(info: dict) -> int | None:
    """Rows a run must have: the listed observations with ``--observations``, else the rows of
    the predictions file (None for outputs written before the count was recorded)."""
    obs = info.get("observations")
    if isinstance(obs, dict) and isinstance(obs.get("n_listed"), int):
        return obs["n_listed"]
    p = (info.get("inputs") or {}).get("preds") if isinstance(info.get("inputs"), dict) else None
    n = p.get("n_rows") if isinstance(p, dict) else None
    return n if isinstance(n, int) else None


def summarize(scores: pa.Table, config: ProtocolConfig) -> dict:
    """Dataset-level figures, valid counts and the unavailable/skip reasons of a scores table.
    Pure function of the rows (in any order): ``verify`` and ``merge`` call it too."""
    cols = {m: _float_col(scores, m) for m in METRIC_COLUMNS}
    figures, counts = aggregate(cols)
    skip_col = scores.column("skip_reason")
    skipped = _value_counts(skip_col.filter(pc.is_valid(skip_col)))
    scored = pc.is_null(skip_col)
    unavailable: dict[str, dict[str, int]] = {}
    for m, rc in REASON_COLUMNS.items():
        missing = pc.and_(scored, pa.array(np.isnan(cols[m])))
        unavailable[m] = _value_counts(scores.column(rc).filter(missing))
    summary = {
        "toolkit": {"name": "navsim-lite", "version": __version__},
        "protocol_name": PROTOCOL_NAME,
        "protocol": config.as_dict(),
        "protocol_hash": config.hash(),
        "n_observations": scores.num_rows,
        "n_scored": int(pc.sum(scored.cast(pa.int64())).as_py() or 0),
        "n_skipped": int(sum(skipped.values())),
        "skipped": dict(sorted(skipped.items())),
    }
    notes = {}
    for k in ("nc", "ep", "ttc", "comfort", "pdms", "nc_v", "ttc_v", "ade_speed", "fde_speed",
              "ade_path", "fde_path"):
        summary[k] = figures[k]
        if figures[k] is None and counts[k]:  # valid values, but no finite mean
            notes[k] = NON_FINITE_REASON
    if notes:
        summary["figure_reasons"] = notes
    summary["n_valid"] = {k: counts[k] for k in ("nc", "ep", "ttc", "comfort", "pdms", "nc_v",
                                                  "ttc_v", "ade_speed", "fde_speed", "ade_path",
                                                  "fde_path")}
    summary["unavailable"] = unavailable
    summary["self_detections"] = count_removed(scores)
    return summary


def _value_counts(values: pa.ChunkedArray) -> dict[str, int]:
    """{value: count}, sorted by value (nulls counted under "null")."""
    out: dict[str, int] = {}
    for item in pc.value_counts(values).to_pylist():
        key = "null" if item["values"] is None else item["values"]
        out[key] = out.get(key, 0) + int(item["counts"])
    return dict(sorted(out.items()))


def _float_col(t: pa.Table, name: str) -> np.ndarray:
    col = t.column(name).cast(pa.float64())
    return np.asarray(pc.fill_null(col, np.nan).to_numpy(), dtype=np.float64)
