"""NAVSIM's LQR tracker (``navsim_lite.protocol.lqr``) against pure pursuit + PID on the same
observations, in one run, on one core (BLAS threads pinned to 1 before numpy loads).

Batched, as the fast engine calls them: ``simulate_lqr_batch`` (numpy) and the compiled
``simulate_batch`` kernel (after a warm-up call that compiles it), a window of ``--batch``
observations at a time; one observation at a time, as the reference engine calls them:
``simulate_lqr`` and ``rollout.simulate``. Prints obs/s of each and the ratios LQR / PP+PID.

    python benchmarks/bench_lqr.py [--obs 20000] [--batch 4096] [--single 400]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from data_adapters.canonical import VehicleGeometry  # noqa: E402
from metrics.config import ProtocolConfig  # noqa: E402
from navsim_lite.engines.fast.kernels.rollout import simulate_batch  # noqa: E402
from navsim_lite.protocol.lqr import simulate_lqr, simulate_lqr_batch  # noqa: E402
from navsim_lite.protocol.rollout import simulate  # noqa: E402


def plans(n: int, seed: int = 0):
    """Plausible waypoints: curved paths at 0–15 m/s with some acceleration and noise."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(0, 15, (n, 1))
    curv = rng.normal(0, 0.04, (n, 1))
    s = v * np.arange(1, 31) * 0.1 + 0.5 * rng.normal(0, 2, (n, 1)) * (np.arange(1, 31) * 0.1)**2
    s = np.maximum.accumulate(np.clip(s, 0, None), axis=1)
    speed = np.stack([np.sin(curv * s + 1e-12) / (curv + 1e-12),
                      (1 - np.cos(curv * s)) / (curv + 1e-12)], -1)
    speed += rng.normal(0, 0.05, speed.shape)
    sp = np.arange(1, 31) * 1.0
    path = np.stack([np.sin(curv * sp) / (curv + 1e-12), (1 - np.cos(curv * sp)) /
                     (curv + 1e-12)], -1)
    return path, speed, v[:, 0] + rng.normal(0, 0.5, n).clip(-v[:, 0], None)


def rate(fn, n: int) -> float:
    t = time.perf_counter()
    fn()
    return n / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--obs", type=int, default=20000)
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--single", type=int, default=400)
    args = ap.parse_args()
    path, speed, v0 = plans(args.obs)
    wb, lr = np.full(args.obs, 2.9), np.full(args.obs, 1.4)
    pp, lq = ProtocolConfig(), ProtocolConfig(tracker="navsim_lqr")
    simulate_batch(path[:8], speed[:8], v0[:8], wb[:8], lr[:8], pp)  # compile

    def batched(fn, cfg, *extra):
        def run():
            for lo in range(0, args.obs, args.batch):
                hi = lo + args.batch
                fn(*(a[lo:hi] for a in extra), speed[lo:hi], v0[lo:hi], wb[lo:hi],
                   lr[lo:hi], cfg)
        return run

    veh = VehicleGeometry(length=4.8, width=1.9, wheelbase=2.9, rear_axle_to_bbox_center=1.4)
    k = min(args.single, args.obs)

    def single(fn, cfg):
        def run():
            for i in range(k):
                fn(path[i], speed[i], float(v0[i]), veh, cfg)
        return run

    out = {
        "lqr_batched_obs_s": rate(batched(simulate_lqr_batch, lq), args.obs),
        "pp_pid_batched_obs_s": rate(batched(simulate_batch, pp, path), args.obs),
        "lqr_single_obs_s": rate(single(simulate_lqr, lq), k),
        "pp_pid_single_obs_s": rate(single(simulate, pp), k),
    }
    out["ratio_batched_lqr_over_pp_pid"] = out["lqr_batched_obs_s"] / out["pp_pid_batched_obs_s"]
    out["ratio_single_lqr_over_pp_pid"] = out["lqr_single_obs_s"] / out["pp_pid_single_obs_s"]
    print(json.dumps({k_: round(v_, 3) for k_, v_ in out.items()}, indent=1))


if __name__ == "__main__":
    main()
