"""Seeded synthetic scenarios written as canonical clips (for tests, the demo and benchmarks).

Each scenario is built in a local road frame (lane along +x, left lane at y = +3.5 m) and then
placed in the clip's world frame by a seeded rigid transform, so every test also exercises the
world → ego transforms. Clips are sampled at 10 Hz from t = −1 s (history) to ``duration_s``.

With ``with_map`` a scenario clip carries its road as a map (``Clip.map``, docs/protocol.md, map
terms): three 3.5 m lanes along the ego's path (the ego's, the left one, the right one where
parked cars stand), their union as the drivable area, from 30 m behind the ego's first pose to
60 m beyond its last. The lanes run in the ego's direction, except the left lane of
``oncoming``. The demo's dataset has it; without it a clip has no map (the default, so a
dataset written before the map terms is written the same).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from data_adapters.canonical import (
    Clip,
    ClipMap,
    EgoPoses,
    MapArea,
    MapLane,
    Obstacles,
    VehicleGeometry,
    write_dataset,
)

SCENARIOS = (
    "straight", "curve", "stopped_lead", "braking_lead", "cut_in", "crossing_pedestrian",
    "parked_cars", "approach_from_behind", "oncoming", "no_labels", "no_vehicle",
)
EGO = VehicleGeometry(length=4.8, width=1.9, wheelbase=2.9, rear_axle_to_bbox_center=1.4,
                      height=1.6)
DT_US = 100_000
_FINE = 0.001  # s, integration step of the generator
LANE_WIDTH = 3.5  # m; lane centres at y = −3.5, 0, +3.5 of the road frame
MAP_BEHIND, MAP_AHEAD = 30.0, 60.0  # m of road before the ego's first and after its last pose
AREA_PIECE, LANE_PIECE = 50.0, 25.0  # m: drivable-area polygons and lane segments, along the road
ARC_STEP = 2.0  # m between vertices along a curve (chord sag ≤ 1 cm at the 60 m radius)


def _ramp(t, t0, t1, v0, v1):
    w = np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return v0 + (v1 - v0) * w


def _brake(t, t_start, v0, decel):
    return np.maximum(0.0, v0 - decel * np.maximum(0.0, t - t_start))


@dataclass
class _Track:
    tid: str
    cls: str
    length: float
    width: float
    fn: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]  # t -> x, y, yaw
    t_from: float = -np.inf
    t_to: float = np.inf
    offset_us: int = 0  # staggered sampling
    gap: tuple[float, float] | None = None  # no observations in (a, b)


def _integrate(speed_fn, curvature: float, t: np.ndarray):
    """Ego rear-axle trajectory in the road frame for a speed profile and constant curvature."""
    tf = np.arange(t[0], t[-1] + _FINE / 2, _FINE)
    v = speed_fn(tf)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * _FINE)])
    s -= np.interp(0.0, tf, s)  # s = 0 at t = 0
    if curvature == 0.0:
        x, y, yaw = s, np.zeros_like(s), np.zeros_like(s)
    else:
        r = 1.0 / curvature
        yaw = s * curvature
        x, y = r * np.sin(yaw), r * (1.0 - np.cos(yaw))
    pick = lambda a: np.interp(t, tf, a)  # noqa: E731
    return pick(x), pick(y), pick(yaw), pick(v)


def _lane_track(tid, cls, x_fn, y_fn, yaw=0.0, length=4.5, width=1.9, **kw) -> _Track:
    def fn(t):
        x, y = x_fn(t), y_fn(t)
        return x, y, np.full_like(x, yaw)
    return _Track(tid, cls, length, width, fn, **kw)


def _const(v):
    return lambda t: np.full_like(np.asarray(t, dtype=float), v)


def _pos_from_speed(x0, speed_fn):
    def fn(t):
        t = np.asarray(t, dtype=float)
        tf = np.arange(-2.0, max(float(np.max(t)), 0.0) + 0.01, 0.001)
        v = speed_fn(tf)
        s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.001)])
        s -= np.interp(0.0, tf, s)
        return x0 + np.interp(t, tf, s)
    return fn


def _scenario(name: str, rng: np.random.Generator):
    """(speed_fn, curvature, tracks) in the road frame."""
    tracks: list[_Track] = []
    curv = 0.0
    if name in ("straight", "no_labels", "no_vehicle"):
        speed = _const(10.0 + rng.uniform(-1, 1))
        tracks.append(_lane_track("far_car", "car", _pos_from_speed(80.0, _const(10.0)),
                                  _const(3.5), offset_us=30_000))
    elif name == "curve":
        speed = _const(8.0)
        curv = 1.0 / 60.0
        tracks.append(_lane_track("sign", "unknown", _const(-30.0), _const(-6.0),
                                  length=0.5, width=0.5))
    elif name == "stopped_lead":
        v0, a = 10.0, 3.0
        # stop with the rear axle at x = 52; the stopped car's centre is at x = 60
        t_brake = (52.0 - v0**2 / (2 * a)) / v0
        speed = lambda t: _brake(t, t_brake, v0, a)  # noqa: E731
        tracks.append(_lane_track("stopped_car", "car", _const(60.0), _const(0.0)))
    elif name == "braking_lead":
        speed = lambda t: _brake(t, 3.5, 10.0, 4.0)  # noqa: E731
        tracks.append(_lane_track("lead", "car", _pos_from_speed(25.0, lambda t: _brake(
            t, 3.0, 10.0, 4.0)), _const(0.0), offset_us=50_000))
    elif name == "cut_in":
        speed = lambda t: _ramp(t, 2.0, 4.0, 12.0, 9.5)  # noqa: E731
        tracks.append(_lane_track("cutter", "car", _pos_from_speed(20.0, _const(10.0)),
                                  lambda t: _ramp(t, 2.0, 5.0, 3.5, 0.0)))
    elif name == "crossing_pedestrian":
        v0, a = 8.0, 2.5
        t_brake = (44.0 - v0**2 / (2 * a)) / v0
        speed = lambda t: _brake(t, t_brake, v0, a)  # noqa: E731
        tracks.append(_lane_track("ped", "pedestrian", _const(50.0),
                                  lambda t: -8.0 + 1.4 * np.maximum(0.0, t - 2.0),
                                  yaw=np.pi / 2, length=0.6, width=0.6, t_from=-0.5))
    elif name == "parked_cars":
        speed = _const(9.0)
        for k, x in enumerate(np.arange(15.0, 130.0, 12.0)):
            tracks.append(_lane_track(f"parked_{k}", "car", _const(float(x)), _const(-3.0)))
        tracks.append(_lane_track("parked_gap", "truck", _const(140.0), _const(-3.2),
                                  length=8.0, width=2.5, gap=(2.0, 3.0)))
    elif name == "approach_from_behind":
        speed = _const(8.0)
        tracks.append(_lane_track("follower", "car", _pos_from_speed(-20.0, _const(14.0)),
                                  lambda t: _ramp(t, 1.5, 3.5, 0.0, 3.5)))
    elif name == "oncoming":
        speed = _const(10.0)
        for k, x0 in enumerate((40.0, 90.0, 140.0)):
            tracks.append(_lane_track(f"oncoming_{k}", "car", _pos_from_speed(x0, _const(-12.0)),
                                      _const(3.6), yaw=np.pi))
        tracks.append(_lane_track("cyclist", "cyclist", _pos_from_speed(30.0, _const(5.0)),
                                  _const(-2.2), length=1.8, width=0.7))
    else:
        raise ValueError(f"unknown scenario {name!r}; choose from {', '.join(SCENARIOS)}")
    return speed, curv, tracks


def _placement(rng: np.random.Generator):
    """Seeded rigid placement of the road frame in the world: (place(x, y, yaw), θ)."""
    th = rng.uniform(-np.pi, np.pi)
    ox, oy = rng.uniform(-500, 500, size=2)
    c, s = np.cos(th), np.sin(th)

    def place(x, y, yaw):
        return ox + c * x - s * y, oy + s * x + c * y, np.angle(np.exp(1j * (yaw + th)))

    return place, th


def _record(tracks: list[_Track], t_us: np.ndarray, place) -> Obstacles:
    """Sample every track at the clip's 10 Hz times (plus its stagger), in the world frame."""
    cols: dict[str, list] = {k: [] for k in ("t", "tid", "cls", "x", "y", "yaw", "l", "w")}
    for tr in tracks:
        tt_us = t_us + tr.offset_us
        tt = tt_us * 1e-6
        keep = (tt >= tr.t_from) & (tt <= tr.t_to) & (tt_us <= t_us[-1])
        if tr.gap is not None:
            keep &= ~((tt > tr.gap[0]) & (tt < tr.gap[1]))
        x, y, yaw = place(*tr.fn(tt[keep]))
        n = int(keep.sum())
        cols["t"].append(tt_us[keep])
        cols["tid"] += [tr.tid] * n
        cols["cls"] += [tr.cls] * n
        for key, val in (("x", x), ("y", y), ("yaw", yaw), ("l", np.full(n, tr.length)),
                         ("w", np.full(n, tr.width))):
            cols[key].append(val)
    if not tracks:
        return Obstacles.empty()
    return Obstacles(
        t_us=np.concatenate(cols["t"]), track_id=np.array(cols["tid"], dtype=object),
        label_class=np.array(cols["cls"], dtype=object), x=np.concatenate(cols["x"]),
        y=np.concatenate(cols["y"]), yaw=np.concatenate(cols["yaw"]),
        length=np.concatenate(cols["l"]), width=np.concatenate(cols["w"]))


