"""A static, self-contained HTML report (one file, images as base64 data URIs, no script, no
server): run provenance, the paper's tables (overall and sliced), a paired comparison when there
are several runs, per-metric histograms and CDFs, a per-clip table and the failure gallery.

Entry point: :func:`write_html_report`.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from metrics.entries import BY_NAME, FAILURE_METRICS  # noqa: E402
from reports.bev import render_bev  # noqa: E402
from reports.compare import compare_runs, flip_lines  # noqa: E402
from reports.gallery import map_failure, worst_failures  # noqa: E402
from reports.loading import MAP_COLUMNS, Run, load_runs, metric  # noqa: E402
from reports.mixed import mixed_marker, notes  # noqa: E402
from reports.slicing import DEFAULT_SPEED_EDGES, Slicer, read_clip_attrs  # noqa: E402
from reports.tables import KINDS, NA, build_table, coverage_lines, kinds_for, render_html  # noqa: E402

CONTINUOUS = ("pdms", "ep", "ade_speed", "fde_speed", "ade_path", "fde_path")
BINARY = tuple(k for k in FAILURE_METRICS if k not in MAP_COLUMNS)
# with a map: PDMS+map's distribution and DAC's violations (DDC takes 0.5 too: not binary)
MAP_CONTINUOUS = ("pdms_map",)
MAP_BINARY = ("dac",)
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2")
MAX_CLIP_ROWS = 300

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
table.runs td,table.runs th{white-space:normal}table.runs td{overflow-wrap:anywhere}table.runs th{overflow-wrap:normal;word-break:normal}
table.runs td:nth-child(2){max-width:260px}
.warnbox{border:2px solid #c62828;background:#fff4f4;border-radius:6px;padding:8px 14px;
margin:14px 0;font-size:14px}.warnbox ul{margin:4px 0;padding-left:20px}
"""


def _png_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def _fig_png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def _img(data: bytes, alt: str, cls: str = "plot") -> str:
    return f'<img class="{cls}" alt="{html.escape(alt)}" src="{_png_uri(data)}">'


def distribution_png(runs: list[Run], key: str) -> bytes:
    """Histogram and empirical CDF of one metric's per-observation values, all runs overlaid."""
    m = metric(key)
    fig, (ah, ac) = plt.subplots(1, 2, figsize=(9.0, 3.2), dpi=110)
    allv = [r.values(key) for r in runs]
    finite = [v[np.isfinite(v)] for v in allv]
    pooled = np.concatenate(finite) if finite else np.zeros(0)
    unit = "0-100" if m.unit == "0-100" else m.unit
    if pooled.size:
        lo, hi = float(pooled.min()), float(pooled.max())
        if hi <= lo:
            hi = lo + 1.0
        bins = np.linspace(lo, hi, 31)
        for i, (r, v) in enumerate(zip(runs, finite)):
            c = COLORS[i % len(COLORS)]
            if v.size:
                ah.hist(v, bins=bins, histtype="step", lw=1.4, color=c,
                        label=f"{r.name} (n={v.size})")
                xs = np.sort(v)
                ac.step(xs, np.arange(1, xs.size + 1) / xs.size, where="post", color=c, lw=1.4)
        ah.legend(fontsize=10)
    else:
        ah.text(0.5, 0.5, "no valid observation", ha="center", transform=ah.transAxes)
    ah.set_title(f"{m.label} ({unit}) histogram", fontsize=12)
    ac.set_title(f"{m.label} ({unit}) empirical CDF", fontsize=12)
    ac.set_ylim(0, 1.02)
    for a in (ah, ac):
        a.tick_params(labelsize=10)
        a.grid(True, lw=0.3, alpha=0.5)
    fig.tight_layout()
    return _fig_png(fig)


