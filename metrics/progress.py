"""EP — ego progress along the recorded expert path (docs/protocol.md#5-metrics-per-observation)."""

from __future__ import annotations

import numpy as np

from metrics.config import DEFAULT, ProtocolConfig
from metrics.geometry import polyline_arclength, project_to_polyline
from metrics.types import MetricResult, Rollout


def ego_progress(rollout: Rollout, reference_xy: np.ndarray | None,
                 config: ProtocolConfig = DEFAULT, *, reason: str | None = None) -> MetricResult:
    """EP ∈ [0, 1]: non-negative arc-length difference between the projections of the first and
    the last simulated rear-axle positions onto the expert reference polyline (ego frame, the
    recorded path over [t0, t0+H]), divided by the polyline length.

    "First" is the pose at t0+Δ (``ep_start="first_pose"``, the paper) or the t0 origin
    (``ep_start="origin"``). Unavailable when ``reference_xy`` is None (``reason`` says why) or
    shorter than ``ep_min_reference_m``; with ``ep_min_recorded_motion_m`` (the variant
    ep-moving-only) also when :func:`recorded_motion_m` is below it. Facts: ``progress_m``,
    ``reference_length_m``."""
    if reference_xy is None:
        return MetricResult.unavailable(reason or "no expert reference path")
    ref = np.asarray(reference_xy, dtype=np.float64)
    length = float(polyline_arclength(ref)[-1]) if ref.shape[0] > 1 else 0.0
    if length < config.ep_min_reference_m:
        return MetricResult.unavailable("expert did not move (reference path shorter than "
                                        f"{config.ep_min_reference_m} m)",
                                        reference_length_m=length)
    if config.ep_min_recorded_motion_m is not None and \
            recorded_motion_m(ref) < config.ep_min_recorded_motion_m:
        return MetricResult.unavailable(ep_stayed_reason(config), reference_length_m=length)
    first = rollout.rear_xy[0 if config.ep_start == "origin" else 1]
    s0 = project_to_polyline(ref, first)
    s1 = project_to_polyline(ref, rollout.rear_xy[-1])
    progress = max(0.0, s1 - s0)
    value = min(1.0, max(0.0, progress / length))
    return MetricResult(value, None, {"progress_m": progress, "reference_length_m": length})


def recorded_motion_m(reference_xy: np.ndarray) -> float:
    """How far the recorded ego moved over the horizon (m): the straight-line distance between
    the first (t0) and the last (t0 + H) point of the EP reference polyline. Pose drift of a
    standing car gives a long, wiggly reference but a short displacement."""
    return float(np.hypot(reference_xy[-1, 0] - reference_xy[0, 0],
                          reference_xy[-1, 1] - reference_xy[0, 1]))


def ep_stayed_reason(config: ProtocolConfig) -> str:
    """EP's reason under ep-moving-only when the recorded ego moved too little."""
    return (f"expert moved less than {config.ep_min_recorded_motion_m:g} m over the horizon "
            "(ep_min_recorded_motion_m)")
