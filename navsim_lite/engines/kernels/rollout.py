"""Ego rollout kernels (docs/protocol.md, "Ego rollout"): pure-pursuit targets and the PID +
kinematic-bicycle substeps of one interval, for each observation of a batch.

The steering formula's ``atan2``/``atan``/``tan`` are *not* taken here: numba calls the C
library, numpy uses its own SIMD implementations (SVML on AVX-512), and the two differ in the
last bit. :func:`simulate_batch` applies them with numpy between these
kernels (:func:`simulate_batch`), exactly as ``navsim_lite.rollout.simulate`` does.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(cache=True, error_model="numpy")
def _target(wps, x, y, c, s, lookahead):
    """``rollout.pure_pursuit_target`` for one waypoint array (M, 2): (found, lx, ly, d) of the
    first usable waypoint (finite, x > 0 in the vehicle frame) at distance ≥ lookahead, else the
    farthest usable one (the first of equals)."""
    far_j = -1
    far_d = 0.0
    far_x = 0.0
    far_y = 0.0
    for j in range(wps.shape[0]):
        dx = wps[j, 0] - x
        dy = wps[j, 1] - y
        lx = c * dx + s * dy
        ly = -s * dx + c * dy
        if not (math.isfinite(lx) and math.isfinite(ly) and lx > 0.0):
            continue
        d = math.hypot(lx, ly)
        if d >= lookahead:
            return 1, lx, ly, d
        if far_j < 0 or d > far_d:
            far_j, far_d, far_x, far_y = j, d, lx, ly
    if far_j < 0:
        return 0, 0.0, 0.0, 0.0
    return 1, far_x, far_y, far_d


@njit(cache=True, error_model="numpy")
def pursuit_targets(path, speed, cgx, cgy, psi, v, lr, min_lookahead, lookahead_time,
                    found, tx, ty, td):
    """Per observation o: the rear axle from the CG state, the lookahead max(Ld_min, t·v), and
    the pure-pursuit target among the path waypoints, else the speed waypoints. Writes
    ``found`` (0: none, 1: path, 2: speed) and the target's vehicle-frame x, y and distance."""
    for o in prange(cgx.shape[0]):
        c, s = math.cos(psi[o]), math.sin(psi[o])
        rx = cgx[o] - lr[o] * c
        ry = cgy[o] - lr[o] * s
        la = lookahead_time * v[o]
        if not la > min_lookahead:  # Python's max(Ld_min, t·v)
            la = min_lookahead
        f, lx, ly, d = _target(path[o], rx, ry, c, s, la)
        if f == 0:
            f, lx, ly, d = _target(speed[o], rx, ry, c, s, la)
            if f:
                f = 2
        found[o], tx[o], ty[o], td[o] = f, lx, ly, d


@njit(cache=True, error_model="numpy")
def advance_interval(k, targets, tan_d, beta, cos_b, wheelbase, lr, h, substeps, kp, ki, kd,
                     window, max_accel, max_decel, keep_nan, errors, n_err,
                     cgx, cgy, psi, v, rear_x, rear_y, yaw_out, v_out, acc_out, cg_x, cg_y):
    """Integrate interval k (steering held) in ``substeps`` forward-Euler substeps of ``h`` for
    each observation, the PID updating at every substep; record step k + 1.

    PID: e = v* − v; a = K_P·e + K_I·mean(last ≤ ``window`` errors) + K_D·(e − e_prev) (0 at the
    first update); optional limits ``max_accel``/``max_decel`` (NaN = off). Per substep the CG
    advances h·v·(cos(ψ+β), sin(ψ+β)), ψ by h·v·cos β·tan δ / L, then v ← max(0, v + a·h).
    ``errors`` (m, window) is a ring of the last errors, ``n_err`` the count so far.
    ``keep_nan``: the clamp lets a NaN speed through (``if v < 0: v = 0``, the protocol with the
    non-finite-rollout rule) instead of Python's ``max(0.0, v)``, which turns NaN into 0."""
    for o in prange(cgx.shape[0]):
        L = wheelbase[o]
        a = 0.0
        for _ in range(substeps):
            e = targets[o, k] - v[o]
            n = n_err[o]
            prev = errors[o, (n - 1) % window] if n > 0 else 0.0
            errors[o, n % window] = e
            n += 1
            n_err[o] = n
            cnt = n if n < window else window
            acc = 0.0
            for q in range(n - cnt, n):  # oldest first, as Python's sum over the window
                acc += errors[o, q % window]
            integral = acc / cnt
            derivative = e - prev if n > 1 else 0.0
            a = kp * e + ki * integral + kd * derivative
            if max_accel < a:
                a = max_accel
            if -max_decel > a:
                a = -max_decel
            heading = psi[o] + beta[o]
            cgx[o] = cgx[o] + h * v[o] * math.cos(heading)
            cgy[o] = cgy[o] + h * v[o] * math.sin(heading)
            psi[o] = psi[o] + h * v[o] * cos_b[o] * tan_d[o] / L
            nv = v[o] + a * h
            if keep_nan:
                v[o] = 0.0 if nv < 0.0 else nv
            else:
                v[o] = nv if nv > 0.0 else 0.0  # Python's max(0, v + a·h)
        rear_x[o, k + 1] = cgx[o] - lr[o] * math.cos(psi[o])
        rear_y[o, k + 1] = cgy[o] - lr[o] * math.sin(psi[o])
        cg_x[o, k + 1] = cgx[o]
        cg_y[o, k + 1] = cgy[o]
        yaw_out[o, k + 1] = psi[o]
        v_out[o, k + 1] = v[o]
        acc_out[o, k + 1] = a