def violations_png(runs: list[Run]) -> bytes:
    """Bar chart of the binary metrics' violation percentages (NC-V, TTC-V, 100 − Comfort, and
    100 − DAC where a run had a map)."""
    fig, ax = plt.subplots(figsize=(9.0, 3.1), dpi=110)
    width = 0.8 / max(len(runs), 1)
    keys = BINARY + (MAP_BINARY if any(r.has_map for r in runs) else ())
    labels = [f"{BY_NAME[k].label}-V" for k in keys]
    for i, r in enumerate(runs):
        vals, ns = [], []
        for key in keys:
            v, n = r.aggregate(key)
            vals.append(math.nan if v is None else 100.0 - v)
            ns.append(n)
        xs = np.arange(len(labels)) + (i - (len(runs) - 1) / 2) * width
        ax.bar(xs, vals, width=width, color=COLORS[i % len(COLORS)], label=r.name)
        for x, v, n in zip(xs, vals, ns):
            ax.text(x, 0 if not math.isfinite(v) else v, NA if not math.isfinite(v) else
                    f"{v:.2f}\nn={n}", ha="center", va="bottom", fontsize=9)
    ax.set_xticks(np.arange(len(labels)), labels)
    ax.set_ylabel("% of valid observations", fontsize=11)
    ax.set_title("Violation percentages (binary metrics)", fontsize=12)
    ax.tick_params(labelsize=10)
    ax.legend(fontsize=10)
    ax.margins(y=0.25)
    fig.tight_layout()
    return _fig_png(fig)


def _runs_table(runs: list[Run]) -> str:
    e = html.escape
    out = ['<div class="wide"><table class="plain runs"><thead><tr><th>run</th>'
           "<th>directory</th><th>observations</th><th>coverage</th><th>toolkit</th>"
           "<th>protocol</th><th>protocol hash</th><th>data fingerprint</th>"
           "</tr></thead><tbody>"]
    for r, cov in zip(runs, coverage_lines(runs)):
        s = r.summary
        tk = s.get("toolkit") or {}
        data = (s.get("inputs") or {}).get("data") or {}
        out.append(
            f"<tr><td>{e(r.name)}</td><td><code>{e(str(r.path))}</code></td><td>{len(r)}</td>"
            f"<td>{e(cov.split(': ', 1)[1])}</td>"
            f"<td>{e(str(tk.get('name', '?')))} {e(str(tk.get('version', '')))}</td>"
            f"<td>{e(_protocol_text(s.get('protocol') or {}))}</td>"
            f"<td><code>{e(str(s.get('protocol_hash', 'n/a'))[:12])}</code></td>"
            f"<td><code>{e(str(data.get('fingerprint', 'n/a'))[:12])}</code></td></tr>")
    out.append("</tbody></table></div>")
    return "\n".join(out)


def _protocol_text(p: dict) -> str:
    try:
        return (f"Ns {p['num_speed']} × {float(p['speed_dt_s']):g} s, "
                f"Np {p['num_path']} × {float(p['path_spacing_m']):g} m")
    except (KeyError, TypeError, ValueError):
        return "n/a"


def _warnings_html(runs: list[Run]) -> str:
    """Mixed runs, coverage below 100 % and plausibility flags, shown at the top."""
    items = []
    marker = mixed_marker(runs)
    if marker:
        items.append(marker)
    items += notes(runs)
    if not items:
        return ""
    return ('<div class="warnbox"><b>Read this first</b><ul>' +
            "".join(f"<li>{html.escape(t)}</li>" for t in items) + "</ul></div>")


def _compare_html(runs: list[Run], resamples: int, seed: int) -> str:
    e = html.escape
    res = compare_runs(runs, resamples=resamples, seed=seed)
    parts = [f'<p class="note">Matched {res.n_matched} observations in {res.n_clips} clips '
             "(inner join on clip_id, t0_us over all runs); dropped: " +
             ", ".join(f"{e(k)} {v}" for k, v in res.dropped.items()) +
             f". Paired bootstrap resampling clips, {res.resamples} resamples, seed {res.seed}, "
             f"{100 * res.confidence:g} % percentile intervals; significant (bold) when the "
             "interval excludes 0. Means over observations valid in both runs.</p>"]
    if res.n_matched == 0:
        return parts[0]
    for comp in res.comparisons:
        parts.append(f"<h3>{e(comp.candidate)} vs {e(comp.baseline)}</h3>")
        parts.append('<table class="plain"><thead><tr><th>metric</th><th>n</th><th>clips</th>'
                     f"<th>{e(comp.baseline)}</th><th>{e(comp.candidate)}</th><th>Δ</th>"
                     "<th>CI</th><th>p</th><th>verdict</th></tr></thead><tbody>")
        for d in comp.deltas:
            k = metric(d.metric).decimals + (0 if d.unit == "m" else 1)

            def f(v, signed=False, k=k):
                if v is None:
                    return NA
                v = round(v, k) + 0.0
                return (f"{v:+.{k}f}" if signed else f"{v:.{k}f}").replace("-", "−")
            ci = NA if d.ci_low is None else f"[{f(d.ci_low, True)}, {f(d.ci_high, True)}]"
            cls = f' class="sig {d.verdict}"' if d.significant else ""
            arrow = "↑" if d.higher_is_better else "↓"
            parts.append(
                f"<tr><td>{e(d.label)} ({e(d.unit)}) {arrow}</td><td>{d.n}</td>"
                f"<td>{d.n_clips}</td><td>{f(d.baseline)}</td><td>{f(d.candidate)}</td>"
                f"<td{cls}>{f(d.delta, True)}</td><td>{ci}</td>"
                f"<td>{NA if d.p_value is None else f'{d.p_value:.3f}'}</td>"
                f"<td{cls}>{e(d.verdict)}</td></tr>")
        parts.append("</tbody></table>")
        fl = flip_lines(comp)
        if fl:
            parts.append('<ul class="note">' + "".join(f"<li>{e(x)}</li>" for x in fl) + "</ul>")
    return "\n".join(parts)


