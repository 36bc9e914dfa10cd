"""``navsim-lite baseline {expert,constant-velocity,never-brakes,straight} --data DATA --out
preds.parquet``: the first check on new data. Expert replay should score NC ≈ 100 and speed ADE =
0; the others are the reference numbers a planner should beat (navsim_lite.tools.baselines,
docs/adapters.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from data_adapters.sources import FORMATS
from navsim_lite.cli.commands.convert import open_source, print_source_report
from navsim_lite.cli.commands.observations import add_label_args, check_grid_args, us_of
from navsim_lite.errors import RunError
from navsim_lite.protocol.observations import no_observations_message
from navsim_lite.tools.baselines import write_baseline

CHOICES = {"expert": "expert", "constant-velocity": "constant_velocity",
           "never-brakes": "never_brakes", "straight": "straight"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "baseline", help="write a baseline's predictions (expert replay, constant velocity, "
                         "never brakes, straight) for a dataset",
        description="Write preds.parquet for a baseline planner over every observation of a "
                    "dataset: expert (replays the recorded future: should score NC near 100 "
                    "and speed ADE 0), constant-velocity (straight ahead at the t0 speed), "
                    "never-brakes (the recorded path, never slowing down), straight (the "
                    "expert's speed profile on the straight line of the t0 heading: leaves a "
                    "curved road, for the map terms). Observation times "
                    "follow the rule of navsim-lite observations (docs/adapters.md).")
    p.add_argument("name", choices=tuple(CHOICES) + tuple(v for v in CHOICES.values()
                                                          if v not in CHOICES),
                   metavar="{expert,constant-velocity,never-brakes,straight}", help="baseline")
    p.add_argument("--data", required=True, help="dataset: canonical directory, MCAP "
                                                 "file/folder, Physical AI AV root or "
                                                 "Argoverse 2 logs")
    p.add_argument("--out", required=True, metavar="FILE", help="output preds.parquet")
    p.add_argument("--data-format", default="auto", choices=("auto", *FORMATS, "pai"),
                   help="format of DATA (default: auto, told from the path)")
    p.add_argument("-o", "--option", action="append", metavar="KEY=VALUE",
                   help="reader option (see navsim-lite convert --help)")
    p.add_argument("--observations", default=None, metavar="FILE",
                   help="observation list (navsim-lite observations): predict exactly these "
                        "(the grid options below are then not used)")
    p.add_argument("--stride-s", type=float, default=0.5, help="grid spacing (default 0.5)")
    p.add_argument("--history-s", type=float, default=0.0,
                   help="egomotion needed before t0 (default 0)")
    add_label_args(p)
    p.add_argument("--max-ego-gap-s", type=float, default=0.5,
                   help="longest gap between ego samples inside a window (default 0.5)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from navsim_lite.run.pipeline import read_observations

    check_grid_args(args)
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise RunError(f"{out} exists (use --overwrite)")
    ds = open_source(args.data, args.data_format, args.option)
    t0_by_clip = None
    if args.observations:
        t0_by_clip = read_observations(args.observations, ds.clip_ids, ds.fingerprint()).keys
    out.parent.mkdir(parents=True, exist_ok=True)
    name = CHOICES.get(args.name, args.name)
    reasons: dict[str, int] = {}
    n = write_baseline(ds, name, out, stride_s=args.stride_s, t0_by_clip=t0_by_clip,
                       reasons=reasons, history_us=us_of(args.history_s), labels=args.labels,
                       label_margin_us=us_of(args.label_margin_s),
                       max_ego_gap_us=us_of(args.max_ego_gap_s))
    print_source_report(ds, "baseline")
    if n == 0:
        raise RunError(f"{args.data}: {no_observations_message(reasons, len(ds.clip_ids))}; "
                       f"nothing written")
    n_clips = len(ds.clip_ids) if t0_by_clip is None else len(t0_by_clip)
    print(f"wrote {n} {name} prediction(s) over {n_clips} clip(s) to {out}", file=sys.stdout)
    return 0
