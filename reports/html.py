"""A static, self-contained HTML report (one file, images as base64 data URIs, no script, no
server): run provenance, the paper's tables (overall and sliced), a paired comparison when there
are several runs, per-metric histograms and CDFs, a per-clip table and the failure gallery.

Entry point: :func:`write_html_report`.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path

from reports.attribution import read_sources
from reports.clip_table import CSS as CLIP_CSS
from reports.clip_table import clip_table
from reports.compare import compare_runs
from reports.compare_render import render_compare_html
from reports.gallery_html import gallery_html
from reports.loading import Run, load_runs, metric
from reports.plots import CONTINUOUS, MAP_CONTINUOUS, distribution_png, png_img, violations_png
from reports.provenance import attribution_html, runs_table, warnings_html
from reports.slicing import DEFAULT_SPEED_EDGES, Slicer, read_clip_attrs
from reports.table_formats import render_html
from reports.tables import KINDS, build_table, kinds_for

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px auto;
max-width:1180px;color:#1b1b1b;padding:0 16px;line-height:1.4}
h1{font-size:24px;margin-bottom:4px}h2{font-size:19px;margin-top:34px;border-bottom:1px solid
#ddd;padding-bottom:4px}h3{font-size:15px}
table{border-collapse:collapse;margin:10px 0 18px;font-size:13px}
caption{caption-side:bottom;text-align:left;font-size:12px;color:#555;padding-top:6px;
max-width:900px}
th,td{padding:3px 9px}thead th{border-bottom:1px solid #333}th.group{border-bottom:1px solid
#999}
table.metrics{border-top:2px solid #333;border-bottom:2px solid #333}
tbody{border-top:1px solid #aaa}td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.count td{color:#777;font-size:11px;padding-top:0}td.label{text-align:left}
table.plain td,table.plain th{border-bottom:1px solid #eee;text-align:right;
white-space:nowrap}
table.plain td:first-child,table.plain th:first-child{text-align:left}
.sig{font-weight:bold}.better{color:#1a7f37}.worse{color:#c62828}
.note{color:#555;font-size:13px}
.card{display:flex;gap:16px;border:1px solid #ddd;border-radius:6px;padding:10px;margin:12px 0;
background:#fafafa}.card img{width:330px;height:auto;flex:none;background:#fff}
.card ul{margin:6px 0;padding-left:18px;font-size:13px}.card h4{margin:2px 0 6px;font-size:14px}
img.plot{max-width:100%;height:auto;display:block;margin:8px 0}
.wide{overflow-x:auto}.toc{font-size:13px;margin:8px 0 0}.toc a{color:#1f5fbf}.why{font-weight:600;margin:6px 0;font-size:14px}
code{background:#f2f2f2;padding:0 3px;border-radius:3px}
table.runs td,table.runs th{white-space:normal;text-align:left}table.runs td{overflow-wrap:break-word}table.runs th{overflow-wrap:normal;word-break:normal}table.runs td.id{white-space:nowrap}
table.runs td:nth-child(2){max-width:260px}
.attribution{border-left:3px solid #888;padding:2px 10px;font-size:13px;color:#333}
.card h4,.card .note{overflow-wrap:anywhere}
.warnbox{border:2px solid #c62828;background:#fff4f4;border-radius:6px;padding:8px 14px;
margin:14px 0;font-size:14px}.warnbox ul{margin:4px 0;padding-left:20px}
"""


def _nav(slices: bool, compare: bool, sections: Sequence[tuple[str, str, str]] = ()) -> str:
    items = [("runs", "Runs"), ("tables", "Summary tables")]
    items += [("slices", "Breakdown")] if slices else []
    items += [("compare", "Paired comparison")] if compare else []
    items += [(anchor, title) for anchor, title, _ in sections]
    items += [("distributions", "Distributions"), ("clips", "Per-clip table"),
              ("gallery", "Failure gallery")]
    return '<nav class="toc">' + " · ".join(f'<a href="#{i}">{t}</a>' for i, t in items) + \
        "</nav>"


