"""Planar geometry: SE(2) frame changes, angle wrapping, oriented-box intersection (SAT).

Boxes are closed rectangles: touching boxes intersect. Headings are given as (cos, sin) pairs
so that every engine feeds the same floating-point numbers into the same formula.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap radians to [-π, π)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def lerp_angle(a0, a1, w):
    """Interpolate headings on the shortest arc: a0 + w·wrap(a1 − a0) (not re-wrapped)."""
    return a0 + w * wrap_angle(np.asarray(a1) - np.asarray(a0))


def to_frame(x, y, x0: float, y0: float, yaw0: float):
    """Express world points (x, y) in the frame with origin (x0, y0) and heading yaw0."""
    c, s = np.cos(yaw0), np.sin(yaw0)
    dx = np.asarray(x, dtype=np.float64) - x0
    dy = np.asarray(y, dtype=np.float64) - y0
    return c * dx + s * dy, -s * dx + c * dy


def boxes_intersect(ax, ay, ac, as_, al, aw, bx, by, bc, bs, bl, bw):
    """Closed oriented-rectangle intersection by the separating-axis theorem (broadcasting).

    Box = centre (x, y), heading as (cos, sin), length along the heading, width across it.
    Returns True where no axis separates the boxes strictly (touching counts as intersecting).
    """
    dx = bx - ax
    dy = by - ay
    ahl, ahw = 0.5 * al, 0.5 * aw
    bhl, bhw = 0.5 * bl, 0.5 * bw
    # Relative rotation terms, shared by all four axes.
    cc = np.abs(ac * bc + as_ * bs)  # |ua·ub| = |va·vb|
    cs = np.abs(ac * bs - as_ * bc)  # |ua·vb| = |va·ub|
    # Axis ua of box A
    ok = np.abs(dx * ac + dy * as_) <= ahl + bhl * cc + bhw * cs
    # Axis va of box A
    ok = ok & (np.abs(-dx * as_ + dy * ac) <= ahw + bhl * cs + bhw * cc)
    # Axis ub of box B
    ok = ok & (np.abs(dx * bc + dy * bs) <= bhl + ahl * cc + ahw * cs)
    # Axis vb of box B
    ok = ok & (np.abs(-dx * bs + dy * bc) <= bhw + ahl * cs + ahw * cc)
    return ok


def box_corners(x, y, yaw, length, width) -> np.ndarray:
    """Corners (…, 4, 2) counter-clockwise from front-left... for drawing and shapely tests."""
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = 0.5 * np.asarray(length), 0.5 * np.asarray(width)
    ox = np.stack([hl, -hl, -hl, hl], axis=-1)
    oy = np.stack([hw, hw, -hw, -hw], axis=-1)
    cx = np.asarray(x)[..., None] + ox * np.asarray(c)[..., None] - oy * np.asarray(s)[..., None]
    cy = np.asarray(y)[..., None] + ox * np.asarray(s)[..., None] + oy * np.asarray(c)[..., None]
    return np.stack([cx, cy], axis=-1)


def polyline_arclength(xy: np.ndarray) -> np.ndarray:
    """Cumulative arc length (M,) of a polyline (M, 2), starting at 0."""
    seg = np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))
    return np.concatenate([[0.0], np.cumsum(seg)])


def project_to_polyline(xy: np.ndarray, point) -> float:
    """Arc length of the point of the polyline nearest to ``point``.

    Ties go to the smallest arc length (the earliest segment). Zero-length segments are points."""
    p = np.asarray(point, dtype=np.float64)
    a, b = xy[:-1], xy[1:]
    ab = b - a
    denom = ab[:, 0] ** 2 + ab[:, 1] ** 2
    ap = p - a
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(denom > 0, (ap[:, 0] * ab[:, 0] + ap[:, 1] * ab[:, 1]) / denom, 0.0)
    u = np.clip(u, 0.0, 1.0)
    qx = a[:, 0] + u * ab[:, 0]
    qy = a[:, 1] + u * ab[:, 1]
    d2 = (qx - p[0]) ** 2 + (qy - p[1]) ** 2
    s = polyline_arclength(xy)
    k = int(np.argmin(d2))  # first minimum
    return float(s[k] + u[k] * np.sqrt(denom[k]))
