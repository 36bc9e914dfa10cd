"""NC — no at-fault collision (docs/protocol.md sections 4, 5). Binary, with the raw contact facts."""

from __future__ import annotations

import numpy as np

from metrics.config import DEFAULT, ProtocolConfig
from metrics.geometry import boxes_intersect
from metrics.types import Boxes, MetricResult, Rollout


def _ego_box_at(rollout: Rollout, k: int):
    c, s = np.cos(rollout.yaw[k]), np.sin(rollout.yaw[k])
    return rollout.cg_xy[k, 0], rollout.cg_xy[k, 1], c, s


def _track_hits(ex, ey, ec, es, rollout: Rollout, boxes: Boxes, i: int) -> np.ndarray:
    """(N,) bool: which obstacle boxes at grid row ``i`` intersect the ego box given."""
    present = boxes.present[i]
    c, s = np.cos(boxes.yaw[i]), np.sin(boxes.yaw[i])
    hit = boxes_intersect(ex, ey, ec, es, rollout.length, rollout.width,
                          boxes.x[i], boxes.y[i], c, s, boxes.length[i], boxes.width[i])
    return present & hit


def excluded_at_t0(rollout: Rollout, boxes: Boxes) -> np.ndarray:
    """(N,) bool: tracks present at t0 whose box touches or overlaps the ego box at t0."""
    ex, ey, ec, es = _ego_box_at(rollout, 0)
    return _track_hits(ex, ey, ec, es, rollout, boxes, boxes.row(0))


def contacts(rollout: Rollout, boxes: Boxes, config: ProtocolConfig = DEFAULT,
             excluded: np.ndarray | None = None) -> np.ndarray:
    """(Ns+1, N) bool: raw ego/obstacle intersections at each rollout step k = 1..Ns
    (row 0 is all False), for tracks not excluded at t0 (``excluded``, computed when None)."""
    if excluded is None:
        excluded = excluded_at_t0(rollout, boxes)
    out = np.zeros((rollout.num_steps + 1, boxes.num_tracks), dtype=bool)
    for k in range(1, rollout.num_steps + 1):
        ex, ey, ec, es = _ego_box_at(rollout, k)
        out[k] = _track_hits(ex, ey, ec, es, rollout, boxes, boxes.row(k * config.dt_us))
        out[k] &= ~excluded
    return out


def is_ahead(ox, oy, ex, ey, ec, es):
    """Obstacle centre strictly in the forward half-plane of the ego box centre."""
    return (ox - ex) * ec + (oy - ey) * es > 0.0


def _ego_stopped(rollout: Rollout, k: int, config: ProtocolConfig) -> bool:
    """The variant ``stopped_ego_not_at_fault``: the simulated ego at step k is slower than
    ``stopped_speed_mps``, so none of its contacts is at fault (NAVSIM, nuPlan)."""
    return config.stopped_ego_not_at_fault and bool(rollout.speed[k] < config.stopped_speed_mps)


def no_at_fault_collision(rollout: Rollout, boxes: Boxes,
                          config: ProtocolConfig = DEFAULT) -> MetricResult:
    """NC ∈ {0, 1}: 0 at the first contact with an obstacle ahead of the ego box centre or
    stopped (speed < ``stopped_speed_mps``) at the contact time; with ``stopped_ego_not_at_fault``
    no contact is at fault while the ego itself is that slow. A non-at-fault contact leaves
    NC unchanged and that track is ignored for the rest of the rollout. Tracks overlapping the ego
    at t0 are excluded. Unavailable without labels or when labels do not cover [t0, t0+H].

    Facts: ``n_excluded_t0``; the first contact of any kind (``contact_*``) and the contact that
    set NC to 0 (``fault_*``): step (1-based), time (s), track id (``*_track``, the
    ``boxes.track_id`` entry) and its column in ``boxes`` (``*_track_index``), at-fault flag,
    kind."""
    horizon_us = rollout.num_steps * config.dt_us
    if boxes.coverage_us is None:
        return MetricResult.unavailable("no obstacle labels")
    if not boxes.covers(0, horizon_us):
        return MetricResult.unavailable("labels do not cover [t0, t0+H]")
    excluded = excluded_at_t0(rollout, boxes)
    ignored = excluded.copy()
    facts: dict = {"n_excluded_t0": int(excluded.sum())}
    value = 1.0
    for k in range(1, rollout.num_steps + 1):
        i = boxes.row(k * config.dt_us)
        ex, ey, ec, es = _ego_box_at(rollout, k)
        hits = _track_hits(ex, ey, ec, es, rollout, boxes, i) & ~excluded
        for n in np.flatnonzero(hits):
            ahead = bool(is_ahead(boxes.x[i, n], boxes.y[i, n], ex, ey, ec, es))
            stopped = bool(boxes.speed[i, n] < config.stopped_speed_mps)
            at_fault = (ahead or stopped) and not _ego_stopped(rollout, k, config)
            if "contact_step" not in facts:
                facts.update(contact_step=k, contact_time_s=k * rollout.dt_s,
                             contact_track=str(boxes.track_id[n]), contact_track_index=int(n),
                             contact_at_fault=at_fault)
            if ignored[n]:
                continue
            if at_fault and value == 1.0:
                value = 0.0
                kind = "+".join(w for w, f in (("ahead", ahead), ("stopped", stopped)) if f)
                facts.update(fault_step=k, fault_time_s=k * rollout.dt_s,
                             fault_track=str(boxes.track_id[n]), fault_track_index=int(n),
                             fault_kind=kind)
            elif not at_fault:
                ignored[n] = True
    return MetricResult(value, None, facts)