def _scene(name: str, seed: int):
    """A scenario's road-frame content and its seeded placement in the world: (speed_fn,
    curvature, tracks, place, θ)."""
    rng = np.random.default_rng(seed)
    speed_fn, curv, tracks = _scenario(name, rng)
    place, th = _placement(rng)
    return speed_fn, curv, tracks, place, th


def scenario_road(name: str, seed: int = 0):
    """The static road of :func:`make_clip`'s clip (world frame), for the rendered front
    camera: the lane the ego drives, along the scenario's constant curvature."""
    from data_adapters.camera.render import Road

    _, curv, _, place, _ = _scene(name, seed)
    ox, oy, oth = place(0.0, 0.0, 0.0)
    return Road.arc(float(ox), float(oy), float(oth), curv)


def _road_points(s: np.ndarray, d: float, curvature: float) -> tuple[np.ndarray, np.ndarray]:
    """Road-frame points at arc length ``s`` along the ego lane's centre and lateral offset
    ``d`` (m, left +), on a road of constant ``curvature`` (1/m) through the origin along +x."""
    if curvature == 0.0:
        return s, np.full_like(s, d)
    r = 1.0 / curvature
    th = s * curvature
    return (r - d) * np.sin(th), r - (r - d) * np.cos(th)


def _stations(s0: float, s1: float, curvature: float) -> np.ndarray:
    """Arc lengths from ``s0`` to ``s1`` (both included): the two ends on a straight road,
    vertices every ≤ ARC_STEP m on a curve."""
    n = 1 if curvature == 0.0 else max(1, int(np.ceil((s1 - s0) / ARC_STEP)))
    return np.linspace(s0, s1, n + 1)


