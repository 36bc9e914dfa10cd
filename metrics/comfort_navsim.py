"""C under NAVSIM's comfort rules (docs/protocol.md, "Protocol variants"): the six bounded
checks of NAVSIM's ``pdm_comfort_metrics.py`` on a per-sample ego state series.

- ``navsim_v1``: NAVSIM v1.1 (autonomousvision/navsim tag v1.1, commit
  0811876c274e8b058ab2be9b3dcd4d37bd23f177): the simulated states t0 … t0+H; rear-axle
  accelerations; the acceleration checks filter over the whole series.
- ``navsim_v2``: NAVSIM v2 "history comfort" (commit
  0a380a9063d7162ec93d0f51e9990ebac585f720, ``pdm_scorer.py`` ``_calculate_history_comfort``):
  the recorded ego 1.5 s before t0 (NAVSIM keeps t0 − 1.5 … t0 − 0.2 s every 0.1 s) and at t0,
  then the simulated states, all filtered as if 0.1 s apart; the longitudinal acceleration
  shifted to the box centre.

Filters are Savitzky–Golay in scipy's ``interp`` mode (polynomial fits at both ends; an even
window estimates between samples and is assigned to the left one), values rounded to 8
decimals, bounds strict, as NAVSIM does. Pure numpy; a batch gives the same numbers as one
series at a time (every sum runs tap by tap).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from metrics.config import NAVSIM_DT_S, ProtocolConfig
from metrics.types import MetricResult, Rollout

MAX_ABS_JERK = 8.37  # m/s³, |d/dt of the acceleration magnitude|
MAX_ABS_LAT_ACCEL = 4.89  # m/s²
MAX_LON_ACCEL, MIN_LON_ACCEL = 2.40, -4.05  # m/s²
MAX_ABS_YAW_ACCEL = 1.93  # rad/s²
MAX_ABS_LON_JERK = 4.13  # m/s³
MAX_ABS_YAW_RATE = 0.95  # rad/s
HISTORY_S = 1.5  # NAVSIM's recorded ego history
HISTORY_SAMPLES = 14  # t0 − 1.5 s … t0 − 0.2 s every 0.1 s (NAVSIM drops the last two)
HISTORY_DIFF_S = 0.05  # half-width of our finite differences of the recorded speed/heading
MIN_SAMPLES = 4  # the yaw-acceleration fit (order 3) needs 4 samples

# Fact keys shared with metrics.comfort, then the checks NAVSIM adds; the failed-check names
CHECKS = ("a_long_lower", "a_long_upper", "a_lat", "jerk", "jerk_long", "yaw_accel",
          "yaw_rate")
NO_HISTORY = "no recorded ego history over the 1.5 s before t0 (navsim_v2 comfort)"
TOO_SHORT = "rollout shorter than NAVSIM's comfort filters (4 samples)"
# per rule: windows (None = the whole series) of the acceleration and the jerk filters
_WINDOWS = {"navsim_v1": (None, None), "navsim_v2": (8, 15)}


@lru_cache(maxsize=64)
def _interp_weights(n: int, window: int, order: int, deriv: int,
                    delta: float) -> tuple[np.ndarray, ...]:
    """Weights (n, window) and first sample (n,) of each output of scipy's ``savgol_filter``
    in ``interp`` mode: output i = Σ_j weights[i, j] · x[start[i] + j]."""
    h = window // 2
    scale = math.factorial(deriv) / delta**deriv

    def fit(points: np.ndarray, at: float) -> np.ndarray:
        vander = points[:, None] ** np.arange(order + 1)[None, :]
        basis = np.zeros(order + 1)  # d^deriv/dx^deriv of x^p at ``at``
        for p in range(deriv, order + 1):
            basis[p] = math.factorial(p) / math.factorial(p - deriv) * at ** (p - deriv)
        return basis @ np.linalg.pinv(vander) * scale / math.factorial(deriv)

    pos = (window - 1) / 2.0
    centre = fit(np.arange(window) - pos, 0.0)
    edge = np.arange(window, dtype=np.float64)
    weights = np.empty((n, window))
    start = np.empty(n, dtype=np.int64)
    for i in range(n):
        if i < h:
            weights[i], start[i] = fit(edge, float(i)), 0
        elif i >= n - h:
            weights[i], start[i] = fit(edge, float(i - (n - window))), n - window
        else:
            weights[i], start[i] = centre, i - (window - 1) // 2
    weights.setflags(write=False)
    start.setflags(write=False)
    return weights, start


def savgol_interp(series: np.ndarray, window: int, order: int, deriv: int = 0,
                  delta: float = 1.0) -> np.ndarray:
    """scipy's ``savgol_filter(series, window, order, deriv, delta, mode="interp")`` on the
    last axis (window capped at the series length), rounded to 8 decimals as NAVSIM does."""
    n = series.shape[-1]
    window = min(window, n)
    weights, start = _interp_weights(n, window, order, deriv, float(delta))
    rows = start[:, None] + np.arange(window)[None, :]  # (n, window) sample indices
    out = weights[:, 0] * series[..., rows[:, 0]]
    for j in range(1, window):
        out = out + weights[:, j] * series[..., rows[:, j]]
    return np.round(out, 8)


def phase_unwrap(heading: np.ndarray) -> np.ndarray:
    """NAVSIM's unwrap: steps of whole turns, round((ψ_{j+1} − ψ_j) / 2π) each."""
    adjust = np.zeros_like(heading)
    adjust[..., 1:] = np.cumsum(np.round(np.diff(heading, axis=-1) / (2 * np.pi)), axis=-1)
    return heading - 2 * np.pi * adjust


