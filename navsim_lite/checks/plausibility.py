"""Plausibility checks of the predictions in ``score`` (docs/protocol.md#10-plausibility-checks).

A prediction in the wrong frame (world coordinates, swapped or mirrored axes) or with the
wrong units still rolls out and still gets a score, often a flattering one. Per observation,
these checks flag waypoints that no car could follow or that fit the recorded future far
better after swapping or mirroring the axes, negating x, or turning them by the ego's world
heading at t0 (world-frame offsets); the run reports the share of flagged observations
per check (terminal footer, ``summary.json`` ``plausibility``, the report's top), and
``score --strict`` makes a check above its share threshold an error.

Everything here is in the ego frame of each observation (x forward, y left, metres), seconds
and m/s; it only reads the predictions and the recorded egomotion, through the engine's own
kernels (``engines/fast/kernels/ego.py``: the pose and speed at t0, the recorded future), and
decides each observation in one kernel (``engines/fast/kernels/checks.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_adapters.canonical import Clip
from metrics.config import ProtocolConfig
from navsim_lite.engines.fast.flat import flat_egomotion
from navsim_lite.engines.fast.kernels import checks as kc
from navsim_lite.engines.fast.kernels import ego as ke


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
    Check("backwards", "the speed waypoints fit the recorded future much better with x "
                       "negated: they point backwards (a negated speed_x?)", 0.05),
    Check("world_rotation", "the speed waypoints fit the recorded future much better turned "
                            "by the ego's heading at t0: world-frame offsets (p − p0) not "
                            "rotated into the ego frame (by −yaw at t0)?", 0.05),
)
CHECK_NAMES = tuple(c.name for c in CHECKS)
DOC = "docs/protocol.md#10-plausibility-checks"


def observation_flags(clip: Clip, t0_us: np.ndarray, path_xy: np.ndarray,
                      speed_xy: np.ndarray, config: ProtocolConfig) -> dict[str, np.ndarray]:
    """Per-observation flags of every check, and ``checked`` (egomotion covers t0; the axis
    checks need [t0, t0 + H] as well). ``path_xy`` (n, Np, 2), ``speed_xy`` (n, Ns, 2)."""
    return part_flags([(clip, t0_us, path_xy, speed_xy)], config)


def part_flags(jobs, config: ProtocolConfig) -> dict[str, np.ndarray]:
    """:func:`observation_flags` of several clips' jobs ``(clip, t0_us, path_xy, speed_xy)``,
    concatenated in job order: the recorded ego of every observation from the scoring kernels,
    then :func:`check_flags`."""
    jobs = [(c, np.asarray(t, dtype=np.int64), p, s) for c, t, p, s in jobs]
    live = [j for j in jobs if len(j[1])]
    if len({(j[2].shape[1:], j[3].shape[1:]) for j in live}) > 1:  # not one predictions file
        per = [part_flags([j], config) for j in jobs]
        return {k: np.concatenate([f[k] for f in per]) for k in ("checked", *CHECK_NAMES)}
    if not live:
        n = sum(len(j[1]) for j in jobs)
        return {k: np.zeros(n, dtype=bool) for k in ("checked", *CHECK_NAMES)}
    speed_xy = np.ascontiguousarray(np.concatenate([j[3] for j in live]), dtype=np.float64)
    path_xy = np.ascontiguousarray(np.concatenate([j[2] for j in live]), dtype=np.float64)
    ego = recorded_ego([j[0] for j in live], [j[1] for j in live], speed_xy.shape[1], config)
    return check_flags(speed_xy, path_xy, *ego, config)


def recorded_ego(clips: list[Clip], t0_us: list[np.ndarray], ns: int, config: ProtocolConfig
                 ) -> tuple[np.ndarray, ...]:
    """What :func:`check_flags` reads of the egomotion, from the scoring kernels, for the
    observations ``t0_us[c]`` of each clip c, concatenated: (checked, v0, yaw0, future_xy
    (n, ns, 2), future_ok)."""
    t0 = np.concatenate(t0_us).astype(np.int64)
    e = flat_egomotion(clips, arc=False)
    t, x, y, yaw, spd = e.t, e.x, e.y, e.yaw, e.v
    sizes = [len(s) for s in t0_us]
    lo, hi = np.repeat(e.lo, sizes), np.repeat(e.hi, sizes)
    pose = np.zeros((t0.size, 4))
    code = np.zeros(t0.size, dtype=np.int64)
    ke.ego_at_t0(t, x, y, yaw, spd, lo, hi, t0, pose, code)
    checked = code != ke.NO_EGO_T0
    v0 = np.where(checked, np.nan_to_num(pose[:, 3]), 0.0)  # no speed at t0: 0
    yaw0 = np.where(checked, pose[:, 2], 0.0)
    future = np.empty((t0.size, ns, 2))
    future_ok = np.zeros(t0.size, dtype=np.bool_)
    ke.recorded_future(t, x, y, yaw, lo, np.where(checked, hi, lo), t0, pose, config.dt_us,
                       future, future_ok)
    return checked, v0, yaw0, future, future_ok


def check_flags(speed_xy: np.ndarray, path_xy: np.ndarray, checked: np.ndarray,
                v0: np.ndarray, yaw0: np.ndarray, future_xy: np.ndarray,
                future_ok: np.ndarray, config: ProtocolConfig) -> dict[str, np.ndarray]:
    """The flags of every check from the values scoring computes: ``checked`` (the egomotion
    covers t0), ``v0`` the recorded speed at t0 (m/s, 0 where unknown), ``yaw0`` the ego's
    world heading at t0 (rad, 0 where unknown), ``future_xy``
    (n, Ns, 2) the recorded rear axle at t0 + iΔ in the ego frame (``future_ok``: the
    egomotion reaches t0 + Ns·Δ). ``speed_xy`` (n, Ns, 2) and ``path_xy`` (n, Np, 2)
    float64, C-contiguous."""
    dt = float(config.speed_dt_s)
    head_k = int(np.clip(round(PATH_HEADING_AT_M / config.path_spacing_m), 1,
                         max(path_xy.shape[1], 1))) - 1
    out = np.zeros((speed_xy.shape[0], len(CHECK_NAMES)), dtype=np.bool_)
    kc.plausibility_flags(speed_xy, path_xy, np.asarray(checked, dtype=np.bool_),
                          np.asarray(v0, dtype=np.float64), np.asarray(yaw0, dtype=np.float64),
                          future_xy,
                          np.asarray(future_ok, dtype=np.bool_), dt, config.path_spacing_m,
                          head_k, max(1, int(round(ACCEL_WINDOW_S / dt))), MAX_SPEED_MPS,
                          MAX_ACCEL_MPS2, FIRST_WAYPOINT_SLACK_M, FORWARD_SPEED_MPS,
                          MAX_PATH_ANGLE_RAD, AXIS_GAIN, AXIS_MIN_M, out)
    flags = {"checked": np.asarray(checked, dtype=bool).copy()}
    flags.update((name, out[:, k].copy()) for k, name in enumerate(CHECK_NAMES))
    return flags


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
