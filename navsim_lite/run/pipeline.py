"""Scoring run: predictions + dataset → ``scores.parquet``, ``failures.parquet``,
``summary.json`` (docs/outputs.md, docs/runs.md).

The coordinator streams the dataset clip by clip, groups clips into *parts* and hands each part
to a backend (serial, process pool, Ray); a worker scores its part and writes it as files
(``parts.py``). The final outputs are assembled from the part files in (clip_id, t0_us) order,
so they are byte-identical for any backend, worker count, shard split and resume history."""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from metrics.config import DEFAULT, ProtocolConfig
from navsim_lite import __version__
from navsim_lite.checks import plausibility
from navsim_lite.errors import RunError
from navsim_lite.run.backends import Backend, get_backend, worker_options, worker_paths
from navsim_lite.run.files import inputs
from navsim_lite.run.files.manifests import Collected, write_manifest
from navsim_lite.run.files.obslist import read_observations  # noqa: F401 (re-exported)
from navsim_lite.run.files.outdir import check_out_dir, refuse_dataset_folder
from navsim_lite.run.files.outlock import OutLock
from navsim_lite.run.files.outputs import (
    MISSING_REASON,
    clear_outputs,
    finalize,
    summarize,
    write_summary,
)
from navsim_lite.run.files.parts import (
    PartSpec,
    drop_kept_parts,
    file_sha256,
    part_is_done,
    plan_parts,
    run_key_id,
    shard_tag,
    write_json_atomic,
)
from navsim_lite.run.selection import EMPTY, RunInputs, Selection, check_keys, load_inputs, select
from navsim_lite.run.worker import ClipWork, PartTask, init_worker, open_dataset, score_part

__all__ = ["open_dataset", "file_sha256", "RunResult", "check_keys", "score",
           "summarize", "finalize", "write_json_atomic", "MISSING_REASON", "DEFAULT_PART_OBS",
           "auto_part_obs"]

DEFAULT_PART_OBS = 4000  # observations per part (whole clips; a clip is never split): a part
# costs ~10 ms beyond its observations (its reads, window, tables, files), so 4,000 leave
# ~2.5 µs/obs of it; peak memory barely grows with it (docs/runs.md)
MIN_AUTO_PART_OBS = 500  # the automatic part size never goes below this


