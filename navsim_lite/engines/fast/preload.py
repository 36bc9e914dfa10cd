"""Importing this module loads the compiled kernels of scoring a part with the fast engine
(from numba's cache, or by compiling them) by scoring one tiny made-up clip.

The process backend names it in ``multiprocessing.set_forkserver_preload`` for fast-engine
runs (docs/runs.md): the fork server then loads the kernels once, and every worker forked from
it starts with them in memory instead of loading them itself on its first part (about 1.5 s
each). Nothing here depends on the run's settings: the kernels' types are the same for any
protocol configuration. A failure is reported as a warning on stderr and goes no further (the
workers then load the kernels themselves): a preload must never stop the fork server.
"""

from __future__ import annotations

import sys

import numpy as np


def warm_fast_engine() -> None:
    """Score a 12 s, 10 Hz straight-road clip with one car ahead and a map of its road (one
    drivable area, one lane), two observations (one following it, one running into it), with
    the default protocol, as a worker scores a part: self-detection removal, every kernel of
    the fast engine (the map terms' and the failure detail rows' too) and the plausibility
    checks run once."""
    from data_adapters.canonical import (
        Clip,
        ClipMap,
        EgoPoses,
        MapArea,
        MapLane,
        Obstacles,
        VehicleGeometry,
    )
    from metrics.config import DEFAULT
    from navsim_lite.checks import plausibility
    from navsim_lite.engines.fast.engine import FastEngine
    from navsim_lite.protocol.selfdetect import remove_self_detections

    n = 121
    t = np.arange(n, dtype=np.int64) * 100_000
    x = 0.5 * np.arange(n, dtype=np.float64)  # 5 m/s along +x
    z = np.zeros(n)
    ego = EgoPoses(t_us=t, x=x, y=z.copy(), yaw=z.copy())
    obst = Obstacles(t_us=t.copy(), track_id=np.array(["lead"] * n, dtype=object),
                     label_class=np.array(["car"] * n, dtype=object), x=x + 12.0,
                     y=z.copy(), yaw=z.copy(), length=np.full(n, 4.5), width=np.full(n, 1.9))
    road = ClipMap("warm-up", (MapArea("road", np.array([[-10.0, -6.0], [150.0, -6.0],
                                                           [150.0, 6.0], [-10.0, 6.0]])),),
                   (MapLane("lane", np.array([[-10.0, 0.0], [150.0, 0.0]]),
                            np.array([[-10.0, 3.0], [150.0, 3.0]]),
                            np.array([[-10.0, -3.0], [150.0, -3.0]])),))
    clip = Clip(clip_id="warm-up", source="preload", ego=ego, obstacles=obst,
                vehicle=VehicleGeometry(4.8, 1.9, 2.9, 1.4), label_t_min_us=0,
                label_t_max_us=int(t[-1]), map=road)
    cfg = DEFAULT
    t0 = np.array([1_000_000, 2_000_000], dtype=np.int64)
    i = np.arange(1, cfg.num_path + 1, dtype=np.float64) * cfg.path_spacing_m
    path = np.stack([np.broadcast_to(i, (2, cfg.num_path)), np.zeros((2, cfg.num_path))], -1)
    k = np.arange(1, cfg.num_speed + 1, dtype=np.float64) * 0.5 * cfg.speed_dt_s * 10.0
    k = np.stack([k, 3.0 * k])  # 5 m/s behind the car; 15 m/s: a collision and its detail row
    speed = np.stack([k, np.zeros((2, cfg.num_speed))], -1)
    clip, _ = remove_self_detections(clip, cfg)
    jobs = [(clip, t0, path, speed)]
    _, fails = FastEngine(cfg).score_clips(jobs, "warm-up")[0]
    assert len(fails) == 1
    plausibility.part_counts(jobs, cfg)


try:
    warm_fast_engine()
except Exception as exc:  # the workers load the kernels themselves instead
    print(f"navsim-lite: warning: preloading the kernels failed ({type(exc).__name__}: {exc}); "
          "each worker loads them on its first part", file=sys.stderr)
