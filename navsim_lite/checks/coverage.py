"""Coverage of an observation list by the predictions (docs/protocol.md#9-coverage).

With an observation list (``score --observations FILE``, or ``DATA/observations.parquet`` when
the dataset folder holds one), a listed observation without a prediction is an error by
default: dropping it would average over the observations the model did predict, which usually
raises the score. ``--missing fail`` scores each one as a failed observation; ``--missing
skip`` leaves it out (a skipped row with reason ``no prediction``) and reports the coverage.

Without a list, the coverage is measured against the observations the data implies: the rule
and defaults of ``navsim-lite observations`` on the clips the predictions name (counted by
each part's worker, which reads those clips anyway), and the clips they do not name are
counted as clips (reading them only to count would cost a pass over the whole dataset).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from metrics.config import ProtocolConfig
from metrics.entries import ENTRIES
from navsim_lite.errors import RunError
from navsim_lite.protocol.observations import observation_times
from navsim_lite.results import SCORES_SCHEMA, skipped_row

MISSING_POLICIES = ("error", "fail", "skip")
SKIP_REASON = "no prediction"  # --missing skip: skip_reason of the row (outputs.MISSING_REASON)
FAILED_REASON = "missing prediction"  # --missing fail: the reason on the failed rows
IMPLIED_LIST = "observations.parquet"  # a dataset folder's own observation list
DOC = "docs/protocol.md#9-coverage"


def implied_observations(data_path: str | os.PathLike) -> Path | None:
    """``DATA/observations.parquet`` when the dataset is a folder holding one."""
    p = Path(data_path) / IMPLIED_LIST
    return p if Path(data_path).is_dir() and p.is_file() else None


def check_policy(policy: str) -> str:
    if policy not in MISSING_POLICIES:
        raise RunError(f"--missing must be one of {', '.join(MISSING_POLICIES)}, got "
                       f"'{policy}'")
    return policy


def missing_row(clip_id: str, t0_us: int, model: str | None, policy: str) -> dict[str, Any]:
    """The row of a listed observation without a prediction: failed (``fail``) or skipped
    with reason ``no prediction`` (``skip``)."""
    if policy == "fail":
        return failed_row(clip_id, t0_us, model)
    return skipped_row(clip_id, t0_us, model, SKIP_REASON)


def check_missing(missing: dict[str, np.ndarray], n_listed: int, list_file: str,
                  preds_file: str, policy: str) -> None:
    """The default policy: a listed observation without a prediction is an error."""
    check_policy(policy)
    n = sum(int(v.size) for v in missing.values())
    if not n or policy != "error":
        return
    cid = sorted(missing)[0]
    t0 = int(missing[cid][0])
    raise RunError(
        f"{n} of {n_listed} observation(s) listed in {list_file} have no prediction in "
        f"{preds_file} (first: clip '{cid}' at t0 = {t0 / 1e6:.2f} s); leaving them out would "
        f"score a different set. Pass --missing fail to score them as failed (NC = 0, "
        f"PDMS = 0) or --missing skip to leave them out with the coverage reported "
        f"({DOC})")


def failed_row(clip_id: str, t0_us: int, model: str | None) -> dict[str, Any]:
    """A listed observation without a prediction, scored as failed (``--missing fail``):
    NC = TTC = EP = C = PDMS = 0, ADE/FDE null with reason ``missing prediction``, and
    ``nc_fault_kind`` = ``missing prediction``. **Decision:** every component is 0, not just
    NC and PDMS, so that PDMS = NC·(5·EP + 5·TTC + 2·C)/12 holds on the row."""
    row = dict.fromkeys(SCORES_SCHEMA.names)
    row.update(clip_id=clip_id, t0_us=int(t0_us), model=model, nc_fault_kind=FAILED_REASON)
    for e in ENTRIES:  # the PDMS terms and PDMS 0, the others null with the reason
        if e.family == "pdms":
            row[e.name] = 0.0
        else:
            row[e.reason] = FAILED_REASON
    return row


def coverage_block(n_listed: int | None, n_missing: int, policy: str | None) -> dict | None:
    """summary.json ``coverage``: listed observations with a prediction, in percent."""
    if n_listed is None:
        return None
    return {"n_listed": int(n_listed), "n_predicted": int(n_listed - n_missing),
            "n_missing": int(n_missing), "missing": policy,
            "percent": 100.0 * (n_listed - n_missing) / n_listed if n_listed else None}


def implied_counts(clips: list[tuple[Any, np.ndarray]], config: ProtocolConfig) -> dict:
    """One part's ``(clip, predicted t0_us)`` pairs: how many observations the data implies
    on those clips (``observation_times`` with the defaults of ``navsim-lite observations``
    and the protocol's horizon Ns·Δ) and how many of them have a prediction."""
    n = hit = 0
    for clip, t0_us in clips:
        t, _ = observation_times(clip, horizon_us=config.num_speed * config.dt_us)
        n += int(t.size)
        hit += int(np.isin(t, t0_us).sum())
    return {"n_implied": n, "n_predicted": hit}


def implied_block(counts: list[dict | None], n_clips: int | None,
                  n_clips_predicted: int) -> dict | None:
    """summary.json ``coverage`` of a run without a list: the parts' ``implied_counts``
    summed, and the dataset's clips without any prediction (None when a part lacks them)."""
    if n_clips is None or any(c is None for c in counts):
        return None
    n = sum(c["n_implied"] for c in counts)
    hit = sum(c["n_predicted"] for c in counts)
    return {"list": "implied", "n_implied": n, "n_predicted": hit, "n_missing": n - hit,
            "percent": 100.0 * hit / n if n else None, "n_clips": int(n_clips),
            "n_clips_without_predictions": int(n_clips - n_clips_predicted)}


def implied_warning(c: dict | None) -> str | None:
    """The warning for an implied coverage under 100 % (or clips without predictions)."""
    if not c or c.get("list") != "implied":
        return None
    short = c["percent"] is not None and c["percent"] < 100.0
    if not short and not c["n_clips_without_predictions"]:
        return None
    pct = "n/a" if c["percent"] is None else f"{c['percent']:.1f} %"
    return (f"the predictions cover {c['n_predicted']} of the {c['n_implied']} observations "
            f"the data implies on the clips they name ({pct}), and "
            f"{c['n_clips_without_predictions']} of {c['n_clips']} clip(s) have no prediction; "
            f"the figures average over the observations predicted only. To score a fixed set, "
            f"write it with navsim-lite observations and pass --observations ({DOC})")
