"""Engine benchmark: fast vs reference, measured in the same run.

Generates a dense-traffic dataset (20 s clips at 10 Hz, ~40 tracks present the whole clip, one
observation every 0.1 s), writes never-brakes predictions, then

1. scores the whole dataset end to end with the fast engine through ``pipeline.score``
   (Parquet load, scoring, Parquet write), single process;
2. scores the first ``--ref-clips`` clips with both engines, per stage, and prints the
   fast/reference ratio on exactly those observations;
3. with ``--rss``, runs the fast end-to-end scoring on 1× and 10× the dataset in fresh processes
   and prints their peak RSS (memory must not grow with the number of clips).

    python benchmarks/bench_engines.py [--clips 20] [--ref-clips 2] [--rss]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from data_adapters import CanonicalDataset, write_dataset
from data_adapters.predictions import read_predictions
from navsim_lite.baselines import write_baseline
from navsim_lite.engines import get_engine
from navsim_lite.pipeline import config_for, score
from navsim_lite.synthetic import dense_traffic_clip

STAGES = ("box preparation", "rollout", "collision+TTC", "comfort/EP/ADE",
          "metrics (NC, TTC, EP, C)", "ADE/FDE, rows")


def make_dataset(root: Path, n_clips: int, tracks: int, duration_s: float) -> tuple[Path, Path]:
    data = root / "data"
    write_dataset(data, (dense_traffic_clip(f"dense_{i:05d}", seed=i, n_tracks=tracks,
                                            duration_s=duration_s) for i in range(n_clips)))
    preds = root / "preds.parquet"
    write_baseline(CanonicalDataset(data), "never_brakes", preds, stride_s=0.1)
    return data, preds


def per_stage(engine_name: str, data: Path, preds_path: Path, n_clips: int):
    """Score the first ``n_clips`` clips with one engine, per stage (clips loaded first; the
    fast engine gets them as one batch, as the pipeline's parts do). A warm-up call on the
    first clip is not counted."""
    preds = read_predictions(preds_path)
    cfg = config_for(preds)
    eng = get_engine(engine_name, cfg)
    ds = CanonicalDataset(data)
    t = time.perf_counter()
    clips = list(ds.iter_clips(clip_ids=ds.clip_ids[:n_clips]))
    t_load = time.perf_counter() - t
    jobs = []
    for clip in clips:
        idx = np.flatnonzero(preds.clip_id == clip.clip_id)
        jobs.append((clip, preds.t0_us[idx], *preds.waypoints(idx)))
    eng.score_clip(*jobs[0], preds.model)  # warm-up
    eng.timer.totals.clear()
    n = sum(len(j[1]) for j in jobs)
    t = time.perf_counter()
    if hasattr(eng, "score_clips"):
        eng.score_clips(jobs, preds.model)
    else:
        for job in jobs:
            eng.score_clip(*job, preds.model)
    total = time.perf_counter() - t
    stages = dict(eng.timer.totals)
    stages["load clips"] = t_load
    return n, total, stages


def end_to_end(data: Path, preds: Path) -> dict:
    with tempfile.TemporaryDirectory() as out:
        t = time.perf_counter()
        res = score(preds, data, out, engine="fast")
        wall = time.perf_counter() - t
    n = res.summary["n_observations"]
    return {"n": n, "wall_s": wall, "obs_per_s": n / wall,
            "timings": res.summary.get("timings_s", {}),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=20)
    ap.add_argument("--tracks", type=int, default=40)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--ref-clips", type=int, default=2)
    ap.add_argument("--rss", action="store_true", help="peak RSS at 1x and 10x the dataset")
    ap.add_argument("--child", nargs=2, metavar=("DATA", "PREDS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(end_to_end(Path(args.child[0]), Path(args.child[1]))))
        return

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}; single process")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t = time.perf_counter()
        data, preds = make_dataset(root / "x1", args.clips, args.tracks, args.duration_s)
        n_obs = len(read_predictions(preds))
        print(f"dataset: {args.clips} clips × {args.duration_s:.0f} s, {args.tracks} tracks, "
              f"{n_obs} observations (generated in {time.perf_counter() - t:.1f} s)\n")

        e2e = end_to_end(data, preds)
        print(f"fast engine end to end (load + score + write): {e2e['n']} obs in "
              f"{e2e['wall_s']:.2f} s = {e2e['obs_per_s']:,.0f} obs/s per core")
        for k, v in e2e["timings"].items():
            if k.endswith("_s") and k != "observations_per_s" and isinstance(v, float):
                print(f"    {k:<22} {v:8.3f} s")

        nf, tf, sf = per_stage("fast", data, preds, args.ref_clips)
        nr, tr, sr = per_stage("reference", data, preds, args.ref_clips)
        print(f"\nsame {nr} observations ({args.ref_clips} clips), per stage, obs/s per core:")
        print(f"    {'stage':<26}{'reference':>12}{'fast':>12}")
        def rate(d: dict, n: int, st: str) -> str:
            return f"{n / d[st]:,.0f}" if d.get(st) else "-"

        for st in ("load clips",) + STAGES:
            if st in sf or st in sr:
                print(f"    {st:<26}{rate(sr, nr, st):>12}{rate(sf, nf, st):>12}")
        print(f"    {'total (scoring)':<26}{nr / tr:>12,.0f}{nf / tf:>12,.0f}")
        print(f"fast / reference = {tr / tf:.0f}x")

        if args.rss:
            print("\npeak RSS of a fresh end-to-end fast run:")
            for mult in (1, 10):
                d, p = (data, preds) if mult == 1 else make_dataset(
                    root / "x10", args.clips * 10, args.tracks, args.duration_s)
                out = subprocess.run([sys.executable, __file__, "--child", str(d), str(p)],
                                     check=True, capture_output=True, text=True).stdout
                r = json.loads(out.strip().splitlines()[-1])
                print(f"    {mult:>3}× dataset: {r['n']:>7} obs, {r['obs_per_s']:,.0f} obs/s, "
                      f"peak RSS {r['peak_rss_mb']:.0f} MB")


if __name__ == "__main__":
    main()
