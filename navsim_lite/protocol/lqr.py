"""NAVSIM's tracker (docs/protocol.md, "Protocol variants"): the LQR of NAVSIM's PDM simulator
on its rear-axle kinematic bicycle, tracking the speed waypoints as poses. Plain numpy,
vectorised over a batch of observations (every operation is elementwise or a per-observation
linear solve, so one observation alone gives the same numbers as inside a batch).

Followed: autonomousvision/navsim at commit 0a380a9063d7162ec93d0f51e9990ebac585f720,
``navsim/planning/simulation/planner/pdm_planner/simulation/`` ``pdm_simulator.py``,
``batch_lqr.py``, ``batch_lqr_utils.py``, ``batch_kinematic_bicycle.py``.

Frame: the ego frame of the observation (rear axle at the origin, heading 0 at t0). The
reference poses are the t0 pose followed by the speed waypoints, linearly interpolated to
NAVSIM's 0.1 s grid; the simulation runs on that grid and is sampled back at every Δ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_adapters.canonical import VehicleGeometry
from metrics.config import DEFAULT, NAVSIM_DT_S, ProtocolConfig
from metrics.types import Rollout
from navsim_lite.protocol.rollout import simulate

# BatchLQRTracker defaults
Q_LONGITUDINAL = 10.0  # velocity
R_LONGITUDINAL = 1.0  # acceleration
Q_LATERAL = (1.0, 10.0, 0.0)  # lateral error, heading error, steering angle
R_LATERAL = 1.0  # steering rate
TRACKING_HORIZON = 10  # steps of NAVSIM_DT_S
JERK_PENALTY = 1e-4
CURVATURE_RATE_PENALTY = 1e-2
INITIAL_CURVATURE_PENALTY = 1e-10
STOPPING_GAIN = 0.5  # 1/s
STOPPING_VELOCITY = 0.2  # m/s
# BatchKinematicBicycleModel defaults
MAX_STEERING_ANGLE = np.pi / 3  # rad
ACCEL_TIME_CONSTANT = 0.2  # s
STEERING_TIME_CONSTANT = 0.05  # s
MIN_HEADING_CHORD_M = 1e-3  # our rule: a shorter chord keeps the previous heading


@dataclass(frozen=True)
class LqrStates:
    """Simulated states of a batch, each (m, K+1) at t0 + k·Δ (index 0 the t0 state), ego frame:
    rear axle, heading (unwrapped), box centre, speed (m/s, rear axle), acceleration state
    (m/s²), steering angle (rad); ``accel`` and ``steer`` are NaN at index 0."""

    rear_x: np.ndarray
    rear_y: np.ndarray
    yaw: np.ndarray
    cg_x: np.ndarray
    cg_y: np.ndarray
    v: np.ndarray
    accel: np.ndarray
    steer: np.ndarray


def reference_poses(speed_xy: np.ndarray, substeps: int) -> np.ndarray:
    """(m, Ns·substeps + 1, 3) poses (x, y, heading) on the 0.1 s grid: the t0 pose, then the
    speed waypoints (m, Ns, 2) interpolated linearly, ``substeps`` = Δ / 0.1 s per interval.
    NAVSIM's planners output headings; ours do not, so the heading of waypoint i is the
    direction of the chord S_{i−1} → S_{i+1} (S_0 the origin; the last waypoint's own chord
    S_{Ns−1} → S_Ns), kept from the previous waypoint when that chord is shorter than
    :data:`MIN_HEADING_CHORD_M`; headings between waypoints are interpolated on the shortest
    arc."""
    m, ns = speed_xy.shape[:2]
    pts = np.concatenate([np.zeros((m, 1, 2)), speed_xy], axis=1)  # S_0..S_Ns
    nxt = np.concatenate([pts[:, 2:], pts[:, -1:]], axis=1)
    prv = np.concatenate([pts[:, :-2], pts[:, -2:-1]], axis=1)
    chord = nxt - prv  # (m, Ns, 2) for waypoints 1..Ns
    heading = np.zeros((m, ns + 1))
    for i in range(ns):
        long_enough = np.hypot(chord[:, i, 0], chord[:, i, 1]) >= MIN_HEADING_CHORD_M
        heading[:, i + 1] = np.where(long_enough, np.arctan2(chord[:, i, 1], chord[:, i, 0]),
                                     heading[:, i])
    w = np.arange(substeps, dtype=np.float64) / substeps  # fractions within an interval
    d_head = np.arctan2(np.sin(np.diff(heading, axis=1)), np.cos(np.diff(heading, axis=1)))
    poses = np.empty((m, ns * substeps + 1, 3))
    for j in range(substeps):
        poses[:, j:-1:substeps, :2] = pts[:, :-1] + w[j] * (pts[:, 1:] - pts[:, :-1])
        poses[:, j:-1:substeps, 2] = heading[:, :-1] + w[j] * d_head
    poses[:, -1, :2] = pts[:, -1]
    poses[:, -1, 2] = heading[:, -1]
    return poses


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.arctan2(np.sin(a), np.cos(a))


def _integrate(initial: np.ndarray, rates: np.ndarray, dt: float) -> np.ndarray:
    """Profile (m, n+1) from its initial value and n rates: initial + running sum of rate·dt."""
    steps = np.cumsum(rates * dt, axis=-1)
    return initial[:, None] + np.concatenate([np.zeros((len(initial), 1)), steps], axis=-1)


def fit_profiles(poses: np.ndarray, dt: float = NAVSIM_DT_S) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and curvature profiles (m, T) of T+1 poses (m, T+1, 3) by NAVSIM's two
    regularised least-squares fits: displacements ≈ dt·v_i·(cos ψ_i, sin ψ_i) with
    v_i = v_0 + dt·Σ_{k<i} a_k and a penalty JERK_PENALTY·Σ(a_{k+1} − a_k)², then heading
    changes ≈ dt·v_i·κ_i with κ_i = κ_0 + dt·Σ_{k<i} κ'_k, a penalty
    CURVATURE_RATE_PENALTY·Σκ'_k² (and INITIAL_CURVATURE_PENALTY·κ_0²). The normal equations
    are solved directly (NAVSIM uses a pseudo-inverse of the same positive definite matrix)."""
    m, n = poses.shape[0], poses.shape[1] - 1
    diff = np.diff(poses, axis=1)
    dxy = diff[..., :2].reshape(m, 2 * n)  # dx_0, dy_0, dx_1, ...
    dpsi = _wrap(diff[..., 2])
    col = np.empty((m, 2 * n))
    col[:, 0::2] = np.cos(poses[:, :-1, 2])
    col[:, 1::2] = np.sin(poses[:, :-1, 2])
    lower = np.repeat(np.tril(np.ones((n, n)), k=0), 2, axis=0)  # row of displacement i: k ≤ i
    design = col[:, :, None] * dt**2 * lower[None]
    design[:, :, 0] = col * dt
    jerk = np.zeros((max(n - 2, 0), n))
    for r in range(n - 2):
        jerk[r, r + 1], jerk[r, r + 2] = -1.0, 1.0
    normal = design.transpose(0, 2, 1) @ design + JERK_PENALTY * (jerk.T @ jerk)[None]
    sol = np.linalg.solve(normal, (design.transpose(0, 2, 1) @ dxy[:, :, None]))[..., 0]
    velocity = _integrate(sol[:, 0], sol[:, 1:], dt)  # (m, n)

    design = np.repeat(np.tril(np.ones((n, n)))[None], m, axis=0)
    design[:, :, 0] = velocity * dt
    design[:, 1:, 1:] *= (velocity[:, 1:] * dt**2)[:, :, None]
    reg = CURVATURE_RATE_PENALTY * np.eye(n)
    reg[0, 0] = INITIAL_CURVATURE_PENALTY
    normal = design.transpose(0, 2, 1) @ design + reg[None]
    sol = np.linalg.solve(normal, (design.transpose(0, 2, 1) @ dpsi[:, :, None]))[..., 0]
    curvature = _integrate(sol[:, 0], sol[:, 1:], dt)
    return velocity, curvature