def _pieces(s_lo: float, s_hi: float, length: float) -> list[tuple[float, float]]:
    edges = np.append(np.arange(s_lo, s_hi, length), s_hi)
    return [(float(a), float(b)) for a, b in zip(edges[:-1], edges[1:]) if b - a > 1e-6]


def scenario_map(name: str, clip_id: str, s_range: tuple[float, float], curvature: float,
                 place) -> ClipMap:
    """The road of a scenario as a map in the clip's world frame: drivable areas over the three
    lanes (|d| ≤ 1.5 lane widths) in ``AREA_PIECE`` m pieces that touch end to end, and lane
    segments of ``LANE_PIECE`` m (left boundary, centreline, right boundary in travel order).
    ``s_range``: the arc lengths (m) the map covers along the ego lane; ``place``: road frame →
    world."""
    def world(s, d):
        x, y = _road_points(s, d, curvature)
        wx, wy, _ = place(x, y, np.zeros_like(x))
        return np.column_stack([wx, wy])

    half = 1.5 * LANE_WIDTH
    areas = []
    for k, (a, b) in enumerate(_pieces(*s_range, AREA_PIECE)):
        st = _stations(a, b, curvature)
        areas.append(MapArea(f"area_{k}", np.concatenate([world(st, -half),
                                                          world(st[::-1], half)])))
    lanes = []
    for centre, tag in ((-LANE_WIDTH, "right"), (0.0, "ego"), (LANE_WIDTH, "left")):
        backwards = tag == "left" and name == "oncoming"
        for k, (a, b) in enumerate(_pieces(*s_range, LANE_PIECE)):
            st = _stations(a, b, curvature)[::-1 if backwards else 1]
            w = -LANE_WIDTH / 2 if backwards else LANE_WIDTH / 2  # left of the travel direction
            lanes.append(MapLane(f"{tag}_{k}", world(st, centre), world(st, centre + w),
                                 world(st, centre - w)))
    return ClipMap(f"synthetic/{clip_id}", tuple(areas), tuple(lanes))


