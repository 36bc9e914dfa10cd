"""Plausibility checks of the predictions in ``score`` (docs/protocol.md#10-plausibility-checks).

A prediction in the wrong frame (world coordinates, swapped or mirrored axes) or with the
wrong units still rolls out and still gets a score, often a flattering one. Per observation,
these checks flag waypoints that no car could follow or that fit the recorded future far
better after swapping or mirroring the axes; the run reports the share of flagged observations
per check (terminal footer, ``summary.json`` ``plausibility``, the report's top), and
``score --strict`` makes a check above its share threshold an error.

Everything here is in the ego frame of each observation (x forward, y left, metres), seconds
and m/s; it only reads the predictions and the recorded egomotion. Vectorised over the
observations of a clip (one ``np.interp`` per column), so it costs little next to scoring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_adapters.canonical import Clip
from metrics.config import ProtocolConfig

from . import check_kernels as kern
from .scene import sample_speeds


@dataclass(frozen=True)
class Check:
    name: str
    what: str  # what a flagged observation shows
    threshold: float  # share of checked observations above which the run is flagged


# Per-observation thresholds (docs/protocol.md#10-plausibility-checks)
MAX_SPEED_MPS = 70.0  # 252 km/h: above any road car's reach in traffic
MAX_ACCEL_MPS2 = 15.0  # |dv/dt| over 0.5 s windows: 1.5 g, beyond a road tyre's grip
ACCEL_WINDOW_S = 0.5
FIRST_WAYPOINT_SLACK_M = 5.0  # first waypoint farther than v0·Δ (speed) / spacing (path) + this
FORWARD_SPEED_MPS = 2.0  # "the ego drives forwards": recorded speed at t0 above this
PATH_HEADING_AT_M = 5.0  # the path's direction is read at this arc length
MAX_PATH_ANGLE_RAD = np.deg2rad(60.0)  # backwards or sideways beyond this
AXIS_GAIN = 0.5  # a transformed prediction fits the recorded future this much better ...
AXIS_MIN_M = 1.0  # ... and by at least this mean distance
WORLD_FRAME_SHARE = 0.5  # first waypoints this often far from the origin: world frame

CHECKS = (
    Check("speed", f"implied speed above {MAX_SPEED_MPS:g} m/s between waypoints", 0.01),
    Check("acceleration", f"implied acceleration above {MAX_ACCEL_MPS2:g} m/s² over "
                          f"{ACCEL_WINDOW_S:g} s", 0.01),
    Check("first_waypoint", f"first waypoint more than {FIRST_WAYPOINT_SLACK_M:g} m beyond "
                            "where the ego can be after one step", 0.01),
    Check("path_direction", "path points backwards or sideways (> 60° at 5 m) while the ego "
                            f"drives forwards (> {FORWARD_SPEED_MPS:g} m/s)", 0.05),
    Check("swapped_axes", "the speed waypoints fit the recorded future much better with x "
                          "and y swapped", 0.05),
    Check("mirrored_y", "the speed waypoints fit the recorded future much better with y "
                        "mirrored (y → −y)", 0.05),
)
CHECK_NAMES = tuple(c.name for c in CHECKS)
DOC = "docs/protocol.md#10-plausibility-checks"


def observation_flags(clip: Clip, t0_us: np.ndarray, path_xy: np.ndarray,
                      speed_xy: np.ndarray, config: ProtocolConfig) -> dict[str, np.ndarray]:
    """Per-observation flags of every check, and ``checked`` (egomotion covers t0; the axis
    checks need [t0, t0 + H] as well). ``path_xy`` (n, Np, 2), ``speed_xy`` (n, Ns, 2)."""
    return part_flags([(clip, t0_us, path_xy, speed_xy)], config)


def _clip_ego(clip: Clip, t0_us: np.ndarray):
    """Per clip: (first, last) egomotion time (µs; (1, 0) without egomotion: nothing is
    checked), the recorded speed at each t0 (m/s, 0 where unknown), and the arrays the axis
    checks interpolate (times as float64 µs, x, y, unwrapped yaw)."""
    ego = clip.ego
    n = len(t0_us)
    if len(ego) == 0 or n == 0:
        return 1, 0, np.zeros(n), None
    speeds = sample_speeds(ego)
    t = ego.t_us.astype(np.float64)
    v0 = np.interp(t0_us.astype(np.float64), t, np.nan_to_num(speeds, nan=0.0)) \
        if len(ego) > 1 else np.full(n, float(np.nan_to_num(speeds[0])))
    return int(ego.t_us[0]), int(ego.t_us[-1]), v0, t


def part_flags(jobs, config: ProtocolConfig) -> dict[str, np.ndarray]:
    """:func:`observation_flags` of several clips' jobs ``(clip, t0_us, path_xy, speed_xy)``,
    concatenated in job order. The egomotion is interpolated clip by clip; everything else is
    element-wise or per row, so it runs once over all the observations (the same operations
    on the same values as clip by clip: the same flags)."""
    jobs = [(c, np.asarray(t, dtype=np.int64), p, s) for c, t, p, s in jobs]
    sizes = [len(j[1]) for j in jobs]
    n = int(sum(sizes))
    out = {name: np.zeros(n, dtype=bool) for name in CHECK_NAMES}
    out["checked"] = np.zeros(n, dtype=bool)
    live = [j for j in jobs if len(j[1])]
    if not live:
        return out
    if len({(j[2].shape[1:], j[3].shape[1:]) for j in live}) > 1:  # not one predictions file
        per = [part_flags([j], config) for j in jobs]
        return {k: np.concatenate([f[k] for f in per]) for k in out}
    t0_us = np.concatenate([j[1] for j in jobs])
    speed_xy = np.concatenate([j[3] for j in live]) if len(live) > 1 else live[0][3]
    path_xy = np.concatenate([j[2] for j in live]) if len(live) > 1 else live[0][2]
    egos = [_clip_ego(j[0], j[1]) for j in jobs]
    lo = np.repeat(np.array([e[0] for e in egos], dtype=np.int64), sizes)
    hi = np.repeat(np.array([e[1] for e in egos], dtype=np.int64), sizes)
    v0 = np.concatenate([e[2] for e in egos])
    checked = (t0_us >= lo) & (t0_us <= hi)
    out["checked"] = checked
    dt = float(config.speed_dt_s)
    ns = speed_xy.shape[1]
    m = max(1, int(round(ACCEL_WINDOW_S / dt)))
    idx = np.arange(0, ns + 1, m)  # windows over the waypoints, S_0 = origin first
    steps = np.full(max(idx.size - 1, 0), m * dt)
    if steps.size:
        steps[0] = m * dt / 2  # v0 is at t0, the first window's mean speed at its middle
    seg_max, acc_max = kern.speed_accel_max(np.ascontiguousarray(speed_xy, dtype=np.float64),
                                            np.ascontiguousarray(v0, dtype=np.float64), idx,
                                            m * dt, steps)
    out["speed"] = (seg_max / dt > MAX_SPEED_MPS) & checked
    if idx.size >= 2:
        out["acceleration"] = (acc_max > MAX_ACCEL_MPS2) & checked
    d_speed = np.hypot(speed_xy[:, 0, 0], speed_xy[:, 0, 1])
    far = d_speed > v0 * dt + FIRST_WAYPOINT_SLACK_M
    if path_xy.shape[1]:
        d_path = np.hypot(path_xy[:, 0, 0], path_xy[:, 0, 1])
        far |= d_path > config.path_spacing_m + FIRST_WAYPOINT_SLACK_M
        k = int(np.clip(round(PATH_HEADING_AT_M / config.path_spacing_m), 1,
                        path_xy.shape[1])) - 1
        px, py = path_xy[:, k, 0], path_xy[:, k, 1]
        angle = np.abs(np.arctan2(py, px))
        out["path_direction"] = (checked & (v0 > FORWARD_SPEED_MPS) & (np.hypot(px, py) > 0.5)
                                 & (angle > MAX_PATH_ANGLE_RAD))
    out["first_waypoint"] = far & checked
    # recorded future at t0 + iΔ, i = 1..Ns, in each observation's ego frame
    t_end = t0_us + int(round(ns * dt * 1e6))
    full = checked & (t_end <= hi)
    if not full.any():
        return out
    rows = np.flatnonzero(full)
    tq = t0_us[rows, None] + np.round(np.arange(1, ns + 1) * dt * 1e6).astype(np.int64)
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    cut = np.searchsorted(rows, bounds)  # rows[cut[c]:cut[c + 1]] are clip c's
    x0, y0, yaw0, xw, yw = [], [], [], [], []
    for c, (clip, *_rest) in enumerate(jobs):
        a, b = cut[c], cut[c + 1]
        if a == b:
            continue
        ego, t = clip.ego, egos[c][3]
        ex = np.ascontiguousarray(ego.x, dtype=np.float64)
        ey = np.ascontiguousarray(ego.y, dtype=np.float64)
        q = t0_us[rows[a:b]].astype(np.float64)
        qx, qy = kern.interp2(q, t, ex, ey)  # = np.interp, one search for both
        x0.append(qx)
        y0.append(qy)
        yaw0.append(np.interp(q, t, np.unwrap(np.asarray(ego.yaw, dtype=np.float64))))
        qx, qy = kern.interp2(tq[a:b].astype(np.float64).ravel(), t, ex, ey)
        xw.append(qx)
        yw.append(qy)
    x0, y0, yaw0 = np.concatenate(x0), np.concatenate(y0), np.concatenate(yaw0)
    xw = np.concatenate(xw).reshape(rows.size, ns)
    yw = np.concatenate(yw).reshape(rows.size, ns)
    err, swapped, mirrored = kern.axis_errors(
        np.ascontiguousarray(speed_xy, dtype=np.float64), rows, xw, yw, x0, y0,
        np.cos(yaw0), np.sin(yaw0))
    err = err.mean(axis=1)
    for name, dist in (("swapped_axes", swapped), ("mirrored_y", mirrored)):
        e2 = dist.mean(axis=1)
        out[name][rows] = (e2 < AXIS_GAIN * err) & (err - e2 > AXIS_MIN_M)
    return out


def count_flags(clip_id: str, t0_us: np.ndarray, flags: dict[str, np.ndarray],
                into: dict | None = None) -> dict:
    """Add one clip's flags to a part's counts ``{"n_checked", "counts", "examples"}``
    (the example is the first flagged observation of each check, in scoring order)."""
    acc = into if into is not None else {"n_checked": 0, "counts": dict.fromkeys(CHECK_NAMES, 0),
                                         "examples": {}}
    acc["n_checked"] += int(flags["checked"].sum())
    for name in CHECK_NAMES:
        f = flags[name]
        k = int(f.sum())
        if k:
            acc["counts"][name] += k
            if name not in acc["examples"]:
                acc["examples"][name] = [clip_id, int(t0_us[int(np.argmax(f))])]
    return acc


def part_counts(jobs, config: ProtocolConfig) -> dict:
    """The counts of a part's jobs ``(clip, t0_us, path_xy, speed_xy)``, in order: what
    :func:`count_flags` adds up clip by clip, from one :func:`part_flags` over the part."""
    flags = part_flags(jobs, config)
    acc = {"n_checked": int(flags["checked"].sum()), "counts": dict.fromkeys(CHECK_NAMES, 0),
           "examples": {}}
    if not len(flags["checked"]):
        return acc
    ends = np.cumsum([len(j[1]) for j in jobs])
    first = []
    for order, name in enumerate(CHECK_NAMES):
        f = flags[name]
        k = int(f.sum())
        if k:
            acc["counts"][name] = k
            i = int(np.argmax(f))
            c = int(np.searchsorted(ends, i, side="right"))
            first.append((c, order, name, i - (int(ends[c - 1]) if c else 0)))
    for c, _, name, i in sorted(first):  # in the order clip by clip counting meets them
        acc["examples"][name] = [jobs[c][0].clip_id, int(np.asarray(jobs[c][1])[i])]
    return acc


def strict_failure(block: dict | None) -> str | None:
    """``score --strict``: the error message when a check is raised (None when none is)."""
    if not block or not (block.get("warnings") or block.get("world_frame")):
        return None
    first = block["warnings"][0] if block.get("warnings") else WORLD_FRAME_TEXT
    return (f"--strict: {len(block.get('warnings') or [1])} plausibility check(s) failed; "
            f"first: {first} ({DOC})")


def merge_counts(parts: list[dict | None]) -> dict | None:
    """A run's plausibility block for summary.json from its parts' counts (in part order)."""
    parts = [p for p in parts if p]
    if not parts:
        return None
    n = sum(p["n_checked"] for p in parts)
    checks = {}
    warnings = []
    for c in CHECKS:
        k = sum(p["counts"].get(c.name, 0) for p in parts)
        ex = next((p["examples"][c.name] for p in parts if c.name in p["examples"]), None)
        share = k / n if n else 0.0
        warn = k > 0 and share > c.threshold
        checks[c.name] = {"n": k, "share": share, "threshold": c.threshold, "warning": warn,
                          "what": c.what, "example": ex}
        if warn:
            warnings.append(f"{c.name}: {k} of {n} observations ({100 * share:.1f} %) — "
                            f"{c.what}; e.g. clip '{ex[0]}' at t0 = {ex[1] / 1e6:.2f} s")
    world = n > 0 and checks["first_waypoint"]["n"] / n >= WORLD_FRAME_SHARE
    return {"n_checked": n, "checks": checks, "warnings": warnings, "world_frame": world,
            "doc": DOC}


WORLD_FRAME_TEXT = ("the predictions look like WORLD-FRAME coordinates: most first waypoints "
                    "lie far from the ego (the origin). Waypoints must be in the ego frame at "
                    "t0 (x forward, y left, rear axle at the origin); these scores are "
                    "meaningless")


def footer_lines(block: dict | None) -> list[str]:
    """Terminal lines for a run's plausibility block (empty when nothing is flagged)."""
    if not block:
        return []
    lines = []
    if block.get("world_frame"):
        lines.append(f"WARNING: {WORLD_FRAME_TEXT} ({block.get('doc', DOC)}).")
    if block["warnings"]:
        lines.append(f"Plausibility: {len(block['warnings'])} check(s) flag these predictions "
                     f"(thresholds: {block.get('doc', DOC)}; score --strict makes them "
                     f"errors):")
        lines += [f"  {w}" for w in block["warnings"]]
    else:
        minor = [f"{k} {v['n']}" for k, v in block["checks"].items() if v["n"]]
        lines.append(f"Plausibility: no check above its threshold on {block['n_checked']} "
                     "observations" + (f" (flagged: {', '.join(minor)})" if minor else ""))
    return lines
