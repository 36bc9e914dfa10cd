"""Terminal output of runs: a header with provenance, the paper's tables (and the table with map
where a clip had a map), unavailable reasons."""

from __future__ import annotations

from metrics.entries import ENTRIES

MAP_TERMS = frozenset(e.name for e in ENTRIES if e.family == "map")


def result_tables(run_dirs, names=None) -> str:
    """The paper's main table and five-score table for result directories, and the
    NAVSIM-style table with map where a run had a map, with valid counts (rendered by
    ``reports``, which reads the written files)."""
    from reports.loading import load_run
    from reports.tables import render_tables

    names = names or [None] * len(run_dirs)
    return render_tables([load_run(d, n) for d, n in zip(run_dirs, names)], "text")


def run_header(s: dict) -> str:
    skipped = ", ".join(f"{r}: {c}" for r, c in s["skipped"].items()) or "none"
    return (f"navsim-lite {s['toolkit']['version']} · {s['protocol_name']} · protocol "
            f"{s['protocol_hash'][:12]} · engine {s.get('engine')}\n"
            f"{s['n_observations']} observations, {s['n_scored']} scored, "
            f"{s['n_skipped']} skipped ({skipped})")


def unavailable_lines(s: dict) -> str:
    """Why values are null, per metric; the map terms only where a clip had a map (without
    one they are all "no map", which the tables already say by leaving them out)."""
    with_map = int((s.get("map") or {}).get("n_clips") or 0) > 0
    out = []
    for m, reasons in s["unavailable"].items():
        if reasons and (with_map or m not in MAP_TERMS):
            out.append(f"  {m} unavailable: " + ", ".join(f"{r} ({c})" for r, c in reasons.items()))
    return "\n".join(out)