def make_clip(name: str, clip_id: str, seed: int = 0, duration_s: float = 12.0,
              speed_source: str = "speed", with_map: bool = False) -> Clip:
    """One scenario clip. ``speed_source``: which ego speed columns to record: ``speed``,
    ``velocity`` (world vx, vy only) or ``none`` (scorer falls back to finite differences);
    ``with_map``: the clip's road as its map (:func:`scenario_map`)."""
    t_us = np.arange(-1_000_000, int(duration_s * 1e6) + 1, DT_US, dtype=np.int64)
    t = t_us * 1e-6
    speed_fn, curv, tracks, place, th = _scene(name, seed)
    ex, ey, eyaw, ev = _integrate(speed_fn, curv, t)
    wx, wy, wyaw = place(ex, ey, eyaw)
    ego = EgoPoses(t_us=t_us, x=wx, y=wy, yaw=wyaw)
    if speed_source == "speed":
        ego.speed = ev
    elif speed_source == "velocity":
        ego.vx, ego.vy = ev * np.cos(eyaw + th), ev * np.sin(eyaw + th)
    elif speed_source != "none":
        raise ValueError(f"unknown speed_source {speed_source!r}")
    labels = name != "no_labels"
    obstacles = _record(tracks, t_us, place) if labels else Obstacles.empty()
    road = None
    if with_map:
        s_ego = ex if curv == 0.0 else eyaw / curv  # arc length along the lane (yaw = s·κ)
        road = scenario_map(name, clip_id, (float(s_ego[0]) - MAP_BEHIND,
                                            float(s_ego[-1]) + MAP_AHEAD), curv, place)
    return Clip(clip_id=clip_id, source="synthetic", ego=ego, obstacles=obstacles,
                vehicle=None if name == "no_vehicle" else EGO,
                label_t_min_us=int(t_us[0]) if labels else None,
                label_t_max_us=int(t_us[-1]) if labels else None,
                attrs={"scenario": name}, map=road)


def _items(scenarios, repeats: int, seed: int):
    """(clip_id, scenario, repeat, clip seed) in clip_id order."""
    items = sorted((f"{name}_{k:03d}", name, k) for name in scenarios for k in range(repeats))
    return [(cid, name, k, seed * 100_003 + i) for i, (cid, name, k) in enumerate(items)]


def generate_clips(scenarios=SCENARIOS, repeats: int = 1, seed: int = 0,
                   duration_s: float = 12.0, with_map: bool = False) -> Iterator[Clip]:
    """Clips in clip_id order: ``{scenario}_{k:03d}`` for each scenario and repeat."""
    speed_sources = ("speed", "velocity", "none")
    for i, (cid, name, k, clip_seed) in enumerate(_items(scenarios, repeats, seed)):
        yield make_clip(name, cid, seed=clip_seed, duration_s=duration_s,
                        speed_source=speed_sources[(i + k) % 3], with_map=with_map)


CAMERA_PERIOD_US = 500_000  # the rendered front camera: a frame every 0.5 s of the clip clock


