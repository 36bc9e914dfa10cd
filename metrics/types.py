"""Data types shared by the metric functions. Everything is in the ego frame of one observation
(the rear-axle pose at t0): x forward, y left, metres, radians, seconds relative to t0."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class MetricResult:
    """A metric value with its validity. ``value`` is None when unavailable, and ``reason`` then
    says why. ``facts`` carries the diagnostics (first contact, worst values, ...)."""

    value: float | None
    reason: str | None = None
    facts: Mapping[str, Any] = field(default_factory=dict)

    @property
    def valid(self) -> bool:
        return self.value is not None

    @staticmethod
    def unavailable(reason: str, **facts: Any) -> MetricResult:
        return MetricResult(None, reason, facts)


ROLLOUT_NOT_FINITE = "rollout not finite"


def rollout_states_finite(rear_x, rear_y, yaw, cg_x, cg_y, speed) -> np.ndarray:
    """True per rollout where every simulated state is finite: rear-axle x, y, heading, CG x, y
    and speed at every step (arrays (..., Ns+1); the result has shape ``...``). A rollout that
    is not finite scores no NC, TTC, EP, C or PDMS (reason :data:`ROLLOUT_NOT_FINITE`): NaN
    compares false everywhere, so it would otherwise pass every check."""
    ok = np.isfinite(rear_x).all(axis=-1)
    for a in (rear_y, yaw, cg_x, cg_y, speed):
        ok = ok & np.isfinite(a).all(axis=-1)
    return ok


@dataclass(frozen=True)
class Rollout:
    """Simulated ego states at t0 + k·dt_s, k = 0..Ns; index 0 is the initial (t0) state.

    ``rear_xy``: rear-axle positions (Ns+1, 2); ``yaw``: heading, unwrapped (Ns+1,);
    ``cg_xy``: box-centre (centre of gravity) positions; ``speed`` in m/s; ``accel``: the
    acceleration command of the last substep before each step (m/s², NaN at index 0);
    ``steer``: the steering angle held during the interval ending at each step (NaN at 0).
    The ego box has ``length`` × ``width`` and is centred on ``cg_xy``.
    """

    dt_s: float
    rear_xy: np.ndarray
    yaw: np.ndarray
    cg_xy: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    steer: np.ndarray
    length: float
    width: float

    @property
    def num_steps(self) -> int:
        return int(self.yaw.shape[0] - 1)

    @property
    def finite(self) -> bool:
        """Every state finite (:func:`rollout_states_finite`)."""
        return bool(rollout_states_finite(self.rear_xy[:, 0], self.rear_xy[:, 1], self.yaw,
                                          self.cg_xy[:, 0], self.cg_xy[:, 1], self.speed))


@dataclass(frozen=True)
class Boxes:
    """Recorded obstacle boxes aligned to the times the metrics need, ego frame.

    ``t_us``: (M,) time offsets from t0 in µs (sorted, includes 0). Per (time, track) arrays of
    shape (M, N): ``present`` and the box centre ``x``, ``y``, heading ``yaw``, ``length``,
    ``width`` and the track's ``speed`` (m/s; see docs/protocol.md#4-recorded-traffic) — NaN where absent.
    ``coverage_us``: the clip's label coverage as offsets from t0, or None when the clip has no
    obstacle labels at all (then NC and TTC are unavailable, never "empty road").
    """

    t_us: np.ndarray
    track_id: np.ndarray
    label_class: np.ndarray
    present: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    length: np.ndarray
    width: np.ndarray
    speed: np.ndarray
    coverage_us: tuple[int, int] | None

    @property
    def num_tracks(self) -> int:
        return int(self.track_id.shape[0])

    def row(self, offset_us: int) -> int:
        """Index of the time offset ``offset_us`` in the grid (KeyError if it is not there)."""
        i = int(np.searchsorted(self.t_us, offset_us))
        if i >= self.t_us.shape[0] or self.t_us[i] != offset_us:
            raise KeyError(f"boxes are not aligned to t0{offset_us / 1e6:+.3f} s")
        return i

    def covers(self, lo_us: int, hi_us: int) -> bool:
        return (self.coverage_us is not None and self.coverage_us[0] <= lo_us
                and self.coverage_us[1] >= hi_us)

    @staticmethod
    def empty(t_us: np.ndarray, coverage_us: tuple[int, int] | None) -> Boxes:
        m = len(t_us)
        z = np.zeros((m, 0))
        return Boxes(np.asarray(t_us, dtype=np.int64), np.zeros(0, dtype=object),
                     np.zeros(0, dtype=object), np.zeros((m, 0), dtype=bool), z, z, z, z, z, z,
                     coverage_us)
