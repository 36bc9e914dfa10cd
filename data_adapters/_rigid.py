"""Small rigid-body helpers shared by the adapters: quaternions (x, y, z, w, scalar last, as in
PAI, Foxglove and SciPy), yaw extraction, and an ego pose track that interpolates position
linearly and orientation on the shortest arc (never extrapolates)."""

from __future__ import annotations

import numpy as np


def quat_from_yaw(yaw: np.ndarray) -> np.ndarray:
    """(n,) yaw in rad → (n, 4) quaternions (x, y, z, w) of a pure rotation about z."""
    yaw = np.asarray(yaw, dtype=np.float64)
    q = np.zeros(yaw.shape + (4,))
    q[..., 2] = np.sin(0.5 * yaw)
    q[..., 3] = np.cos(0.5 * yaw)
    return q


def yaw_from_quat(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w) → yaw = atan2(2(wz + xy), 1 − 2(y² + z²)) in (−π, π]."""
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) quaternions (x, y, z, w)."""
    ax, ay, az, aw = (a[..., i] for i in range(4))
    bx, by, bz, bw = (b[..., i] for i in range(4))
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (..., 3) vectors by unit quaternions (..., 4): R(q)·v."""
    u = q[..., :3]
    w = q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_conj(q: np.ndarray) -> np.ndarray:
    out = np.array(q, dtype=np.float64, copy=True)
    out[..., :3] *= -1.0
    return out


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap to (−π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)


class PoseTrack:
    """Ego (rig → world) poses at strictly increasing integer-µs times.

    ``at(t_us)`` interpolates: position linearly, orientation by slerp on the shortest arc.
    Sample times are returned exactly. Times outside [t_us[0], t_us[-1]] are not extrapolated:
    ``covers`` tells which queries are inside."""

    def __init__(self, t_us: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> None:
        self.t_us = np.asarray(t_us, dtype=np.int64)
        self.pos = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
        self.quat = quat_normalize(np.asarray(quat, dtype=np.float64).reshape(-1, 4))

    def covers(self, t_us: np.ndarray) -> np.ndarray:
        t = np.asarray(t_us, dtype=np.int64)
        if self.t_us.size == 0:
            return np.zeros(t.shape, dtype=bool)
        return (t >= self.t_us[0]) & (t <= self.t_us[-1])

    def at(self, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, 3) and quaternions (n, 4) at ``t_us`` (all must be covered)."""
        t = np.atleast_1d(np.asarray(t_us, dtype=np.int64))
        if not np.all(self.covers(t)):
            raise ValueError("pose query outside the recorded span")
        n = self.t_us.size
        if n == 1:
            return np.repeat(self.pos, t.size, axis=0), np.repeat(self.quat, t.size, axis=0)
        i = np.clip(np.searchsorted(self.t_us, t, side="right") - 1, 0, n - 2)
        t0, t1 = self.t_us[i], self.t_us[i + 1]
        u = ((t - t0) / (t1 - t0).astype(np.float64))[:, None]
        p = self.pos[i] * (1.0 - u) + self.pos[i + 1] * u
        exact0 = (t == t0)
        exact1 = (t == t1)
        p[exact0] = self.pos[i][exact0]
        p[exact1] = self.pos[i + 1][exact1]
        q = slerp(self.quat[i], self.quat[i + 1], u[:, 0])
        q[exact0] = self.quat[i][exact0]
        q[exact1] = self.quat[i + 1][exact1]
        return p, q


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Shortest-arc spherical interpolation of unit quaternions, u ∈ [0, 1]."""
    q1 = np.array(q1, dtype=np.float64, copy=True)
    d = np.sum(q0 * q1, axis=-1)
    neg = d < 0
    q1[neg] *= -1.0
    d = np.abs(d)
    u = np.asarray(u, dtype=np.float64)
    out = np.empty_like(q0)
    near = d > 0.9995
    if np.any(near):
        lin = q0[near] + (q1[near] - q0[near]) * u[near, None]
        out[near] = quat_normalize(lin)
    far = ~near
    if np.any(far):
        theta = np.arccos(np.clip(d[far], -1.0, 1.0))
        s = np.sin(theta)
        a = np.sin((1.0 - u[far]) * theta) / s
        b = np.sin(u[far] * theta) / s
        out[far] = a[:, None] * q0[far] + b[:, None] * q1[far]
    return out


def lift_to_world(track: PoseTrack, t_ref_us: np.ndarray, c_rig: np.ndarray,
                  q_rig: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boxes given in the rig frame at ``t_ref_us`` → world: ``c = R(q_ego)·c_rig + p_ego``,
    ``q = q_ego ⊗ q_box``, with the ego pose interpolated at each box's own reference time."""
    p, q = track.at(t_ref_us)
    c = quat_rotate(q, np.asarray(c_rig, dtype=np.float64)) + p
    return c, quat_mul(q, quat_normalize(q_rig))


def world_to_rig(track: PoseTrack, t_ref_us: np.ndarray, c_world: np.ndarray,
                 q_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`lift_to_world`."""
    p, q = track.at(t_ref_us)
    qi = quat_conj(q)
    return quat_rotate(qi, np.asarray(c_world, dtype=np.float64) - p), quat_mul(qi, q_world)