def write_synthetic_dataset(root, scenarios=SCENARIOS, repeats: int = 1, seed: int = 0,
                            duration_s: float = 12.0, camera: bool = False,
                            with_map: bool = False) -> int:
    """Generate and write a canonical dataset; returns the number of clips. With ``camera``,
    also its ``camera_frames`` table: a pinhole front camera (``front``, 448×896) rendered
    from each clip's road and boxes every 0.5 s (``data_adapters.camera.render``); with
    ``with_map``, each clip's road as its map (the ``map`` table)."""
    n = write_dataset(root, generate_clips(scenarios, repeats, seed, duration_s, with_map))
    if camera:
        from data_adapters.camera.render import write_rendered_frames

        roads = {cid: scenario_road(name, clip_seed)
                 for cid, name, _, clip_seed in _items(scenarios, repeats, seed)}
        clips = generate_clips(scenarios, repeats, seed, duration_s)
        write_rendered_frames(root, ((c, roads[c.clip_id]) for c in clips),
                              times_us=lambda c: c.ego.t_us[c.ego.t_us % CAMERA_PERIOD_US == 0])
    return n


def dense_traffic_clip(clip_id: str, seed: int = 0, n_tracks: int = 40,
                       duration_s: float = 20.0) -> Clip:
    """A busy multi-lane road for benchmarks: the ego in lane 0 with a seeded speed profile, a
    lead vehicle, traffic in both directions on four more lanes, parked cars on the shoulders
    and pedestrians on the sidewalks; about ``n_tracks`` tracks, all present the whole clip,
    sampled at 10 Hz (some staggered by 50 ms)."""
    rng = np.random.default_rng(seed)
    t_us = np.arange(-1_000_000, int(duration_s * 1e6) + 1, DT_US, dtype=np.int64)
    t = t_us * 1e-6
    v_ego = float(rng.uniform(6, 14))
    knots = np.linspace(t[0], t[-1], 5)
    v_prof = np.clip(v_ego + rng.normal(0, 1.5, 5), 1.0, None)
    speed_fn = lambda tt: np.interp(tt, knots, v_prof)  # noqa: E731
    ex, ey, eyaw, ev = _integrate(speed_fn, 0.0, t)
    lanes = (-7.0, -3.5, 3.5, 7.0)
    tracks: list[_Track] = [_lane_track("lead", "car", lambda tt: np.interp(tt, t, ex) + 18.0,
                                        _const(0.0))]
    kinds = rng.choice(["lane", "parked", "ped"], size=n_tracks - 1, p=[0.6, 0.25, 0.15])
    for k, kind in enumerate(kinds):
        x0 = float(rng.uniform(-60, 250))
        if kind == "lane":
            lane = float(rng.choice(lanes))
            v = float(rng.uniform(4, 16)) * (1.0 if lane < 0 else -1.0)
            tracks.append(_lane_track(f"veh{k:03d}", str(rng.choice(["car", "truck", "bus"])),
                                      _pos_from_speed(x0, _const(v)), _const(lane),
                                      yaw=0.0 if v > 0 else np.pi,
                                      length=float(rng.uniform(4, 12)), width=2.0,
                                      offset_us=int(rng.choice([0, 50_000]))))
        elif kind == "parked":
            tracks.append(_lane_track(f"park{k:03d}", "car", _const(x0),
                                      _const(float(rng.choice([-10.5, 10.5]))),
                                      length=4.5, width=1.9))
        else:
            side = float(rng.choice([-13.0, 13.0]))
            tracks.append(_lane_track(f"ped{k:03d}", "pedestrian",
                                      _pos_from_speed(x0, _const(float(rng.uniform(-1.5, 1.5)))),
                                      _const(side), length=0.6, width=0.6))
    place, _ = _placement(rng)
    wx, wy, wyaw = place(ex, ey, eyaw)
    ego = EgoPoses(t_us=t_us, x=wx, y=wy, yaw=wyaw, speed=ev)
    obstacles = _record(tracks, t_us, place)
    return Clip(clip_id, "synthetic-dense", ego, obstacles, EGO, int(t_us[0]), int(t_us[-1]),
                attrs={"scenario": "dense"})
