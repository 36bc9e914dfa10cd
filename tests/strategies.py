"""Hypothesis strategies for whole clips with the structure of real logs, for the engine
property test (tests/test_engines_properties.py).

A clip is drawn as a :class:`ClipSpec` of small integer choices (indices into the tables
below), and :func:`build` turns it into a canonical :class:`Clip`, the observation times and
the predictions. Shrinking therefore works on the choices: a failure reduces to a few tracks
with the simplest rate, placement and motion that still fail, and the printed spec reads like a
description of the clip.

Structures covered: single-observation tracks anywhere in the track order; tracks that start
after t0 or end before t0 + H; zero tracks and, by replication, up to 500; 10 Hz labels, 2 Hz
keyframes with timing jitter, irregular stamps (some 1 µs apart), missing observations; recorded
obstacle velocities, with nulls; egomotion at 5–200 Hz, irregular 20–50 Hz and with stamps
1 µs apart; clip clocks far from zero (1.7e15 µs, negative); world coordinates far from the
origin; tracks behind the ego; partial or absent label coverage; a missing vehicle; plans that
exercise the pure-pursuit fallbacks, stops, and extreme finite waypoints (±99,999 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from data_adapters import Clip, EgoPoses, Obstacles, VehicleGeometry
from metrics import DEFAULT

# Profiles: the quick one runs in the normal suite (deterministic, no example database), the
# long one behind the ``slow`` marker.
settings.register_profile(
    "navsim-quick", max_examples=80, derandomize=True, database=None, deadline=None,
    print_blob=True, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile(
    "navsim-long", max_examples=400, deadline=None, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
QUICK = settings.get_profile("navsim-quick")
LONG = settings.get_profile("navsim-long")

DURATION_US = 6_000_000  # every clip: 6 s of egomotion from its clock origin
CLOCKS = (0, 1_700_000_000_000_000, -86_400_000_000, -1_700_000_000_123_457)  # µs
WORLD = ((0.0, 0.0), (452_871.25, 5_411_020.5), (-3.0e6, 1.0e5))  # metres (UTM-like)
# Egomotion sample intervals (µs), cycled: 10, 5, 20, 50, 200 Hz, irregular 20–50 Hz, bursts
# with stamps 1 µs apart.
EGO_RATES = ((100_000,), (200_000,), (50_000,), (20_000,), (5_000,),
             (20_000, 47_000, 33_000, 50_000, 21_000, 38_000), (1, 99_999, 1, 49_999, 50_000))
# (speed m/s, curvature 1/m, stop time s or None)
EGO_MOTIONS = ((10.0, 0.0, None), (8.0, 0.03, None), (0.0, 0.0, None), (12.0, -0.05, None),
               (6.0, 0.0, 2.0))
EGO_YAW = (0.0, 1.2, -2.9, np.pi - 1e-3)
VEHICLES = (VehicleGeometry(4.0, 2.0, 2.8, 1.5), VehicleGeometry(5.2, 1.9, 3.1, 1.3), None)
COVERAGE = ("full", "until 3.2 s", "from 1 s", "none")
CONFIGS = (DEFAULT, DEFAULT.replace(max_track_gap_s=0.5),
           DEFAULT.replace(speed_dt_s=0.25, num_speed=12, num_path=25, path_spacing_m=1.5),
           DEFAULT.replace(ep_start="origin", max_accel_mps2=3.0, max_decel_mps2=6.0,
                           max_steer_rad=0.5))

# Tracks: stamp pattern (µs intervals, cycled), placement relative to the ego at the anchor
# time, motion.
TRACK_RATES = ((100_000,), (500_000,), (1, 170_000, 33_000, 400_000, 700_000))
TRACK_JITTER = (0, -50_000, 30_000, -20_000, 50_000)  # µs, added per observation (cycled)
ALONG = (8.0, 0.0, 20.0, -12.0, 35.0, 4.0, -6.0)  # metres ahead of the ego rear axle
SIDE = (0.0, 2.2, -3.5, 1.0, 6.0)  # metres to the left
HEADING = (0.0, np.pi, 0.5 * np.pi, 0.15, -2.0)  # relative to the ego heading at the anchor
SPEED = (0.0, 8.0, 1.0, 0.004, 15.0)  # m/s; 0.004: just under the stopped threshold
LABEL_JITTER = (0.0, 0.002)  # metres, alternating sign per observation
SIZES = ((4.5, 1.9), (0.5, 0.5), (12.0, 2.6), (2.0, 1.0))
CLASSES = ("car", "truck", "pedestrian", "cone")
VELOCITY = ("none", "recorded", "recorded with nulls")
# Plans (ego frame): (kind, speed m/s, curvature 1/m)
PLANS = (("straight", 10.0, 0.0), ("curve", 8.0, 0.04), ("stop", 0.0, 0.0),
         ("behind", 10.0, 0.0), ("neither", 0.0, 0.0), ("extreme", 0.0, 0.0),
         ("straight", 20.0, -0.02))


@dataclass(frozen=True)
class TrackSpec:
    rate: int  # TRACK_RATES
    start: int  # first stamp: start × 0.25 s after the clip origin (≥ 24: past the egomotion)
    count: int  # observations before drops (1 = a single observation)
    jitter: tuple[int, ...]  # TRACK_JITTER indices, cycled over the observations
    drop: tuple[int, ...]  # observation indices that are missing
    anchor: int  # placed relative to the ego at observation anchor // 2 (cycled), + 0.5 s if odd
    along: int
    side: int
    heading: int
    speed: int
    label_jitter: int
    size: int
    cls: int
    velocity: int
    nulls: tuple[int, ...]  # observation indices whose recorded velocity is null


@dataclass(frozen=True)
class ClipSpec:
    clock: int
    world: int
    ego_rate: int
    ego_motion: int
    ego_yaw: int
    ego_speed: int  # 0: positions only, 1: `speed` column, 2: vx, vy
    vehicle: int
    coverage: int
    config: int
    tracks: tuple[TrackSpec, ...]
    copies: int  # the tracks are replicated this many times (shifted), up to 500 in all
    obs: tuple[tuple[int, int], ...]  # (t0 step of 0.25 s from the origin, -1: before; plan)


def _i(options, *weights: int) -> st.SearchStrategy[int]:
    """An index into ``options``; optional integer weights (default: equal). Shrinks to 0."""
    w = weights or (1,) * len(options)
    return st.sampled_from([i for i, k in enumerate(w) for _ in range(k)])


def track_specs() -> st.SearchStrategy[TrackSpec]:
    return st.builds(
        TrackSpec, rate=_i(TRACK_RATES, 3, 2, 1),
        start=st.one_of(st.integers(0, 4), st.integers(0, 26)),
        count=st.integers(1, 60), jitter=st.lists(_i(TRACK_JITTER), max_size=4).map(tuple),
        drop=st.lists(st.integers(0, 59), max_size=4).map(tuple),
        anchor=_i(range(8), 4, 1, 2, 1, 1, 1, 1, 1), along=_i(ALONG, 3, 1, 2, 1, 1, 2, 1),
        side=_i(SIDE, 4, 2, 1, 2, 1), heading=_i(HEADING),
        speed=_i(SPEED, 3, 2, 1, 1, 1), label_jitter=_i(LABEL_JITTER), size=_i(SIZES),
        cls=_i(CLASSES), velocity=_i(VELOCITY),
        nulls=st.lists(st.integers(0, 59), max_size=3).map(tuple))


def clip_specs(max_tracks: int = 6, copies=(1,), max_obs: int = 5) -> st.SearchStrategy[ClipSpec]:
    step = st.one_of(st.integers(0, 8), st.integers(-1, 23))  # mostly t0 + H + 0.9 s inside
    obs = st.tuples(step, _i(PLANS, 4, 2, 1, 1, 1, 1, 2))
    return st.builds(
        ClipSpec, clock=_i(CLOCKS), world=_i(WORLD), ego_rate=_i(EGO_RATES),
        ego_motion=_i(EGO_MOTIONS, 3, 2, 1, 2, 2), ego_yaw=_i(EGO_YAW),
        ego_speed=st.integers(0, 2), vehicle=_i(VEHICLES, 6, 3, 1),
        coverage=_i(COVERAGE, 6, 2, 1, 1), config=_i(CONFIGS, 6, 2, 2, 1),
        tracks=st.lists(track_specs(), max_size=max_tracks).map(tuple),
        copies=st.sampled_from(copies),
        obs=st.lists(obs, min_size=1, max_size=max_obs, unique_by=lambda o: o[0]).map(tuple))


# Building ------------------------------------------------------------------------------------
def _stamps(intervals, n: int) -> np.ndarray:
    steps = np.resize(np.asarray(intervals, dtype=np.int64), max(n - 1, 0))
    return np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)


def _ego(spec: ClipSpec) -> EgoPoses:
    rate = EGO_RATES[spec.ego_rate]
    n = int(DURATION_US // (sum(rate) / len(rate))) + 2
    rel = _stamps(rate, n)
    rel = rel[rel <= DURATION_US]
    t = rel * 1e-6
    v, kappa, stop = EGO_MOTIONS[spec.ego_motion]
    s = v * (t if stop is None else np.minimum(t, stop))
    yaw0 = EGO_YAW[spec.ego_yaw]
    yaw = yaw0 + kappa * s
    if kappa == 0.0:
        dx, dy = s * np.cos(yaw0), s * np.sin(yaw0)
    else:
        dx, dy = (np.sin(yaw) - np.sin(yaw0)) / kappa, (np.cos(yaw0) - np.cos(yaw)) / kappa
    x0, y0 = WORLD[spec.world]
    speed = np.where(t <= (np.inf if stop is None else stop), v, 0.0)
    ego = EgoPoses(CLOCKS[spec.clock] + rel, x0 + dx, y0 + dy, np.angle(np.exp(1j * yaw)))
    if spec.ego_speed == 1:
        ego.speed = speed
    elif spec.ego_speed == 2:
        ego.vx, ego.vy = speed * np.cos(yaw), speed * np.sin(yaw)
    return ego


def _track_rows(tr: TrackSpec, ego: EgoPoses, origin: int, t0: np.ndarray,
                shift: float) -> dict:
    rel = 250_000 * tr.start + _stamps(TRACK_RATES[tr.rate], tr.count)
    if tr.jitter:
        rel = rel + np.resize([TRACK_JITTER[j] for j in tr.jitter], len(rel))
    keep = np.ones(len(rel), dtype=bool)
    keep[[d for d in tr.drop if d < len(rel)]] = False
    rel, idx = rel[keep], np.flatnonzero(keep)
    rel, first = np.unique(rel, return_index=True)  # jitter may reorder or merge stamps
    idx = idx[first]
    ta = int(t0[(tr.anchor // 2) % len(t0)]) + 500_000 * (tr.anchor % 2)
    k = min(int(np.searchsorted(ego.t_us, ta)), len(ego) - 1)
    yaw_e = float(ego.yaw[k])
    fwd, left = np.array([np.cos(yaw_e), np.sin(yaw_e)]), np.array([-np.sin(yaw_e), np.cos(yaw_e)])
    c0 = np.array([ego.x[k], ego.y[k]]) + (ALONG[tr.along] + shift) * fwd + SIDE[tr.side] * left
    hdg = yaw_e + HEADING[tr.heading]
    vel = SPEED[tr.speed] * np.array([np.cos(hdg), np.sin(hdg)])
    dt = (origin + rel - int(ego.t_us[k])) * 1e-6
    pos = c0[None, :] + dt[:, None] * vel[None, :]
    pos[:, 0] += LABEL_JITTER[tr.label_jitter] * (-1.0) ** idx
    n = len(rel)
    vx, vy = np.full(n, vel[0]), np.full(n, vel[1])
    if VELOCITY[tr.velocity] == "none":
        vx[:], vy[:] = np.nan, np.nan
    elif VELOCITY[tr.velocity] == "recorded with nulls":
        for j in tr.nulls:
            hit = idx == j
            vx[hit] = np.nan
            vy[hit if j % 2 else np.zeros(n, dtype=bool)] = np.nan
    length, width = SIZES[tr.size]
    return {"t": origin + rel, "x": pos[:, 0], "y": pos[:, 1],
            "yaw": np.full(n, np.angle(np.exp(1j * hdg))), "l": np.full(n, length),
            "w": np.full(n, width), "vx": vx, "vy": vy, "cls": [CLASSES[tr.cls]] * n}


def _obstacles(spec: ClipSpec, ego: EgoPoses, t0: np.ndarray) -> Obstacles:
    origin = CLOCKS[spec.clock]
    parts, ids = [], []
    n_copies = spec.copies if spec.tracks else 1
    total = 0
    for c in range(n_copies):
        for j, tr in enumerate(spec.tracks):
            if total >= 500:
                break
            rows = _track_rows(tr, ego, origin, t0, shift=7.0 * c)
            parts.append(rows)
            ids += [f"t{j:02d}c{c:03d}"] * len(rows["t"])  # sorts by spec order, then copy
            total += 1
    if not parts:
        return Obstacles.empty()
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "cls"}
    cls = np.array(sum((p["cls"] for p in parts), []), dtype=object)
    order = np.argsort(cat["t"], kind="stable")
    return Obstacles(cat["t"][order], np.array(ids, dtype=object)[order], cls[order],
                     cat["x"][order], cat["y"][order], cat["yaw"][order], cat["l"][order],
                     cat["w"][order], vx=cat["vx"][order], vy=cat["vy"][order])


def _plan(kind: str, v: float, kappa: float, ns: int, np_: int, dt: float):
    """(path (Np, 2), speed (Ns, 2)) in the ego frame."""
    def arc(s):
        if kappa == 0.0:
            return np.stack([s, np.zeros_like(s)], -1)
        return np.stack([np.sin(kappa * s) / kappa, (1 - np.cos(kappa * s)) / kappa], -1)

    speed = arc(v * dt * np.arange(1, ns + 1))
    path = arc(np.arange(1, np_ + 1, dtype=float))
    if kind == "behind":  # no usable path point: pure pursuit falls back to the speed waypoints
        path = -path
    elif kind == "neither":
        path, speed = -path, np.zeros((ns, 2))
    elif kind == "extreme":  # finite, just inside the 1e5 m bound
        k = np.arange(ns)
        speed = np.stack([np.full(ns, 99_999.0), np.where(k % 2, 99_999.0, -99_999.0)], -1)
        path = np.stack([np.linspace(-99_999.0, 99_999.0, np_), np.full(np_, -99_999.0)], -1)
    return path, speed


def build(spec: ClipSpec):
    """(clip, t0_us, path (n, Np, 2), speed (n, Ns, 2), config) of a spec."""
    cfg = CONFIGS[spec.config]
    ego = _ego(spec)
    origin = CLOCKS[spec.clock]
    lo, hi = origin, origin + DURATION_US
    cov = COVERAGE[spec.coverage]
    if cov == "until 3.2 s":
        hi = origin + 3_200_000
    elif cov == "from 1 s":
        lo = origin + 1_000_000
    labels = (None, None) if cov == "none" else (lo, hi)
    obs = sorted(spec.obs)
    t0 = np.array([origin - 30_000 if s < 0 else origin + 250_000 * s + 13_000 * (s % 3)
                   for s, _ in obs], dtype=np.int64)
    clip = Clip("gen", "hypothesis", ego, _obstacles(spec, ego, t0), VEHICLES[spec.vehicle],
                *labels)
    plans = [_plan(*PLANS[p], cfg.num_speed, cfg.num_path, cfg.speed_dt_s) for _, p in obs]
    path = np.stack([p for p, _ in plans])
    speed = np.stack([s for _, s in plans])
    return clip, t0, path, speed, cfg
