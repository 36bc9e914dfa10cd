"""Terminal rendering of one run's summary in the layout of the paper's NAVSIM-style table."""

from __future__ import annotations

FIVE = (("NC-V", "nc_v", "↓"), ("TTC-V", "ttc_v", "↓"), ("NC", "nc", "↑"), ("EP", "ep", "↑"),
        ("TTC", "ttc", "↑"), ("C", "comfort", "↑"), ("PDMS", "pdms", "↑"))
DISP = (("ADE-s", "ade_speed"), ("FDE-s", "fde_speed"), ("ADE-p", "ade_path"),
        ("FDE-p", "fde_path"))


def _fmt(v, nd=2) -> str:
    return "n/a" if v is None else f"{v:.{nd}f}"


def summary_table(summaries: list[tuple[str, dict]]) -> str:
    """Rows ``name | NC-V TTC-V NC EP TTC C PDMS | ADE/FDE speed (3 s) and path (30 m)``, then a
    line of valid counts under each run."""
    head = [f"{n}{a}" for n, _, a in FIVE] + [f"{n}↓" for n, _ in DISP]
    width = max([len("run")] + [len(n) for n, _ in summaries]) + 2
    lines = ["run".ljust(width) + "".join(h.rjust(9) for h in head)]
    for name, s in summaries:
        vals = [_fmt(s.get(k)) for _, k, _ in FIVE] + [_fmt(s.get(k)) for _, k in DISP]
        lines.append(name.ljust(width) + "".join(v.rjust(9) for v in vals))
        nv = s.get("n_valid", {})
        counts = [str(nv.get(k, 0)) for _, k, _ in FIVE] + [str(nv.get(k, 0)) for _, k in DISP]
        lines.append("  n valid".ljust(width) + "".join(c.rjust(9) for c in counts))
    return "\n".join(lines)


def run_header(s: dict) -> str:
    skipped = ", ".join(f"{r}: {c}" for r, c in s["skipped"].items()) or "none"
    return (f"navsim-lite {s['toolkit']['version']} · {s['protocol_name']} · protocol "
            f"{s['protocol_hash'][:12]} · engine {s.get('engine')}\n"
            f"{s['n_observations']} observations, {s['n_scored']} scored, "
            f"{s['n_skipped']} skipped ({skipped})")


def unavailable_lines(s: dict) -> str:
    out = []
    for m, reasons in s["unavailable"].items():
        if reasons:
            out.append(f"  {m} unavailable: " + ", ".join(f"{r} ({c})" for r, c in reasons.items()))
    return "\n".join(out)
