"""Engine benchmark: throughput per data kind, fast vs reference, cold start and peak RSS, in one
run (docs/runs.md, "Throughput").

1. cold start: a fresh process scores a small dataset with an empty kernel cache (compilation
   included), then again with the cache filled (a normal first run after the first one);
2. end to end per data kind (Parquet load → scoring → outputs written) through
   ``pipeline.score``, single process, serial backend, in a fresh process per kind (the heap
   of a ``score`` command, not this one's with every dataset generated), after one warm-up
   run that loads the kernels; twice: the process's first pass over the dataset (cold file,
   footer and allocator caches, as one command) and the same run again (the rate a long run
   settles at; the best of ``--again`` repeats, with their median): (a) ``dense``
   10 Hz 40-track clips, (b) ``irregular`` 20–50 Hz egomotion scored for three models (one
   predictions file each, one after the other), (c) ``reallog`` ~200 Hz egomotion (some
   stamps 1 µs apart), ~130 tracks of limited lifetime incl. single-observation tracks,
   (d) ``failures`` the demo's scenarios with the never-brakes baseline (about one observation
   in ten has a failure detail row), (e) ``av2`` the two real Argoverse 2 logs of
   ``../shared/realdata/av2`` through the adapter, repeated under new clip ids (only when the
   folder is there); every kind ``--clips`` clips;
   obs/s from wall time and from the process's CPU time (the two differ when other
   processes share the cores or the run waits for the disk), per stage;
3. fast / reference on the same observations of (a), per stage;
4. with ``--rss``: peak RSS of fresh end-to-end runs at 1× and 4× (a), of one clip with 16,000
   observations and 40 tracks, and of one clip with 5,000 tracks over 800 observations;
5. ``onegroup`` (with ``--kinds onegroup``, alone: only this): the canonical reader on the
   same ``--onegroup-clips`` clips (300: ~670k obstacle rows) stored as one row group per table
   and in 50k-row row groups: every clip read part by part as scoring reads them (fresh
   process per layout, alternating, best of five), the time ratio and peak RSS; then end to
   end.

    python benchmarks/bench_engines.py [--clips 40] [--duration-s 20] [--ref-clips 2] [--rss]
        [--again 3] [--kinds dense reallog onegroup] [--onegroup-clips 300]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))

import datasets as D  # noqa: E402
from memory import peak_rss_mb  # noqa: E402

from data_adapters import CanonicalDataset, Obstacles, write_dataset  # noqa: E402
from data_adapters.canonical import UNSCORED  # noqa: E402
from data_adapters.predictions import read_predictions  # noqa: E402
from navsim_lite.checks.protocol_lock import resolve_protocol  # noqa: E402
from navsim_lite.engines import get_engine  # noqa: E402
from navsim_lite.engines.fast.preload import warm_fast_engine  # noqa: E402
from navsim_lite.run.allocator import keep_freed_memory  # noqa: E402
from navsim_lite.run.files.parts import plan_parts  # noqa: E402
from navsim_lite.run.pipeline import DEFAULT_PART_OBS, score  # noqa: E402

STAGES = ("load clips", "box preparation", "rollout", "collision+TTC", "map terms",
          "comfort/EP/ADE", "rows",
          "metrics (NC, TTC, EP, C)", "ADE/FDE, rows")
LABELS = {"dense": "(a) dense 10 Hz, 40 tracks",
          "irregular": "(b) 20–50 Hz ego, 3 model files",
          "reallog": "(c) real-log density",
          "failures": "(d) demo scenarios, failures",
          "av2": "(e) real AV2 logs, repeated"}


def end_to_end(data: Path, preds, engine: str = "fast") -> dict:
    """Scoring runs in this process, one per predictions file (``preds``: a path or a list):
    wall and CPU seconds, per-stage timings (summed), peak RSS."""
    n, n_fail, wall, cpu, timings = 0, 0, 0.0, 0.0, {}
    for p in preds if isinstance(preds, list) else [preds]:
        with tempfile.TemporaryDirectory() as out:
            t, c = time.perf_counter(), time.process_time()
            res = score(p, data, out, engine=engine)
            wall += time.perf_counter() - t
            cpu += time.process_time() - c
            n_fail += pq.read_metadata(Path(out) / "failures.parquet").num_rows
        n += res.summary["n_observations"]
        for k, v in res.summary.get("timings_s", {}).items():
            if isinstance(v, dict):
                d = timings.setdefault(k, {})
                for kk, vv in v.items():
                    d[kk] = d.get(kk, 0.0) + vv
            elif isinstance(v, (int, float)):
                timings[k] = timings.get(k, 0.0) + v
    return {"n": n, "n_failures": n_fail, "wall_s": wall, "cpu_s": cpu, "obs_per_s": n / wall,
            "obs_per_cpu_s": n / cpu, "timings": timings, "peak_rss_mb": peak_rss_mb()}


def per_stage(engine_name: str, data: Path, preds_path: Path, n_clips: int):
    """Score the first ``n_clips`` clips with one engine, per stage (clips loaded first, given
    as one batch as the pipeline's parts do); a warm-up call on the first clip is not counted."""
    preds = read_predictions(preds_path)
    eng = get_engine(engine_name, resolve_protocol(preds, from_preds=True))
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


def _child(args: list[str], env: dict | None = None, prefix: bool = True) -> dict:
    out = subprocess.run([sys.executable, __file__, *(["--child"] if prefix else []), *args],
                         check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def cold_start(root: Path) -> None:
    """Fresh processes on a small dense dataset: empty kernel cache, then the filled cache."""
    data, preds = D.write_kind(root / "cold", "dense", 1, 5.0)
    cache = root / "numba-cache"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    print("cold start (fresh process, import + compile/load kernels + score "
          f"{len(read_predictions(preds[0]))} obs):")
    for what in ("empty kernel cache (first run after install)", "kernel cache filled"):
        t = time.perf_counter()
        r = _child([str(data), str(preds[0])], env)
        print(f"    {what:<46} {time.perf_counter() - t:6.2f} s process, "
              f"{r['wall_s']:6.2f} s in score()")


def _print_e2e(kind: str, e: dict, name: str = "") -> None:
    extra = f"  {e['n_failures']} failure rows" if kind == "failures" else ""
    label = f"{LABELS[kind]}, {name}" if name else LABELS[kind]
    if "median_obs_per_s" in e:
        extra += f"  (best of {e['repeats']}; median {e['median_obs_per_s']:,.0f} obs/s wall)"
    print(f"  {label:<38} {e['n']:>7} obs  {e['obs_per_s']:>8,.0f} obs/s wall  "
          f"{e['obs_per_cpu_s']:>8,.0f} obs/s CPU{extra}")
    tm = e["timings"]
    # the run's stages in the order they happen; the engine's inside "score"
    order = ["load_predictions_s", "read_clips_s", "self_detection_s", "tasks_s",
             "plausibility_s", "part_tables_s", "write_parts_s", "write_s"]
    parts = [(k.removesuffix("_s").replace("_", " "), tm.get(k)) for k in order]
    parts[-1] = ("write outputs", tm.get("write_s"))  # the Parquet outputs, inside assemble_s
    parts.append(("summary", (tm.get("assemble_s") or 0.0) - (tm.get("write_s") or 0.0)))
    parts[3:3] = [(k, v) for k, v in (tm.get("engine_stages_s") or {}).items()]
    known = sum(v for _, v in parts if v)
    parts.append(("other", e["wall_s"] - known))
    print("      " + ", ".join(f"{k} {1e6 * v / e['n']:.1f}" for k, v in parts if v)
          + "  (µs/obs, wall)")


def memory_probes(root: Path, args) -> None:
    print("\npeak RSS of a fresh end-to-end fast run (default part size):")
    data, preds = root / "dense" / "data", root / "dense" / "preds_never_brakes.parquet"
    probes = [("(a) 1×", data, preds)]
    d4, p4 = D.write_kind(root / "dense4", "dense", 4 * args.clips, args.duration_s)
    probes.append(("(a) 4×", d4, p4[0]))
    d, p = root / "long" / "data", root / "long" / "preds.parquet"
    write_dataset(d, [D.long_clip("long_00000", args.long_obs, 40)])
    D.write_straight(CanonicalDataset(d), p)
    probes.append((f"one clip, {args.long_obs:,} obs, 40 tracks", d, p))
    d, p = root / "many" / "data", root / "many" / "preds.parquet"
    write_dataset(d, [_many_tracks_clip(args.many_tracks, 800)])
    D.write_straight(CanonicalDataset(d), p)
    probes.append((f"one clip, {args.many_tracks:,} tracks, 800 obs", d, p))
    for name, d, p in probes:
        r = _child([str(d), str(p)])
        print(f"    {name:<34} {r['n']:>7} obs  {r['obs_per_s']:>8,.0f} obs/s  "
              f"peak RSS {r['peak_rss_mb']:,.0f} MB")


def _many_tracks_clip(n_tracks: int, n_obs: int):
    """One clip with ``n_tracks`` tracks, each observed for 3–10 s somewhere in the clip."""
    clip = D.long_clip("many_00000", n_obs, n_tracks, seed=3)
    o = clip.obstacles
    rng = np.random.default_rng(3)
    names, inv = np.unique(o.track_id.astype(str), return_inverse=True)
    dur = (n_obs + 40) / 10.0
    start = rng.uniform(-1.0, dur, size=len(names))
    life = rng.uniform(3.0, 10.0, size=len(names))
    tt = o.t_us * 1e-6
    keep = (tt >= start[inv]) & (tt <= start[inv] + life[inv])
    clip.obstacles = Obstacles(o.t_us[keep], o.track_id[keep], o.label_class[keep], o.x[keep],
                               o.y[keep], o.yaw[keep], o.length[keep], o.width[keep])
    return clip


def read_parts(data: Path, parts: list[list[str]]) -> dict:
    """Every clip of ``parts`` read as a scoring worker reads them (unscored columns left
    unread, one ``iter_clips`` per part, in order): wall and CPU seconds, peak RSS."""
    t, c = time.perf_counter(), time.process_time()
    ds = CanonicalDataset(data)
    ds.leave_unread(UNSCORED)
    n = sum(len(list(ds.iter_clips(clip_ids=p))) for p in parts)
    return {"n_clips": n, "wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - c,
            "peak_rss_mb": peak_rss_mb()}


def onegroup(root: Path, n_clips: int, repeats: int = 5) -> None:
    """Section 5: one row group per table against 50k-row row groups."""
    t = time.perf_counter()
    layouts, preds = D.write_onegroup(root / "onegroup", n_clips)
    ds = CanonicalDataset(next(iter(layouts.values())))
    rows = {n: sum(pq.read_metadata(f).num_rows for f in ds.files[n])
            for n in ("ego_poses", "obstacles")}
    p = read_predictions(preds)
    ids, counts = np.unique(p.clip_id.astype(str), return_counts=True)
    parts = [s.clip_ids for s in plan_parts(list(zip(ids.tolist(), counts.tolist())),
                                         DEFAULT_PART_OBS, root, "p")]
    plan = root / "onegroup" / "parts.json"
    plan.write_text(json.dumps(parts))
    print(f"\n(onegroup) {n_clips} clips, {rows['obstacles']:,} obstacle rows, "
          f"{rows['ego_poses']:,} egomotion rows, {len(parts)} parts of ~{DEFAULT_PART_OBS} "
          f"observations (written in {time.perf_counter() - t:.1f} s); every clip read part "
          f"by part, a fresh process per layout (best of {repeats}, alternating):")
    best: dict[str, dict] = {}
    for _ in range(repeats):
        for name, data in layouts.items():
            r = _child(["--read-child", str(data), str(plan)], prefix=False)
            b = best.setdefault(name, dict(r))
            for k in ("wall_s", "cpu_s"):
                b[k] = min(b[k], r[k])
            b["peak_rss_mb"] = max(b["peak_rss_mb"], r["peak_rss_mb"])
    for name, r in best.items():
        print(f"    {name:<22} {r['n_clips']} clips  {r['wall_s']:7.3f} s wall  "
              f"{r['cpu_s']:7.3f} s CPU  peak RSS {r['peak_rss_mb']:,.0f} MB")
    one, other = (best[n] for n in D.ONEGROUP_LAYOUTS)
    print(f"    one row group / 50k-row row groups = {one['wall_s'] / other['wall_s']:.2f}x "
          f"wall, {one['cpu_s'] / other['cpu_s']:.2f}x CPU")
    print("  end to end (load + score + write), a fresh process per layout:")
    for name, data in layouts.items():
        r = _child([str(data), str(preds)])
        print(f"    {name:<22} {r['n']:>7} obs  {r['obs_per_s']:>8,.0f} obs/s  read clips "
              f"{r['timings'].get('read_clips_s', 0.0):.3f} s  peak RSS "
              f"{r['peak_rss_mb']:,.0f} MB")


def fast_vs_reference(data: Path, preds: list[Path], ref_clips: int) -> None:
    """Both engines on the same observations of (a), per stage, and their ratio."""
    nf, tf, sf = per_stage("fast", data, preds[0], ref_clips)
    nr, tr, sr = per_stage("reference", data, preds[0], ref_clips)
    print(f"\nsame {nr} observations of (a) ({ref_clips} clips), per stage, obs/s:")
    print(f"    {'stage':<26}{'reference':>12}{'fast':>12}")

    def rate(d: dict, n: int, st: str) -> str:
        return f"{n / d[st]:,.0f}" if d.get(st) else "-"

    for st in STAGES:
        if st in sf or st in sr:
            print(f"    {st:<26}{rate(sr, nr, st):>12}{rate(sf, nf, st):>12}")
    print(f"    {'total (scoring)':<26}{nr / tr:>12,.0f}{nf / tf:>12,.0f}")
    print(f"fast / reference = {tr / tf:.0f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=40, help="clips per data kind")
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--ref-clips", type=int, default=2)
    ap.add_argument("--rss", action="store_true", help="peak RSS probes (fresh processes)")
    ap.add_argument("--again", type=int, default=3,
                    help="repeats of each kind after its first pass (the best is shown, with "
                         "the median: the machine's speed varies from run to run)")
    ap.add_argument("--kinds", nargs="+", metavar="KIND",
                    help="only these data kinds (dense irregular reallog failures av2 "
                         "onegroup); dense always runs (the fast / reference comparison uses "
                         "it), except for onegroup alone")
    ap.add_argument("--long-obs", type=int, default=16_000)
    ap.add_argument("--many-tracks", type=int, default=5_000)
    ap.add_argument("--onegroup-clips", type=int, default=300)
    ap.add_argument("--child", nargs=2, metavar=("DATA", "PREDS"), help=argparse.SUPPRESS)
    ap.add_argument("--read-child", nargs=2, metavar=("DATA", "PARTS"), help=argparse.SUPPRESS)
    ap.add_argument("--warm-child", nargs="+", metavar="PATH", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child or args.warm_child:  # a scoring process, as the CLI sets it up
        keep_freed_memory()
    if args.child:
        print(json.dumps(end_to_end(Path(args.child[0]), Path(args.child[1]))))
        return
    if args.read_child:
        parts = json.loads(Path(args.read_child[1]).read_text())
        print(json.dumps(read_parts(Path(args.read_child[0]), parts)))
        return
    if args.warm_child:  # WARM_DATA WARM_PREDS DATA PREDS...: a fresh process's two passes
        warm_fast_engine()
        end_to_end(Path(args.warm_child[0]), Path(args.warm_child[1]))
        data, preds = Path(args.warm_child[2]), [Path(x) for x in args.warm_child[3:]]
        first = end_to_end(data, preds)
        again = [end_to_end(data, preds) for _ in range(max(1, args.again))]
        best = min(again, key=lambda e: e["wall_s"])
        best["median_obs_per_s"] = float(np.median([e["obs_per_s"] for e in again]))
        best["repeats"] = len(again)
        print(json.dumps({"first": first, "again": best}))
        return

    import numba

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}, numba "
          f"{numba.__version__}; single process, serial backend")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        if args.kinds == ["onegroup"]:
            onegroup(root, args.onegroup_clips)
            return
        cold_start(root)
        built = {}
        t = time.perf_counter()
        kinds = [k for k in D.KINDS + D.real_kinds() if not args.kinds or k in args.kinds]
        if "dense" not in kinds:
            kinds.insert(0, "dense")  # the fast / reference comparison runs on it
        for kind in kinds:
            built[kind] = D.write_kind(root / kind, kind, args.clips, args.duration_s)
        os.sync()  # the datasets' write-back now, not during the first kinds' runs
        print(f"\ndatasets generated in {time.perf_counter() - t:.1f} s; {args.clips} clips × "
              f"{args.duration_s:.0f} s for (a)–(d)" + (
                  f"; (e) the two real Argoverse 2 logs (Argoverse 2, Argo AI; CC BY-NC-SA "
                  f"4.0) from {D.REALDATA / 'av2'}, {args.clips} clips of them"
                  if "av2" in kinds else "" if args.kinds and "av2" not in args.kinds
                  else f"; (e) skipped: the real Argoverse 2 logs are not in "
                  f"{D.REALDATA / 'av2'}"))
        print("\nend to end (load + score + write), per core, each kind in a fresh process with "
              "the kernels loaded:\n  first: the process's first pass over the dataset (cold "
              "caches, as one `score` command);\n  again: the same run repeated in that "
              "process (the rate a long run settles at)")
        warm = [str(root / "cold" / "data"), str(root / "cold" / "preds_never_brakes.parquet")]
        for kind in kinds:
            data, preds = built[kind]
            r = subprocess.run([sys.executable, __file__, "--warm-child", *warm, str(data),
                                *map(str, preds), "--again", str(args.again)], check=True,
                               capture_output=True, text=True)
            passes = json.loads(r.stdout.strip().splitlines()[-1])
            for name in ("first", "again"):
                _print_e2e(kind, passes[name], name)
        warm_fast_engine()  # every kernel loaded here too, for the per-stage comparison
        fast_vs_reference(*built["dense"], args.ref_clips)
        if args.rss:
            memory_probes(root, args)
        if not args.kinds or "onegroup" in args.kinds:
            onegroup(root, args.onegroup_clips)


if __name__ == "__main__":
    main()
