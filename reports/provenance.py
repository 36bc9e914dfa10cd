"""Where the runs come from, shown first in the HTML report: the dataset attribution a source
asks for (:mod:`reports.attribution`), the runs table (directory, observations, coverage,
toolkit, protocol, hashes) and the "Read this first" box (mixed runs, coverage below 100 %,
plausibility flags)."""

from __future__ import annotations

import html

from reports.attribution import attributions
from reports.loading import Run
from reports.mixed import mixed_marker, notes
from reports.tables import coverage_lines


def runs_table(runs: list[Run]) -> str:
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
            f"<tr><td>{e(r.name)}</td><td><code>{_path_html(r.path)}</code></td><td>{len(r)}</td>"
            f"<td>{e(cov.split(': ', 1)[1])}</td>"
            f"<td>{e(str(tk.get('name', '?')))} {e(str(tk.get('version', '')))}</td>"
            f"<td>{e(_protocol_text(s.get('protocol') or {}))}</td>"
            f"<td class=\"id\"><code>{e(str(s.get('protocol_hash', 'n/a'))[:12])}</code></td>"
            f"<td class=\"id\"><code>{e(str(data.get('fingerprint', 'n/a'))[:12])}</code></td>"
            "</tr>")
    out.append("</tbody></table></div>")
    return "\n".join(out)


def _path_html(path) -> str:
    """The escaped path with a line-break opportunity after each separator, so that a long
    path wraps between its folders rather than inside a name."""
    return "/<wbr>".join(html.escape(part) for part in str(path).split("/"))


def _protocol_text(p: dict) -> str:
    try:
        return (f"Ns {p['num_speed']} × {float(p['speed_dt_s']):g} s, "
                f"Np {p['num_path']} × {float(p['path_spacing_m']):g} m")
    except (KeyError, TypeError, ValueError):
        return "n/a"


def warnings_html(runs: list[Run]) -> str:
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



def attribution_html(runs: list[Run], clip_sources: dict[str, str] | None = None,
                     cls: str = "attribution") -> str:
    """One paragraph per dataset attribution the runs need (credit, licence, its address; the
    runs concerned when not all of them); empty for synthetic data."""
    e = html.escape
    out = []
    for a, names in attributions(runs, clip_sources):
        which = "" if len(names) == len(runs) else f" (runs: {', '.join(names)})"
        out.append(f'<p class="{cls}">{e(a.line)}{e(which)}</p>')
    return "\n".join(out)
