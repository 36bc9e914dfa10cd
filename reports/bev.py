"""Bird's-eye-view pictures of one failure row (failures.parquet), like the paper's qualitative
figure: ego footprints along the rollout, predicted path and speed waypoints, the recorded
expert path, the obstacle boxes at the snapshot time (the first infraction), and the contact
marked with a cross labelled with its time. Where the row has map geometry, the drivable areas
(filled, light) and lane segments (outlines) lie under everything, and a DAC or DDC failure
marks the ego box at its first step outside (with the corner) or its CG at the first step
against traffic. Everything is in the ego frame of the observation; the picture shows x
(forward) up and y (left) to the left. matplotlib with the Agg backend, PNG bytes out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402
from matplotlib.path import Path as MplPath  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402

from reports.plots import fig_png, fit_title, legend_below  # noqa: E402

EGO = "#1f5fbf"
PRED = "#2ca02c"
SPEED = "#ff7f0e"
EXPERT = "#222222"
HIT = "#d62728"
OTHER = "#8c8c8c"
AREA = "#e3f1dc"  # drivable area fill
LANE = "#a9a9a9"  # lane segment outlines
OFF_MAP = "#d4007a"  # DAC / DDC marks (magenta: orange is the speed waypoints)
CORNER_INDEX = {"front_left": 0, "rear_left": 1, "rear_right": 2, "front_right": 3}  # box_corners
ASPECT = 0.75  # picture width / height (forward is up)


def box_corners(cx: float, cy: float, yaw: float, length: float, width: float) -> np.ndarray:
    """Corners (4, 2) of an oriented box, counter-clockwise."""
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])


def _clip(poly: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Keep the part of ``poly`` left of the directed edge a→b (Sutherland–Hodgman step)."""
    def side(p):
        return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])

    out = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        sp, sq = side(p), side(q)
        if sp >= 0:
            out.append(p)
        if (sp >= 0) != (sq >= 0):
            t = sp / (sp - sq)
            out.append(p + t * (q - p))
    return np.array(out) if out else np.zeros((0, 2))


