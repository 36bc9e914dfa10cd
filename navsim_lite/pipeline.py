"""Scoring run: predictions + dataset → ``scores.parquet``, ``failures.parquet``,
``summary.json`` (SPEC B.3). Streams the dataset clip by clip."""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from data_adapters.errors import InputError
from data_adapters.predictions import Predictions, read_predictions
from metrics.config import DEFAULT, PROTOCOL_NAME, ProtocolConfig
from metrics.pdms import aggregate

from . import __version__
from .engines import get_engine
from .errors import RunError
from .results import FAILURES_SCHEMA, METRIC_COLUMNS


def open_dataset(path: str | os.PathLike, fmt: str = "auto"):
    """Open a dataset for reading clips (canonical Parquet, or any adapter's source)."""
    try:
        from data_adapters.sources import open_dataset as _open
    except ImportError:  # adapters for other sources not installed in this build
        from data_adapters.canonical import CanonicalDataset

        if fmt not in ("auto", "canonical"):
            raise RunError(f"data format {fmt!r} is not supported by this build") from None
        return CanonicalDataset(path)
    return _open(path, fmt)


def config_for(preds: Predictions, base: ProtocolConfig = DEFAULT) -> ProtocolConfig:
    """Protocol settings for these predictions: Np, Ns, Δ and the path spacing come from the
    predictions file (per-dataset settings); everything else from ``base``."""
    return base.replace(num_path=int(preds.path.shape[1]), num_speed=int(preds.speed.shape[1]),
                        speed_dt_s=float(preds.speed_dt_s),
                        path_spacing_m=float(preds.path_spacing_m))


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass
class RunResult:
    out_dir: Path
    summary: dict
    scores: pa.Table


def check_keys(preds: Predictions, clip_ids: list[str]) -> None:
    """Every prediction row must name a clip of the dataset."""
    known = set(clip_ids)
    for i, cid in enumerate(preds.clip_id):
        if cid not in known:
            raise InputError(f"clip_id '{cid}' is not in the dataset", file=preds.file, row=i,
                             field="clip_id")


def score(preds_path: str | os.PathLike, data_path: str | os.PathLike,
          out_dir: str | os.PathLike, *, engine: str = "reference",
          base_config: ProtocolConfig = DEFAULT, data_format: str = "auto",
          command: list[str] | None = None, progress=None) -> RunResult:
    """Score a predictions file against a dataset and write the outputs atomically."""
    timings: dict[str, float] = {}
    t = time.perf_counter()
    preds = read_predictions(preds_path)
    config = config_for(preds, base_config)
    data = open_dataset(data_path, data_format)
    check_keys(preds, data.clip_ids)
    timings["load_predictions_s"] = time.perf_counter() - t

    eng = get_engine(engine, config)
    order = np.lexsort((preds.t0_us, preds.clip_id.astype(str)))
    by_clip: dict[str, np.ndarray] = {}
    cids = preds.clip_id[order]
    bounds = np.flatnonzero(np.concatenate([[True], cids[1:] != cids[:-1], [True]]))
    for a, b in zip(bounds[:-1], bounds[1:]):
        by_clip[str(cids[a])] = order[a:b]

    tables: list[pa.Table] = []
    failures: list[dict] = []
    t_score = time.perf_counter()
    t_read = 0.0
    it = data.iter_clips(clip_ids=list(by_clip))
    while True:
        t1 = time.perf_counter()
        clip = next(it, None)
        t_read += time.perf_counter() - t1
        if clip is None:
            break
        idx = by_clip[clip.clip_id]
        r, f = eng.score_clip(clip, preds.t0_us[idx], preds.path[idx], preds.speed[idx],
                              preds.model)
        tables.append(r)
        failures.extend(f)
        if progress is not None:
            progress(len(idx))
    timings["read_clips_s"] = t_read
    timings["score_s"] = time.perf_counter() - t_score - t_read
    if not tables:
        raise RunError("zero observations were scored")

    t = time.perf_counter()
    scores = pa.concat_tables(tables)
    skips = Counter(r for r in scores.column("skip_reason").to_pylist() if r is not None)
    if sum(skips.values()) == scores.num_rows:
        why = ", ".join(f"{r}: {c}" for r, c in sorted(skips.items()))
        raise RunError(f"zero observations could be scored: all {scores.num_rows} were "
                       f"skipped ({why})")
    fails = pa.Table.from_pylist(failures, schema=FAILURES_SCHEMA)
    summary = summarize(scores, config)
    summary.update({
        "engine": engine,
        "inputs": {"preds": {"path": str(preds_path), "sha256": file_sha256(preds_path)},
                   "data": {"path": str(data_path), "fingerprint": data.fingerprint()}},
        "command": command,
        "model": preds.model,
    })
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_parquet_atomic(scores, out / "scores.parquet", summary)
    _write_parquet_atomic(fails, out / "failures.parquet", summary)
    timings["write_s"] = time.perf_counter() - t
    summary["timings_s"] = {k: round(v, 6) for k, v in timings.items()}
    write_json_atomic(out / "summary.json", summary)
    return RunResult(out, summary, scores)


