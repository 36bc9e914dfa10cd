"""From a canonical clip to the per-observation, ego-frame inputs of the metrics (docs/protocol.md sections 1, 4).

Plain reference code: one observation at a time, one track at a time. The fast engine computes
the same numbers in batches and is held to these by the differential test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_adapters.canonical import Clip, ClipMap, EgoPoses, VehicleGeometry, string_codes
from metrics.config import DEFAULT, ProtocolConfig
from metrics.geometry import lerp_angle, to_frame
from metrics.pdms import box_times_us as box_time_offsets  # the grid pdms reads boxes at
from metrics.types import Boxes

SKIP_NO_VEHICLE = "no vehicle metadata"


def vehicle_skip_reason(clip: Clip) -> str:
    """Why a clip without usable vehicle geometry is skipped."""
    if clip.vehicle_issue:
        return f"incomplete vehicle metadata ({clip.vehicle_issue})"
    return SKIP_NO_VEHICLE
SKIP_NO_EGO_T0 = "egomotion does not cover t0"
SKIP_NO_SPEED = "cannot derive a speed at t0 (one egomotion sample, no speed or velocity)"
EGO_SHORT_H = "egomotion does not reach t0+H"
EGO_SHORT_PATH = "recorded path shorter than Np·spacing"


class ObservationSkipped(Exception):
    """The observation cannot be scored at all; ``reason`` is reported per row."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True)
class Pose:
    """Rear-axle pose in the clip's world frame."""

    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class Scene:
    """Everything needed to score one observation, in its ego frame (relative times)."""

    clip_id: str
    t0_us: int
    pose0: Pose  # world
    speed0: float  # recorded speed at t0, m/s
    vehicle: VehicleGeometry
    boxes: Boxes
    expert_speed_xy: np.ndarray | None  # recorded rear axle at t0 + iΔ, i = 1..Ns
    expert_speed_reason: str | None
    path_polyline_xy: np.ndarray  # t0 position, then every later recorded sample
    ep_reference_xy: np.ndarray | None  # recorded path over [t0, t0+H]
    ep_reference_reason: str | None
    map: ClipMap | None = None  # the clip's map, world frame (None: none; map terms unavailable)


# Ego -----------------------------------------------------------------------------------------
def sample_speeds(ego: EgoPoses) -> np.ndarray:
    """Per-sample speed (m/s): the ``speed`` column where present and finite, else |(vx, vy)|,
    else a central finite difference of positions (one-sided at the first and last sample)."""
    n = len(ego)
    out = np.full(n, np.nan)
    if ego.speed is not None:
        out = np.where(np.isfinite(ego.speed), ego.speed, np.nan)
    if ego.vx is not None and ego.vy is not None:
        hv = np.hypot(ego.vx, ego.vy)
        out = np.where(np.isnan(out) & np.isfinite(hv), hv, out)
    if np.isnan(out).any() and n >= 2:
        lo = np.clip(np.arange(n) - 1, 0, n - 1)
        hi = np.clip(np.arange(n) + 1, 0, n - 1)
        dt = (ego.t_us[hi] - ego.t_us[lo]) * 1e-6
        fd = np.hypot(ego.x[hi] - ego.x[lo], ego.y[hi] - ego.y[lo]) / dt
        out = np.where(np.isnan(out), fd, out)
    return out


def interp_pose(ego: EgoPoses, t_us: int) -> Pose:
    """Rear-axle pose at ``t_us``: position linear, yaw on the shortest arc. Requires
    t_first ≤ t_us ≤ t_last (never extrapolates)."""
    t = ego.t_us
    j = int(np.searchsorted(t, t_us, side="right")) - 1
    if j == len(t) - 1:
        return Pose(float(ego.x[j]), float(ego.y[j]), float(ego.yaw[j]))
    w = (t_us - t[j]) / (t[j + 1] - t[j])
    return Pose(float(ego.x[j] + w * (ego.x[j + 1] - ego.x[j])),
                float(ego.y[j] + w * (ego.y[j + 1] - ego.y[j])),
                float(lerp_angle(ego.yaw[j], ego.yaw[j + 1], w)))


def interp_scalar(t: np.ndarray, values: np.ndarray, t_us: int) -> float:
    """Linear interpolation in time of a per-sample value (t_first ≤ t_us ≤ t_last)."""
    j = int(np.searchsorted(t, t_us, side="right")) - 1
    if j == len(t) - 1:
        return float(values[j])
    w = (t_us - t[j]) / (t[j + 1] - t[j])
    return float(values[j] + w * (values[j + 1] - values[j]))


def covers(ego: EgoPoses, t_us: int) -> bool:
    return len(ego) > 0 and int(ego.t_us[0]) <= t_us <= int(ego.t_us[-1])


