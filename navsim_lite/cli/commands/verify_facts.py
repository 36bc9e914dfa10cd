"""``verify``'s checks beyond PDMS and the figures: the per-row diagnostic columns that follow
from the scores (which facts a 0 or a 1 must carry, step times), the summary fields recomputable
from the rows (model, coverage of a list), and the digests that pin everything else: the
summary's other fields (in scores.parquet's metadata) and the two Parquet files (in
summary.json's ``outputs_sha256``), docs/outputs.md."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa

from metrics.comfort import CHECKS
from metrics.config import ProtocolConfig
from navsim_lite.checks import coverage as cov
from navsim_lite.run.files.outputs import (
    MISSING_REASON,
    OUTPUT_HASHED,
    SUMMARY_META,
    summary_digest,
)
from navsim_lite.run.files.parts import RUN_META, file_sha256

TIME_TOL = 1e-9  # s: a step's time is step·Δ, computed once by the engine
# (score, step column, time column): a score below 1 has the step of its event, a 1 has none
STEP_FACTS = (("nc", "nc_fault_step", "nc_fault_time_s"), ("ttc", "ttc_step", "ttc_time_s"))


def check_facts(scores: pa.Table, v: dict[str, np.ndarray], config: ProtocolConfig,
                where) -> list[str]:
    """Per scored row (not a listed observation scored as failed): NC and TTC below 1 exactly
    when their event step is set, every step time = step·Δ (also the contact's), and
    ``comfort_failed`` empty exactly when comfort = 1 (else the failed checks)."""
    problems: list[str] = []
    skip = scores.column("skip_reason").to_pylist()
    kind = scores.column("nc_fault_kind").to_pylist()
    col = {c: scores.column(c).to_pylist() for _, c, t in STEP_FACTS for c in (c, t)}
    col.update({c: scores.column(c).to_pylist() for c in ("nc_contact_step",
                                                            "nc_contact_time_s")})
    failed = scores.column("comfort_failed").to_pylist()
    pairs = [*((m, c, t) for m, c, t in STEP_FACTS), (None, "nc_contact_step",
                                                      "nc_contact_time_s")]
    for i in range(scores.num_rows):
        if skip[i] is not None or kind[i] == cov.FAILED_REASON:
            continue
        for m, step_c, time_c in pairs:
            k, t = col[step_c][i], col[time_c][i]
            if m is not None and not np.isnan(v[m][i]) and (v[m][i] < 1.0) != (k is not None):
                problems.append(f"{where(i)}: field {step_c} is {k!r} but {m} = "
                                f"{float(v[m][i])!r} (a score below 1 has its event's step, "
                                f"a 1 has none)")
            if (k is None) != (t is None) or (k is not None and
                                              abs(t - k * config.speed_dt_s) > TIME_TOL):
                problems.append(f"{where(i)}: field {time_c} is {t!r} but {step_c} = {k!r} "
                                f"gives {None if k is None else k * config.speed_dt_s!r} "
                                f"(step·Δ)")
        problems += _comfort_facts(v["comfort"][i], failed[i], where(i))
    return problems


def _comfort_facts(c: float, failed: str | None, at: str) -> list[str]:
    names = [] if not failed else failed.split(",")
    if np.isnan(c):
        ok = failed is None
    else:
        ok = failed is not None and (c == 1.0) == (not names) and set(names) <= set(CHECKS)
    return [] if ok else [f"{at}: field comfort_failed is {failed!r} but comfort = "
                          f"{float(c)!r} (empty exactly when comfort = 1, else the failed "
                          f"checks of {', '.join(CHECKS)})"]


def check_pinned(d: Path, summary: dict, meta: dict, scores: pa.Table) -> list[str]:
    """The summary fields recomputable from the rows (model, a list's coverage), the digest of
    the summary's other fields, and the sha256 of the two Parquet files."""
    problems: list[str] = []
    models = {m for m in scores.column("model").to_pylist()}
    if len(models) == 1 and summary.get("model") != next(iter(models)):
        problems.append(f"summary.json: field model is {json.dumps(summary.get('model'))} but "
                        f"the rows name {json.dumps(next(iter(models)))}")
    obs = summary.get("observations")
    if isinstance(obs, dict):
        skip = scores.column("skip_reason").to_pylist()
        kind = scores.column("nc_fault_kind").to_pylist()
        n_missing = skip.count(MISSING_REASON) + kind.count(cov.FAILED_REASON)
        run = json.loads(meta.get(RUN_META, b"{}"))
        want = cov.coverage_block(obs.get("n_listed"), n_missing, run.get("missing"))
        if json.loads(json.dumps(want)) != summary.get("coverage"):
            problems.append(f"summary.json: field coverage is "
                            f"{json.dumps(summary.get('coverage'))} but the rows give "
                            f"{json.dumps(want)}")
    stored = meta.get(SUMMARY_META, b"").decode()
    if stored != summary_digest(summary):
        problems.append("summary.json: its fields differ from those the run wrote (their "
                        "digest in scores.parquet's metadata differs): an edited summary")
    hashes = summary.get("outputs_sha256")
    for f in OUTPUT_HASHED:
        want = hashes.get(f) if isinstance(hashes, dict) else None
        if want != file_sha256(d / f):
            problems.append(f"{f}: its bytes differ from those the run wrote (sha256 in "
                            f"summary.json outputs_sha256: {want}): an edited or replaced file")
    return problems
