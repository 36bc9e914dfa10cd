"""Ego self-detections: obstacle tracks that are the ego vehicle itself (docs/protocol.md,
"Ego self-detections").

Real machine labels can contain the ego as an obstacle; such a track sits on the ego box and
would become an NC/TTC failure of the expert itself. Before any engine sees a clip, a track is
removed when it has at least ``self_detection_min_obs`` observations at times inside the
egomotion span and, at strictly more than ``self_detection_share`` of them, its box centre lies
within ``self_detection_radius_m`` (inclusive) of the ego box centre: the rear-axle pose
interpolated at the box's own time (:func:`navsim_lite.scene.interp_pose`, vectorised here with
the same arithmetic) moved ℓr forward along its heading. World frame, metres, int64 µs.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from data_adapters.canonical import Clip, EgoPoses, Obstacles, track_codes
from metrics.config import DEFAULT, ProtocolConfig
from metrics.geometry import lerp_angle

__all__ = ["interp_poses", "remove_self_detections", "self_detection_tracks"]


def interp_poses(ego: EgoPoses, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rear-axle (x, y, yaw) at each of ``t_us`` (all inside [t_first, t_last]), with exactly
    the arithmetic of :func:`navsim_lite.scene.interp_pose` (position linear, yaw on the
    shortest arc; a query at the last sample returns that sample)."""
    t = ego.t_us
    q = np.asarray(t_us, dtype=np.int64)
    n = len(t)
    j = np.searchsorted(t, q, side="right") - 1
    last = j == n - 1
    jj = np.minimum(j, max(n - 2, 0))
    x = ego.x[j].astype(np.float64)
    y = ego.y[j].astype(np.float64)
    yaw = ego.yaw[j].astype(np.float64)
    mid = ~last
    if n >= 2 and mid.any():
        a, b = jj[mid], jj[mid] + 1
        w = (q[mid] - t[a]) / (t[b] - t[a])
        x[mid] = ego.x[a] + w * (ego.x[b] - ego.x[a])
        y[mid] = ego.y[a] + w * (ego.y[b] - ego.y[a])
        yaw[mid] = lerp_angle(ego.yaw[a], ego.yaw[b], w)
    return x, y, yaw


def self_detection_tracks(clip: Clip, config: ProtocolConfig = DEFAULT) -> list[str] | None:
    """Sorted ids of the clip's self-detection tracks, or None when the rule cannot be applied
    (no vehicle geometry: the scorer skips every observation of such a clip anyway; or no
    egomotion)."""
    if clip.vehicle is None or len(clip.ego) == 0:
        return None
    o = clip.obstacles
    if len(o) == 0:
        return []
    t0, t1 = int(clip.ego.t_us[0]), int(clip.ego.t_us[-1])
    inside = (o.t_us >= t0) & (o.t_us <= t1)
    if not inside.any():
        return []
    rows = np.flatnonzero(inside)
    ex, ey, eyaw = interp_poses(clip.ego, o.t_us[rows])
    lr = float(clip.vehicle.rear_axle_to_bbox_center)
    cx, cy = ex + lr * np.cos(eyaw), ey + lr * np.sin(eyaw)
    close = np.hypot(o.x[rows] - cx, o.y[rows] - cy) <= config.self_detection_radius_m
    codes = track_codes(o.track_id)[rows]
    n_in = np.bincount(codes, minlength=0)
    n_close = np.bincount(codes, weights=close.astype(np.float64), minlength=n_in.size)
    hit = (n_in >= config.self_detection_min_obs) & \
        (n_close > config.self_detection_share * n_in)
    if not hit.any():
        return []
    names = {int(c): str(tid) for c, tid in zip(codes, o.track_id[rows])}
    return sorted(names[int(c)] for c in np.flatnonzero(hit))


def remove_self_detections(clip: Clip, config: ProtocolConfig = DEFAULT
                           ) -> tuple[Clip, list[str] | None]:
    """The clip without its self-detection tracks (every row of a removed track, also rows
    outside the egomotion span), and the removed track ids (sorted; None when the rule was not
    applied, see :func:`self_detection_tracks`). The label coverage is unchanged: the clip was
    labelled there, the ego's own box is simply not traffic. The input clip is not modified."""
    removed = self_detection_tracks(clip, config)
    if not removed:
        return clip, removed
    o = clip.obstacles
    keep = ~np.isin(o.track_id.astype(str), np.array(removed, dtype=str))
    kept = Obstacles(**{f.name: (None if getattr(o, f.name) is None
                                 else getattr(o, f.name)[keep])
                        for f in dataclasses.fields(Obstacles)})
    return dataclasses.replace(clip, obstacles=kept), removed