def _clip_table(runs: list[Run], clip_attrs: dict[str, dict[str, object]] | None) -> str:
    e = html.escape
    attr_cols = sorted(clip_attrs or {})
    keys = ("pdms", "nc_v", "ttc_v", "ade_speed")
    per_run = []
    clips: set[str] = set()
    for r in runs:
        cid = r.column("clip_id").astype(str)
        uniq, inv = np.unique(cid, return_inverse=True)
        clips.update(uniq.tolist())
        stats = {}
        for key in keys:
            v = r.values(key)
            ok = np.isfinite(v)
            s = np.bincount(inv[ok], weights=v[ok], minlength=len(uniq))
            n = np.bincount(inv[ok], minlength=len(uniq))
            with np.errstate(invalid="ignore", divide="ignore"):
                stats[key] = dict(zip(uniq.tolist(), zip((s / n).tolist(), n.tolist())))
        nobs = dict(zip(uniq.tolist(), np.bincount(inv, minlength=len(uniq)).tolist()))
        per_run.append((stats, nobs))

    def worst(c):
        vals = [st["pdms"].get(c, (math.nan, 0))[0] for st, _ in per_run]
        vals = [v for v in vals if math.isfinite(v)]
        return (min(vals) if vals else math.inf, c)

    order = sorted(clips, key=worst)
    shown = order[:MAX_CLIP_ROWS]
    head = "".join(f"<th>{e(a)}</th>" for a in attr_cols)
    sub = "".join(f"<th>{e(r.name)}<br>{e(metric(k).label)}</th>" for r in runs for k in keys)
    out = [f'<p class="note">{len(order)} clips, sorted by their worst mean PDMS over runs'
           + (f"; the first {MAX_CLIP_ROWS} are shown" if len(order) > MAX_CLIP_ROWS else "")
           + ". Cells give the clip mean and, after the slash, its valid count.</p>",
           '<div class="wide"><table class="plain"><thead><tr><th>clip</th>'
           f"{head}<th>obs</th>{sub}</tr></thead><tbody>"]
    for c in shown:
        attrs = "".join(f"<td>{e(str((clip_attrs or {}).get(a, {}).get(c)))}</td>"
                        for a in attr_cols)
        nobs = max(nb.get(c, 0) for _, nb in per_run)
        cells = []
        for st, _ in per_run:
            for k in keys:
                v, n = st[k].get(c, (math.nan, 0))
                dec = metric(k).decimals
                cells.append(f"<td>{NA if not n else f'{v:.{dec}f}'}/{n}</td>")
        out.append(f"<tr><td><code>{e(c)}</code></td>{attrs}<td>{nobs}</td>{''.join(cells)}"
                   "</tr>")
    out.append("</tbody></table></div>")
    return "\n".join(out)


