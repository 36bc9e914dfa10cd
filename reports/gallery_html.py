"""The HTML report's failure gallery: one card per chosen failure (:mod:`reports.gallery`), its
BEV picture (:mod:`reports.bev`) beside the scores and the sentences explaining it."""

from __future__ import annotations

import html

from reports.bev import render_bev
from reports.gallery import map_failure, worst_failures
from reports.loading import Run
from reports.plots import png_img
from reports.tables import NA


def _score(v: float | None) -> str:
    """A failures.parquet score (0–1) on the report's 0–100 scale."""
    return NA if v is None else f"{100.0 * v:.2f}"


def gallery_html(run: Run, top_k: int) -> str:
    """The gallery of one run: its ``top_k`` worst failures as cards (picture, scores and the
    sentences explaining them)."""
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
        scores = "Scores (0–100): " + " · ".join(f"{lab} {_score(f.get(k))}"
                                                 for lab, k in labels)
        head = f"<p class=\"why\">{e(it.headline)}</p>" if it.headline else ""
        lis = "".join(f"<li>{e(s)}</li>" for s in it.lines)
        h4 = title + (f" · {what}" if what else "")
        parts.append(
            f'<div class="card">{png_img(png, "BEV of " + title, "bev")}<div>'
            f"<h4>{e(h4)}</h4><div class=\"note\">{e(scores)}</div>{head}<ul>{lis}</ul>"
            "</div></div>")
    return "\n".join(parts)

