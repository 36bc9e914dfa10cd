"""Views of a :class:`reports.compare.CompareResult`: terminal text, Markdown, LaTeX, JSON and
the HTML report's section "Paired comparison"."""

from __future__ import annotations

import html
import json

from metrics.entries import BY_NAME
from reports.compare import FEW_CLIPS, CompareResult, Comparison
from reports.loading import metric
from reports.table_formats import latex_escape
from reports.tables import NA


def flip_lines(comp: Comparison) -> list[str]:
    """Plain sentences: how many observations each binary metric broke or fixed."""
    lines = []
    for key, f in comp.flips.items():
        line = (f"{BY_NAME[key].label}: {f['new']} new failure{'' if f['new'] == 1 else 's'} (pass in "
                f"{comp.baseline}, fail in {comp.candidate}), {f['fixed']} fixed (the reverse), "
                f"of {f['n']} observations valid in both")
        if f["new_examples"]:
            line += "; first new failures: " + ", ".join(
                f"{c} @ {int(t) / 1e6:.2f} s" for c, t in f["new_examples"][:3])
        lines.append(line)
    return lines



def _f(v: float | None, dec: int, signed: bool = False) -> str:
    if v is None:
        return NA
    v = round(v, dec) + 0.0  # no "−0.000"
    s = f"{v:+.{dec}f}" if signed else f"{v:.{dec}f}"
    return s.replace("-", "−") if signed else s


def _dec(key: str) -> int:
    return metric(key).decimals + (1 if metric(key).unit != "m" else 0)


def _header_lines(res: CompareResult) -> list[str]:
    pct = f"{100 * res.confidence:g} %"
    lines = [f"Paired comparison vs '{res.runs[0]}' on the same observations",
             f"matched {res.n_matched} observations in {res.n_clips} clips "
             "(inner join on clip_id, t0_us over all runs)"]
    for name in res.runs:
        lines.append(f"  {name}: {res.rows[name]} rows, {res.dropped[name]} not in every run "
                     "(dropped)")
    lines.append(f"Paired bootstrap resampling clips: {res.resamples} resamples, seed {res.seed},"
                 f" {pct} percentile interval; significant when it excludes 0. Means use the "
                 "observations valid in both runs (n).")
    if res.n_clips < FEW_CLIPS:
        lines.append(f"  NOTE: only {res.n_clips} clip(s): the bootstrap resamples clips, so "
                     f"with fewer than {FEW_CLIPS} its intervals and p-values are not "
                     f"meaningful; compare on more clips")
    lines += [f"  WARNING {n}" for n in res.notes]
    return lines


def render_compare_text(res: CompareResult) -> str:
    lines = _header_lines(res)
    pct = f"{100 * res.confidence:g}% CI"
    for comp in res.comparisons:
        lines += ["", f"{comp.candidate} vs {comp.baseline}"]
        head = ["Metric", "n", "clips", comp.baseline, comp.candidate, "Δ", pct, "p", "verdict"]
        rows = [head]
        for d in comp.deltas:
            k = _dec(d.metric)
            unit = "(m)" if d.unit == "m" else ("(%)" if d.unit == "%" else "")
            ci = NA if d.ci_low is None else f"[{_f(d.ci_low, k, True)}, {_f(d.ci_high, k, True)}]"
            rows.append([f"{d.label} {unit}".strip() + f" {'↑' if d.higher_is_better else '↓'}",
                         str(d.n), str(d.n_clips), _f(d.baseline, k), _f(d.candidate, k),
                         _f(d.delta, k, True), ci, NA if d.p_value is None else
                         f"{d.p_value:.3f}", d.verdict])
        widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
        for i, r in enumerate(rows):
            lines.append("  ".join(c.ljust(w) if j in (0, 8) else c.rjust(w)
                                   for j, (c, w) in enumerate(zip(r, widths))).rstrip())
            if i == 0:
                lines.append("-" * (sum(widths) + 2 * (len(widths) - 1)))
        lines += ["  " + ln for ln in flip_lines(comp)]
    return "\n".join(lines) + "\n"