def _steering_rate(lat_err, head_err, steer, v, accel, curv, wheelbase, dt):
    """The lateral LQR: the steering rate that, held over the horizon, minimises the weighted
    lateral state error at its end (NAVSIM's one-step lateral LQR). ``curv`` (m, N) is the
    reference curvature over the horizon; the speed follows the longitudinal command."""
    p = np.zeros_like(v)  # composed dynamics A = [[1, p, q], [0, 1, r], [0, 0, 1]]
    q = np.zeros_like(v)
    r = np.zeros_like(v)
    b0, b1, b2 = np.zeros_like(v), np.zeros_like(v), np.zeros_like(v)  # input column B
    g0, g1 = np.zeros_like(v), np.zeros_like(v)  # affine term g (its third entry stays 0)
    ramp = np.zeros_like(v)
    for j in range(curv.shape[1]):
        vj = v + ramp  # the speed at horizon step j under the held acceleration
        ramp = ramp + accel * dt
        a_ = vj * dt
        b_ = vj * dt / wheelbase
        p, q, r = p + a_, q + a_ * r, r + b_
        b0, b1, b2 = b0 + a_ * b1, b1 + b_ * b2, b2 + dt
        g0, g1 = g0 + a_ * g1, g1 - vj * curv[:, j] * dt
    e0 = lat_err + p * head_err + q * steer + g0
    e1 = _wrap(head_err + r * steer + g1)
    e2 = _wrap(steer)
    w0, w1, w2 = b0 * Q_LATERAL[0], b1 * Q_LATERAL[1], b2 * Q_LATERAL[2]
    inv = -1.0 / (w0 * b0 + w1 * b1 + w2 * b2 + R_LATERAL)
    return inv * (w0 * e0 + w1 * e1 + w2 * e2)


