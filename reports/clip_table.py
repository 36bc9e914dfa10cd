"""The HTML report's per-clip table: per clip and run, the clip means of PDMS, NC-V, TTC-V and
speed ADE with their valid counts, worst clips first."""

from __future__ import annotations

import html
import math

import numpy as np

from reports.loading import Run, metric
from reports.tables import NA

MAX_CLIP_ROWS = 300
KEYS = ("pdms", "nc_v", "ttc_v", "ade_speed")
# The table scrolls inside its own box (both ways, so the header can stick to its top) with
# the clip column pinned at the left: with six runs it is ~1,800 px wide, wider than the page.
CSS = """
.scroll{overflow:auto;max-height:80vh;max-width:100%;border:1px solid #ddd;margin:10px 0 18px}
.scroll table{margin:0}
.scroll thead{position:sticky;top:0;z-index:2}
.scroll thead th{background:#fff}
.scroll .stick{position:sticky;left:0;background:#fff;z-index:1;text-align:left;
min-width:12em;max-width:20em;white-space:normal;overflow-wrap:anywhere;
border-right:1px solid #ccc}
.scroll th.run{text-align:center;border-bottom:1px solid #999;border-left:1px solid #ddd;
white-space:normal}
"""


def _clip_stats(runs: list[Run]) -> tuple[list[tuple[dict, dict]], set[str]]:
    """Per run: {metric key: {clip: (clip mean on the report scale, valid count)}} and
    {clip: observations}; and every clip id."""
    per_run = []
    clips: set[str] = set()
    for r in runs:
        cid = r.column("clip_id").astype(str)
        uniq, inv = np.unique(cid, return_inverse=True)
        clips.update(uniq.tolist())
        stats = {}
        for key in KEYS:
            v = r.values(key)
            ok = np.isfinite(v)
            s = np.bincount(inv[ok], weights=v[ok], minlength=len(uniq))
            n = np.bincount(inv[ok], minlength=len(uniq))
            with np.errstate(invalid="ignore", divide="ignore"):
                stats[key] = dict(zip(uniq.tolist(), zip((s / n).tolist(), n.tolist())))
        nobs = dict(zip(uniq.tolist(), np.bincount(inv, minlength=len(uniq)).tolist()))
        per_run.append((stats, nobs))
    return per_run, clips


def _head(runs: list[Run], attr_cols: list[str]) -> str:
    """Two header rows: the run names over their metric columns, then each metric with its
    unit; clip, clips attributes and observations span both."""
    e = html.escape
    lead = '<th rowspan="2" class="stick">clip</th>' + "".join(
        f'<th rowspan="2">{e(a)}</th>' for a in attr_cols) + '<th rowspan="2">obs</th>'
    groups = "".join(f'<th colspan="{len(KEYS)}" class="run">{e(r.name)}</th>' for r in runs)
    units = "".join(f"<th>{e(metric(k).label)}<br>({e(metric(k).unit)})</th>" for k in KEYS)
    return f"<thead><tr>{lead}{groups}</tr><tr>{units * len(runs)}</tr></thead>"


def clip_table(runs: list[Run], clip_attrs: dict[str, dict[str, object]] | None) -> str:
    """The per-clip table (worst mean PDMS over runs first, at most :data:`MAX_CLIP_ROWS`
    rows) in its scroll box: clip means on the report scale (0–100, % or m) with their valid
    counts."""
    e = html.escape
    attr_cols = sorted(clip_attrs or {})
    per_run, clips = _clip_stats(runs)

    def worst(c):
        vals = [st["pdms"].get(c, (math.nan, 0))[0] for st, _ in per_run]
        vals = [v for v in vals if math.isfinite(v)]
        return (min(vals) if vals else math.inf, c)

    order = sorted(clips, key=worst)
    out = [f'<p class="note">{len(order)} clips, sorted by their worst mean PDMS over runs'
           + (f"; the first {MAX_CLIP_ROWS} are shown" if len(order) > MAX_CLIP_ROWS else "")
           + ". Cells give the clip mean and, after the slash, its valid count; the table "
           "scrolls sideways with the clip column kept in view.</p>",
           '<div class="scroll"><table class="plain clips">' + _head(runs, attr_cols)
           + "<tbody>"]
    for c in order[:MAX_CLIP_ROWS]:
        attrs = "".join(f"<td>{e(str((clip_attrs or {}).get(a, {}).get(c)))}</td>"
                        for a in attr_cols)
        nobs = max(nb.get(c, 0) for _, nb in per_run)
        cells = []
        for st, _ in per_run:
            for k in KEYS:
                v, n = st[k].get(c, (math.nan, 0))
                dec = metric(k).decimals
                cells.append(f"<td>{NA if not n else f'{v:.{dec}f}'}/{n}</td>")
        out.append(f'<tr><td class="stick"><code>{e(c)}</code></td>{attrs}<td>{nobs}</td>'
                   f"{''.join(cells)}</tr>")
    out.append("</tbody></table></div>")
    return "\n".join(out)
