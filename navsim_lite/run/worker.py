"""The worker side of a scoring run: one part of whole clips → its part files.

Each worker builds its engine once (``init_worker``), reads the clips of its own parts, removes
ego self-detections, scores and writes the part atomically (``score_part``). Errors come back
as data naming the clip."""

from __future__ import annotations

import os
import sys
import time
import traceback
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from data_adapters.canonical import UNSCORED
from data_adapters.errors import InputError
from metrics.config import ProtocolConfig
from navsim_lite.checks import coverage as cov
from navsim_lite.checks import plausibility
from navsim_lite.engines import Engine, get_engine
from navsim_lite.errors import RunError
from navsim_lite.protocol.selfdetect import remove_self_detections
from navsim_lite.results import (
    FAILURES_SCHEMA,
    SCORES_SCHEMA,
    SELF_DETECTIONS_COLUMN,
)
from navsim_lite.run.files import inputs
from navsim_lite.run.files.outputs import clip_content
from navsim_lite.run.files.parts import PartSpec
from navsim_lite.run.files.partwrite import abort_part, finish_part, start_part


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
        if hasattr(_WORKER["data"], "leave_unread"):  # the canonical layout's reader
            _WORKER["data"].leave_unread(UNSCORED)
        _WORKER["pins"] = data[3] if len(data) > 3 else None


def score_part(task: PartTask) -> dict:
    """Score one part and write its files; returns a small result record (errors as data, with
    the clip being scored). ``timings`` in the record: seconds of this part's self-detection
    removal, plausibility counts, table building and part writing (the engine's own stages come
    in ``stages``, reading the clips in ``read_s``)."""
    t = time.perf_counter()
    cid = None
    tm: dict[str, float] = {}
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
        t1 = time.perf_counter()
        read_s = t1 - t_read
        content = clip_content(list(clips.values()))
        # ego self-detections leave every clip here, before any engine sees it
        config = _WORKER["config"]
        removed = {}
        for c in list(clips):
            clips[c], removed[c] = remove_self_detections(clips[c], config)
        for w in task.clips:
            if w.clip_id not in clips:
                raise RunError(f"clip '{w.clip_id}' could not be read from the dataset")
            if task.fail_clip == w.clip_id:
                cid = w.clip_id
                raise RuntimeError(f"injected failure (NAVSIM_LITE_FAIL_CLIP={cid})")
        jobs = [(clips[w.clip_id], w.t0_us, w.path_xy, w.speed_xy) for w in task.clips
                if w.t0_us.size]
        t2 = time.perf_counter()
        tm["self_detection_s"] = t2 - t1
        results = _score_jobs(eng, jobs, task.model)
        t3 = time.perf_counter()
        scores, fails = _part_tables(task, results, removed)
        cid = None
        t4 = time.perf_counter()
        tm["part_tables_s"] = t4 - t3
        stages = {} if timer is None else {
            k: v - before.get(k, 0.0) for k, v in timer.totals.items()}
        found = {c: ids for c, ids in sorted(removed.items()) if ids}
        extra = {"score_s": round(t4 - t, 6), "self_detections": found,
                 "inputs_read": None if not pins else inputs.digest(pins)}
        # the part files are fsynced while the plausibility counts are computed; the counts go
        # into the done marker, written once both files are on disk
        pending = start_part(task.spec, scores, fails, task.run_key, extra=extra)
        t5 = time.perf_counter()
        try:
            checks = plausibility.part_counts(jobs, config or eng.config)
        except BaseException:
            abort_part(pending)
            raise
        t6 = time.perf_counter()
        tm["plausibility_s"] = t6 - t5
        implied = cov.implied_counts([(clips[w.clip_id], w.t0_us) for w in task.clips],
                                     config or eng.config)
        finish_part(pending, {"plausibility": checks, "implied": implied, "content": content})
        tm["write_parts_s"] = (t5 - t4) + (time.perf_counter() - t6)
        dt = (t4 - t) + (t6 - t5)  # scoring, without writing the part
        return {"part": task.spec.name, "n_rows": scores.num_rows, "score_s": dt,
                "read_s": read_s, "stages": stages, "timings": tm, "error": None}
    except Exception as exc:
        msg = str(exc) if isinstance(exc, (InputError, RunError)) else \
            f"{type(exc).__name__}: {exc}"
        return {"part": task.spec.name, "n_rows": 0, "score_s": time.perf_counter() - t,
                "error": msg, "clip_id": cid or getattr(exc, "clip_id", None),
                "input_error": isinstance(exc, InputError),
                "traceback": traceback.format_exc()}


_EMPTY_SCORES = SCORES_SCHEMA.empty_table()
_EMPTY_FAILURES = FAILURES_SCHEMA.empty_table()


def _part_tables(task: PartTask, results, removed: dict) -> tuple[pa.Table, pa.Table]:
    """The part's scores and failures tables from the engine's per-clip results (in the
    order of ``task.clips``; clips without predictions have none): listed observations without
    a prediction merged in by t0, ``self_detections_removed`` filled per clip (null where the
    rule was not applied), as one column for the whole part."""
    tables: list[pa.Table] = []
    failures: list[pa.Table] = []
    per_row: list[int] = []  # rows of each clip, for the removed-tracks column
    counts: list[int] = []  # removed tracks of each clip, -1: rule not applied
    k = 0
    for w in task.clips:
        try:
            if w.t0_us.size:
                r, f = results[k]
                k += 1
                if len(f):  # most clips have none (an empty table costs ~0.1 ms to build)
                    failures.append(f.table)
            else:
                r = _EMPTY_SCORES
            if w.missing_t0_us.size:
                miss = pa.Table.from_pylist(
                    [cov.missing_row(w.clip_id, int(t0), task.model, task.missing_policy)
                     for t0 in w.missing_t0_us], schema=SCORES_SCHEMA)
                r = pa.concat_tables([r, miss]).sort_by("t0_us")
        except Exception as exc:
            exc.clip_id = w.clip_id  # the error names its clip (score_part reports it)
            raise
        if r.num_rows:
            tables.append(r)
            found = removed.get(w.clip_id)
            per_row.append(r.num_rows)
            counts.append(-1 if found is None else len(found))
    if not tables:
        scores = _EMPTY_SCORES
    else:
        # one chunk: the part file encodes ~20 % faster, assembling concatenates less
        scores = pa.concat_tables(tables).combine_chunks() if len(tables) > 1 else tables[0]
        n = np.repeat(np.asarray(counts, dtype=np.int64), per_row)
        i = scores.schema.get_field_index(SELF_DETECTIONS_COLUMN)
        scores = scores.set_column(i, SCORES_SCHEMA.field(i),
                                   pa.array(n, pa.int64(), mask=n < 0))
    fails = pa.concat_tables(failures) if failures else _EMPTY_FAILURES
    return scores, fails


def _score_jobs(eng: Engine, jobs, model):
    """All clips of a part in one engine call; if that fails, clip by clip so the error names
    its clip."""
    if not jobs:
        return []
    try:
        return eng.score_clips(jobs, model)
    except Exception as exc:  # find the clip that fails, clip by clip
        print(f"navsim-lite: warning: scoring {len(jobs)} clip(s) in one call failed "
              f"({type(exc).__name__}: {exc}); scoring them one at a time", file=sys.stderr)
    out = []
    for clip, *arrays in jobs:
        try:
            out.append(eng.score_clip(clip, *arrays, model))
        except Exception as exc:
            exc.clip_id = clip.clip_id
            raise
    return out