def _gallery(run: Run, top_k: int) -> str:
    e = html.escape
    if run.failures_path is None:
        return f'<p class="note">{e(run.name)}: no failures.parquet in {e(str(run.path))}.</p>'
    items = worst_failures(run, top_k)
    total = run.failures.num_rows
    with_map = run.has_map
    if not items:
        what = "NC, TTC, Comfort, DAC or DDC" if with_map else "NC, TTC or Comfort"
        return f'<p class="note">{e(run.name)}: no failures (no observation with {what} = 0).</p>'
    parts = [f'<p class="note">{e(run.name)}: the {len(items)} worst of {total} failure rows '
             f"({'PDMS+map' if with_map else 'PDMS'} ascending, then NC, then TTC). Ego frame "
             "at t0: x forward (up), y left; blue outlines are ego footprints every 0.5 s, the "
             "filled blue box is the ego at the first infraction, red the involved track, the "
             "cross the contact with its time."
             + (" Light green: the mapped drivable area; grey outlines: lane segments; a "
                "magenta box and dot: the ego leaving the drivable area or driving against "
                "traffic." if with_map else "") + "</p>"]
    labels = (("NC", "nc"), ("TTC", "ttc"), ("C", "comfort"), ("EP", "ep"), ("PDMS", "pdms"))
    if with_map:
        labels += (("DAC", "dac"), ("DDC", "ddc"), ("PDMS+map", "pdms_map"))
    for it in items:
        f = it.failure
        title = f"#{it.rank} {f['clip_id']} @ t0 = {int(f['t0_us']) / 1e6:.2f} s"
        png = render_bev(f, title=title)
        what = map_failure(f)
        scores = " · ".join(f"{lab} {NA if f.get(k) is None else format(f[k], '.2f')}"
                            for lab, k in labels)
        head = f"<p class=\"why\">{e(it.headline)}</p>" if it.headline else ""
        lis = "".join(f"<li>{e(s)}</li>" for s in it.lines)
        h4 = title + (f" · {what}" if what else "")
        parts.append(
            f'<div class="card">{_img(png, "BEV of " + title, "bev")}<div>'
            f"<h4>{e(h4)}</h4><div class=\"note\">{e(scores)}</div>{head}<ul>{lis}</ul>"
            "</div></div>")
    return "\n".join(parts)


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
               sections: Sequence[tuple[str, str, str]] = ()) -> str:
    """The report as one HTML string (see :func:`write_html_report`)."""
    e = html.escape
    slicer = Slicer(by, clip_attrs, tuple(speed_edges)) if by else None
    body = [f"<h1>{e(title)}</h1>",
            '<p class="note">Open-loop, non-reactive NAVSIM-style evaluation (FIVE-VLA '
            "protocol). Every mean is over its own valid observations; n gives that count; "
            "n/a means no valid observation (never 0). Read-only view of the result files.</p>",
            _warnings_html(runs),
            _nav(by is not None, compare and len(runs) >= 2, sections),
            "<h2 id=\"runs\">Runs</h2>", _runs_table(runs),
            "<h2 id=\"tables\">Summary tables</h2>"]
    kinds = kinds_for(runs, kinds)
    for kind in kinds:
        body.append(render_html(build_table(kind, runs)))
    if slicer is not None:
        body.append(f"<h2 id=\"slices\">Breakdown by {e(by)}</h2>")
        for kind in kinds:
            body.append(render_html(build_table(kind, runs, slicer)))
    if compare and len(runs) >= 2:
        body += [f"<h2 id=\"compare\">Paired comparison vs {e(runs[0].name)}</h2>",
                 _compare_html(runs, resamples, seed)]
    for anchor, heading, section in sections:
        body += [f"<h2 id=\"{e(anchor)}\">{e(heading)}</h2>", section]
    body.append("<h2 id=\"distributions\">Distributions</h2>")
    body.append(_img(violations_png(runs), "violation percentages"))
    for key in CONTINUOUS + (MAP_CONTINUOUS if any(r.has_map for r in runs) else ()):
        body.append(_img(distribution_png(runs, key), f"{metric(key).label} distribution"))
    body += ["<h2 id=\"clips\">Per-clip table</h2>", _clip_table(runs, clip_attrs)]
    body.append("<h2 id=\"gallery\">Failure gallery</h2>")
    for i, r in enumerate(runs):
        body += [f'<h3 id="gallery-{i}">{e(r.name)}</h3>', _gallery(r, top_k)]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{e(title)}</title><link rel=\"icon\" href=\"data:,\">"
            f"<style>{CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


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
    ``scenario``) are shown per clip and can be sliced by. ``top_k``: gallery size per run.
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
    doc = build_html(loaded, by=by, clip_attrs=clip_attrs, speed_edges=speed_edges, top_k=top_k,
                     kinds=kinds, title=title, compare=compare, resamples=resamples, seed=seed,
                     sections=sections)
    out = Path(out_path)
    if out.parent and not out.parent.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(doc, encoding="utf-8")
    tmp.replace(out)
    return out
