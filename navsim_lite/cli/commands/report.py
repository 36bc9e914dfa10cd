"""``navsim-lite report DIR...``: the paper's tables, or a static HTML report, from result dirs."""

from __future__ import annotations

import sys
from pathlib import Path

from data_adapters.errors import InputError
from navsim_lite.cli.commands.common import write_output
from navsim_lite.errors import RunError
from reports.attribution import read_sources
from reports.gates import check_gates, parse_gates, scale_warnings
from reports.loading import load_runs
from reports.mixed import check_mixed
from reports.slicing import Slicer, parse_edges, read_clip_attrs
from reports.tables import KINDS, render_tables

_SUFFIX_FORMAT = {".html": "html", ".htm": "html", ".md": "md", ".tex": "latex"}


def add_parser(sub) -> None:
    p = sub.add_parser(
        "report", help="tables / HTML report from score result directories",
        description="Read one or more `navsim-lite score --out DIR` result directories and print "
                    "the paper's tables (main: speed/path ADE/FDE, NC-V, TTC-V; five-score: "
                    "NC-V, TTC-V, NC, EP, TTC, Comfort, PDMS), or write a static HTML report. "
                    "Never re-runs scoring.")
    p.add_argument("runs", nargs="+", metavar="DIR", help="result directories (one row per run)")
    p.add_argument("--format", choices=("text", "md", "latex", "html"), default=None,
                   help="output format (default: from --out's suffix, else text)")
    p.add_argument("--out", metavar="PATH", help="write here instead of stdout "
                   "(html default: report.html)")
    p.add_argument("--table", choices=("both", "main", "five", "map"), default="both",
                   help="which layout(s) to print (default both: main and five, and the "
                        "NAVSIM-style table with map when a run had a map)")
    add_slice_options(p, "add breakdowns by")
    p.add_argument("--top-k", type=int, default=12, metavar="K",
                   help="html: failures shown per run in the gallery (default 12)")
    p.add_argument("--fail-under", action="append", default=[], metavar="METRIC=VALUE",
                   help="exit 1 if a run's higher-is-better figure (nc, ep, ttc, comfort, pdms; "
                        "with a map dac, ddc, pdms_map; on the 0-100 scale: pdms=85) is below "
                        "VALUE; repeatable")
    p.add_argument("--fail-over", action="append", default=[], metavar="METRIC=VALUE",
                   help="exit 1 if a run's lower-is-better figure (nc_v, ttc_v in percent, "
                        "0-100: nc_v=1 means 1 %%; ade_speed, fde_speed, ade_path, fde_path "
                        "in m) is above VALUE; repeatable")
    p.add_argument("--min-coverage", type=float, default=100.0, metavar="PERCENT",
                   help="with gates: fail a run whose observation-list coverage is below "
                        "PERCENT (default 100; docs/protocol.md#9-coverage)")
    p.add_argument("--allow-flagged", action="store_true",
                   help="with gates: check a run whose plausibility checks fired (by default "
                        "such a run fails every gate: its figures may be meaningless)")
    p.add_argument("--allow-mixed", action="store_true",
                   help="show runs that are not comparable side by side (another protocol, or "
                        "other clips, labels or ego vehicle; every table is marked); refused "
                        "by default (docs/reports.md#mixed-runs)")
    p.set_defaults(func=run)


def check_slice_coverage(runs, by: str, values: dict, data: str, command: str = "report"
                         ) -> None:
    """``--by COLUMN`` of ``--data``'s clips table: a run none of whose clips is in that
    dataset is an error (every row would fall in "(none)"); a partial match is a warning
    (``command`` names the command in it)."""
    for r in runs:
        if r.has_column(by):  # a scores column: sliced by the run's own values
            continue
        ids = list(r.column("clip_id"))
        if not ids:
            continue
        missing = sum(1 for c in ids if c not in values)
        if missing == len(ids):
            raise InputError(f"--by {by}: none of the {len(ids)} observations of {r.path} is "
                             f"on a clip of --data {data} (wrong dataset?); every row would "
                             f"fall in the slice '(none)'", file=data, field=by)
        if missing:
            print(f"navsim-lite {command}: warning: --by {by}: {missing} of {len(ids)} "
                  f"observations of {r.path} are on clips that --data {data} does not list; "
                  f"they fall in the slice '(none)'", file=sys.stderr)