# Boxes ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Track:
    """One obstacle track's observations, sorted by time (world frame)."""

    track_id: str
    label_class: str
    t_us: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    length: np.ndarray
    width: np.ndarray
    vx: np.ndarray  # recorded world-frame velocity (m/s); NaN where not recorded
    vy: np.ndarray


def clip_tracks(clip: Clip) -> list[Track]:
    """Tracks in sorted track_id order. The label class is the track's most frequent class
    (ties: the alphabetically first)."""
    o = clip.obstacles
    tracks: list[Track] = []
    if len(o) == 0:
        return tracks
    codes = string_codes(o, "track_id")[1]
    order = np.lexsort((o.t_us, codes))  # by track, then time
    sorted_codes = codes[order]
    starts = np.flatnonzero(np.concatenate([[True], sorted_codes[1:] != sorted_codes[:-1]]))
    nan = np.full(len(o), np.nan)
    vx = nan if o.vx is None else o.vx
    vy = nan if o.vy is None else o.vy
    for a, b in zip(starts, np.append(starts[1:], len(order))):
        rows = order[a:b]
        classes, counts = np.unique(o.label_class[rows].astype(str), return_counts=True)
        tracks.append(Track(str(o.track_id[rows[0]]), str(classes[np.argmax(counts)]),
                            o.t_us[rows], o.x[rows], o.y[rows], o.yaw[rows], o.length[rows],
                            o.width[rows], vx[rows], vy[rows]))
    return tracks


def track_gap_limit_us(tracks: list[Track], config: ProtocolConfig = DEFAULT) -> float:
    """The clip's track gap limit in µs (docs/protocol.md, "Recorded traffic"): the explicit
    ``max_track_gap_s`` when set, else max(0.5 s, 1.5 × the median interval between consecutive
    observations of the same track, pooled over all tracks of the clip)."""
    intervals = [np.diff(tr.t_us) for tr in tracks if len(tr.t_us) > 1]
    pooled = np.concatenate(intervals) if intervals else np.zeros(0, dtype=np.int64)
    return config.track_gap_limit_us(pooled)


def track_speed(tr: Track, t_us: int, j: int) -> float:
    """Obstacle speed (m/s) at ``t_us`` for the "stopped" rule, with ``j`` the index of the last
    observation at or before ``t_us``. Over the consecutive observations t_a ≤ t < t_b (the last
    pair at the final observation): the norm of the linearly interpolated recorded velocity when
    vx and vy are finite at both ends, else |c(t_b) − c(t_a)| / (t_b − t_a). A single
    observation: the norm of its recorded velocity when finite, else 0."""
    t = tr.t_us
    if len(t) == 1:
        v = float(np.hypot(tr.vx[0], tr.vy[0]))
        return v if np.isfinite(v) else 0.0
    a = min(j, len(t) - 2)
    if np.isfinite(tr.vx[a]) and np.isfinite(tr.vy[a]) and np.isfinite(tr.vx[a + 1]) \
            and np.isfinite(tr.vy[a + 1]):
        w = (t_us - t[a]) / (t[a + 1] - t[a])
        return float(np.hypot(tr.vx[a] + w * (tr.vx[a + 1] - tr.vx[a]),
                              tr.vy[a] + w * (tr.vy[a + 1] - tr.vy[a])))
    return float(np.hypot(tr.x[a + 1] - tr.x[a], tr.y[a + 1] - tr.y[a])
                 / ((t[a + 1] - t[a]) * 1e-6))


def track_state(tr: Track, t_us: int, max_gap_us: float):
    """World-frame box of a track at ``t_us`` and its speed (:func:`track_speed`), or None when
    absent.

    Centre linear, yaw on the shortest arc, size from the nearest observation (the earlier one
    on a tie). Absent before the first and after the last observation, and strictly between two
    observations more than ``max_gap_us`` apart."""
    t = tr.t_us
    n = len(t)
    j = int(np.searchsorted(t, t_us, side="right")) - 1
    if j < 0 or (j == n - 1 and t_us > t[j]):
        return None
    speed = track_speed(tr, t_us, j)
    if t_us == t[j]:
        return tr.x[j], tr.y[j], tr.yaw[j], tr.length[j], tr.width[j], speed
    if t[j + 1] - t[j] > max_gap_us:
        return None
    w = (t_us - t[j]) / (t[j + 1] - t[j])
    near = j if (t_us - t[j]) <= (t[j + 1] - t_us) else j + 1
    return (tr.x[j] + w * (tr.x[j + 1] - tr.x[j]), tr.y[j] + w * (tr.y[j + 1] - tr.y[j]),
            lerp_angle(tr.yaw[j], tr.yaw[j + 1], w), tr.length[near], tr.width[near], speed)


