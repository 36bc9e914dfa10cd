"""Runs that cannot be put side by side without a warning (docs/reports.md#mixed-runs).

``report`` and ``compare`` refuse runs scored under different protocol hashes (``compare``
also different datasets or observation lists) unless ``--allow-mixed``; then every affected
table carries a marker naming what differs. Also the per-run coverage and plausibility notes
the reports print at the top."""

from __future__ import annotations

from data_adapters.errors import InputError
from reports.loading import Run

PROTOCOL_KEYS = ("num_speed", "speed_dt_s", "num_path", "path_spacing_m")


def _protocol_diff(runs: list[Run]) -> str:
    ps = [r.summary.get("protocol") or {} for r in runs]
    keys = sorted({k for p in ps for k in p if len({repr(q.get(k)) for q in ps}) > 1},
                  key=lambda k: (k not in PROTOCOL_KEYS, k))
    return ", ".join(f"{k} " + " vs ".join(str(p.get(k)) for p in ps) for k in keys[:4])


def mixed_reasons(runs: list[Run], *, inputs: bool = False) -> list[str]:
    """What differs between the runs: protocol hash, and with ``inputs`` the dataset
    fingerprint and the observation list."""
    out = []
    hashes = [str(r.summary.get("protocol_hash")) for r in runs]
    if len(set(hashes)) > 1:
        out.append("protocol hashes differ (" + ", ".join(
            f"{r.name}: {h[:12]}" for r, h in zip(runs, hashes)) + "; " +
            _protocol_diff(runs) + ")")
    if inputs:
        fps = [str(((r.summary.get("inputs") or {}).get("data") or {}).get("fingerprint"))
               for r in runs]
        if len(set(fps)) > 1:
            out.append("datasets differ (fingerprints " + ", ".join(
                f"{r.name}: {f[:12]}" for r, f in zip(runs, fps)) + ")")
        obs = [str((r.summary.get("observations") or {}).get("sha256")) for r in runs]
        if len(set(obs)) > 1:
            out.append("observation lists differ (" + ", ".join(
                f"{r.name}: {'none' if o == 'None' else o[:12]}" for r, o in zip(runs, obs))
                + ")")
    return out


def check_mixed(runs: list[Run], allow: bool, command: str, *, inputs: bool = False) -> list[str]:
    """Refuse mixed runs unless ``allow``; returns the marker lines (empty when not mixed)."""
    why = mixed_reasons(runs, inputs=inputs)
    if why and not allow:
        raise InputError(f"the runs are not comparable: {'; '.join(why)}. Pass "
                         f"--allow-mixed to show them side by side anyway (every table is "
                         f"then marked)")
    return why


def mixed_marker(runs: list[Run], inputs: bool = False) -> str | None:
    why = mixed_reasons(runs, inputs=inputs)
    return None if not why else "MIXED RUNS, not comparable: " + "; ".join(why)


def coverage_percent(run: Run) -> float | None:
    """Share (%) of the run's listed observations that have a prediction; None without an
    observation list (the predictions define the set)."""
    s = run.summary
    c = s.get("coverage")
    if isinstance(c, dict) and c.get("list") == "implied":  # no list: see implied_note
        return None
    if isinstance(c, dict) and c.get("percent") is not None:
        return float(c["percent"])
    obs = s.get("observations")
    if isinstance(obs, dict) and obs.get("n_listed"):
        n = int(obs["n_listed"])
        return 100.0 * (n - int(obs.get("n_missing") or 0)) / n
    return None


def notes(runs: list[Run]) -> list[str]:
    """Warnings shown above the tables: coverage below 100 % and plausibility flags."""
    out = []
    for r in runs:
        c = coverage_percent(r)
        if c is not None and c < 100.0:
            cv = r.summary.get("coverage") or {}
            how = {"fail": "scored as failed", "skip": "left out"}.get(cv.get("missing"),
                                                                        "left out")
            out.append(f"{r.name}: coverage {c:.1f} % of the listed observations "
                       f"({cv.get('n_missing', '?')} without a prediction, {how})")
        implied = implied_note(r)
        if implied:
            out.append(f"{r.name}: {implied}")
        out += [f"{r.name}: {why}" for why in plausibility_flags(r)]
    return out


def implied_note(run: Run) -> str | None:
    """A run without an observation list whose predictions miss observations the data implies
    (summary.json ``coverage`` with ``list`` = ``implied``, docs/protocol.md#9-coverage)."""
    c = run.summary.get("coverage")
    if not isinstance(c, dict) or c.get("list") != "implied":
        return None
    pct = c.get("percent")
    gone = c.get("n_clips_without_predictions") or 0
    if (pct is None or pct >= 100.0) and not gone:
        return None
    share = "n/a" if pct is None else f"{pct:.1f} %"
    return (f"no observation list: the predictions cover {share} of the observations the "
            f"data implies on their clips ({c.get('n_missing')} without a prediction), and "
            f"{gone} of {c.get('n_clips')} clip(s) have none")


WORLD_FRAME = ("the predictions look like world-frame coordinates (first waypoints far from "
               "the ego); these scores are meaningless")


def plausibility_flags(run: Run) -> list[str]:
    """Why a run's figures may be meaningless: the plausibility checks that fired (its
    ``summary.json`` ``plausibility`` block)."""
    p = run.summary.get("plausibility") or {}
    return ([WORLD_FRAME] if p.get("world_frame") else []) + \
        [f"plausibility: {w}" for w in p.get("warnings") or []]
