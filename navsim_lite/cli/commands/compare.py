"""``navsim-lite compare A B [C...]``: paired per-metric deltas vs A with clip-bootstrap CIs."""

from __future__ import annotations

import sys

from navsim_lite.cli.commands.common import float_open, int_in, seed, write_output
from reports.compare import COMPARE_METRICS, compare_runs
from reports.compare_render import render_compare
from reports.loading import load_runs
from reports.mixed import check_mixed

MAX_RESAMPLES = 10_000_000  # streamed (memory stays flat); the time grows with the count


def add_parser(sub) -> None:
    p = sub.add_parser(
        "compare", help="paired comparison of runs on the same observations",
        description="Compare runs B, C, ... against A on the observations they share (inner join "
                    "on clip_id, t0_us): per-metric deltas with a paired bootstrap confidence "
                    "interval resampled by clip, and a significance flag (see docs/reports.md).")
    p.add_argument("runs", nargs="+", metavar="DIR", help="result directories; the first is the "
                   "baseline")
    p.add_argument("--resamples", type=int_in(1, MAX_RESAMPLES), default=2000,
                   help=f"bootstrap resamples (default 2000, at most {MAX_RESAMPLES:,}; "
                        f"streamed in chunks, so memory does not grow with the count, time "
                        f"does)")
    p.add_argument("--seed", type=seed, default=0, help="bootstrap seed (default 0)")
    p.add_argument("--confidence", type=float_open(0.0, 1.0), default=0.95,
                   help="interval level (default 0.95)")
    p.add_argument("--metrics", default=None, metavar="M1,M2,...",
                   help=f"metrics to compare (default {','.join(COMPARE_METRICS)}, then "
                        f"dac,ddc,pdms_map where every run had a map)")
    p.add_argument("--format", choices=("text", "md", "latex", "json"), default="text",
                   help="output format (default: text)")
    p.add_argument("--out", metavar="PATH", help="write here instead of stdout")
    p.add_argument("--allow-mixed", action="store_true",
                   help="compare runs that are not comparable anyway (another protocol, or "
                        "other clips, labels or ego vehicle; the output is marked); refused by "
                        "default (docs/reports.md#mixed-runs)")
    p.set_defaults(func=run)


def run(args) -> int:
    from data_adapters.errors import InputError

    if len(args.runs) < 2:
        raise InputError("compare needs at least two result directories (baseline first)")
    runs = load_runs(args.runs)
    check_mixed(runs, args.allow_mixed, "compare")
    metrics = None if args.metrics is None else [m.strip() for m in args.metrics.split(",")
                                                 if m.strip()]
    res = compare_runs(runs, metrics, resamples=args.resamples, seed=args.seed,
                       confidence=args.confidence)
    if res.n_matched == 0:
        from navsim_lite.errors import RunError

        raise RunError("the runs share no observation (inner join on clip_id, t0_us is empty)")
    text = render_compare(res, args.format)
    if args.out:
        write_output(args.out, text)
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return 0