def build_html(runs: list[Run], *, by: str | None = None,
               clip_attrs: dict[str, dict[str, object]] | None = None,
               speed_edges: Sequence[float] = DEFAULT_SPEED_EDGES, top_k: int = 12,
               kinds: Sequence[str] = KINDS, title: str = "navsim-lite report",
               compare: bool = True, resamples: int = 2000, seed: int = 0,
               sections: Sequence[tuple[str, str, str]] = (),
               clip_sources: dict[str, str] | None = None) -> str:
    """The report as one HTML string (see :func:`write_html_report`; ``clip_sources``: the
    dataset's sources by clip id, for the attribution a source asks for)."""
    e = html.escape
    slicer = Slicer(by, clip_attrs, tuple(speed_edges)) if by else None
    body = [f"<h1>{e(title)}</h1>",
            '<p class="note">Open-loop, non-reactive NAVSIM-style evaluation (FIVE-VLA '
            "protocol). Every mean is over its own valid observations; n gives that count; "
            "n/a means no valid observation (never 0). Scores are on 0–100, violations in %, "
            "errors in metres. Read-only view of the result files.</p>",
            attribution_html(runs, clip_sources), warnings_html(runs),
            _nav(by is not None, compare and len(runs) >= 2, sections),
            "<h2 id=\"runs\">Runs</h2>", runs_table(runs),
            "<h2 id=\"tables\">Summary tables</h2>"]
    kinds = kinds_for(runs, kinds)
    for kind in kinds:
        body.append(render_html(build_table(kind, runs, None, clip_sources)))
    if slicer is not None:
        body.append(f"<h2 id=\"slices\">Breakdown by {e(by)}</h2>")
        for kind in kinds:
            body.append(render_html(build_table(kind, runs, slicer, clip_sources)))
    if compare and len(runs) >= 2:
        body += [f"<h2 id=\"compare\">Paired comparison vs {e(runs[0].name)}</h2>",
                 render_compare_html(compare_runs(runs, resamples=resamples, seed=seed))]
    for anchor, heading, section in sections:
        body += [f"<h2 id=\"{e(anchor)}\">{e(heading)}</h2>", section]
    body += ["<h2 id=\"distributions\">Distributions</h2>",
             attribution_html(runs, clip_sources, "note attribution")]
    body.append(png_img(violations_png(runs), "violation percentages"))
    for key in CONTINUOUS + (MAP_CONTINUOUS if any(r.has_map for r in runs) else ()):
        body.append(png_img(distribution_png(runs, key), f"{metric(key).label} distribution"))
    body += ["<h2 id=\"clips\">Per-clip table</h2>", clip_table(runs, clip_attrs)]
    body.append("<h2 id=\"gallery\">Failure gallery</h2>")
    for i, r in enumerate(runs):
        body += [f'<h3 id="gallery-{i}">{e(r.name)}</h3>', gallery_html(r, top_k),
                 attribution_html([r], clip_sources, "note attribution")]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{e(title)}</title><link rel=\"icon\" href=\"data:,\">"
            f"<style>{CSS}{CLIP_CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def write_html_report(runs: Sequence[str | Path | Run], out_path: str | Path, *,
                      by: str | None = None, data: str | Path | None = None,
                      clip_attrs: dict[str, dict[str, object]] | None = None,
                      speed_edges: Sequence[float] = DEFAULT_SPEED_EDGES, top_k: int = 12,
                      kinds: Sequence[str] = KINDS,
                      title: str = "navsim-lite report", compare: bool = True,
                      resamples: int = 2000, seed: int = 0,
                      sections: Sequence[tuple[str, str, str]] = ()) -> Path:
    """Write a self-contained HTML report for result directories and return its path.

    ``runs``: result directories of ``navsim-lite score --out DIR`` (or loaded :class:`Run`s),
    the first is the comparison baseline. ``by``: slice column (a scores column, ``speed_bin``
    or a clips column of ``data``). ``data``: canonical dataset whose clips columns (e.g.
    ``scenario``) are shown per clip and can be sliced by, and whose ``source`` column names
    the data's origin for the attribution (a converted Argoverse 2 copy). ``top_k``: gallery size per run.
    ``sections``: further sections (anchor, heading, HTML body) after the comparison, e.g.
    ``reports.sensitivity_render.render_html_section``'s.
    Raises ``data_adapters.errors.InputError`` for missing or malformed result files."""
    loaded = [r for r in runs if isinstance(r, Run)]
    if len(loaded) != len(runs):
        if loaded:
            raise TypeError("pass either result directories or Run objects, not both")
        loaded = load_runs(list(runs))
    if clip_attrs is None and data is not None:
        clip_attrs = read_clip_attrs(data)
    clip_sources = read_sources(data) if data is not None else None
    doc = build_html(loaded, by=by, clip_attrs=clip_attrs, speed_edges=speed_edges, top_k=top_k,
                     kinds=kinds, title=title, compare=compare, resamples=resamples, seed=seed,
                     sections=sections, clip_sources=clip_sources)
    out = Path(out_path)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(doc, encoding="utf-8")
    tmp.replace(out)
    return out