def auto_part_obs(total_obs: int, workers: int | None) -> int:
    """The default part size for ``total_obs`` observations on ``workers`` workers (None: not
    known before the backend starts, e.g. Ray on a cluster): ``DEFAULT_PART_OBS``, or fewer,
    down to ``MIN_AUTO_PART_OBS``, so that each of several workers gets at least two parts
    (a free worker takes the next one, so none waits on a single large part)."""
    if not workers or workers <= 1:
        return DEFAULT_PART_OBS
    return min(DEFAULT_PART_OBS, max(MIN_AUTO_PART_OBS, -(-total_obs // (2 * workers))))


@dataclass
class RunResult:
    out_dir: Path
    summary: dict | None  # None for one shard of a sharded run (merge assembles the outputs)
    manifest: Path | None = None
    stats: dict = field(default_factory=dict)


# Coordinator ----------------------------------------------------------------------------------
def score(preds_path: str | os.PathLike, data_path: str | os.PathLike,
          out_dir: str | os.PathLike, *, engine: str = "fast",
          base_config: ProtocolConfig = DEFAULT, data_format: str = "auto",
          data_options: dict | None = None, command: list[str] | None = None, progress=None,
          backend: str | Backend = "serial", workers: int | None = None,
          ray_address: str | None = None, shard: tuple[int, int] = (0, 1),
          part_obs: int | None = None,
          observations: str | os.PathLike | None = None, protocol_from_preds: bool = False,
          missing: str = "error", strict: bool = False, overwrite: bool = False) -> RunResult:
    """Score a predictions file against a dataset (or one shard of it) and write the outputs.

    Resumable: parts already written by an earlier run with the same settings and inputs are
    reused. With ``shard=(i, n)``, n > 1, only shard i's parts and its manifest are written;
    ``merge`` assembles the outputs. ``part_obs``: observations per part (None:
    :func:`auto_part_obs` for the backend's workers). ``progress``: a callable taking a count
    of observations, optionally with ``start(total, initial)``.

    One run per ``out_dir`` at a time (``outlock``); the inputs are pinned (``inputs``).

    Trust (docs/protocol.md#8-protocol-lock and the sections after it): the predictions must
    follow ``base_config``'s Ns, Δ, Np and spacing unless ``protocol_from_preds``; listed
    observations without a prediction are an error unless ``missing`` is "fail" or "skip";
    with ``strict`` a plausibility check above its threshold is an error; an ``out_dir``
    holding another run (or the dataset) is refused unless ``overwrite``."""
    preds_path, data_path, out_dir, observations = worker_paths(
        backend, preds_path, data_path, out_dir, observations)
    data_options = worker_options(backend, data_options)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise RunError(f"--out {out} is a file, not a folder")
    refuse_dataset_folder(out, data_path, overwrite)  # before the lock writes into it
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


@dataclass
class _Plan:
    """This run's parts and where they go."""
    run_key: dict
    pdir: Path  # the parts folder of this run key
    backend: Backend
    part_obs: int
    specs: list[PartSpec]
    done: list[PartSpec]  # reused from an earlier run
    todo: list[PartSpec]  # scored now
    total: int  # observations over all parts


@dataclass
class _Scored:
    """What the workers reported back, summed over parts (seconds)."""
    errors: list[dict] = field(default_factory=list)
    score_cpu: float = 0.0
    read_s: float = 0.0
    tasks_s: float = 0.0  # the coordinator's shipping of waypoints to the parts
    stages: Counter[str] = field(default_factory=Counter)  # the engines' stages
    worker_s: Counter[str] = field(default_factory=Counter)  # the workers' own stages
    wall_s: float = 0.0  # incl. reading clips


def _score(preds_path, data_path, out: Path, *, engine, base_config, data_format,
           data_options, command, progress, backend, workers, ray_address, shard, part_obs,
           observations, protocol_from_preds, missing, strict, overwrite) -> RunResult:
    """:func:`score` inside the output folder's lock: load and select, plan the parts, score
    those not done, then write the manifest and (unsharded) assemble the outputs."""
    timings: dict[str, float] = {}
    t = time.perf_counter()
    ins = load_inputs(preds_path, data_path, out, base_config=base_config,
                      data_format=data_format, data_options=data_options,
                      observations=observations, protocol_from_preds=protocol_from_preds,
                      missing=missing)
    timings["load_predictions_s"] = time.perf_counter() - t
    sel = select(ins, shard)
    plan = _plan(ins, sel, out, data_path, engine=engine, backend=backend, workers=workers,
                 ray_address=ray_address, shard=shard, overwrite=overwrite, part_obs=part_obs)
    if progress is not None and hasattr(progress, "start"):
        progress.start(plan.total, sum(p.n_obs for p in plan.done))
    data_spec = (str(data_path), data_format, data_options, ins.pins)
    scored = _score_parts(ins, sel, plan, engine, data_spec, getattr(progress, "update", progress))
    timings.update(_score_timings(scored))
    _raise_part_errors(scored.errors, plan)
    # the outputs are assembled from parts scored from exactly the hashed inputs
    inputs.check_snapshot(ins.pins, "during the run")
    ins.preds.check_unchanged()
    stats = {"parts": len(plan.specs), "part_size": int(plan.part_obs),
             "parts_reused": len(plan.done), "parts_scored": len(plan.todo),
             "observations": plan.total, **plan.backend.describe()}
    info = _run_info(ins, sel, preds_path, data_spec, engine=engine, command=command,
                     stats=stats, timings=timings)
    plan.pdir.mkdir(parents=True, exist_ok=True)  # an empty shard writes its manifest too
    manifest = write_manifest(plan.pdir, shard[0], shard[1], plan.run_key, plan.specs, info)
    if shard[1] > 1:
        return RunResult(out, None, manifest, stats)
    t = time.perf_counter()
    summary = finalize(Collected(plan.run_key, 1, [info], plan.specs), out, command=command,
                       timings=timings)
    summary["timings_s"]["assemble_s"] = round(time.perf_counter() - t, 6)
    _rate_of_this_invocation(summary, plan.total - sum(p.n_obs for p in plan.done))
    if strict and plausibility.strict_failure(summary.get("plausibility")):
        clear_outputs(out)  # no summary: the parts are kept, a rerun without --strict reuses them
        raise RunError(plausibility.strict_failure(summary.get("plausibility")))
    write_summary(out, summary)
    return RunResult(out, summary, manifest, stats)


def _plan(ins: RunInputs, sel: Selection, out: Path, data_path, *, engine: str,
          backend: str | Backend, workers: int | None, ray_address: str | None,
          shard: tuple[int, int], overwrite: bool, part_obs: int | None) -> _Plan:
    """The run key, the output folder checked and cleared, the backend, and the parts: those
    an earlier run with the same key finished, and those to score now."""
    run_key = {"toolkit_version": __version__, "protocol_hash": ins.config.hash(),
               "engine": engine, "preds_sha256": ins.preds_sha,
               "data_fingerprint": ins.fingerprint,
               "observations_sha256": None if ins.obs is None else ins.obs.sha256}
    if ins.obs is not None:
        run_key["missing"] = ins.missing_mode  # skip and fail write different rows
    check_out_dir(out, run_key, data_path, overwrite)
    # never leave an older run's results beside this run's parts (a shard run too: a
    # summary in OUT must not look current once OUT holds other parts)
    clear_outputs(out)
    pdir = out / "parts" / run_key_id(run_key)
    be = backend if isinstance(backend, Backend) else get_backend(
        backend, workers, ray_address=ray_address)
    if part_obs is None:
        part_obs = auto_part_obs(sum(k for _, k in sel.clip_obs), be.workers)
    specs = plan_parts(sel.clip_obs, max(1, int(part_obs)), pdir, shard_tag(*shard))
    done = [p for p in specs if part_is_done(p, run_key)]
    done_names = {p.name for p in done}
    todo = [p for p in specs if p.name not in done_names]
    return _Plan(run_key, pdir, be, part_obs, specs, done, todo, sum(p.n_obs for p in specs))


def _part_tasks(ins: RunInputs, sel: Selection, plan: _Plan, fail_clip: str | None,
                scored: _Scored) -> Iterator[PartTask]:
    """The tasks of the parts to score, built as the backend asks for them; the time spent
    building them goes to ``scored.tasks_s``."""
    preds = ins.preds
    for p in plan.todo:
        t_task = time.perf_counter()
        work = []
        idx = [sel.rows.get(cid, EMPTY) for cid in p.clip_ids]
        # the part's waypoints in one array (read back one row group at a time), each
        # clip's a view of it: the engine's windows then join them without copying
        path_xy, speed_xy = preds.waypoints(np.concatenate(idx))
        a = 0
        for cid, ix in zip(p.clip_ids, idx):
            b = a + len(ix)
            work.append(ClipWork(cid, preds.t0_us[ix], path_xy[a:b], speed_xy[a:b],
                                 sel.missing.get(cid, EMPTY)))
            a = b
        task = PartTask(p, work, preds.model, plan.run_key, fail_clip,
                        "skip" if ins.missing_mode == "error" else ins.missing_mode)
        scored.tasks_s += time.perf_counter() - t_task
        yield task


def _score_parts(ins: RunInputs, sel: Selection, plan: _Plan, engine: str, data_spec: tuple,
                 update) -> _Scored:
    """Score the parts to do on the backend; ``update`` (or None) gets each finished part's
    observation count."""
    scored = _Scored()
    fail_clip = os.environ.get("NAVSIM_LITE_FAIL_CLIP") or None
    t_score = time.perf_counter()
    if plan.todo:
        plan.pdir.mkdir(parents=True, exist_ok=True)
        with plan.backend:
            tasks = _part_tasks(ins, sel, plan, fail_clip, scored)
            for res in plan.backend.map_unordered(score_part, tasks, init_worker,
                                                  (engine, ins.config, data_spec)):
                scored.score_cpu += res["score_s"]
                scored.read_s += res.get("read_s", 0.0)
                scored.stages.update(res.get("stages") or {})
                scored.worker_s.update(res.get("timings") or {})
                if res["error"] is not None:
                    scored.errors.append(res)
                elif update is not None:
                    update(res["n_rows"])
    scored.wall_s = time.perf_counter() - t_score
    return scored


def _score_timings(scored: _Scored) -> dict:
    """The scoring stage's entries of ``timings_s``, in their order."""
    timings: dict = {"read_clips_s": scored.read_s,  # summed over workers
                     "score_s": scored.wall_s, "score_cpu_s": scored.score_cpu,
                     "tasks_s": scored.tasks_s}
    for k in ("self_detection_s", "plausibility_s", "part_tables_s", "write_parts_s"):
        if k in scored.worker_s:
            timings[k] = scored.worker_s[k]
    if scored.stages:
        timings["engine_stages_s"] = {k: round(v, 6) for k, v in sorted(scored.stages.items())}
    return timings


def _raise_part_errors(errors: list[dict], plan: _Plan) -> None:
    """One error for the failed parts, naming the first (by part) and what to do."""
    if not errors:
        return
    errors.sort(key=lambda e: e["part"])
    e = errors[0]
    where = f"clip '{e['clip_id']}'" if e.get("clip_id") else f"part {e['part']}"
    then = ("fix that input, then rerun the same command (the finished parts are reused "
            "where the inputs did not change)" if e.get("input_error") else
            "rerun the same command to resume")
    raise RunError(f"{len(errors)} of {len(plan.todo)} part(s) failed; first: {where}: "
                   f"{e['error']}; the other parts are kept in {plan.pdir}; {then}")


def _run_info(ins: RunInputs, sel: Selection, preds_path, data_spec: tuple, *, engine: str,
              command: list[str] | None, stats: dict, timings: dict) -> dict:
    """The manifest's description of this run (inputs, protocol, command, stats, timings);
    the data entry records the format and reader options it was opened with, so that
    ``verify --inputs`` reopens it the same way."""
    obs = ins.obs
    data_path, data_format, data_options = data_spec[:3]
    return {"engine": engine, "model": ins.preds.model,
            "inputs": {"preds": {"path": str(preds_path), "sha256": ins.preds_sha,
                                 "n_rows": len(ins.preds)},
                       "data": {"path": str(data_path), "format": data_format,
                                "options": dict(data_options or {}),
                                "fingerprint": ins.fingerprint, **_reader_notes(ins.data)}},
            "observations": None if obs is None else {
                "path": obs.file, "sha256": obs.sha256, "n_listed": obs.n},
            "n_not_listed": sel.n_not_listed, "n_clips": len(ins.data.clip_ids),
            "protocol": ins.config.as_dict(),
            "command": command, "stats": stats,
            "timings_s": {k: (round(v, 6) if isinstance(v, float) else v)
                          for k, v in timings.items()}}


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