def _commands(k, x, y, psi, v, steer, poses, vel_ref, curv_ref, wheelbase, dt):
    """NAVSIM's tracker at grid step k: (acceleration, steering rate) commands."""
    n = vel_ref.shape[1]
    ref = min(k + TRACKING_HORIZON, n - 1)
    v_target = vel_ref[:, ref]
    curv = np.empty((len(v), TRACKING_HORIZON))
    curv[:, :ref - k] = curv_ref[:, k:ref]
    curv[:, ref - k:] = curv_ref[:, ref:ref + 1]
    hx, hy, hpsi = poses[:, k, 0], poses[:, k, 1], poses[:, k, 2]
    lat_err = -(x - hx) * np.sin(hpsi) + (y - hy) * np.cos(hpsi)
    head_err = _wrap(psi - hpsi)
    b = TRACKING_HORIZON * dt
    inv = -1.0 / (b * Q_LONGITUDINAL * b + R_LONGITUDINAL)
    accel = inv * b * Q_LONGITUDINAL * (v - v_target)
    rate = _steering_rate(lat_err, head_err, steer, v, accel, curv, wheelbase, dt)
    stop = (v_target <= STOPPING_VELOCITY) & (v <= STOPPING_VELOCITY)
    accel = np.where(stop, -STOPPING_GAIN * (v - v_target), accel)
    return accel, np.where(stop, 0.0, rate)


