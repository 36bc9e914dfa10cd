"""The paper's tables, for one or many runs: terminal text, Markdown, LaTeX (booktabs), HTML.

Three layouts (docs/reports.md):
- ``main`` — the FIVE-VLA NVIDIA table: speed ADE/FDE over the speed horizon (3 s), path ADE/FDE
  over the path length (30 m), NC-V and TTC-V in percent;
- ``five`` — the NAVSIM-style appendix table: NC-V, TTC-V and the five-score suite NC, EP, TTC,
  Comfort, PDMS on 0–100;
- ``map`` — NAVSIM-style with map: NC, DAC, DDC, EP, TTC, Comfort, PDMS+map on 0–100; only
  where a run had a map (the paper's two tables never change).

One row per run, followed by a count row ``n`` giving the valid observations behind every mean.
The best value of each column is bold (minimum for ↓, maximum for ↑), compared at the displayed
precision so that ties are all bold; a null mean (no valid observation) prints ``n/a`` and never
takes part. With a slicer, one block per slice value, best marked within each block.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from data_adapters.errors import InputError
from reports.attribution import attributions
from reports.loading import Metric, Run, metric
from reports.mixed import coverage_percent, mixed_marker, notes
from reports.slicing import Slicer
from reports.table_formats import md_escape, render_html, render_latex, render_markdown, render_text

MAIN = ("ade_speed", "fde_speed", "ade_path", "fde_path", "nc_v", "ttc_v")
FIVE = ("nc_v", "ttc_v", "nc", "ep", "ttc", "comfort", "pdms")
MAP = ("nc", "dac", "ddc", "ep", "ttc", "comfort", "pdms_map")
KINDS = ("main", "five", "map")  # "map" only where a run had a map (:func:`kinds_for`)
NA = "n/a"


@dataclass
class Cell:
    value: float | None
    n: int
    decimals: int
    bold: bool = False

    @property
    def text(self) -> str:
        return NA if self.value is None else f"{self.value:.{self.decimals}f}"


@dataclass
class Row:
    label: str
    cells: list[Cell]
    slice: str | None = None


@dataclass
class Table:
    kind: str
    title: str
    caption: str
    metrics: list[Metric]
    groups: list[tuple[str, int]]
    short: list[str]  # column header under its group (text / LaTeX)
    flat: list[str]  # stand-alone column header (Markdown / HTML)
    blocks: list[list[Row]] = field(default_factory=list)
    slice_name: str | None = None


def _horizons(runs: list[Run]) -> tuple[str, str]:
    sp = {r.protocol_label("speed") for r in runs} - {None}
    pa_ = {r.protocol_label("path") for r in runs} - {None}
    speed = sp.pop() if len(sp) == 1 else ("3 s" if not sp else "mixed")
    path = pa_.pop() if len(pa_) == 1 else ("30 m" if not pa_ else "mixed")
    return speed, path


def _layout(kind: str, runs: list[Run]):
    speed, path = _horizons(runs)
    if kind == "main":
        keys = MAIN
        groups = [(f"Speed ({speed})", 2), (f"Path ({path})", 2), ("Safety (%)", 2)]
        short = ["ADE", "FDE", "ADE", "FDE", "NC-V", "TTC-V"]
        flat = [f"Speed ADE ({speed})", f"Speed FDE ({speed})", f"Path ADE ({path})",
                f"Path FDE ({path})", "NC-V (%)", "TTC-V (%)"]
        title = "Main table: displacement errors (m) and safety violations (%)"
        caption = (f"Speed waypoints over {speed}, path waypoints over {path} (errors in "
                   "metres); NC-V/TTC-V: at-fault collision and time-to-collision violation "
                   "percentages, non-reactive NAVSIM-style simulation.")
    elif kind == "five":
        keys = FIVE
        groups = [("Safety violations (%)", 2), ("NAVSIM-style scores (0-100)", 5)]
        short = ["NC-V", "TTC-V", "NC", "EP", "TTC", "Comfort", "PDMS"]
        flat = ["NC-V (%)", "TTC-V (%)", "NC", "EP", "TTC", "Comfort", "PDMS"]
        title = "NAVSIM-style evaluation: violations (%) and the five-score suite (0-100)"
        caption = ("NC/TTC report compliance; PDMS = NC·(5·EP + 5·TTC + 2·C)/12 per "
                   "observation, then averaged (not the official NAVSIM score: no map term).")
    elif kind == "map":
        keys = MAP
        groups = [("NAVSIM-style scores with map (0-100)", 7)]
        short = ["NC", "DAC", "DDC", "EP", "TTC", "C", "PDMS+map"]
        flat = short
        title = "NAVSIM-style with map: drivable area (DAC) and driving direction (DDC)"
        caption = ("PDMS+map = NC·DAC·DDC·(5·EP + 5·TTC + 2·C)/12 per observation, then "
                   "averaged; DAC/DDC and PDMS+map only on clips with a map (the paper's PDMS "
                   "above is unchanged).")
    else:
        raise ValueError(f"unknown table kind '{kind}'")
    ms = [metric(k) for k in keys]
    flat = [f"{f} {m.arrow}" for f, m in zip(flat, ms)]
    return ms, groups, short, flat, title, caption


def _mark_best(rows: list[Row], hib: list[bool]) -> None:
    if not rows:
        return
    for j in range(len(rows[0].cells)):
        cells = [r.cells[j] for r in rows]
        shown = [float(c.text) if c.value is not None else None for c in cells]
        vals = [v for v in shown if v is not None]
        if not vals:
            continue
        best = max(vals) if hib[j] else min(vals)
        for c, v in zip(cells, shown):
            c.bold = v is not None and v == best


def build_table(kind: str, runs: list[Run], slicer: Slicer | None = None,
                clip_sources: dict[str, str] | None = None) -> Table:
    """Aggregate ``runs`` into a table of the given layout (``main``, ``five`` or ``map``); the
    caption carries the attribution a data source asks for (:mod:`reports.attribution`;
    ``clip_sources``: the dataset's sources by clip id, where known)."""
    ms, groups, short, flat, title, caption = _layout(kind, runs)
    hib = [m.higher_is_better for m in ms]

    def make_row(run: Run, mask, label_slice=None) -> Row:
        cells = []
        for m in ms:
            v, n = run.aggregate(m.key, mask)
            cells.append(Cell(v, n, m.decimals))
        cov = coverage_percent(run)
        label = run.name if cov is None or cov >= 100.0 else f"{run.name} (coverage {cov:.1f} %)"
        return Row(label, cells, label_slice)

    cap_best = "Bold: best per column"
    table = Table(kind, title, caption, ms, groups, short, flat)
    if slicer is None:
        block = [make_row(r, None) for r in runs]
        _mark_best(block, hib)
        table.blocks = [block]
    else:
        labels = {id(r): slicer.labels(r) for r in runs}
        present = set()
        for lab in labels.values():
            present.update(lab.tolist())
        for value in slicer.order(present):
            block = [make_row(r, labels[id(r)] == value, value) for r in runs]
            _mark_best(block, hib)
            table.blocks.append(block)
        table.slice_name = slicer.by
        table.title += f", by {slicer.by}"
        cap_best += " within each slice"
    table.caption += f" {cap_best} (ties all bold); n: valid observations behind each mean."
    marker = mixed_marker(runs)
    if marker:  # only reachable with --allow-mixed: mark every affected table
        table.title = f"[MIXED] {table.title}"
        table.caption = f"{marker}. {table.caption}"
    for attribution, _ in attributions(runs, clip_sources):
        table.caption += f" {attribution.short}"
    if any((coverage_percent(r) or 100.0) < 100.0 for r in runs):
        table.caption += (" Coverage: share of the listed observations with a prediction "
                          "(docs/protocol.md#9-coverage).")
    return table


def render(table: Table, fmt: str, color: bool = False) -> str:
    if fmt == "text":
        return render_text(table, color=color)
    if fmt == "md":
        return render_markdown(table)
    if fmt == "latex":
        return render_latex(table)
    if fmt == "html":
        return render_html(table)
    raise ValueError(f"unknown format '{fmt}'")


def coverage_lines(runs: list[Run]) -> list[str]:
    """One line per run: observations, scored, skipped with reasons."""
    out = []
    for r in runs:
        n = len(r)
        if r.has_column("skip_reason"):
            reasons = Counter(v for v in r.column("skip_reason") if v is not None)
        else:
            reasons = Counter()
        skipped = sum(reasons.values())
        why = "; ".join(f"{k}: {v}" for k, v in sorted(reasons.items()))
        line = f"{r.name}: {n} observations, {n - skipped} scored, {skipped} skipped"
        cov = coverage_percent(r)
        if cov is not None:
            why += ("; " if why else "") + f"coverage {cov:.1f} % of the listed observations"
        out.append(line + (f" ({why})" if why else ""))
    return out


def kinds_for(runs: list[Run], kinds=KINDS) -> tuple[str, ...]:
    """The requested layouts that apply: ``map`` only when a run had a map. Asking for the map
    table alone of runs without a map is an error (it would be all n/a)."""
    with_map = any(r.has_map for r in runs)
    if tuple(kinds) == ("map",) and not with_map:
        raise InputError("no run has a map, so there is no map table (DAC and DDC need a map: "
                         "docs/protocol.md, map terms)")
    return tuple(k for k in kinds if k != "map" or with_map)


def render_tables(runs: list[Run], fmt: str, kinds=KINDS, slicer: Slicer | None = None,
                  color: bool = False, clip_sources: dict[str, str] | None = None) -> str:
    """Every requested layout that applies (:func:`kinds_for`), overall and (with a slicer)
    per slice, in one document, ending with the coverage lines and the attribution a data
    source asks for (``clip_sources``: :func:`reports.attribution.read_sources`)."""
    kinds = kinds_for(runs, kinds)
    parts = []
    top = notes(runs)
    if top and fmt != "html":
        lead = {"latex": "% ", "md": "> "}.get(fmt, "")
        parts.append("\n".join(lead + "WARNING " + t for t in top) + "\n")
    for kind in kinds:
        parts.append(render(build_table(kind, runs, None, clip_sources), fmt, color))
        if slicer is not None:
            parts.append(render(build_table(kind, runs, slicer, clip_sources), fmt, color))
    cov = coverage_lines(runs) + [a.line for a, _ in attributions(runs, clip_sources)]
    if fmt == "latex":
        parts.append("\n".join("% " + c for c in cov) + "\n")
    elif fmt == "md":
        parts.append("\n".join("- " + md_escape(c) for c in cov) + "\n")
    elif fmt == "text":
        parts.append("\n".join(cov) + "\n")
    return "\n".join(parts)
