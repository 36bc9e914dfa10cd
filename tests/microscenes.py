"""Hand-built rollouts and box sets for the metric micro-scene catalogue.

Ego: length 4 m, width 2 m, box centre 1 m ahead of the rear axle (ℓr = 1), so at step k the
ego box spans x ∈ [cg − 2, cg + 2], y ∈ [−1, 1]. Times are Δ = 0.1 s steps, Ns = 30.
"""

from __future__ import annotations

import numpy as np

from metrics.config import DEFAULT
from metrics.types import Boxes, Rollout

NS = 30
DT = 0.1
LR = 1.0
EGO_L, EGO_W = 4.0, 2.0


def rollout_from(rear_x, rear_y=None, yaw=None, speed=None, dt=DT, lr=LR) -> Rollout:
    """A rollout from explicit rear-axle states at k = 0..Ns (CG = rear + ℓr along yaw)."""
    rear_x = np.asarray(rear_x, dtype=float)
    n = rear_x.shape[0]
    rear_y = np.zeros(n) if rear_y is None else np.asarray(rear_y, dtype=float)
    yaw = np.zeros(n) if yaw is None else np.asarray(yaw, dtype=float)
    if speed is None:
        speed = np.zeros(n)
    speed = np.broadcast_to(np.asarray(speed, dtype=float), (n,)).copy()
    cg = np.stack([rear_x + lr * np.cos(yaw), rear_y + lr * np.sin(yaw)], axis=-1)
    nanv = np.full(n, np.nan)
    return Rollout(dt, np.stack([rear_x, rear_y], -1), yaw, cg, speed, nanv, nanv.copy(),
                   EGO_L, EGO_W)


def straight(v: float, ns: int = NS) -> Rollout:
    """Constant speed v along +x from the origin: rear x = v·k·Δ."""
    k = np.arange(ns + 1)
    return rollout_from(v * DT * k, speed=v)


def grid_us(config=DEFAULT) -> np.ndarray:
    steps = np.arange(config.num_speed + 1) * config.dt_us
    offs = np.asarray(config.ttc_offsets_us)
    return np.unique(np.concatenate([[0], (steps[:, None] + offs[None, :]).ravel()]))


def boxes_from(tracks: list[dict], coverage=(0, 4_000_000), config=DEFAULT) -> Boxes:
    """Boxes on the metric time grid from track specs.

    Each spec: ``fn(t_s) -> (x, y, yaw, length, width, speed) or None`` (None = absent),
    ``id`` and ``cls``."""
    t = grid_us(config)
    m, n = len(t), len(tracks)
    present = np.zeros((m, n), dtype=bool)
    a = {k: np.full((m, n), np.nan) for k in ("x", "y", "yaw", "length", "width", "speed")}
    for j, tr in enumerate(tracks):
        for i, tu in enumerate(t):
            st = tr["fn"](tu * 1e-6)
            if st is None:
                continue
            present[i, j] = True
            for key, val in zip(("x", "y", "yaw", "length", "width", "speed"), st):
                a[key][i, j] = val
    return Boxes(t, np.array([tr.get("id", f"t{j}") for j, tr in enumerate(tracks)], dtype=object),
                 np.array([tr.get("cls", "car") for tr in tracks], dtype=object), present,
                 coverage_us=coverage, **a)


def track(fn, id="t0", cls="car") -> dict:
    return {"fn": fn, "id": id, "cls": cls}
