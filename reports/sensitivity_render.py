"""Text, Markdown and HTML views of a :class:`reports.sensitivity.Sensitivity` (the HTML one is
the report's section "Is this ranking robust?")."""

from __future__ import annotations

import html

from reports.sensitivity import Flip, Scope, Sensitivity, VariantView
from reports.tables import NA

TITLE = "Is this ranking robust?"
HEADER = ("run", "PDMS base", "PDMS variant", "rank", "NC", "EP", "TTC", "C")


def _f(v: float | None, dec: int = 2, signed: bool = False) -> str:
    if v is None:
        return NA
    return f"{v:+.{dec}f}" if signed else f"{v:.{dec}f}"


def _rank(r: int | None) -> str:
    return NA if r is None else str(r)


def _rows(scope: Scope, view: VariantView) -> list[list[str]]:
    """One row per run: PDMS under the base and the variant, the rank change, the variant's
    sub-scores."""
    out = []
    for name in _by_base_rank(scope):
        vs = view.scores[name]
        out.append([name, _f(scope.base_scores[name]["pdms"]), _f(vs["pdms"]),
                    f"{_rank(scope.base_ranks[name])} → {_rank(view.ranks[name])}",
                    *(_f(vs[k]) for k in ("nc", "ep", "ttc", "comfort"))])
    return out


def _ci(ci: tuple) -> str:
    return "no interval" if ci[0] is None else f"[{_f(ci[0], signed=True)}, " \
                                               f"{_f(ci[1], signed=True)}]"


def flip_line(f: Flip, variant: str) -> str:
    """One line per flipped pair: both orders with their paired intervals, then the verdict."""
    sig = {True: "significant", False: "n.s."}
    return (f"{f.a} > {f.b} under the base (Δ {_f(f.base_delta, signed=True)} "
            f"{_ci(f.base_ci)}, {sig[f.base_significant]}) → {f.b} > {f.a} under {variant} "
            f"(Δ {_f(f.variant_delta, signed=True)} {_ci(f.variant_ci)}, "
            f"{sig[f.variant_significant]}; {f.n} observations, {f.unit}): {f.verdict}")


def _headline(view: VariantView) -> str:
    tau = NA if view.tau_b is None else f"{view.tau_b:.3f}"
    flips = "no pair flips" if not view.flips else \
        f"{len(view.flips)} of {view.n_pairs} pairs flip"
    return f"{view.variant}: Kendall τ-b {tau} ({view.n_pairs} pairs), {flips}"


def _by_base_rank(scope: Scope) -> list[str]:
    """The runs by their base rank (runs without a PDMS last)."""
    return sorted(scope.base_scores, key=lambda n: (scope.base_ranks[n] is None,
                                                    scope.base_ranks[n] or 0))


def _base_ranking(scope: Scope) -> str:
    order = _by_base_rank(scope)
    return " · ".join(f"{_rank(scope.base_ranks[n])}. {n} {_f(scope.base_scores[n]['pdms'])}"
                      for n in order)


def _preamble(res: Sensitivity) -> list[str]:
    h = (res.base_protocol_hash or "mixed")[:12]
    return [f"{TITLE} {len(res.runs)} run(s) under {len(res.variants)} protocol variant(s) "
            f"(docs/protocol.md#13-protocol-variants)",
            f"base protocol {h}; paired bootstrap of the PDMS difference over clips (blocks of "
            f"consecutive observations with fewer than 20 clips): {res.resamples} resamples, "
            f"{res.confidence:.0%} intervals, seed {res.seed}"]


def _scope_title(res: Sensitivity, scope: Scope) -> str:
    return "All observations" if scope.label is None else f"{res.by} = {scope.label}"


def render_text(res: Sensitivity) -> str:
    lines = _preamble(res)
    for scope in res.scopes:
        lines += ["", _scope_title(res, scope), f"  base ranking (PDMS): {_base_ranking(scope)}"]
        for view in scope.variants:
            rows = [list(HEADER), *_rows(scope, view)]
            widths = [max(len(r[c]) for r in rows) for c in range(len(HEADER))]
            lines.append(f"  {_headline(view)}")
            for r in rows:
                lines.append("    " + "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                                                for i, (c, w) in enumerate(zip(r, widths))))
            lines += [f"    flip: {flip_line(f, view.variant)}" for f in view.flips]
    return "\n".join(lines) + "\n"


def _md(s: str) -> str:
    return s.replace("|", "\\|")


def render_markdown(res: Sensitivity) -> str:
    pre = _preamble(res)
    lines = [f"## {TITLE}", "", pre[0][len(TITLE) + 1:] + ".", "", pre[1] + "."]
    for scope in res.scopes:
        lines += ["", f"### {_md(_scope_title(res, scope))}", "",
                  f"Base ranking (PDMS): {_md(_base_ranking(scope))}"]
        for view in scope.variants:
            lines += ["", f"**{_md(_headline(view))}**", "",
                      "| " + " | ".join(HEADER) + " |",
                      "|" + "|".join(["---"] + ["---:"] * (len(HEADER) - 1)) + "|"]
            lines += ["| " + " | ".join(_md(c) for c in r) + " |" for r in _rows(scope, view)]
            if view.flips:
                lines.append("")
                lines += [f"- {_md(flip_line(f, view.variant))}" for f in view.flips]
    return "\n".join(lines) + "\n"


def render_html_section(res: Sensitivity) -> str:
    """The body of the HTML report's section "Is this ranking robust?"."""
    e = html.escape
    pre = _preamble(res)
    parts = [f'<p class="note">{e(pre[0][len(TITLE) + 1:])}. {e(pre[1])}.</p>']
    for scope in res.scopes:
        parts.append(f"<h3>{e(_scope_title(res, scope))}</h3>")
        parts.append(f"<p>Base ranking (PDMS): {e(_base_ranking(scope))}</p>")
        for view in scope.variants:
            head = "".join(f"<th>{e(h)}</th>" for h in HEADER)
            body = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>"
                           for r in _rows(scope, view))
            parts.append(f"<h4>{e(_headline(view))}</h4><table><thead><tr>{head}</tr>"
                         f"</thead><tbody>{body}</tbody></table>")
            if view.flips:
                parts.append("<ul>" + "".join(f"<li>{e(flip_line(f, view.variant))}</li>"
                                              for f in view.flips) + "</ul>")
    return "\n".join(parts)


def render(res: Sensitivity, fmt: str) -> str:
    if fmt == "md":
        return render_markdown(res)
    return render_text(res)
