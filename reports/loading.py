"""Read the result files of ``navsim-lite score --out DIR`` (docs/outputs.md); never writes them.

A :class:`Run` holds one result directory: ``scores.parquet`` (one row per observation),
``failures.parquet`` (BEV detail rows, optional for tables) and ``summary.json``. Aggregates are
recomputed from the per-observation rows with the docs/protocol.md#6-aggregation rules (mean over each metric's own
valid observations, null when none is valid) so that slices and paired comparisons use exactly
the same numbers as the overall tables; :func:`Run.summary_mismatches` lists any figure in
``summary.json`` that disagrees with the rows.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from data_adapters.errors import InputError
from metrics.entries import ENTRIES, REPORT_FIGURES, Figure

SCORES_FILE = "scores.parquet"
FAILURES_FILE = "failures.parquet"
SUMMARY_FILE = "summary.json"

# The map terms (docs/protocol.md, map terms) sit in their own family: a run scored without
# them (an older toolkit) has none of their columns and reads as a run without a map.
MAP_FAMILY = "map"
MAP_COLUMNS = tuple(e.name for e in ENTRIES if e.family == MAP_FAMILY)
SCORE_COLUMNS = ("clip_id", "t0_us", *(e.name for e in ENTRIES if e.family != MAP_FAMILY))
FAILURE_COLUMNS = ("clip_id", "t0_us", "nc", "ttc", "comfort", "ep", "pdms",
                   "ego_length", "ego_width", "rollout_x", "rollout_y", "rollout_yaw",
                   "rollout_cg_x", "rollout_cg_y", "pred_path_x", "pred_path_y",
                   "pred_speed_x", "pred_speed_y", "expert_x", "expert_y", "snapshot_time_s",
                   "snapshot_ego_x", "snapshot_ego_y", "snapshot_ego_yaw", "box_track",
                   "box_class", "box_x", "box_y", "box_yaw", "box_length", "box_width",
                   "highlight_track", "explanation")


Metric = Figure  # one reported figure (``metrics.entries``: key, label, column, kind, ...)
METRICS: dict[str, Metric] = {f.key: f for f in REPORT_FIGURES}
# the figures of the map terms (DAC, DDC, PDMS+map): shown only for runs with a map
MAP_METRICS: tuple[str, ...] = tuple(k for k, m in METRICS.items() if m.column in MAP_COLUMNS)


def metric(key: str) -> Metric:
    try:
        return METRICS[key]
    except KeyError:
        raise InputError(f"unknown metric '{key}' (known: {', '.join(METRICS)})") from None


def mean_and_count(values: np.ndarray) -> tuple[float | None, int]:
    """Mean over finite entries and their count; ``(None, 0)`` when none is valid."""
    ok = np.isfinite(values)
    n = int(ok.sum())
    if n == 0:
        return None, 0
    return float(values[ok].mean()), n


@dataclass
class Run:
    """One scored run (a result directory), read-only."""

    name: str
    path: Path
    scores: pa.Table
    summary: dict[str, Any]
    failures_path: Path | None
    _failures: pa.Table | None = field(default=None, repr=False)
    _cache: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return self.scores.num_rows

    # -- columns --------------------------------------------------------------------------
    def has_column(self, name: str) -> bool:
        return name in self.scores.column_names

    @property
    def has_map(self) -> bool:
        """Whether any observation of the run had a map: ``summary.json``'s ``map.n_clips`` > 0
        or a valid value in a map-term column. A run without them (no map, or scored before
        the map terms existed) reports exactly the tables and figures of the paper."""
        if int(((self.summary.get("map") or {}).get("n_clips")) or 0) > 0:
            return True
        return any(self.has_column(c) and np.isfinite(self.column(c)).any() for c in MAP_COLUMNS)

    def column(self, name: str) -> np.ndarray:
        """A scores column as numpy: floats with NaN for nulls, object arrays for strings. A
        map-term value column the run does not have reads as all null (no map)."""
        if name not in self._cache:
            if name in MAP_COLUMNS and name not in self.scores.column_names:
                self._cache[name] = np.full(self.scores.num_rows, np.nan)
            else:
                self._cache[name] = self._read_column(name)
        return self._cache[name]

    def _read_column(self, name: str) -> np.ndarray:
        if name not in self.scores.column_names:
            raise InputError(f"no column '{name}'", file=str(self.path / SCORES_FILE))
        col = self.scores.column(name)
        t = col.type
        if name == "t0_us":
            return np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.int64)
        if pa.types.is_floating(t) or pa.types.is_integer(t):
            return np.asarray(col.cast(pa.float64()).to_numpy(zero_copy_only=False),
                              dtype=np.float64)
        if pa.types.is_boolean(t):
            return np.array([None if v is None else bool(v) for v in col.to_pylist()],
                            dtype=object)
        return np.array(col.to_pylist(), dtype=object)

    def values(self, key: str) -> np.ndarray:
        """Per-observation values of a reported metric on its report scale (NaN = not valid)."""
        m = metric(key)
        return m.transform(self.column(m.column))

    def aggregate(self, key: str, mask: np.ndarray | None = None) -> tuple[float | None, int]:
        v = self.values(key)
        if mask is not None:
            v = v[mask]
        return mean_and_count(v)

    # -- failures -------------------------------------------------------------------------
    @property
    def failures(self) -> pa.Table:
        if self._failures is None:
            if self.failures_path is None:
                raise InputError("missing failures file (needed for the failure gallery)",
                                 file=str(self.path / FAILURES_FILE))
            self._failures = _read_parquet(self.failures_path, FAILURE_COLUMNS)
        return self._failures

    # -- provenance -----------------------------------------------------------------------
    def summary_mismatches(self, tol: float = 1e-6) -> list[str]:
        """Figures in summary.json that disagree with the per-observation rows."""
        out = []
        n_valid = self.summary.get("n_valid") or {}
        for key in METRICS:
            if key not in self.summary:
                continue
            want = self.summary.get(key)
            got, n = self.aggregate(key)
            if (want is None) != (got is None) or (
                    want is not None and not math.isclose(float(want), got, rel_tol=tol,
                                                          abs_tol=tol)):
                out.append(f"{key}: summary.json {want!r} vs scores.parquet {got!r}")
            nv = n_valid.get(key)
            if nv is not None and int(nv) != n:
                out.append(f"n_valid[{key}]: summary.json {nv} vs scores.parquet {n}")
        return out

    def protocol_label(self, which: str) -> str | None:
        """Horizon label for the table headers (``speed``: '3 s', ``path``: '30 m')."""
        p = self.summary.get("protocol") or {}
        if which == "speed":
            h = p.get("horizon_s")
            if h is None:
                ns = p.get("num_speed") or p.get("n_speed")
                dt = p.get("speed_dt_s") or p.get("dt_s")
                if ns is not None and dt is not None:
                    h = float(ns) * float(dt)
            return None if h is None else f"{float(h):g} s"
        n = p.get("num_path") or p.get("n_path")
        sp = p.get("path_spacing_m") or 1.0
        return None if n is None else f"{float(n) * float(sp):g} m"


def _read_parquet(path: Path, required: tuple[str, ...]) -> pa.Table:
    try:
        tbl = pq.read_table(str(path))
    except (OSError, pa.ArrowException) as exc:
        raise InputError(f"cannot read Parquet file ({exc})", file=str(path)) from None
    missing = [c for c in required if c not in tbl.column_names]
    if missing:
        raise InputError(f"missing column(s) {', '.join(missing)} (see docs/outputs.md)",
                         file=str(path))
    return tbl


def load_run(path: str | Path, name: str | None = None) -> Run:
    """Open one result directory (``scores.parquet`` + ``summary.json``; ``failures.parquet``
    is read lazily). Raises :class:`InputError` naming the offending file."""
    d = Path(path)
    if not d.is_dir():
        raise InputError("result directory does not exist", file=str(d))
    sp = d / SCORES_FILE
    if not sp.is_file():
        raise InputError("missing scores file (run `navsim-lite score ... --out DIR` first)",
                         file=str(sp))
    scores = _read_parquet(sp, SCORE_COLUMNS)
    jp = d / SUMMARY_FILE
    if not jp.is_file():
        raise InputError("missing summary file", file=str(jp))
    try:
        summary = json.loads(jp.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read JSON ({exc})", file=str(jp)) from None
    if not isinstance(summary, dict):
        raise InputError("expected a JSON object", file=str(jp))
    fp = d / FAILURES_FILE
    run_name = name or summary.get("model") or d.resolve().name
    return Run(name=str(run_name), path=d, scores=scores, summary=summary,
               failures_path=fp if fp.is_file() else None)


def load_runs(paths: list[str | Path]) -> list[Run]:
    """Open several result directories; duplicate run names get their directory appended."""
    if not paths:
        raise InputError("no result directories given")
    runs = [load_run(p) for p in paths]
    names = [r.name for r in runs]
    for r in runs:
        if names.count(r.name) > 1:
            r.name = f"{r.name} ({r.path})"
    return runs


def observation_keys(run: Run) -> np.ndarray:
    """Structured (clip_id, t0_us) keys as an object array of tuples."""
    cid = run.column("clip_id")
    t0 = run.column("t0_us")
    return np.array(list(zip(cid.tolist(), t0.tolist())), dtype=object)