def navsim_comfort_batch(heading, accel_x, accel_y, yaw_rate, yaw_accel, rear_to_centre,
                         rule: str) -> dict[str, np.ndarray]:
    """NAVSIM's six checks on state series (m, n) sampled every 0.1 s: heading (rad), the
    rear-axle acceleration in the body frame (m/s²), yaw rate (rad/s) and yaw acceleration
    (rad/s²) as the states carry them; ``rear_to_centre`` (m,) in metres. Returns the worst
    values (``a_long_min``, ``a_long_max``, ``a_lat_max_abs``, ``jerk_max_abs``,
    ``jerk_long_max_abs``, ``yaw_accel_max_abs``, ``yaw_rate_max_abs``; (m,) each) and
    ``failed`` (m, 7) booleans in :data:`CHECKS` order."""
    n = heading.shape[-1]
    dt = NAVSIM_DT_S
    acc_window, jerk_window = (w or n for w in _WINDOWS[rule])
    if rule == "navsim_v2":  # nuPlan's rigid-body shift to the box centre, as NAVSIM v2
        d = np.asarray(rear_to_centre, dtype=np.float64)[:, None]
        lon = accel_x + d * yaw_rate**2 + d * yaw_accel
    else:
        lon = accel_x
    a_lon = savgol_interp(lon, acc_window, 2)
    a_lat = savgol_interp(accel_y, acc_window, 2)
    mag = savgol_interp(np.hypot(accel_x, accel_y), 8, 2)
    jerk = savgol_interp(mag, jerk_window, 2, 1, dt)
    jerk_lon = savgol_interp(savgol_interp(lon, 8, 2), jerk_window, 2, 1, dt)
    psi = phase_unwrap(heading)
    rate = savgol_interp(psi, 5, 2, 1, dt)
    accel = savgol_interp(psi, 5, 3, 2, dt)
    out = {"a_long_min": a_lon.min(axis=-1), "a_long_max": a_lon.max(axis=-1),
           "a_lat_max_abs": np.abs(a_lat).max(axis=-1),
           "jerk_max_abs": np.abs(jerk).max(axis=-1),
           "jerk_long_max_abs": np.abs(jerk_lon).max(axis=-1),
           "yaw_accel_max_abs": np.abs(accel).max(axis=-1),
           "yaw_rate_max_abs": np.abs(rate).max(axis=-1)}
    # NAVSIM passes when every sample lies strictly inside its bounds (NaN fails)
    inside = [~(a_lon > MIN_LON_ACCEL).all(axis=-1), ~(a_lon < MAX_LON_ACCEL).all(axis=-1)]
    for values, bound in ((a_lat, MAX_ABS_LAT_ACCEL), (jerk, MAX_ABS_JERK),
                          (jerk_lon, MAX_ABS_LON_JERK), (accel, MAX_ABS_YAW_ACCEL),
                          (rate, MAX_ABS_YAW_RATE)):
        inside.append(~((values > -bound) & (values < bound)).all(axis=-1))
    out["failed"] = np.stack(inside, axis=-1)
    return out


