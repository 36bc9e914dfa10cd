"""``navsim-lite demo [--out DIR]``: synthetic dataset → baselines → scores → comparison."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..baselines import BASELINES, write_baseline
from ..display import result_tables
from ..pipeline import open_dataset, score
from ..synthetic import write_synthetic_dataset


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="generate a synthetic dataset, score the baselines, compare",
                       description="The main job on an embedded default: writes a seeded "
                                   "synthetic dataset, runs the baseline planners and a tiny "
                                   "FIVE-VLA (random init, briefly trained on the same data: "
                                   "stage 1, a matched stage-2 control without memory, and "
                                   "stage 2 with RAM, each labelled with its training budget), "
                                   "scores each, prints the comparison table and writes an "
                                   "HTML report (docs/fivevla.md).")
    p.add_argument("--out", default="navsim_lite_demo", help="output directory "
                                                            "(default: %(default)s)")
    p.add_argument("--repeats", type=int, default=2, help="clips per scenario (default: 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--engine", default="fast", choices=("reference", "fast"),
                   help="scoring engine (default: %(default)s)")
    p.add_argument("--no-report", action="store_true", help="skip the HTML report")
    p.add_argument("--no-model", action="store_true",
                   help="skip the tiny FIVE-VLA rows (they need torch)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    data = out / "data"
    n = write_synthetic_dataset(data, repeats=args.repeats, seed=args.seed)
    print(f"synthetic dataset: {n} clips in {data}")
    dataset = open_dataset(data)
    summaries = []
    runs = []
    (out / "preds").mkdir(parents=True, exist_ok=True)
    for name in BASELINES:
        preds = out / "preds" / f"{name}.parquet"
        rows = write_baseline(dataset, name, preds)
        res = score(preds, data, out / "runs" / name, engine=args.engine, command=args.argv)
        summaries.append((name, res.summary))
        runs.append(out / "runs" / name)
        print(f"  {name}: {rows} observations, {res.summary['n_scored']} scored → "
              f"{out / 'runs' / name}")
    if not args.no_model:
        try:
            from fivevla.demo import tiny_rows  # lazy: the only torch import
        except ImportError as exc:
            print(f"  FIVE-VLA rows skipped: {exc} (install the 'model' extra)")
        else:
            for name, label, preds in tiny_rows(data, out / "preds", seed=args.seed):
                res = score(preds, data, out / "runs" / name, engine=args.engine,
                            command=args.argv)
                summaries.append((label, res.summary))
                runs.append(out / "runs" / name)
                print(f"  {name}: {res.summary['n_observations']} observations, "
                      f"{res.summary['n_scored']} scored → {out / 'runs' / name}")
    print()
    print(result_tables(runs, [name for name, _ in summaries]))
    if not args.no_report:
        from reports.html import write_html_report

        html = write_html_report(runs, out / "report.html", data=data, by="scenario")
        print(f"\nreport: {html}  (open it in a browser)")
    return 0
