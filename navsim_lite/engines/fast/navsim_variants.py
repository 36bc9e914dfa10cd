"""The fast engine's steps for the NAVSIM protocol variants (docs/protocol.md, "Protocol
variants"): NAVSIM's LQR tracker and NAVSIM's comfort rules. Both call the numpy reference
(``navsim_lite.protocol.lqr``, ``metrics.comfort_navsim``), vectorised over the window's
observations, so the two engines compute the same numbers."""

from __future__ import annotations

import numpy as np

from metrics import comfort_navsim as cn
from metrics.config import ProtocolConfig
from navsim_lite.engines.fast.columns import Columns
from navsim_lite.engines.fast.kernels.rollout import RolloutStates
from navsim_lite.protocol.lqr import simulate_lqr_batch

# every combination of failed checks (bit j: CHECKS[j]) as the comma-joined string
_FAILED = np.array([",".join(c for j, c in enumerate(cn.CHECKS) if m >> j & 1)
                    for m in range(1 << len(cn.CHECKS))], dtype=object)


def lqr_rollout(speed_xy: np.ndarray, v0: np.ndarray, wheelbase: np.ndarray, lr: np.ndarray,
                config: ProtocolConfig) -> RolloutStates:
    """:func:`simulate_lqr_batch` as the kernels' :data:`RolloutStates`."""
    s = simulate_lqr_batch(speed_xy, v0, wheelbase, lr, config)
    return RolloutStates(s.rear_x, s.rear_y, s.yaw, s.cg_x, s.cg_y, s.v, s.accel, s.steer,
                         np.cos(s.yaw), np.sin(s.yaw))


def navsim_comfort(fc, w, cols: Columns, config: ProtocolConfig) -> np.ndarray:
    """C of the window's scored observations ``w`` under ``config.comfort_rule``: writes the
    comfort value, reason and fact columns at ``w.rows``; returns the values (NaN:
    unavailable)."""
    r = w.roll
    value = np.full(w.m, np.nan)
    if r.yaw.shape[1] < cn.MIN_SAMPLES:
        cols.set_str("comfort_reason", w.rows, cn.TOO_SHORT)
        cols.set_float("comfort", w.rows, value, False)
        return value
    series = cn.rollout_series(r.yaw, r.v, r.accel, r.steer, fc.wheelbase[w.clip])
    ok = np.ones(w.m, dtype=np.bool_)
    if config.comfort_rule == "navsim_v2":
        hist = [cn.recorded_history(fc.E_t[lo:hi], fc.E_yaw[lo:hi], fc.E_v[lo:hi], int(t0))
                for lo, hi, t0 in zip(w.ego_lo, w.ego_hi, w.t0)]
        ok = np.array([h is not None for h in hist], dtype=np.bool_)
        blank = tuple(np.zeros(cn.HISTORY_SAMPLES + 1) for _ in range(5))
        past = [np.stack([(h if h is not None else blank)[c] for h in hist]) if w.m else
                np.zeros((0, cn.HISTORY_SAMPLES + 1)) for c in range(5)]
        series = tuple(np.concatenate([p, s[:, 1:]], axis=-1) for p, s in zip(past, series))
    with np.errstate(invalid="ignore", over="ignore"):
        out = cn.navsim_comfort_batch(*series, fc.lr[w.clip], config.comfort_rule)
    failed = out["failed"]
    value[ok] = np.where(failed[ok].any(axis=-1), 0.0, 1.0)
    rows = w.rows
    cols.set_float("comfort", rows, value, ok)
    cols.set_float("comfort_a_long_min", rows, out["a_long_min"], ok)
    cols.set_float("comfort_a_long_max", rows, out["a_long_max"], ok)
    cols.set_float("comfort_a_lat_max_abs", rows, out["a_lat_max_abs"], ok)
    cols.set_float("comfort_yaw_rate_max_abs", rows, out["yaw_rate_max_abs"], ok)
    mask = (failed * (1 << np.arange(len(cn.CHECKS)))).sum(axis=-1)
    cols.set_indexed("comfort_failed", rows, np.where(ok, mask, -1), _FAILED)
    cols.choose("comfort_reason", rows, [(ok, None)], cn.NO_HISTORY)
    return value
