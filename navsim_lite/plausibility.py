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

from . import check_ego
from . import check_kernels as kern
from .arrays import joined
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


def _span(clip: Clip, n: int) -> tuple[int, int]:
    """(first, last) egomotion time of a clip (µs); (1, 0) without egomotion or observations:
    nothing is checked."""
    t = clip.ego.t_us
    return (1, 0) if len(t) == 0 or n == 0 else (int(t[0]), int(t[-1]))


_EMPTY = np.zeros(0)


def _compiled(ego) -> bool:
    """Whether :func:`check_ego.clip_ego_queries` computes exactly what numpy does on this
    egomotion: int64 times and float64 columns (another dtype rounds differently in numpy)."""
    return ego.t_us.dtype == np.int64 and all(
        a is None or a.dtype == np.float64
        for a in (ego.x, ego.y, ego.yaw, ego.speed, ego.vx, ego.vy))


def _ego_values(jobs, sizes, t0_us, full, r, offsets):
    """Per observation the recorded speed at t0 (m/s; np.interp of ``sample_speeds``, NaN as
    0; 0 without egomotion) and, for the ``r`` observations with ``full`` set (in order), the
    world x, y and unwrapped yaw at t0 and x, y at t0 + ``offsets`` (µs): one compiled pass
    per clip, else numpy (:func:`_ego_values_numpy`)."""
    ns = offsets.size
    v0 = np.zeros(t0_us.size)
    x0, y0, yaw0 = np.empty(r), np.empty(r), np.empty(r)
    xw, yw = np.empty((r, ns)), np.empty((r, ns))
    a = k = 0
    for (clip, *_rest), m in zip(jobs, sizes):
        ego, b = clip.ego, a + m
        if m and len(ego):
            if _compiled(ego):
                sp, has_v = ego.speed, ego.vx is not None and ego.vy is not None
                k = check_ego.clip_ego_queries(
                    t0_us[a:b], full[a:b], offsets, np.ascontiguousarray(ego.t_us),
                    np.ascontiguousarray(ego.x), np.ascontiguousarray(ego.y),
                    np.ascontiguousarray(ego.yaw), _EMPTY if sp is None else sp,
                    _EMPTY if not has_v else ego.vx, _EMPTY if not has_v else ego.vy,
                    sp is not None, has_v,
                    v0[a:b], k, x0, y0, yaw0, xw, yw)
            else:
                k = _ego_values_numpy(ego, t0_us[a:b], full[a:b], offsets, v0[a:b], k,
                                      (x0, y0, yaw0, xw, yw))
        a = b
    return v0, x0, y0, yaw0, xw, yw