def rollout_series(heading, speed, accel, steer, wheelbase) -> tuple[np.ndarray, ...]:
    """The state series NAVSIM's comfort reads, from rollouts (m, Ns+1) at 0.1 s: heading,
    acceleration (the rollout's, 0 at t0), no lateral acceleration (NAVSIM's bicycle keeps
    none), yaw rate v·tan δ / L (0 at t0, as NAVSIM's recorded t0 state) and its step
    difference. ``wheelbase`` (m,) in metres."""
    ax = np.where(np.arange(heading.shape[-1]) == 0, 0.0, accel)
    omega = np.where(np.arange(heading.shape[-1]) == 0, 0.0,
                     speed * np.tan(steer) / np.asarray(wheelbase)[:, None])
    alpha = np.zeros_like(omega)
    alpha[:, 1:] = (omega[:, 1:] - omega[:, :-1]) / NAVSIM_DT_S
    return heading, ax, np.zeros_like(ax), omega, alpha


def recorded_history(t_us, yaw, speed, t0_us: int) -> tuple[np.ndarray, ...] | None:
    """The recorded ego as NAVSIM's history states and its t0 state, in the ego frame of t0:
    (heading, a_x, a_y, 0, 0), each (15,), at t0 − 1.5 + 0.1·j s (j = 0..13) and at t0.
    a_x = dv/dt and a_y = v·dψ/dt are differences of the recorded speed and heading (linear
    in time): central over ±0.05 s in the history, over [t0 − 0.1 s, t0] at t0. Only samples
    at or before t0 are read; None when the egomotion does not cover [t0 − 1.55 s, t0]."""
    t_us = np.asarray(t_us)
    h_us = int(round(HISTORY_DIFF_S * 1e6))
    first = t0_us - int(round(HISTORY_S * 1e6))
    if len(t_us) == 0 or t_us[0] > first - h_us or t_us[-1] < t0_us:
        return None
    keep = t_us <= t0_us
    t = t_us[keep].astype(np.float64)
    head = np.unwrap(np.asarray(yaw, dtype=np.float64)[keep])
    v = np.asarray(speed, dtype=np.float64)[keep]
    times = np.append(first + np.arange(HISTORY_SAMPLES) * int(round(NAVSIM_DT_S * 1e6)),
                      t0_us)
    lo = times - h_us
    hi = times + h_us
    lo[-1], hi[-1] = t0_us - 2 * h_us, t0_us  # t0: a one-sided difference, nothing later
    span = 2 * HISTORY_DIFF_S
    ax = (np.interp(hi, t, v) - np.interp(lo, t, v)) / span
    ay = np.interp(times, t, v) * (np.interp(hi, t, head) - np.interp(lo, t, head)) / span
    psi = np.interp(times, t, head) - np.interp(t0_us, t, head)
    zero = np.zeros(len(times))
    return psi, ax, ay, zero, zero.copy()


def result_from_batch(out: dict[str, np.ndarray], i: int) -> MetricResult:
    """Observation ``i`` of :func:`navsim_comfort_batch` as a :class:`MetricResult`."""
    failed = tuple(c for c, f in zip(CHECKS, out["failed"][i]) if f)
    facts = {k: float(v[i]) for k, v in out.items() if k != "failed"}
    facts["failed"] = failed
    return MetricResult(0.0 if failed else 1.0, None, facts)


def comfort_navsim(rollout: Rollout, wheelbase: float, rear_to_centre: float,
                   config: ProtocolConfig, history: tuple[np.ndarray, ...] | None = None
                   ) -> MetricResult:
    """C ∈ {0, 1} under ``config.comfort_rule`` (``navsim_v1`` or ``navsim_v2``): 0 when any of
    NAVSIM's checks fails. ``history``: :func:`recorded_history` (v2 only; None makes v2
    unavailable). Facts: the worst value of each channel and ``failed`` (checks, in
    :data:`CHECKS` order)."""
    if rollout.speed.shape[0] < MIN_SAMPLES:
        return MetricResult.unavailable(TOO_SHORT)
    series = rollout_series(rollout.yaw[None], rollout.speed[None], rollout.accel[None],
                            rollout.steer[None], np.array([wheelbase]))
    if config.comfort_rule == "navsim_v2":
        if history is None:
            return MetricResult.unavailable(NO_HISTORY)
        series = tuple(np.concatenate([h[None], s[:, 1:]], axis=-1)
                       for h, s in zip(history, series))
    out = navsim_comfort_batch(*series, np.array([rear_to_centre]), config.comfort_rule)
    return result_from_batch(out, 0)
