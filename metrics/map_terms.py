"""Map terms (docs/protocol.md, "Map terms"): DAC, drivable area compliance, and DDC, driving
direction compliance, where a clip has a map. Pure numpy, one observation at a time.

Frames: the rollout is in the ego frame of the observation (rear axle at t0, x forward); the
map is in the clip's world frame. The map is never transformed: the ego's points (box corners,
CG, heading) go ego → world with ``pose0`` = (x0, y0, ψ0), the recorded rear-axle pose at t0:
``xw = x0 + c0·xe − s0·ye``, ``yw = y0 + s0·xe + c0·ye`` with c0, s0 = cos ψ0, sin ψ0.

Point in polygon (closed sets): for each edge a → b of a ring the orientation
``o = (bx − ax)·(py − ay) − (px − ax)·(by − ay)`` is computed in float64; the point is on the
ring when some ``o`` is exactly 0 with the point inside that edge's bounding box (ends
included), else inside when its winding number (Sunday's rule: an upward edge ay ≤ py < by
with o > 0 counts +1, a downward edge by ≤ py < ay with o < 0 counts −1) is not 0. A point
outside a ring's bounding box is outside the ring. An area holds a point on or inside its
outer ring and not strictly inside a hole (a hole's ring belongs to the area); the drivable
area is the union of the areas.

Maps are duck-typed (``data_adapters.canonical.MapArea``/``MapLane`` fit): an area has
``outer`` (k, 2) and ``holes`` (rings (k, 2)); a lane has ``centerline`` (k, 2) in travel
order, ``polygon()`` (its closed ring) and ``is_intersection``. Rings do not repeat their first
vertex."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from metrics.config import DEFAULT, ProtocolConfig
from metrics.types import ROLLOUT_NOT_FINITE, MetricResult, Rollout

NO_MAP = "no map"
NO_AREAS = "map has no drivable areas"
STARTS_OUTSIDE = "ego starts outside the mapped drivable area"
NO_LANES = "map has no lane segments"
# the corners of the ego box in the order they are tested: (sign along, sign across)
CORNERS = (("front_left", 1.0, 1.0), ("front_right", 1.0, -1.0),
           ("rear_left", -1.0, 1.0), ("rear_right", -1.0, -1.0))
OUTSIDE, ON, INSIDE = 0, 1, 2


class AreaLike(Protocol):
    outer: np.ndarray
    holes: tuple[np.ndarray, ...]


class LaneLike(Protocol):
    centerline: np.ndarray
    is_intersection: bool

    def polygon(self) -> np.ndarray: ...


# Point in polygon ----------------------------------------------------------------------------
def ring_location(px: float, py: float, ring: np.ndarray) -> int:
    """:data:`OUTSIDE`, :data:`ON` or :data:`INSIDE` of the closed ring (k, 2) (module
    docstring: exact-zero orientation on an edge = on the ring; winding number otherwise)."""
    xs, ys = ring[:, 0], ring[:, 1]
    if px < xs.min() or px > xs.max() or py < ys.min() or py > ys.max():
        return OUTSIDE
    n = ring.shape[0]
    wn = 0
    for i in range(n):
        ax, ay = float(xs[i]), float(ys[i])
        j = i + 1 if i + 1 < n else 0
        bx, by = float(xs[j]), float(ys[j])
        o = (bx - ax) * (py - ay) - (px - ax) * (by - ay)
        if o == 0.0 and min(ax, bx) <= px <= max(ax, bx) and min(ay, by) <= py <= max(ay, by):
            return ON
        if ay <= py:
            if by > py and o > 0.0:
                wn += 1
        elif by <= py and o < 0.0:
            wn -= 1
    return INSIDE if wn != 0 else OUTSIDE


def area_contains(px: float, py: float, area: AreaLike) -> bool:
    """The closed area (outer ring minus the open interiors of its holes) holds the point."""
    if ring_location(px, py, area.outer) == OUTSIDE:
        return False
    return all(ring_location(px, py, h) != INSIDE for h in area.holes)


def drivable_contains(px: float, py: float, areas: Sequence[AreaLike]) -> bool:
    """The union of the drivable areas holds the world point (px, py)."""
    return any(area_contains(px, py, a) for a in areas)


# Ego → world -------------------------------------------------------------------------------
def ego_to_world(xe: float, ye: float, pose0: tuple[float, float, float]) -> tuple[float, float]:
    """An ego-frame point in the world frame of ``pose0`` = (x0, y0, ψ0) (module docstring)."""
    x0, y0, yaw0 = pose0
    c0, s0 = math.cos(yaw0), math.sin(yaw0)
    return x0 + c0 * xe - s0 * ye, y0 + s0 * xe + c0 * ye


def box_corners_world(rollout: Rollout, k: int, pose0) -> list[tuple[float, float]]:
    """The four corners (order :data:`CORNERS`) of the NC box at step k in the world frame
    (cos/sin: the C library's, as the kernels'):
    ego frame ``c_k + a·(L/2)·(cos ψ_k, sin ψ_k) + b·(W/2)·(−sin ψ_k, cos ψ_k)``, then
    :func:`ego_to_world`."""
    c, s = math.cos(float(rollout.yaw[k])), math.sin(float(rollout.yaw[k]))
    cx, cy = float(rollout.cg_xy[k, 0]), float(rollout.cg_xy[k, 1])
    hl, hw = 0.5 * rollout.length, 0.5 * rollout.width
    out = []
    for _, a, b in CORNERS:
        ox, oy = a * hl, b * hw
        out.append(ego_to_world(cx + ox * c - oy * s, cy + ox * s + oy * c, pose0))
    return out


# DAC ---------------------------------------------------------------------------------------
def _first_outside(rollout: Rollout, k: int, pose0, areas) -> int:
    """Index into :data:`CORNERS` of the first corner of step k outside the areas, else −1."""
    for j, (px, py) in enumerate(box_corners_world(rollout, k, pose0)):
        if not drivable_contains(px, py, areas):
            return j
    return -1


def dac(rollout: Rollout, areas: Sequence[AreaLike] | None, pose0: tuple[float, float, float],
        config: ProtocolConfig = DEFAULT) -> MetricResult:
    """DAC, drivable area compliance ∈ {0, 1}: 0 when a corner of the ego box at any step k = 1..Ns lies outside the
    union of the drivable areas (world frame; ``pose0`` the rear-axle pose at t0 in it).
    Unavailable with ``areas`` None (no map), with no areas, when the box at t0 (rollout state 0,
    the recorded pose) already has a corner outside, or when the rollout is not finite. Facts:
    ``outside_step``, ``outside_time_s``, ``outside_corner`` (front_left, front_right,
    rear_left, rear_right) of the first corner outside."""
    if not rollout.finite:
        return MetricResult.unavailable(ROLLOUT_NOT_FINITE)
    if areas is None:
        return MetricResult.unavailable(NO_MAP)
    if len(areas) == 0:
        return MetricResult.unavailable(NO_AREAS)
    if _first_outside(rollout, 0, pose0, areas) >= 0:
        return MetricResult.unavailable(STARTS_OUTSIDE)
    for k in range(1, rollout.num_steps + 1):
        j = _first_outside(rollout, k, pose0, areas)
        if j >= 0:
            return MetricResult(0.0, None, {"outside_step": k,
                                            "outside_time_s": k * config.speed_dt_s,
                                            "outside_corner": CORNERS[j][0]})
    return MetricResult(1.0)


# DDC ---------------------------------------------------------------------------------------
def lane_direction(centerline: np.ndarray, px: float, py: float) -> tuple[float, float] | None:
    """(dx, dy) of the centreline segment nearest to (px, py): squared distance to the
    segment, the first of equals; segments of zero length are skipped (None: all are)."""
    best, out = math.inf, None
    for i in range(centerline.shape[0] - 1):
        ax, ay = float(centerline[i, 0]), float(centerline[i, 1])
        dx, dy = float(centerline[i + 1, 0]) - ax, float(centerline[i + 1, 1]) - ay
        den = dx * dx + dy * dy
        if den == 0.0:
            continue
        u = min(max(((px - ax) * dx + (py - ay) * dy) / den, 0.0), 1.0)
        qx, qy = ax + u * dx - px, ay + u * dy - py
        d2 = qx * qx + qy * qy
        if d2 < best:
            best, out = d2, (dx, dy)
    return out


def heading_angle(dx: float, dy: float, hx: float, hy: float) -> float:
    """The angle in [0, π] between the direction (dx, dy) and the unit heading (hx, hy):
    ``atan2(|d × h|, d · h)``."""
    return math.atan2(abs(dx * hy - dy * hx), dx * hx + dy * hy)


def against_traffic(px: float, py: float, hx: float, hy: float, lanes: Sequence[LaneLike],
                    tolerance_rad: float) -> bool:
    """The CG (px, py) lies in a non-intersection lane whose direction differs from the
    heading (hx, hy) by more than ``tolerance_rad``, and in no lane whose direction differs by
    at most that (world frame)."""
    against = False
    for lane in lanes:
        if ring_location(px, py, lane.polygon()) == OUTSIDE:
            continue
        d = lane_direction(lane.centerline, px, py)
        if d is None:
            continue
        if heading_angle(d[0], d[1], hx, hy) <= tolerance_rad:
            return False
        against = against or not lane.is_intersection
    return against


def ddc_window_steps(config: ProtocolConfig) -> int:
    """Steps per DDC window: round(ddc_window_s / Δ), at least 1."""
    return max(1, round(config.ddc_window_s / config.speed_dt_s))


def window_max(d: np.ndarray, w: int) -> float:
    """The largest sum of ``w`` consecutive values of ``d`` (each summed left to right); the
    sum of all when there are fewer."""
    n = d.shape[0]
    best = 0.0
    for j in range(max(1, n - w + 1)):
        s = 0.0
        for k in range(j, min(n, j + w)):
            s += float(d[k])
        best = max(best, s)
    return best


def ddc(rollout: Rollout, lanes: Sequence[LaneLike] | None, pose0: tuple[float, float, float],
        config: ProtocolConfig = DEFAULT) -> MetricResult:
    """DDC, driving direction compliance ∈ {0, 0.5, 1}: the distance driven against traffic (:func:`against_traffic` at the
    CG c_k with heading ψ_k, k = 1..Ns; a flagged step adds |c_k − c_{k−1}| =
    sqrt(Δx² + Δy²) in the ego frame, c_0 the CG at t0) in the worst window of
    :func:`ddc_window_steps` steps: 1 when ≤ ``ddc_full_m``, 0.5 when ≤ ``ddc_half_m``,
    else 0. Unavailable with ``lanes`` None (no map), no lanes, or a rollout not finite.
    Facts: ``against_m`` (that worst window's metres), ``first_against_step``."""
    if not rollout.finite:
        return MetricResult.unavailable(ROLLOUT_NOT_FINITE)
    if lanes is None:
        return MetricResult.unavailable(NO_MAP)
    if len(lanes) == 0:
        return MetricResult.unavailable(NO_LANES)
    x0, y0, yaw0 = pose0
    c0, s0 = math.cos(yaw0), math.sin(yaw0)
    ns = rollout.num_steps
    dist = np.zeros(ns)
    first = None
    for k in range(1, ns + 1):
        cx, cy = float(rollout.cg_xy[k, 0]), float(rollout.cg_xy[k, 1])
        c, s = math.cos(float(rollout.yaw[k])), math.sin(float(rollout.yaw[k]))
        px, py = ego_to_world(cx, cy, pose0)
        hx, hy = c0 * c - s0 * s, s0 * c + c0 * s
        if against_traffic(px, py, hx, hy, lanes, config.ddc_direction_tolerance_rad):
            ddx = cx - float(rollout.cg_xy[k - 1, 0])
            ddy = cy - float(rollout.cg_xy[k - 1, 1])
            dist[k - 1] = math.sqrt(ddx * ddx + ddy * ddy)
            first = k if first is None else first
    worst = window_max(dist, ddc_window_steps(config))
    value = 1.0 if worst <= config.ddc_full_m else 0.5 if worst <= config.ddc_half_m else 0.0
    facts = {"against_m": worst}
    if first is not None:
        facts["first_against_step"] = first
    return MetricResult(value, None, facts)
