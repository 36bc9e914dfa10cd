"""The HTML report's per-clip table: per clip and run, the clip means of PDMS, NC-V, TTC-V and
speed ADE with their valid counts, worst clips first."""

from __future__ import annotations

import html
import math

import numpy as np

from reports.loading import Run, metric
from reports.tables import NA

MAX_CLIP_ROWS = 300


def clip_table(runs: list[Run], clip_attrs: dict[str, dict[str, object]] | None) -> str:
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