def _ego_values_numpy(ego, t0_us, full, offsets, v0, k, outs) -> int:
    """:func:`_ego_values` of one clip with numpy (any dtypes); returns the next row."""
    speeds = sample_speeds(ego)
    t = ego.t_us.astype(np.float64)
    v0[:] = np.interp(t0_us.astype(np.float64), t, np.nan_to_num(speeds, nan=0.0)) \
        if len(ego) > 1 else float(np.nan_to_num(speeds[0]))
    sel = t0_us[full]
    if not sel.size:
        return k
    x0, y0, yaw0, xw, yw = outs
    q = sel.astype(np.float64)
    b = k + sel.size
    x0[k:b] = np.interp(q, t, ego.x)
    y0[k:b] = np.interp(q, t, ego.y)
    yaw0[k:b] = np.interp(q, t, np.unwrap(np.asarray(ego.yaw, dtype=np.float64)))
    tq = (sel[:, None] + offsets).astype(np.float64)
    xw[k:b] = np.interp(tq, t, ego.x)
    yw[k:b] = np.interp(tq, t, ego.y)
    return b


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
    speed_xy = joined([j[3] for j in live])  # a view when the jobs share one array
    path_xy = joined([j[2] for j in live])
    spans = [_span(j[0], len(j[1])) for j in jobs]
    lo = np.repeat(np.array([e[0] for e in spans], dtype=np.int64), sizes)
    hi = np.repeat(np.array([e[1] for e in spans], dtype=np.int64), sizes)
    checked = (t0_us >= lo) & (t0_us <= hi)
    out["checked"] = checked
    dt = float(config.speed_dt_s)
    ns = speed_xy.shape[1]
    # recorded future at t0 + iΔ, i = 1..Ns, in each observation's ego frame
    offsets = np.round(np.arange(1, ns + 1) * dt * 1e6).astype(np.int64)
    full = checked & (t0_us + int(round(ns * dt * 1e6)) <= hi)
    rows = np.flatnonzero(full)
    v0, x0, y0, yaw0, xw, yw = _ego_values(jobs, sizes, t0_us, full, rows.size, offsets)
    m = max(1, int(round(ACCEL_WINDOW_S / dt)))
    idx = np.arange(0, ns + 1, m)  # windows over the waypoints, S_0 = origin first
    steps = np.full(max(idx.size - 1, 0), m * dt)
    if steps.size:
        steps[0] = m * dt / 2  # v0 is at t0, the first window's mean speed at its middle
    speed_xy = np.ascontiguousarray(speed_xy, dtype=np.float64)
    fast, accel = speed_accel(speed_xy, v0, idx, m * dt, steps, dt)
    out["speed"] = fast & checked
    if idx.size >= 2:
        out["acceleration"] = accel & checked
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
    if not rows.size:
        return out
    swapped, mirrored, undecided = check_ego.axis_flags(speed_xy, rows, xw, yw, x0, y0, yaw0,
                                                   AXIS_GAIN, AXIS_MIN_M, check_ego.DECIDE_TOL)
    out["swapped_axes"][rows] = swapped
    out["mirrored_y"][rows] = mirrored
    if undecided.any():  # near a threshold: numpy's exact expressions decide
        u = np.flatnonzero(undecided)
        for name, flags in zip(("swapped_axes", "mirrored_y"),
                               axis_flags_exact(speed_xy, rows[u], xw[u], yw[u], x0[u], y0[u],
                                                yaw0[u])):
            out[name][rows[u]] = flags
    return out


def speed_accel(speed_xy, v0, idx, win_dt, steps, dt) -> tuple[np.ndarray, np.ndarray]:
    """Per observation: a step between speed waypoints above ``MAX_SPEED_MPS``, a windowed
    acceleration above ``MAX_ACCEL_MPS2``; decided quickly where clear of the thresholds
    (:func:`check_ego.speed_accel_flags`), else by the exact loop."""
    fast, accel, undecided = check_ego.speed_accel_flags(
        speed_xy, v0, idx, win_dt, steps, dt, MAX_SPEED_MPS, MAX_ACCEL_MPS2,
        check_ego.DECIDE_TOL)
    if undecided.any():
        u = np.flatnonzero(undecided)
        fast[u], accel[u] = speed_accel_exact(speed_xy[u], v0[u], idx, win_dt, steps, dt)
    return fast, accel


def speed_accel_exact(speed_xy, v0, idx, win_dt, steps, dt) -> tuple[np.ndarray, np.ndarray]:
    """:func:`speed_accel` from the exact values (:func:`check_kernels.speed_accel_max`)."""
    seg_max, acc_max = kern.speed_accel_max(speed_xy, v0, idx, win_dt, steps)
    return seg_max / dt > MAX_SPEED_MPS, acc_max > MAX_ACCEL_MPS2


def axis_flags_exact(speed_xy, rows, xw, yw, x0, y0, yaw0) -> tuple[np.ndarray, np.ndarray]:
    """The swapped/mirrored flags of the observations ``rows`` from the exact expressions
    (numpy's cos/sin and row means around :func:`check_kernels.axis_errors`)."""
    err, swapped, mirrored = kern.axis_errors(speed_xy, rows, xw, yw, x0, y0, np.cos(yaw0),
                                              np.sin(yaw0))
    err = err.mean(axis=1)
    return tuple((e2 < AXIS_GAIN * err) & (err - e2 > AXIS_MIN_M)
                 for e2 in (swapped.mean(axis=1), mirrored.mean(axis=1)))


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
