"""Map-term benchmark (docs/performance.md, "Map terms"): DAC + DDC µs per observation on the
two real Argoverse 2 logs with their maps (``../shared/realdata/av2``; Argoverse 2, Argo AI,
CC BY-NC-SA 4.0), fast kernels against the reference in the same run.

Every observation of both logs at 10 Hz, for the expert, constant-velocity and never-brakes
baselines (the expert stays on the road; the others leave it on curves, where DAC stops at the
first outside corner). The rollouts are computed once; the timed part is the map step alone:
the kernels over the per-map index (built once per map, timed apart) and the reference's
``metrics.dac`` + ``metrics.ddc`` on a subsample.

    python benchmarks/bench_map_terms.py [--repeats 5] [--ref-obs 200]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from datasets import REALDATA  # noqa: E402

from metrics import DEFAULT, dac, ddc  # noqa: E402
from metrics.map_terms import ddc_window_steps  # noqa: E402
from metrics.types import Rollout  # noqa: E402
from navsim_lite.engines.fast.kernels import ego as ke  # noqa: E402
from navsim_lite.engines.fast.kernels import map_terms as km  # noqa: E402
from navsim_lite.engines.fast.kernels.rollout import simulate_batch  # noqa: E402
from navsim_lite.engines.fast.map_index import MapIndex  # noqa: E402
from navsim_lite.protocol.observations import observation_times  # noqa: E402
from navsim_lite.tools.baselines import predict_clip  # noqa: E402


def observations(clip, cfg):
    """Poses at t0 and rollouts of the three baselines at every 10 Hz observation."""
    t0s, _ = observation_times(clip, stride_us=100_000, horizon_us=cfg.num_speed * cfg.dt_us,
                               labels="ignore")
    parts = [predict_clip(clip, b, t0s, cfg) for b in ("expert", "constant_velocity",
                                                        "never_brakes")]
    t0 = np.concatenate([p[0] for p in parts])
    path = np.concatenate([p[1] for p in parts])
    speed = np.concatenate([p[2] for p in parts])
    e = clip.ego
    spd = np.asarray(e.speed if e.speed is not None else np.zeros(len(e)), dtype=np.float64)
    pose = np.zeros((len(t0), 4))
    code = np.zeros(len(t0), dtype=np.int64)
    lo, hi = np.zeros(len(t0), np.int64), np.full(len(t0), len(e), np.int64)
    ke.ego_at_t0(e.t_us, e.x, e.y, e.yaw, spd, lo, hi, t0, pose, code)
    v = clip.vehicle
    m = len(t0)
    roll = simulate_batch(path, speed, pose[:, 3], np.full(m, v.wheelbase),
                          np.full(m, v.rear_axle_to_bbox_center), cfg)
    return pose, roll, np.full(m, v.length), np.full(m, v.width)


def kernels(ix: MapIndex, pose, roll, length, width, cfg) -> km.MapResults:
    res = km.map_results(len(pose))
    obs = np.arange(len(pose), dtype=np.int64)
    km.dac(ix.arrays, obs, pose, roll.cg_x, roll.cg_y, roll.cos_yaw, roll.sin_yaw, length,
           width, res)
    km.ddc(ix.arrays, obs, pose, roll.cg_x, roll.cg_y, roll.cos_yaw, roll.sin_yaw,
           cfg.ddc_direction_tolerance_rad, ddc_window_steps(cfg), cfg.ddc_full_m,
           cfg.ddc_half_m, np.empty(cfg.num_speed), res)
    return res


def reference_us(clip, pose, roll, length, width, n: int, cfg) -> float:
    idx = np.linspace(0, len(pose) - 1, min(n, len(pose))).astype(int)
    t = time.perf_counter()
    for f in idx:
        r = Rollout(cfg.speed_dt_s, np.stack([roll.rear_x[f], roll.rear_y[f]], -1), roll.yaw[f],
                    np.stack([roll.cg_x[f], roll.cg_y[f]], -1), roll.v[f], roll.accel[f],
                    roll.steer[f], float(length[f]), float(width[f]))
        p0 = tuple(float(v) for v in pose[f, :3])
        dac(r, clip.map.areas, p0, cfg)
        ddc(r, clip.map.lanes, p0, cfg)
    return (time.perf_counter() - t) / len(idx) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ref-obs", type=int, default=200, help="reference observations per log")
    args = ap.parse_args()
    from data_adapters.av2 import AV2Dataset

    root = REALDATA / "av2"
    if not root.is_dir():
        sys.exit(f"the real Argoverse 2 logs are not in {root}")
    cfg = DEFAULT
    clips = list(AV2Dataset(root).iter_clips())
    MapIndex(clips[0].map)  # the index kernels loaded (compiled or from the cache)
    for clip in clips:
        m = clip.map
        t = time.perf_counter()
        ix = MapIndex(m)
        build_ms = (time.perf_counter() - t) * 1e3
        pose, roll, length, width = observations(clip, cfg)
        kernels(ix, pose, roll, length, width, cfg)  # compiled / loaded; the cells' answers kept
        best = np.inf
        for _ in range(args.repeats):
            t = time.perf_counter()
            res = kernels(ix, pose, roll, length, width, cfg)
            best = min(best, time.perf_counter() - t)
        fast = best / len(pose) * 1e6
        ref = reference_us(clip, pose, roll, length, width, args.ref_obs, cfg)
        n_out = int((res.dac_code == km.DAC_OUTSIDE).sum())
        print(f"{clip.clip_id[:8]}: map {len(m.areas)} areas, {len(m.lanes)} lanes (index "
              f"{build_ms:.1f} ms); {len(pose)} observations ({n_out} DAC = 0): DAC + DDC "
              f"{fast:.2f} µs/obs fast (best of {args.repeats}), {ref:.0f} µs/obs reference, "
              f"ratio {ref / fast:.0f}×")


if __name__ == "__main__":
    main()