def add_slice_options(p, by_what: str) -> None:
    """``--by``, ``--data`` and ``--speed-bins``, as ``report`` and ``sensitivity`` take them
    (``by_what`` opens --by's help)."""
    p.add_argument("--by", metavar="COLUMN", help=f"{by_what} a scores column, a clips column "
                   "of --data (e.g. scenario) or speed_bin")
    p.add_argument("--data", metavar="DATA", help="canonical dataset, to slice by its clips "
                   "columns")
    p.add_argument("--speed-bins", metavar="EDGES", help="speed_bin edges in m/s, comma "
                   "separated (default 0,2,5,10,15,20)")


def run(args) -> int:
    gates = parse_gates(args.fail_under, args.fail_over)
    for msg in scale_warnings(gates):
        print(f"navsim-lite report: warning: {msg}", file=sys.stderr)
    fmt = args.format
    if fmt is None:
        fmt = _SUFFIX_FORMAT.get(Path(args.out).suffix.lower(), "text") if args.out else "text"
    runs = load_runs(args.runs)
    for why in check_mixed(runs, args.allow_mixed, "report"):
        print(f"navsim-lite report: warning: mixed runs: {why}", file=sys.stderr)
    for r in runs:
        for msg in r.summary_mismatches():
            print(f"navsim-lite report: warning: {r.path}: {msg}", file=sys.stderr)
    clip_attrs = read_clip_attrs(args.data) if args.data else None
    edges = parse_edges(args.speed_bins)
    slicer = Slicer(args.by, clip_attrs, edges) if args.by else None
    if slicer is not None and clip_attrs and args.by in clip_attrs:
        check_slice_coverage(runs, args.by, clip_attrs[args.by], args.data)
    if fmt == "html":
        for r in runs:
            if r.failures_path is None:
                print(f"navsim-lite report: warning: {r.path}: no failures.parquet, so the "
                      f"report has no failure gallery for {r.name}", file=sys.stderr)
    kinds = KINDS if args.table == "both" else (args.table,)
    if fmt == "html":
        try:
            from reports.html import write_html_report
        except ModuleNotFoundError as exc:
            if exc.name != "matplotlib":
                raise
            raise RunError("--format html needs matplotlib: pip install 'navsim-lite[reports]' "
                           "(or pip install matplotlib); text, md and latex work without it") \
                from None

        target = args.out or "report.html"
        try:
            out = write_html_report(runs, target, by=args.by, data=args.data,
                                    clip_attrs=clip_attrs,
                                    speed_edges=edges, top_k=args.top_k, kinds=kinds)
        except OSError as exc:
            raise RunError(f"--out {target}: cannot write it ({exc.strerror or exc})") from None
        print(f"wrote {out}")
    else:
        color = args.out is None and fmt == "text" and sys.stdout.isatty()
        text = render_tables(runs, fmt, kinds, slicer, color=color,
                             clip_sources=read_sources(args.data) if args.data else None)
        if args.out:
            write_output(args.out, text)
            print(f"wrote {args.out}")
        else:
            sys.stdout.write(text)
    failed = check_gates(runs, gates, args.min_coverage, args.allow_flagged)
    for msg in failed:
        print(f"navsim-lite report: gate failed: {msg}", file=sys.stderr)
    if gates and not failed:
        print(f"navsim-lite report: {len(gates)} gate(s) passed for {len(runs)} run(s)",
              file=sys.stderr)
    return 1 if failed else 0
