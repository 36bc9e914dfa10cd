"""``navsim-lite score preds.parquet --data DATA --out DIR [--workers N --backend ...]``."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from data_adapters.sources import parse_options
from navsim_lite.checks import coverage, plausibility
from navsim_lite.cli.display import result_tables, run_header, unavailable_lines
from navsim_lite.engines import ENGINES
from navsim_lite.run.backends import BACKENDS
from navsim_lite.run.files.parts import parse_shard
from navsim_lite.run.pipeline import DEFAULT_PART_OBS, MIN_AUTO_PART_OBS, MISSING_REASON, score
from navsim_lite.run.progress import Progress

_PROTOCOL_FLAGS = {"num_speed": "num_speed", "speed_dt_s": "speed_dt_s",
                   "num_path": "num_path", "path_spacing_m": "path_spacing_m"}


def _explicit_protocol(args: argparse.Namespace) -> dict:
    """The protocol settings given on the command line (--num-speed, ...), checked against
    the protocol's bounds."""
    from metrics.config import DEFAULT
    from navsim_lite.errors import RunError

    out = {k: getattr(args, a) for k, a in _PROTOCOL_FLAGS.items()
           if getattr(args, a) is not None}
    for k, v in out.items():
        if not v > 0:
            raise RunError(f"--{k.replace('_', '-')} must be positive, got {v}")
    try:  # the bounds of a scorable horizon (docs/protocol.md, "Predictions")
        DEFAULT.replace(**out)
    except ValueError as exc:
        flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in out.items())
        raise RunError(f"{flags}: {exc}") from None
    return out


def _base_config(args: argparse.Namespace):
    """The paper's protocol with the explicit settings and the ``--variant``s applied; two of
    them setting one setting differently is an error."""
    from metrics import variants
    from metrics.config import DEFAULT
    from navsim_lite.errors import RunError

    explicit = _explicit_protocol(args)
    if args.ep_start is not None:
        explicit["ep_start"] = args.ep_start
    try:
        changes = variants.combined_changes(args.variant, explicit)
        return DEFAULT.replace(**{**explicit, **changes})
    except ValueError as exc:
        raise RunError(f"--variant: {exc}") from None


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("score", help="score a predictions file against a dataset",
                       description="Roll out every prediction and score it (the protocol: "
                                   "docs/protocol.md); writes scores.parquet, failures.parquet "
                                   "and summary.json (docs/outputs.md). Results are written "
                                   "part by part under OUT/parts/, so an interrupted run "
                                   "resumes where it stopped (docs/runs.md). The paper's "
                                   "protocol (Ns = 30 at 0.1 s, Np = 30 at 1 m) is enforced "
                                   "unless you say otherwise "
                                   "(docs/protocol.md#8-protocol-lock).")
    p.add_argument("preds", help="predictions file (preds.parquet, docs/protocol.md#2-predictions)")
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
    p.add_argument("--part-size", type=int, default=None, metavar="OBS",
                   help=f"observations per part file (whole clips; default {DEFAULT_PART_OBS}, "
                        f"or fewer, down to {MIN_AUTO_PART_OBS}, so that each of several "
                        "workers gets at least two parts; docs/runs.md)")
    p.add_argument("--observations", default=None, metavar="FILE",
                   help="observation list (navsim-lite observations): score exactly these "
                        "(default: DATA/observations.parquet when the dataset folder holds "
                        "one); see --missing")
    p.add_argument("--missing", choices=("error", "fail", "skip"), default="error",
                   help="listed observations without a prediction: an error (default), "
                        "scored as failed (NC = 0, PDMS = 0), or left out with the coverage "
                        "reported (docs/protocol.md#9-coverage)")
    g = p.add_argument_group("protocol (docs/protocol.md#8-protocol-lock)")
    g.add_argument("--protocol-from-preds", action="store_true",
                   help="accept the waypoint counts and metadata of the predictions file "
                        "instead of the paper's protocol")
    g.add_argument("--num-speed", type=int, default=None, metavar="NS",
                   help="speed waypoints expected (default 30)")
    g.add_argument("--speed-dt-s", type=float, default=None, metavar="S",
                   help="speed waypoint interval in seconds (default 0.1)")
    g.add_argument("--num-path", type=int, default=None, metavar="NP",
                   help="path waypoints expected (default 30)")
    g.add_argument("--path-spacing-m", type=float, default=None, metavar="M",
                   help="path waypoint spacing in metres (default 1)")
    p.add_argument("--strict", action="store_true",
                   help="plausibility checks above their thresholds are errors "
                        "(docs/protocol.md#10-plausibility-checks)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace another run's results in --out (or write into the dataset "
                        "folder); the same run always resumes")
    p.add_argument("--ep-start", choices=("first_pose", "origin"), default=None,
                   help="EP start point: first simulated pose (paper, default) or t0 origin")
    p.add_argument("--variant", action="append", default=[], metavar="NAME",
                   help="apply a named protocol variant, repeatable (navsim-lite variants "
                        "lists them; docs/protocol.md#13-protocol-variants)")
    p.add_argument("--quiet", action="store_true", help="no table, no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from navsim_lite.errors import RunError

    if args.workers is not None and args.workers < 1:
        raise RunError("--workers must be at least 1")
    cpus = os.cpu_count() or 1
    if args.backend == "process" and args.workers is not None and args.workers > cpus:
        print(f"navsim-lite score: note: --workers {args.workers} is more than this machine's "
              f"{cpus} CPU(s); using {cpus} (more processes would only share the same cores)",
              file=sys.stderr)
        args.workers = cpus
    if args.part_size is not None and args.part_size < 1:
        raise RunError(f"--part-size must be at least 1 observation, got {args.part_size}")
    shard = parse_shard(args.shard)
    base = _base_config(args)
    with Progress(enabled=not args.quiet) as bar:
        result = score(args.preds, args.data, args.out, engine=args.engine, base_config=base,
                       data_format=args.data_format,
                       data_options=parse_options(args.option), command=args.argv, progress=bar,
                       backend=args.backend, workers=args.workers,
                       ray_address=args.ray_address, shard=shard, part_obs=args.part_size,
                       observations=args.observations,
                       protocol_from_preds=args.protocol_from_preds, missing=args.missing,
                       strict=args.strict, overwrite=args.overwrite)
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
    plaus = plausibility.footer_lines(s.get("plausibility"))
    if (s.get("plausibility") or {}).get("world_frame"):
        print(f"navsim-lite score: {plaus[0]}", file=sys.stderr)
    c = s.get("coverage") or {}
    if coverage.implied_warning(c):
        print(f"navsim-lite score: warning: {coverage.implied_warning(c)}", file=sys.stderr)
    elif c.get("n_missing"):
        how = ("scored as failed (NC = 0, PDMS = 0)" if c.get("missing") == "fail" else
               f"left out (rows with skip_reason '{MISSING_REASON}')")
        print(f"navsim-lite score: warning: {c['n_missing']} of {c['n_listed']} listed "
              f"observation(s) have no prediction, {how}: coverage {c['percent']:.1f} %",
              file=sys.stderr)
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
        for line in plaus:
            print(line)
        print(f"wrote {result.out_dir}/scores.parquet, failures.parquet, summary.json",
              file=sys.stderr)
    return 0