def convex_intersection(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Intersection polygon of two convex counter-clockwise polygons (may be empty)."""
    out = np.asarray(p, dtype=float)
    for i in range(len(q)):
        if len(out) == 0:
            break
        out = _clip(out, q[i], q[(i + 1) % len(q)])
    return out


def polygon_area(p: np.ndarray) -> float:
    if len(p) < 3:
        return 0.0
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def contact_point(ego: np.ndarray, other: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and area of the overlap of two boxes; for touching or disjoint boxes, the midpoint
    of their closest corners and area 0."""
    inter = convex_intersection(ego, other)
    if len(inter) >= 3 and polygon_area(inter) > 1e-9:
        return inter.mean(axis=0), polygon_area(inter)
    if len(inter):
        return inter.mean(axis=0), 0.0
    d = np.linalg.norm(ego[:, None, :] - other[None, :, :], axis=2)
    i, j = np.unravel_index(int(np.argmin(d)), d.shape)
    return (ego[i] + other[j]) / 2.0, 0.0


def _arr(row: Mapping[str, Any], key: str) -> np.ndarray:
    v = row.get(key)
    if v is None:
        return np.zeros(0)
    return np.asarray([np.nan if x is None else x for x in v], dtype=float)


def _f(row: Mapping[str, Any], key: str, default: float = math.nan) -> float:
    v = row.get(key)
    return default if v is None else float(v)


def _uv(x, y):
    """Ego frame → picture: forward up, left to the left."""
    return -np.asarray(y), np.asarray(x)


def _patch(ax, corners, **kw):
    u, v = _uv(corners[:, 0], corners[:, 1])
    # clipped at the axes, so no part of the layout (measuring hundreds of map rings is slow)
    ax.add_patch(Polygon(np.column_stack([u, v]), closed=True, in_layout=False, **kw))


def snapshot_geometry(row: Mapping[str, Any]) -> dict[str, Any]:
    """Ego box at the snapshot, the highlighted box, and the contact point/area (or None)."""
    L, W = _f(row, "ego_length", 4.5), _f(row, "ego_width", 1.9)
    ego = box_corners(_f(row, "snapshot_ego_x", 0.0), _f(row, "snapshot_ego_y", 0.0),
                      _f(row, "snapshot_ego_yaw", 0.0), L, W)
    tracks = list(row.get("box_track") or [])
    hi = row.get("highlight_track")
    out: dict[str, Any] = {"ego": ego, "box": None, "contact": None, "area": None}
    if hi is not None and hi in tracks:
        j = tracks.index(hi)
        box = box_corners(row["box_x"][j], row["box_y"][j], row["box_yaw"][j],
                          row["box_length"][j], row["box_width"][j])
        out["box"] = box
        out["class"] = (row.get("box_class") or [None] * len(tracks))[j]
        if np.all(np.isfinite(box)) and np.all(np.isfinite(ego)):
            out["contact"], out["area"] = contact_point(ego, box)
    return out


def bev_figure(row: Mapping[str, Any], title: str | None = None, size_in: float = 5.0,
               dpi: int = 96):
    """The BEV picture of one failures.parquet row (a dict of its columns) as a matplotlib
    figure: the title wrapped to the figure's width, the legend under the picture."""
    fig, ax = plt.subplots(figsize=(size_in * ASPECT, size_in * 1.08), dpi=dpi,
                           layout="constrained")
    _draw(ax, row)
    if title:
        fit_title(fig, title, fontsize=10)
    legend_below(fig, *ax.get_legend_handles_labels(), fontsize=8)
    return fig


def render_bev(row: Mapping[str, Any], title: str | None = None, size_in: float = 5.0,
               dpi: int = 96) -> bytes:
    """PNG bytes of :func:`bev_figure`."""
    return fig_png(bev_figure(row, title, size_in, dpi))


def short_track(track) -> str:
    """A track id short enough for a label in the picture (a UUID: its first 8 characters);
    the card beside the picture names it in full."""
    t = str(track)
    return t if len(t) <= 12 else t[:8] + "…"


def _draw(ax, row: Mapping[str, Any]) -> None:
    """The failure snapshot of one failures.parquet ``row`` on ``ax``, in the ego frame at t0
    (x forward drawn up, y left drawn left; metres)."""
    L, W = _f(row, "ego_length", 4.5), _f(row, "ego_width", 1.9)
    ra = _f(row, "ego_rear_axle_to_center", L / 4.0)
    pts = [np.array([[0.0, 0.0]])]  # every drawn point, for the view limits
    _draw_map(ax, row)
    _draw_plans(ax, row, pts)
    _draw_rollout(ax, row, L, W, ra, pts)
    _draw_snapshot(ax, row, pts)
    _draw_map_failure(ax, row, L, W)
    _frame(ax, pts)
    _labels_inside(ax)


def _labels_inside(ax) -> None:
    """Labels next to a point run towards the picture's centre (right of the point in the left
    half, left of it in the right half), so they stay inside the axes; they take no part in the
    layout and are clipped at the axes rather than at the figure's edge."""
    x0, x1 = ax.get_xlim()
    for ann in ax.texts:
        if not hasattr(ann, "xyann"):
            continue
        if ann.xy[0] > (x0 + x1) / 2.0:
            ann.xyann = (-abs(ann.xyann[0]), ann.xyann[1])
            ann.set_horizontalalignment("right")
        ann.set_in_layout(False)
        ann.set_clip_on(True)


def _rings(row: Mapping[str, Any], kx: str, ky: str) -> list[np.ndarray]:
    """The rings (k, 2) of a list<list<float64>> pair of columns (none when null)."""
    xs, ys = row.get(kx) or [], row.get(ky) or []
    out = []
    for rx, ry in zip(xs, ys):
        if rx is not None and ry is not None and len(rx) >= 3 and len(rx) == len(ry):
            out.append(np.column_stack([np.asarray(rx, float), np.asarray(ry, float)]))
    return out


def _holes(rings: list[np.ndarray]) -> list[bool]:
    """Which rings are holes: every vertex strictly inside another ring (the rows list outer
    rings and holes alike)."""
    paths = [MplPath(r) for r in rings]
    return [any(j != i and paths[j].contains_points(r).all() for j in range(len(rings)))
            for i, r in enumerate(rings)]


def _draw_map(ax, row: Mapping[str, Any]) -> None:
    """Drivable areas (opaque light fill, so overlapping areas read as one; holes blank) and
    lane polygons (outlines) under everything else; they do not widen the view."""
    rings = _rings(row, "map_areas_x", "map_areas_y")
    holes = _holes(rings)
    first = holes.index(False) if False in holes else -1
    for k, (ring, hole) in enumerate(zip(rings, holes)):
        _patch(ax, ring, fill=True, fc="white" if hole else AREA, ec="none",
               zorder=0.6 if hole else 0.5, label="drivable area" if k == first else None)
    for k, ring in enumerate(_rings(row, "map_lanes_x", "map_lanes_y")):
        _patch(ax, ring, fill=False, ec=LANE, lw=0.6, zorder=1,
               label="lane segments" if k == 0 else None)


def _step_pose(row: Mapping[str, Any], step) -> tuple[float, float, float] | None:
    """CG pose (x, y, ψ) of rollout step ``step`` (1..Ns; the arrays hold steps 1..Ns)."""
    cx, cy, cyaw = _arr(row, "rollout_cg_x"), _arr(row, "rollout_cg_y"), _arr(row, "rollout_yaw")
    if step is None or not 1 <= int(step) <= min(len(cx), len(cy), len(cyaw)):
        return None
    k = int(step) - 1
    pose = (float(cx[k]), float(cy[k]), float(cyaw[k]))
    return pose if all(math.isfinite(v) for v in pose) else None


def _draw_map_failure(ax, row: Mapping[str, Any], L: float, W: float) -> None:
    """DAC = 0: the ego box at its first step outside, the first outside corner as a dot;
    DDC < 1: the CG at the first step against traffic."""
    if row.get("dac") == 0.0:
        pose = _step_pose(row, row.get("dac_outside_step"))
        if pose is not None:
            box = box_corners(*pose, L, W)
            _patch(ax, box, fill=False, ec=OFF_MAP, lw=1.8, zorder=8,
                   label=f"off the drivable area (step {int(row['dac_outside_step'])})")
            j = CORNER_INDEX.get(str(row.get("dac_outside_corner")))
            if j is not None:
                ax.plot(*_uv(box[j, 0], box[j, 1]), "o", color=OFF_MAP, ms=6, zorder=10)
    ddc = row.get("ddc")
    if ddc is not None and ddc < 1.0:
        pose = _step_pose(row, row.get("ddc_first_against_step"))
        if pose is not None:
            ax.plot(*_uv(pose[0], pose[1]), "D", color=OFF_MAP, ms=6, zorder=10,
                    label="first step against traffic")


def _draw_plans(ax, row: Mapping[str, Any], pts: list[np.ndarray]) -> None:
    """The recorded expert path, the predicted path and the speed waypoints."""
    ex, ey = _arr(row, "expert_x"), _arr(row, "expert_y")
    if len(ex) and len(ex) == len(ey):
        ax.plot(*_uv(ex, ey), "--", color=EXPERT, lw=1.4, label="recorded expert", zorder=9)
        pts.append(np.column_stack([ex, ey]))
    px, py = _arr(row, "pred_path_x"), _arr(row, "pred_path_y")
    if len(px) and len(px) == len(py):
        ax.plot(*_uv(px, py), "-", color=PRED, lw=1.5, marker=".", ms=3,
                label="predicted path", zorder=4)
        pts.append(np.column_stack([px, py]))
    sx, sy = _arr(row, "pred_speed_x"), _arr(row, "pred_speed_y")
    if len(sx) and len(sx) == len(sy):
        ax.plot(*_uv(sx, sy), "o", color=SPEED, ms=2.5, label="speed waypoints", zorder=5)
        pts.append(np.column_stack([sx, sy]))


def _draw_rollout(ax, row: Mapping[str, Any], L: float, W: float, ra: float,
                  pts: list[np.ndarray]) -> None:
    """The ego box at t0 (``ra``: rear axle to centre, m), the rollout's rear-axle path and
    ego footprints along it."""
    # ego footprints along the rollout (t0, then every 0.5 s, the last at the horizon)
    rx, ry = _arr(row, "rollout_x"), _arr(row, "rollout_y")
    cx, cy, cyaw = _arr(row, "rollout_cg_x"), _arr(row, "rollout_cg_y"), _arr(row, "rollout_yaw")
    _patch(ax, box_corners(ra, 0.0, 0.0, L, W), fill=True, fc=EGO, alpha=0.15, ec=EGO, lw=0.8,
           zorder=2)
    if len(rx) and len(rx) == len(ry):
        ax.plot(*_uv(np.r_[0.0, rx], np.r_[0.0, ry]), "-", color=EGO, lw=1.6,
                label="rollout (rear axle)", zorder=6)
        pts.append(np.column_stack([rx, ry]))
    n = len(cx)
    if n and len(cy) == n and len(cyaw) == n:
        steps = sorted(set(list(range(4, n, 5)) + [n - 1]))
        for k in steps:
            if not (np.isfinite(cx[k]) and np.isfinite(cy[k]) and np.isfinite(cyaw[k])):
                continue
            a = 0.25 + 0.6 * (k + 1) / n
            _patch(ax, box_corners(cx[k], cy[k], cyaw[k], L, W), fill=False, ec=EGO, lw=0.8,
                   alpha=a, zorder=6)


def _draw_snapshot(ax, row: Mapping[str, Any], pts: list[np.ndarray]) -> None:
    """The obstacles at the snapshot time, the highlighted track, the ego box then and the
    contact point."""
    geo = snapshot_geometry(row)
    tracks = list(row.get("box_track") or [])
    hi = row.get("highlight_track")
    for j, tr in enumerate(tracks):
        corners = box_corners(row["box_x"][j], row["box_y"][j], row["box_yaw"][j],
                              row["box_length"][j], row["box_width"][j])
        if tr == hi:
            continue
        _patch(ax, corners, fill=True, fc=OTHER, alpha=0.35, ec="#555555", lw=0.8, zorder=3)
    if geo["box"] is not None:
        _patch(ax, geo["box"], fill=True, fc=HIT, alpha=0.45, ec=HIT, lw=1.4, zorder=7,
               label=f"track {short_track(hi)}")
        pts.append(geo["box"])
        c = geo["box"].mean(axis=0)
        u, v = _uv(c[0], c[1])
        ax.annotate(f"{short_track(hi)}\n({geo.get('class') or '?'})", (u, v), xytext=(6, 6),
                    textcoords="offset points", fontsize=9, color=HIT, zorder=9)
    t_snap = _f(row, "snapshot_time_s")
    # NC fault first, else TTC (the ego box is then the constant-velocity projection), else
    # the map terms, else comfort
    what = next((w for w, k in (("NC", "nc"), ("TTC", "ttc"), ("DAC", "dac"), ("DDC", "ddc"))
                 if row.get(k) == 0.0), "C")
    if not math.isfinite(t_snap):
        ego_label = "ego at snapshot"
    elif what == "TTC":
        ego_label = f"ego projected to +{t_snap:.1f} s"
    else:
        ego_label = f"ego at +{t_snap:.1f} s"
    _patch(ax, geo["ego"], fill=True, fc=EGO, alpha=0.35, ec=EGO, lw=1.6, zorder=8,
           label=ego_label)
    pts.append(geo["ego"])
    if geo["contact"] is not None:
        u, v = _uv(geo["contact"][0], geo["contact"][1])
        ax.plot([u], [v], marker="x", color=HIT, ms=11, mew=2.5, zorder=10)
        if math.isfinite(t_snap):
            tag = {"NC": "", "TTC": "TTC ", "DAC": "", "DDC": "", "C": "comfort "}[what]
            ax.annotate(f"{tag}+{t_snap:.1f} s", (u, v), xytext=(8, -12), textcoords="offset points",
                        fontsize=9, color=HIT, fontweight="bold", zorder=10)


def _frame(ax, pts: list[np.ndarray]) -> None:
    """View limits around every drawn point (in the picture's aspect ratio) and the axes."""
    allp = np.vstack([p for p in pts if len(p)])
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    lo, hi_ = allp.min(axis=0) - 4.0, allp.max(axis=0) + 4.0
    # forward span (vertical) and lateral span (horizontal) in the picture's aspect ratio
    span = max(float(hi_[0] - lo[0]), float(hi_[1] - lo[1]) / ASPECT, 16.0)
    wspan = span * ASPECT
    mid = (lo + hi_) / 2.0
    ax.set_xlim(-(mid[1] + wspan / 2), -(mid[1] - wspan / 2))
    ax.set_ylim(mid[0] - span / 2, mid[0] + span / 2)
    ax.set_aspect("equal")
    ax.xaxis.set_major_formatter(FuncFormatter(lambda val, _: f"{-val + 0.0:g}"))
    ax.set_xlabel("y (m, left +)", fontsize=9)
    ax.set_ylabel("x (m, forward)", fontsize=9)
    ax.tick_params(labelsize=9)
    ax.grid(True, lw=0.3, alpha=0.5)