def simulate_lqr_batch(speed_xy: np.ndarray, v0: np.ndarray, wheelbase: np.ndarray,
                       lr: np.ndarray, config: ProtocolConfig = DEFAULT) -> LqrStates:
    """Roll out a batch from the t0 states (rear axle at the origin, heading 0, speed ``v0``
    (m,), zero acceleration and steering): ``speed_xy`` (m, Ns, 2), ``wheelbase`` and ``lr``
    (rear axle to box centre) (m,) in metres. Per 0.1 s step: the tracker's commands, then the
    bicycle (first-order lags on acceleration and steering, forward Euler from the state at
    the start of the step, steering clipped to ±π/3; the speed is not clamped at 0). A
    non-finite observation gives NaN states."""
    dt = NAVSIM_DT_S
    sub = int(round(config.speed_dt_s / dt))
    speed_xy = np.asarray(speed_xy, dtype=np.float64)
    v0 = np.asarray(v0, dtype=np.float64)
    bad = ~(np.isfinite(speed_xy).all(axis=(1, 2)) & np.isfinite(v0))
    speed_xy = np.where(bad[:, None, None], 0.0, speed_xy)
    m = len(v0)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        poses = reference_poses(speed_xy, sub)
        vel_ref, curv_ref = fit_profiles(poses, dt)
        n = vel_ref.shape[1]
        out = np.full((6, m, n + 1), np.nan)  # x, y, psi, v, accel, steer
        x, y, psi, a, steer = (np.zeros(m) for _ in range(5))
        v = np.where(bad, 0.0, v0)
        out[:4, :, 0] = x, y, psi, v
        for k in range(n):
            a_cmd, rate_cmd = _commands(k, x, y, psi, v, steer, poses, vel_ref, curv_ref,
                                        wheelbase, dt)
            a = dt / (dt + ACCEL_TIME_CONSTANT) * (a_cmd - a) + a
            ideal = dt * rate_cmd + steer
            filtered = dt / (dt + STEERING_TIME_CONSTANT) * (ideal - steer) + steer
            rate = (filtered - steer) / dt
            x, y, psi, v, steer = (x + v * np.cos(psi) * dt, y + v * np.sin(psi) * dt,
                                   psi + v * np.tan(steer) / wheelbase * dt, v + a * dt,
                                   np.clip(steer + rate * dt, -MAX_STEERING_ANGLE,
                                           MAX_STEERING_ANGLE))
            out[:, :, k + 1] = x, y, psi, v, a, steer
        out = out[:, :, ::sub]
        out[:, bad] = np.nan
        cg_x = out[0] + lr[:, None] * np.cos(out[2])
        cg_y = out[1] + lr[:, None] * np.sin(out[2])
    return LqrStates(out[0], out[1], out[2], cg_x, cg_y, out[3], out[4], out[5])


def simulate_lqr(path_xy: np.ndarray, speed_xy: np.ndarray, v0: float, vehicle: VehicleGeometry,
                 config: ProtocolConfig = DEFAULT) -> Rollout:
    """:func:`simulate_lqr_batch` for one observation, as the :class:`Rollout` that
    ``rollout.simulate`` returns (``path_xy`` is not used: NAVSIM tracks poses in time)."""
    s = simulate_lqr_batch(np.asarray(speed_xy, dtype=np.float64)[None], np.array([v0], float),
                           np.array([vehicle.wheelbase]),
                           np.array([vehicle.rear_axle_to_bbox_center]), config)
    return Rollout(dt_s=config.speed_dt_s, rear_xy=np.stack([s.rear_x[0], s.rear_y[0]], -1),
                   yaw=s.yaw[0], cg_xy=np.stack([s.cg_x[0], s.cg_y[0]], -1), speed=s.v[0],
                   accel=s.accel[0], steer=s.steer[0], length=vehicle.length,
                   width=vehicle.width)


def tracker(config: ProtocolConfig):
    """The rollout function of ``config.tracker``: ``rollout.simulate`` (pure pursuit + PID) or
    :func:`simulate_lqr`; both take (path_xy, speed_xy, v0, vehicle, config)."""
    return simulate_lqr if config.tracker == "navsim_lqr" else simulate
