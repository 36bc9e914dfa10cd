"""``navsim-lite score preds.parquet --data DATA --out DIR [--workers N --backend ...]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from data_adapters.sources import parse_options

from ..backends import BACKENDS
from ..display import result_tables, run_header, unavailable_lines
from ..engines import ENGINES
from ..parts import parse_shard
from ..pipeline import DEFAULT_PART_OBS, MISSING_REASON, score
from ..progress import Progress


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("score", help="score a predictions file against a dataset",
                       description="Roll out every prediction and score it (SPEC A); writes "
                                   "scores.parquet, failures.parquet and summary.json. Results "
                                   "are written part by part under OUT/parts/, so an "
                                   "interrupted run resumes where it stopped (docs/runs.md).")
    p.add_argument("preds", help="predictions file (preds.parquet, SPEC B.2)")
    p.add_argument("--data", required=True, help="dataset (canonical directory, or a source "
                                                 "an adapter reads)")
    p.add_argument("--data-format", default="auto",
                   help="auto (default), canonical, mcap, physical-ai-av, av2")
    p.add_argument("-o", "--option", action="append", metavar="KEY=VALUE",
                   help="reader option for the data source, repeatable (see navsim-lite "
                        "convert --help and docs/adapters.md)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--engine", choices=ENGINES, default="fast",
                   help="scoring engine (default: %(default)s; 'reference' is the readable "
                        "one the fast engine is tested against)")
    p.add_argument("--backend", choices=BACKENDS, default="process",
                   help="where parts are scored: this process, a local process pool "
                        "(default) or Ray")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes / Ray actors (default: the CPUs available)")
    p.add_argument("--ray-address", default=None,
                   help="Ray cluster to join (e.g. auto, ray://head:10001); default: a "
                        "local Ray on 127.0.0.1")
    p.add_argument("--shard", default="0/1", metavar="I/N",
                   help="score only shard I of N (contiguous clip ranges of about equal observation counts); "
                        "combine the shards with navsim-lite merge")
    p.add_argument("--part-size", type=int, default=DEFAULT_PART_OBS, metavar="OBS",
                   help="observations per part file (whole clips; default %(default)s)")
    p.add_argument("--observations", default=None, metavar="FILE",
                   help="observation list (navsim-lite observations): score exactly these; "
                        "listed observations without a prediction are counted as missing")
    p.add_argument("--ep-start", choices=("first_pose", "origin"), default="first_pose",
                   help="EP start point: first simulated pose (paper, default) or t0 origin")
    p.add_argument("--quiet", action="store_true", help="no table, no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from metrics.config import DEFAULT

    from ..errors import RunError

    if args.workers is not None and args.workers < 1:
        raise RunError("--workers must be at least 1")
    shard = parse_shard(args.shard)
    base = DEFAULT.replace(ep_start=args.ep_start)
    with Progress(enabled=not args.quiet) as bar:
        result = score(args.preds, args.data, args.out, engine=args.engine, base_config=base,
                       data_format=args.data_format,
                       data_options=parse_options(args.option), command=args.argv, progress=bar,
                       backend=args.backend, workers=args.workers,
                       ray_address=args.ray_address, shard=shard, part_obs=args.part_size,
                       observations=args.observations)
    st = result.stats
    if st.get("parts_reused"):
        print(f"resumed: reused {st['parts_reused']} of {st['parts']} finished part(s)",
              file=sys.stderr)
    s = result.summary
    if s is None:
        if not st["observations"]:
            print(f"navsim-lite score: warning: no clip falls in shard {shard[0]}/{shard[1]} "
                  f"(more shards than clips?)", file=sys.stderr)
        print(f"shard {shard[0]}/{shard[1]}: {st['observations']} observation(s) in "
              f"{st['parts']} part(s) under {result.manifest.parent}; when every shard is "
              f"done: navsim-lite merge DIR... --out OUT", file=sys.stderr)
        return 0
    obs = s.get("observations")
    if s.get("n_missing"):
        print(f"navsim-lite score: warning: {s['n_missing']} of {s['n_observations']} listed "
              f"observation(s) have no prediction (rows with skip_reason "
              f"'{MISSING_REASON}')", file=sys.stderr)
    if obs and obs.get("n_not_listed"):
        print(f"navsim-lite score: warning: {obs['n_not_listed']} prediction row(s) are not in "
              f"{obs['path']} and were not scored", file=sys.stderr)
    reader = ((s.get("inputs") or {}).get("data") or {}).get("reader") or {}
    if reader.get("vehicle"):
        v = reader["vehicle"]
        print(f"navsim-lite score: vehicle: {v['source']} (length {v['length']} m, width {v['width']} m, "
              f"wheelbase {v['wheelbase']} m, rear axle to bbox centre "
              f"{v['rear_axle_to_bbox_center']} m)", file=sys.stderr)
    for log_id, why in (reader.get("skipped_logs") or {}).items():
        print(f"navsim-lite score: warning: skipped log '{log_id}': {why}", file=sys.stderr)
    if not args.quiet:
        print(run_header(s))
        print(result_tables([args.out], [s.get("model") or Path(args.out).name]))
        extra = unavailable_lines(s)
        if extra:
            print(extra)
        print(f"wrote {result.out_dir}/scores.parquet, failures.parquet, summary.json",
              file=sys.stderr)
    return 0