@njit(cache=True, error_model="numpy")
def target_speeds(speed, dt_s):
    """v*_i = ‖S_i − S_{i−1}‖ / Δ with S_0 = origin (m, Ns)."""
    m, ns = speed.shape[0], speed.shape[1]
    out = np.empty((m, ns))
    for o in prange(m):
        px, py = 0.0, 0.0
        for i in range(ns):
            out[o, i] = math.hypot(speed[o, i, 0] - px, speed[o, i, 1] - py) / dt_s
            px, py = speed[o, i, 0], speed[o, i, 1]
    return out


def simulate_batch(path, speed, v0, wheelbase, lr, config, keep_nan=True):
    """``navsim_lite.rollout.simulate`` for a batch of observations: path (m, Np, 2), speed
    (m, Ns, 2) ego frame, initial speed ``v0`` (m,), wheelbase and ℓr per observation.

    Returns (rear_x, rear_y, yaw, cg_x, cg_y, v, accel, steer), each (m, Ns + 1), index 0 the
    t0 state (accel and steer NaN there). Per interval: the targets (kernel), the steering
    δ = atan(2·L·sin α / max(d, Ld_min)) with numpy's functions (the reference's), then the
    substeps (kernel)."""
    cfg = config
    m, ns = speed.shape[0], speed.shape[1]
    path = np.ascontiguousarray(path, dtype=np.float64)
    speed = np.ascontiguousarray(speed, dtype=np.float64)
    wheelbase = np.ascontiguousarray(wheelbase, dtype=np.float64)
    lr = np.ascontiguousarray(lr, dtype=np.float64)
    h = cfg.speed_dt_s / cfg.substeps
    targets = target_speeds(speed, cfg.speed_dt_s)
    out = [np.zeros((m, ns + 1)) for _ in range(6)]
    rear_x, rear_y, yaw, cg_x, cg_y, vel = out
    accel = np.full((m, ns + 1), np.nan)
    steer = np.full((m, ns + 1), np.nan)
    psi = np.zeros(m)
    v = np.asarray(v0, dtype=np.float64).copy()
    cgx = lr.copy()
    cgy = np.zeros(m)
    cg_x[:, 0] = cgx
    vel[:, 0] = v
    win = cfg.integral_window
    errors = np.zeros((m, win))
    n_err = np.zeros(m, dtype=np.int64)
    found = np.zeros(m, dtype=np.int64)
    tx, ty, td = np.zeros(m), np.zeros(m), np.zeros(m)
    nan = float("nan")
    max_a = nan if cfg.max_accel_mps2 is None else float(cfg.max_accel_mps2)
    max_d = nan if cfg.max_decel_mps2 is None else float(cfg.max_decel_mps2)
    with np.errstate(over="ignore", invalid="ignore"):  # absurd inputs: non-finite rollouts
        for k in range(ns):
            pursuit_targets(path, speed, cgx, cgy, psi, v, lr, cfg.min_lookahead_m,
                            cfg.lookahead_time_s, found, tx, ty, td)
            alpha = np.arctan2(ty, tx)
            delta = np.arctan(2.0 * wheelbase * np.sin(alpha)
                              / np.maximum(td, cfg.min_lookahead_m))
            delta = np.where(found > 0, delta, 0.0)
            if cfg.max_steer_rad is not None:
                delta = np.minimum(np.maximum(delta, -cfg.max_steer_rad), cfg.max_steer_rad)
            tan_d = np.tan(delta)
            beta = np.arctan(lr * tan_d / wheelbase)
            cos_b = np.cos(beta)
            advance_interval(k, targets, tan_d, beta, cos_b, wheelbase, lr, h, cfg.substeps,
                             cfg.kp, cfg.ki, cfg.kd, win, max_a, max_d, keep_nan, errors,
                             n_err, cgx, cgy, psi, v, rear_x, rear_y, yaw, vel, accel, cg_x,
                             cg_y)
            steer[:, k + 1] = delta
    return rear_x, rear_y, yaw, cg_x, cg_y, vel, accel, steer