def boxes_for_observation(clip: Clip, tracks: list[Track], t0_us: int, pose0: Pose,
                          config: ProtocolConfig = DEFAULT,
                          gap_us: float | None = None) -> Boxes:
    """Boxes of every track at every needed time, in the ego frame of the observation.
    ``gap_us``: the clip's gap limit (:func:`track_gap_limit_us`), computed when not given."""
    offsets = box_time_offsets(config)
    coverage = None
    if clip.has_labels:
        coverage = (int(clip.label_t_min_us) - t0_us, int(clip.label_t_max_us) - t0_us)
    m, n = len(offsets), len(tracks)
    present = np.zeros((m, n), dtype=bool)
    arrs = {k: np.full((m, n), np.nan) for k in ("x", "y", "yaw", "length", "width", "speed")}
    if gap_us is None:
        gap_us = track_gap_limit_us(tracks, config)
    for jn, tr in enumerate(tracks):
        for i, off in enumerate(offsets):
            st = track_state(tr, t0_us + int(off), gap_us)
            if st is None:
                continue
            wx, wy, wyaw, ln, wd, sp = st
            ex, ey = to_frame(wx, wy, pose0.x, pose0.y, pose0.yaw)
            present[i, jn] = True
            arrs["x"][i, jn], arrs["y"][i, jn] = ex, ey
            arrs["yaw"][i, jn] = wyaw - pose0.yaw
            arrs["length"][i, jn], arrs["width"][i, jn], arrs["speed"][i, jn] = ln, wd, sp
    return Boxes(t_us=offsets, track_id=np.array([t.track_id for t in tracks], dtype=object),
                 label_class=np.array([t.label_class for t in tracks], dtype=object),
                 present=present, coverage_us=coverage, **arrs)


# Scene ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EgoFuture:
    """The recorded ego around one observation, in its ego frame."""

    pose0: Pose  # world
    speed0: float
    expert_speed_xy: np.ndarray | None  # recorded rear axle at t0 + iΔ, i = 1..Ns
    path_polyline_xy: np.ndarray  # t0 position, then every later recorded sample
    ep_reference_xy: np.ndarray | None  # t0, samples strictly inside, t0 + H
    reason: str | None  # why the two above are None


def ego_future(ego: EgoPoses, t0_us: int, speeds: np.ndarray,
               config: ProtocolConfig = DEFAULT) -> EgoFuture:
    """Pose and speed at t0 and the recorded future in the ego frame; raises
    :class:`ObservationSkipped` when egomotion does not cover t0."""
    if not covers(ego, t0_us):
        raise ObservationSkipped(SKIP_NO_EGO_T0)
    pose0 = interp_pose(ego, t0_us)
    speed0 = interp_scalar(ego.t_us, speeds, t0_us)
    if not np.isfinite(speed0):  # only possible with a single sample and no speed columns
        raise ObservationSkipped(SKIP_NO_SPEED)
    t_end = t0_us + config.num_speed * config.dt_us

    def ego_xy(xw, yw):
        x, y = to_frame(xw, yw, pose0.x, pose0.y, pose0.yaw)
        return np.stack([np.atleast_1d(x), np.atleast_1d(y)], axis=-1)

    def pose_xy(t_us: int) -> np.ndarray:
        p = interp_pose(ego, t_us)
        return ego_xy(p.x, p.y)

    later = ego.t_us > t0_us
    path_poly = np.concatenate([pose_xy(t0_us), ego_xy(ego.x[later], ego.y[later])])
    if not covers(ego, t_end):
        return EgoFuture(pose0, speed0, None, path_poly, None, EGO_SHORT_H)
    expert = np.concatenate([pose_xy(t0_us + i * config.dt_us)
                             for i in range(1, config.num_speed + 1)])
    inside = later & (ego.t_us < t_end)
    ep_ref = np.concatenate([pose_xy(t0_us), ego_xy(ego.x[inside], ego.y[inside]),
                             pose_xy(t_end)])
    return EgoFuture(pose0, speed0, expert, path_poly, ep_ref, None)


def build_scene(clip: Clip, tracks: list[Track], t0_us: int, speeds: np.ndarray,
                config: ProtocolConfig = DEFAULT, gap_us: float | None = None) -> Scene:
    """Ego-frame scene of the observation at ``t0_us``; raises :class:`ObservationSkipped`.
    ``gap_us``: the clip's track gap limit, computed from ``tracks`` when not given."""
    if clip.vehicle is None:
        raise ObservationSkipped(vehicle_skip_reason(clip))
    fut = ego_future(clip.ego, t0_us, speeds, config)
    boxes = boxes_for_observation(clip, tracks, t0_us, fut.pose0, config, gap_us)
    return Scene(clip.clip_id, t0_us, fut.pose0, fut.speed0, clip.vehicle, boxes,
                 fut.expert_speed_xy, fut.reason, fut.path_polyline_xy, fut.ep_reference_xy,
                 fut.reason, clip_map(clip))


def clip_map(clip: Clip) -> ClipMap | None:
    """The clip's map for the map terms; an empty map is no map."""
    m = clip.map
    return None if m is None or m.is_empty else m
