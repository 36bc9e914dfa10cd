"""The table renderers: terminal text, Markdown, LaTeX (booktabs) and HTML of a
:class:`reports.tables.Table` (docs/reports.md); the escapes of model names and clip ids for
Markdown and LaTeX."""

from __future__ import annotations

import html as _html
import textwrap
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from reports.tables import Table


def _pad(cells: list[str], widths: list[int], left: int) -> str:
    out = []
    for i, (c, w) in enumerate(zip(cells, widths)):
        out.append(c.ljust(w) if i < left else c.rjust(w))
    return "  ".join(out).rstrip()


def render_text(table: Table, color: bool = False) -> str:
    """Plain-text table for the terminal. Best values get ``*`` (or ANSI bold with color)."""
    lead = ([table.slice_name] if table.slice_name else []) + ["Method"]
    nl = len(lead)
    header = lead + [f"{s} {m.arrow}" for s, m in zip(table.short, table.metrics)]
    body: list[list[str] | None] = []
    bold_at: list[list[bool]] = []
    for bi, block in enumerate(table.blocks):
        if bi:
            body.append(None)
            bold_at.append([])
        for ri, row in enumerate(block):
            first = ([row.slice or "" if ri == 0 else ""] if table.slice_name else []) + \
                [row.label]
            body.append(first + [c.text + ("*" if c.bold and not color else " ")
                                  for c in row.cells])
            bold_at.append([False] * nl + [c.bold for c in row.cells])
            body.append([""] * (nl - 1) + ["  n"] + [f"{c.n} " for c in row.cells])
            bold_at.append([])
    widths = [len(h) for h in header]
    for r in body:
        if r is not None:
            widths = [max(w, len(c)) for w, c in zip(widths, r)]
    # group line
    group_cells = []
    gw = sum(widths[:nl]) + 2 * (nl - 1)
    group_line = " " * gw
    j = nl
    for label, span in table.groups:
        w = sum(widths[j:j + span]) + 2 * (span - 1)
        group_cells.append(label.center(w))
        j += span
    group_line = (group_line + "  " + "  ".join(group_cells)).rstrip()
    total = sum(widths) + 2 * (len(widths) - 1)
    lines = [table.title, group_line, _pad(header, widths, nl), "-" * total]
    for r, b in zip(body, bold_at):
        if r is None:
            lines.append("-" * total)
            continue
        if color and any(b):
            cells = []
            for i, (c, w) in enumerate(zip(r, widths)):
                s = c.ljust(w) if i < nl else c.rjust(w)
                if i < len(b) and b[i]:
                    s = f"\x1b[1m{s}\x1b[0m"
                cells.append(s)
            lines.append("  ".join(cells).rstrip())
        else:
            lines.append(_pad(r, widths, nl))
    lines.append("-" * total)
    cap = table.caption if color else table.caption.replace("Bold:", "*:").replace(
        "ties all bold", "ties all marked")
    lines.extend(textwrap.wrap(cap, 100))
    return "\n".join(lines) + "\n"


_MD_HTML = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}
_MD_PUNCT = set("\\`*[]|")  # emphasis, code, links and cell breaks


def md_escape(s: str) -> str:
    """Text for a Markdown table cell: HTML special characters as entities (a model name or
    clip id is never raw HTML), Markdown punctuation backslash-escaped (no links, emphasis or
    cell breaks), line breaks and other control characters as spaces."""
    out = []
    for ch in s:
        if ch in _MD_HTML:
            out.append(_MD_HTML[ch])
        elif ch in _MD_PUNCT:
            out.append("\\" + ch)
        elif not ch.isprintable():
            out.append(" ")
        else:
            out.append(ch)
    return "".join(out)


def render_markdown(table: Table) -> str:
    lead = ([table.slice_name] if table.slice_name else []) + ["Method"]
    header = lead + table.flat
    lines = [f"**{table.title}**", "",
             "| " + " | ".join(md_escape(h) for h in header) + " |",
             "|" + "|".join([":--"] * len(lead) + ["--:"] * len(table.flat)) + "|"]
    for block in table.blocks:
        for ri, row in enumerate(block):
            first = ([md_escape(row.slice or "") if ri == 0 else ""] if table.slice_name
                     else []) + [md_escape(row.label)]
            vals = [f"**{c.text}**" if c.bold else c.text for c in row.cells]
            lines.append("| " + " | ".join(first + vals) + " |")
            cnt = [""] * (len(lead) - 1) + ["*n*"] + [str(c.n) for c in row.cells]
            lines.append("| " + " | ".join(cnt) + " |")
    lines += ["", table.caption]
    return "\n".join(lines) + "\n"


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                  "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                  "^": r"\textasciicircum{}"}


