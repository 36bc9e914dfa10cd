"""Baseline planners that write ``preds.parquet``: explainable reference numbers.

- ``expert``: replays the recorded future (speed waypoints time-aligned, path resampled along the
  recorded path) — should score at the ceiling.
- ``constant_velocity``: straight ahead at the recorded t0 speed.
- ``never_brakes``: the recorded path, driven at a speed that never decreases below the highest
  recorded speed so far.
- ``straight``: the expert's speed profile laid on the straight line of the t0 heading: speed
  waypoint k lies at the expert's recorded distance along its route at k·Δ, straight ahead; the
  path is straight ahead as well. It ignores the road's curve, so on a curved road it leaves
  the lane (what the map terms catch, docs/protocol.md).
"""

from __future__ import annotations

import os

import numpy as np

from data_adapters.canonical import Clip
from data_adapters.predictions import write_predictions
from metrics.config import DEFAULT, ProtocolConfig
from metrics.geometry import polyline_arclength
from navsim_lite.protocol.observations import observation_times
from navsim_lite.protocol.scene import ObservationSkipped, ego_future, sample_speeds

BASELINES = ("expert", "constant_velocity", "never_brakes", "straight")


def _resample(poly: np.ndarray, s_query: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``s_query`` along a polyline, extended straight past its end."""
    s = polyline_arclength(poly)
    keep = np.concatenate([[True], np.diff(s) > 0])
    poly, s = poly[keep], s[keep]
    if len(poly) < 2:
        return np.stack([s_query, np.zeros_like(s_query)], axis=-1)
    d = poly[-1] - poly[-2]
    d = d / np.hypot(*d)
    out = np.stack([np.interp(s_query, s, poly[:, 0]), np.interp(s_query, s, poly[:, 1])], -1)
    beyond = s_query > s[-1]
    out[beyond] = poly[-1] + (s_query[beyond] - s[-1])[:, None] * d
    return out


def _expert_distance(expert_xy: np.ndarray) -> np.ndarray:
    """Distance (m) the expert has driven along its route at t0 and at each speed waypoint
    (n + 1 values, the first 0): the arc length of the ego-frame polyline origin → waypoints."""
    return polyline_arclength(np.concatenate([np.zeros((1, 2)), expert_xy]))


def predict_clip(clip: Clip, name: str, t0s: np.ndarray,
                 config: ProtocolConfig = DEFAULT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t0_us, path (n, Np, 2), speed (n, Ns, 2)) for the observations the baseline can make."""
    speeds = sample_speeds(clip.ego)
    s_path = config.path_spacing_m * np.arange(1, config.num_path + 1)
    times = config.speed_dt_s * np.arange(1, config.num_speed + 1)
    out_t, out_p, out_s = [], [], []
    for t0 in t0s:
        try:
            scene = ego_future(clip.ego, int(t0), speeds, config)
        except ObservationSkipped:
            continue
        if scene.expert_speed_xy is None:
            continue
        poly = scene.path_polyline_xy
        path = _resample(poly, s_path)
        if name == "expert":
            speed = scene.expert_speed_xy
        elif name == "constant_velocity":
            v = scene.speed0
            speed = np.stack([v * times, np.zeros_like(times)], axis=-1)
            path = np.stack([s_path, np.zeros_like(s_path)], axis=-1)
        elif name == "never_brakes":
            v_exp = np.diff(_expert_distance(scene.expert_speed_xy)) / config.speed_dt_s
            v = np.maximum.accumulate(np.maximum(v_exp, scene.speed0))
            s_t = np.cumsum(v * config.speed_dt_s)
            speed = _resample(poly, s_t)
        elif name == "straight":
            s_t = _expert_distance(scene.expert_speed_xy)[1:]
            speed = np.stack([s_t, np.zeros_like(s_t)], axis=-1)
            path = np.stack([s_path, np.zeros_like(s_path)], axis=-1)
        else:
            raise ValueError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}")
        out_t.append(int(t0))
        out_p.append(path)
        out_s.append(speed)
    if not out_t:
        return np.zeros(0, dtype=np.int64), np.zeros((0, config.num_path, 2)), \
            np.zeros((0, config.num_speed, 2))
    return np.array(out_t, dtype=np.int64), np.stack(out_p), np.stack(out_s)


def write_baseline(dataset, name: str, out_path: str | os.PathLike, stride_s: float = 0.5,
                   config: ProtocolConfig = DEFAULT, *, t0_by_clip: dict | None = None,
                   reasons: dict[str, int] | None = None, **observation_options) -> int:
    """Run a baseline over every clip of an opened dataset; returns the number of rows.

    Observation times: ``t0_by_clip`` ({clip_id: t0_us array}, e.g. a list written by
    ``navsim-lite observations``) when given, else :func:`observation_times` on a
    ``stride_s`` grid with ``observation_options`` (the defaults of ``observations``); ``reasons``,
    when given, counts why clips gave no observation."""
    cids, ts, ps, ss = [], [], [], []
    wanted = None if t0_by_clip is None else sorted(t0_by_clip)
    for clip in dataset.iter_clips(clip_ids=wanted):
        if t0_by_clip is not None:
            t0s = np.asarray(t0_by_clip[clip.clip_id], dtype=np.int64)
        else:
            t0s, why = observation_times(clip, stride_us=int(round(stride_s * 1e6)),
                                         horizon_us=config.num_speed * config.dt_us,
                                         **observation_options)
            if why is not None and reasons is not None:
                reasons[why] = reasons.get(why, 0) + 1
        t, p, s = predict_clip(clip, name, t0s, config)
        cids += [clip.clip_id] * len(t)
        ts.append(t)
        ps.append(p)
        ss.append(s)
    t0 = np.concatenate(ts) if ts else np.zeros(0, np.int64)
    if t0.size == 0:
        return 0
    write_predictions(out_path, cids, t0, np.concatenate(ps), np.concatenate(ss), model=name,
                      speed_dt_s=config.speed_dt_s, path_spacing_m=config.path_spacing_m)
    return len(t0)
