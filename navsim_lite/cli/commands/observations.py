"""``navsim-lite observations``: the list of scored observations (clip_id, t0_us) of a dataset.

Rule (documented in docs/adapters.md): grid points k·stride on the clip clock (k integer, so
the same times are chosen whatever the coverage), each replaced by the nearest *recorded* ego
sample, if one lies within half the median ego sampling interval, that

- has egomotion over [t0 − history, t0 + horizon] (no extrapolation) with no gap between
  consecutive samples longer than ``max_ego_gap``;
- with ``labels="require"``: lies in a clip with obstacle labels whose coverage
  [label_t_min_us, label_t_max_us] contains [t0, t0 + horizon + label_margin] (the TTC window by
  default, so NC and TTC are both available); clips without labels give no observation.
  ``labels="ignore"`` (default, ``LABELS_DEFAULT``, shared with ``baseline``) checks egomotion
  only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from data_adapters.sources import FORMATS
from navsim_lite.cli.commands.convert import open_source
from navsim_lite.errors import RunError
from navsim_lite.protocol.observations import (
    LABELS_DEFAULT,
    no_observations_message,
    observation_times,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("observations", help="list the scored observations of a dataset",
                       description="Write the scored-observation list (clip_id, t0_us at "
                                   "recorded ego sample times) of a dataset.")
    p.add_argument("data", metavar="DATA", help="canonical dataset, MCAP file/folder, "
                                                 "Physical AI AV root or Argoverse 2 logs")
    p.add_argument("--out", required=True, metavar="FILE", help="output .parquet")
    p.add_argument("--data-format", default="auto", choices=("auto", *FORMATS, "pai"),
                   help="format of DATA (default: auto, told from the path)")
    p.add_argument("-o", "--option", action="append", metavar="KEY=VALUE",
                   help="reader option (see navsim-lite convert --help)")
    p.add_argument("--stride-s", type=float, default=0.5,
                   help="grid spacing (default 0.5; at least 0.001)")
    p.add_argument("--horizon-s", type=float, default=3.0,
                   help="egomotion (and labels) needed after t0 (default 3.0 = Ns·Δ)")
    p.add_argument("--history-s", type=float, default=0.0,
                   help="egomotion needed before t0 (default 0)")
    add_label_args(p)
    p.add_argument("--max-ego-gap-s", type=float, default=0.5,
                   help="longest gap between ego samples inside a window (default 0.5)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out file (refused by default)")
    p.set_defaults(func=run)


def add_label_args(p: argparse.ArgumentParser) -> None:
    """``--labels`` and ``--label-margin-s``, the same for ``observations`` and ``baseline``."""
    p.add_argument("--labels", choices=("require", "ignore"), default=LABELS_DEFAULT,
                   help=f"ignore: every t0 with egomotion over the horizon (NC/TTC may be "
                        f"unavailable near the end of the labels); require: also obstacle-label "
                        f"coverage of [t0, t0+horizon+margin] (default {LABELS_DEFAULT})")
    p.add_argument("--label-margin-s", type=float, default=0.9,
                   help="with --labels require: label coverage needed beyond the horizon "
                        "(default 0.9, the TTC projection)")


def us_of(s: float) -> int:
    return int(round(s * 1e6))


MIN_STRIDE_S = 0.001  # a finer grid is not a sampling of µs time stamps anyone means
MAX_SECONDS = 86_400.0  # no grid option spans more than a day (and µs stay inside int64)


def check_grid_args(args: argparse.Namespace) -> None:
    """The grid options shared by ``observations`` and ``baseline`` (``baseline`` has no
    ``--horizon-s``: the protocol's horizon)."""
    for name in ("stride_s", "horizon_s", "history_s", "label_margin_s", "max_ego_gap_s"):
        v = getattr(args, name, 1.0)
        if not math.isfinite(v) or abs(v) > MAX_SECONDS:
            raise RunError(f"--{name.replace('_', '-')} must be a finite number of seconds "
                           f"up to {MAX_SECONDS:g} s, got {v}")
    if args.stride_s < MIN_STRIDE_S:
        raise RunError(f"--stride-s must be at least {MIN_STRIDE_S} s, got {args.stride_s}")
    if getattr(args, "horizon_s", 1.0) <= 0 or args.history_s < 0 or args.label_margin_s < 0 \
            or args.max_ego_gap_s <= 0:
        raise RunError("--horizon-s and --max-ego-gap-s must be positive, --history-s and "
                       "--label-margin-s >= 0")
    out = Path(args.out)
    if out.is_dir():
        raise RunError(f"--out {out} is a folder; give the output file's name "
                       f"(e.g. {out / 'file.parquet'})")


def run(args: argparse.Namespace) -> int:
    check_grid_args(args)
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise RunError(f"--out {out} exists; pass --overwrite to replace it (an observation "
                       f"list that changes under a run changes what the run scores)")
    ds = open_source(args.data, args.data_format, args.option)
    settings = {"stride_us": us_of(args.stride_s), "horizon_us": us_of(args.horizon_s),
                "history_us": us_of(args.history_s), "labels": args.labels,
                "label_margin_us": us_of(args.label_margin_s),
                "max_ego_gap_us": us_of(args.max_ego_gap_s)}
    ids: list[str] = []
    t0s: list[np.ndarray] = []
    reasons: Counter[str] = Counter()
    n_clips = 0
    for clip in ds.iter_clips():
        n_clips += 1
        t, why = observation_times(clip, **settings)
        if why is not None:
            reasons[why] += 1
            continue
        ids.extend([clip.clip_id] * t.size)
        t0s.append(t)
    t0 = np.concatenate(t0s) if t0s else np.zeros(0, np.int64)
    n_used = n_clips - sum(reasons.values())
    why_none = ", ".join(f"{n} {why}" for why, n in sorted(reasons.items()))
    if t0.size == 0:
        raise RunError(no_observations_message(reasons, n_clips))
    meta = {b"navsim_lite.observations": json.dumps(
        {**settings, "data_fingerprint": ds.fingerprint()}, sort_keys=True).encode()}
    schema = pa.schema([("clip_id", pa.string()), ("t0_us", pa.int64())], metadata=meta)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")  # no half-written list on failure
    try:
        pq.write_table(pa.Table.from_pydict({"clip_id": ids, "t0_us": t0}, schema=schema), tmp)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    msg = f"wrote {t0.size} observation(s) from {n_used} of {n_clips} clip(s) to {out}"
    if reasons:
        msg += f"; clips without observations: {why_none}"
    print(msg)
    return 0
