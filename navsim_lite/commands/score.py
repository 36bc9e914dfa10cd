"""``navsim-lite score preds.parquet --data DATA --out DIR``."""

from __future__ import annotations

import argparse
import sys

from ..display import run_header, summary_table, unavailable_lines
from ..engines import ENGINES
from ..pipeline import score
from ..progress import Progress


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("score", help="score a predictions file against a dataset",
                       description="Roll out every prediction and score it (SPEC A); writes "
                                   "scores.parquet, failures.parquet and summary.json.")
    p.add_argument("preds", help="predictions file (preds.parquet, SPEC B.2)")
    p.add_argument("--data", required=True, help="dataset (canonical directory, or a source "
                                                 "an adapter reads)")
    p.add_argument("--data-format", default="auto",
                   help="auto (default), canonical, mcap, physical-ai-av")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--engine", choices=ENGINES, default="fast",
                   help="scoring engine (default: %(default)s)")
    p.add_argument("--ep-start", choices=("first_pose", "origin"), default="first_pose",
                   help="EP start point: first simulated pose (paper, default) or t0 origin")
    p.add_argument("--quiet", action="store_true", help="no table, no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from metrics.config import DEFAULT

    base = DEFAULT.replace(ep_start=args.ep_start)
    with Progress(enabled=not args.quiet) as bar:
        result = score(args.preds, args.data, args.out, engine=args.engine, base_config=base,
                       data_format=args.data_format, command=args.argv, progress=bar.update)
    if not args.quiet:
        s = result.summary
        print(run_header(s))
        print(summary_table([(s.get("model") or "run", s)]))
        extra = unavailable_lines(s)
        if extra:
            print(extra)
        print(f"wrote {result.out_dir}/scores.parquet, failures.parquet, summary.json",
              file=sys.stderr)
    return 0