def render_compare_markdown(res: CompareResult) -> str:
    lines = [f"**{_header_lines(res)[0]}**", ""] + [
        ("  - " if ln.startswith("  ") else "- ") + ln.strip() for ln in _header_lines(res)[1:]]
    pct = f"{100 * res.confidence:g}% CI"
    for comp in res.comparisons:
        lines += ["", f"**{comp.candidate} vs {comp.baseline}**", "",
                  f"| Metric | n | clips | {comp.baseline} | {comp.candidate} | Δ | {pct} | p | "
                  "verdict |", "|:--|--:|--:|--:|--:|--:|--:|--:|:--|"]
        for d in comp.deltas:
            k = _dec(d.metric)
            ci = NA if d.ci_low is None else f"[{_f(d.ci_low, k, True)}, {_f(d.ci_high, k, True)}]"
            delta = _f(d.delta, k, True)
            if d.significant:
                delta = f"**{delta}**"
            lines.append(f"| {d.label} ({d.unit}) {'↑' if d.higher_is_better else '↓'} | {d.n} "
                         f"| {d.n_clips} | {_f(d.baseline, k)} | {_f(d.candidate, k)} | {delta} "
                         f"| {ci} | {NA if d.p_value is None else f'{d.p_value:.3f}'} | "
                         f"{d.verdict} |")
        fl = flip_lines(comp)
        if fl:
            lines += [""] + [f"- {ln}" for ln in fl]
    return "\n".join(lines) + "\n"


def render_compare_latex(res: CompareResult) -> str:
    lines = [r"\begin{table}[t]", r"\centering",
             r"\caption{\textbf{Paired comparison.} " + latex_escape(
                 f"Δ vs {res.runs[0]} on {res.n_matched} matched observations in "
                 f"{res.n_clips} clips; {100 * res.confidence:g} % intervals from a paired "
                 f"bootstrap over clips ({res.resamples} resamples, seed {res.seed}). Bold: "
                 "interval excludes 0.").replace("Δ", r"$\Delta$") + "}",
             r"\begin{tabular}{@{}llrrrrl@{}}", r"\toprule",
             r"\textbf{Run} & \textbf{Metric} & \textbf{n} & \textbf{Base} & \textbf{Run} & "
             r"\textbf{$\Delta$} & \textbf{CI} \\", r"\midrule"]
    for ci_, comp in enumerate(res.comparisons):
        if ci_:
            lines.append(r"\midrule")
        for i, d in enumerate(comp.deltas):
            k = _dec(d.metric)
            delta = _f(d.delta, k, True).replace("−", "-")
            if d.significant:
                delta = r"\textbf{" + delta + "}"
            ci = NA if d.ci_low is None else (
                f"[{_f(d.ci_low, k, True)}, {_f(d.ci_high, k, True)}]".replace("−", "-"))
            lines.append(" & ".join([latex_escape(comp.candidate) if i == 0 else "",
                                     latex_escape(d.label), str(d.n), _f(d.baseline, k),
                                     _f(d.candidate, k), delta, ci]) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def _mixed_prefix(res: CompareResult, fmt: str) -> str:
    if not res.mixed:
        return ""
    text = "MIXED RUNS, not comparable: " + "; ".join(res.mixed)
    return {"md": f"> **{text}**\n\n", "latex": f"% {text}\n"}.get(fmt, f"{text}\n\n")


def render_compare(res: CompareResult, fmt: str) -> str:
    if fmt == "text":
        return _mixed_prefix(res, fmt) + render_compare_text(res)
    if fmt == "md":
        return _mixed_prefix(res, fmt) + render_compare_markdown(res)
    if fmt == "latex":
        return _mixed_prefix(res, fmt) + render_compare_latex(res)
    if fmt == "json":
        return json.dumps(res.to_dict(), indent=1) + "\n"
    raise ValueError(f"unknown format '{fmt}'")


def render_compare_html(res: CompareResult) -> str:
    """The HTML report's section \"Paired comparison\" (one table per candidate run)."""
    e = html.escape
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