def summarize(scores: pa.Table, config: ProtocolConfig) -> dict:
    """Dataset-level figures, valid counts and the unavailable/skip reasons of a scores table.
    Pure function of the rows: ``verify`` and ``merge`` call it too."""
    cols = {m: _float_col(scores, m) for m in METRIC_COLUMNS}
    figures, counts = aggregate(cols)
    skip = scores.column("skip_reason").to_pylist()
    skipped = Counter(r for r in skip if r is not None)
    scored = [r is None for r in skip]
    unavailable: dict[str, dict[str, int]] = {}
    reason_col = {"nc": "nc_reason", "ttc": "ttc_reason", "ep": "ep_reason",
                  "comfort": "comfort_reason", "pdms": "pdms_reason",
                  "ade_speed": "speed_de_reason", "fde_speed": "speed_de_reason",
                  "ade_path": "path_de_reason", "fde_path": "path_de_reason"}
    for m, rc in reason_col.items():
        reasons = scores.column(rc).to_pylist()
        c = Counter(r for r, ok, v in zip(reasons, scored, cols[m]) if ok and np.isnan(v))
        unavailable[m] = dict(sorted(c.items()))
    summary = {
        "toolkit": {"name": "navsim-lite", "version": __version__},
        "protocol_name": PROTOCOL_NAME,
        "protocol": config.as_dict(),
        "protocol_hash": config.hash(),
        "n_observations": scores.num_rows,
        "n_scored": int(sum(scored)),
        "n_skipped": int(sum(skipped.values())),
        "skipped": dict(sorted(skipped.items())),
    }
    for k in ("nc", "ep", "ttc", "comfort", "pdms", "nc_v", "ttc_v", "ade_speed", "fde_speed",
              "ade_path", "fde_path"):
        summary[k] = figures[k]
    summary["n_valid"] = {k: counts[k] for k in ("nc", "ep", "ttc", "comfort", "pdms", "nc_v",
                                                  "ttc_v", "ade_speed", "fde_speed", "ade_path",
                                                  "fde_path")}
    summary["unavailable"] = unavailable
    return summary


def _float_col(t: pa.Table, name: str) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in t.column(name).to_pylist()],
                    dtype=np.float64)


def _write_parquet_atomic(table: pa.Table, path: Path, summary: dict) -> None:
    meta = {b"navsim_lite.version": __version__.encode(),
            b"navsim_lite.protocol_hash": summary["protocol_hash"].encode()}
    table = table.replace_schema_metadata(meta)
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, str(tmp))
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w") as fh:
        json.dump(obj, fh, indent=2, sort_keys=False)
        fh.write("\n")
    os.replace(tmp, path)