def latex_escape(s: str) -> str:
    s = "".join(_LATEX_SPECIAL.get(ch, ch) for ch in s)
    return (s.replace("–", "--").replace("≥", r"$\geq$").replace("·", r"$\cdot$")
            .replace("↑", r"$\uparrow$").replace("↓", r"$\downarrow$"))


def render_latex(table: Table) -> str:
    nl = 2 if table.slice_name else 1
    spec = "@{}" + "l" * nl + "".join("|" + "c" * span for _, span in table.groups) + "@{}"
    lines = [r"\begin{table}[t]", r"\centering",
             r"\caption{\textbf{" + latex_escape(table.title) + ".} " +
             latex_escape(table.caption).replace("Bold:", r"\textbf{Bold}:") + "}",
             r"\label{tab:navsim_lite_" + table.kind +
             (f"_by_{_label_id(table.slice_name)}" if table.slice_name else "") + "}",
             r"\begin{tabular}{" + spec + "}", r"\toprule"]
    group_cells = []
    rules = []
    col = nl + 1
    for gi, (label, span) in enumerate(table.groups):
        sep = "c|" if gi + 1 < len(table.groups) else "c"
        group_cells.append(r"\multicolumn{" + str(span) + "}{" + sep + r"}{\textbf{" +
                           latex_escape(label).replace(" s)", r"\,s)").replace(" m)", r"\,m)")
                           + "}}")
        rules.append(r"\cmidrule(lr){" + f"{col}-{col + span - 1}" + "}")
        col += span
    lines.append(" & ".join([""] * nl + group_cells) + r" \\")
    lines.append("".join(rules))
    lead = ([r"\textbf{" + latex_escape(table.slice_name) + "}"] if table.slice_name else []) \
        + [r"\textbf{Method}"]
    heads = [r"\textbf{" + latex_escape(s) + "} " + ("$\\uparrow$" if m.higher_is_better
                                                        else "$\\downarrow$")
             for s, m in zip(table.short, table.metrics)]
    lines.append(" & ".join(lead + heads) + r" \\")
    lines.append(r"\midrule")
    for bi, block in enumerate(table.blocks):
        if bi:
            lines.append(r"\midrule")
        for ri, row in enumerate(block):
            first = ([latex_escape(row.slice or "") if ri == 0 else ""] if table.slice_name
                     else []) + [latex_escape(row.label)]
            vals = [r"\textbf{" + c.text + "}" if c.bold else c.text for c in row.cells]
            lines.append(" & ".join(first + vals) + r" \\")
            cnt = [""] * (nl - 1) + [r"\quad\footnotesize\textit{n}"] + \
                [r"\footnotesize " + str(c.n) for c in row.cells]
            lines.append(" & ".join(cnt) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def _label_id(s: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in s)


def render_html(table: Table) -> str:
    e = _html.escape
    lead = ([table.slice_name] if table.slice_name else []) + ["Method"]
    nl = len(lead)
    out = [f'<table class="metrics"><caption><b>{e(table.title)}.</b> {e(table.caption)}'
           "</caption>", "<thead><tr>" + "".join("<th></th>" for _ in range(nl))]
    out[-1] += "".join(f'<th colspan="{span}" class="group">{e(label)}</th>'
                       for label, span in table.groups) + "</tr>"
    out.append("<tr>" + "".join(f"<th>{e(h)}</th>" for h in lead) +
               "".join(f"<th>{e(s)} {m.arrow}</th>" for s, m in zip(table.short, table.metrics))
               + "</tr></thead>")
    for block in table.blocks:
        out.append("<tbody>")
        for ri, row in enumerate(block):
            first = ([row.slice or "" if ri == 0 else ""] if table.slice_name else []) + \
                [row.label]
            tds = "".join(f'<td class="label">{e(v)}</td>' for v in first)
            tds += "".join(f'<td class="num">{"<b>" + c.text + "</b>" if c.bold else c.text}'
                           "</td>" for c in row.cells)
            out.append(f"<tr>{tds}</tr>")
            cnt = "".join('<td class="label"></td>' for _ in range(nl - 1))
            cnt += '<td class="label count">n</td>'
            cnt += "".join(f'<td class="num count">{c.n}</td>' for c in row.cells)
            out.append(f'<tr class="count">{cnt}</tr>')
        out.append("</tbody>")
    out.append("</table>")
    return "\n".join(out) + "\n"
