"""A transform tree (tf): static edges and time series, looked up along the frame chain.

Edges are ``parent → child`` poses (the child's pose in the parent frame, as tf, foxglove
FrameTransform and ROS TransformStamped store them). ``lookup(target, source, t_us)`` composes
the chain from ``target`` to ``source`` (edges walked backwards are inverted); time-series edges
are interpolated per :class:`~data_adapters._rigid.PoseTrack` (position linear, orientation slerp)
and never extrapolated: times outside an edge's samples are reported as not covered.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from data_adapters import _rigid

_BLOCK = 1 << 16  # samples looked up at a time


def unit(q: np.ndarray) -> np.ndarray:
    """Normalise quaternions whose norm is not 1 within 1e-12 (unit ones are kept bit for bit,
    so a recorded orientation's yaw is read exactly as written)."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    off = np.abs(n - 1.0) > 1e-12
    return np.where(off, q / np.where(n == 0, 1.0, n), q)


def compose(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray,
            q2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """T1 · T2 for (n, 3) positions and (n, 4) quaternions (x, y, z, w)."""
    return p1 + _rigid.quat_rotate(q1, p2), _rigid.quat_mul(q1, q2)


def invert(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    qi = _rigid.quat_conj(q)
    return -_rigid.quat_rotate(qi, p), qi


class TfTree:
    """Static and time-series transforms between named frames."""

    def __init__(self) -> None:
        self.static: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
        self._rows: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
        self.dynamic: dict[tuple[str, str], _rigid.PoseTrack] = {}
        self.raw: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def add_static(self, parent: str, child: str, pos: tuple, quat: tuple) -> None:
        self.static[(parent, child)] = (np.asarray(pos, float), np.asarray(quat, float))

    def add(self, parent: str, child: str, t_us: np.ndarray, pos: np.ndarray,
            quat: np.ndarray) -> None:
        """Samples of the edge ``parent → child``: times (µs, (n,)), positions (n, 3),
        quaternions (n, 4)."""
        self._rows.setdefault((parent, child), []).append((t_us, pos, quat))

    def add_track(self, parent: str, child: str, track: _rigid.PoseTrack) -> None:
        self.dynamic[(parent, child)] = track
        self.raw.pop((parent, child), None)

    def finish(self) -> list[str]:
        """Sort the time series into tracks; returns the edges with two different transforms at
        one time (the later one in the file is dropped), as warning texts."""
        issues = []
        for edge, chunks in self._rows.items():
            t, pos, q = (np.concatenate([c[k] for c in chunks]) if len(chunks) > 1 else
                         chunks[0][k] for k in range(3))
            t, pos, q = t.astype(np.int64, copy=False), pos.reshape(-1, 3), q.reshape(-1, 4)
            if np.any(np.diff(t) < 0):  # (a stable sort of sorted times changes nothing)
                order = np.argsort(t, kind="stable")
                t, pos, q = t[order], pos[order], q[order]
            keep = np.ones(t.size, dtype=bool)
            dup = np.flatnonzero(np.diff(t) == 0)
            if dup.size:
                differ = ~np.all((pos[dup] == pos[dup + 1]) & True, axis=1) | \
                    ~np.all(q[dup] == q[dup + 1], axis=1)
                if np.any(differ):
                    issues.append(f"transform {edge[0]}→{edge[1]} has {int(differ.sum())} "
                                  f"time(s) with two different values; the first is used")
                keep[dup + 1] = False
            if not np.all(keep):
                t, pos, q = t[keep], pos[keep], q[keep]
            self.dynamic[edge] = _rigid.PoseTrack(t, pos, q)
            self.raw[edge] = (t, pos, q)
        self._rows = {}
        return issues

    def frames(self) -> set[str]:
        out: set[str] = set()
        for a, b in list(self.static) + list(self.dynamic) + list(self._rows):
            out.update((a, b))
        return out

    def path(self, target: str, source: str) -> list[tuple[str, str, bool]] | None:
        """Edges from ``target`` to ``source``: (parent, child, walked parent→child)."""
        if target == source:
            return []
        adj: dict[str, list[tuple[str, tuple[str, str, bool]]]] = {}
        for parent, child in list(self.static) + list(self.dynamic):
            adj.setdefault(parent, []).append((child, (parent, child, True)))
            adj.setdefault(child, []).append((parent, (parent, child, False)))
        prev: dict[str, tuple[str, tuple[str, str, bool]] | None] = {target: None}
        queue = deque([target])
        while queue:
            f = queue.popleft()
            for nxt, edge in sorted(adj.get(f, []), key=lambda e: e[0]):
                if nxt not in prev:
                    prev[nxt] = (f, edge)
                    queue.append(nxt)
        if source not in prev:
            return None
        out = []
        f = source
        while prev[f] is not None:
            f, edge = prev[f]
            out.append(edge)
        return out[::-1]

    def sample_times(self, target: str, source: str) -> np.ndarray | None:
        """Times of the densest time-series edge on the chain (None: all static)."""
        path = self.path(target, source)
        best = None
        for parent, child, _ in path or []:
            tr = self.dynamic.get((parent, child))
            if tr is not None and (best is None or tr.t_us.size > best.size):
                best = tr.t_us
        return best

    def lookup(self, target: str, source: str,
               t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Pose of ``source`` in ``target`` at each time: (pos (n,3), quat (n,4), covered (n,))
        or None when no chain connects the frames."""
        path = self.path(target, source)
        if path is None:
            return None
        t = np.asarray(t_us, dtype=np.int64)
        if len(path) == 1 and path[0][2] and (path[0][0], path[0][1]) in self.raw:
            rt, rp, rq = self.raw[(path[0][0], path[0][1])]
            if np.array_equal(rt, t):  # the recorded samples themselves, bit for bit
                return rp.copy(), unit(rq), np.ones(t.size, dtype=bool)
        pos, q = np.empty((t.size, 3)), np.empty((t.size, 4))
        ok = np.ones(t.size, dtype=bool)
        for lo in range(0, t.size, _BLOCK):  # blocks bound the temporaries
            part = slice(lo, lo + _BLOCK)
            pos[part], q[part], ok[part] = self._compose_path(path, t[part])
        return pos, q, ok

    def _compose_path(self, path: list[tuple[str, str, bool]], t: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The poses along ``path`` at times ``t`` composed: (pos, unit quat, covered)."""
        n = t.size
        pos = np.zeros((n, 3))
        q = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (n, 1))
        ok = np.ones(n, dtype=bool)
        for parent, child, forward in path:
            if (parent, child) in self.dynamic:
                tr = self.dynamic[(parent, child)]
                cov = tr.covers(t)
                ok &= cov
                pe, qe = np.zeros((n, 3)), np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (n, 1))
                if np.any(cov):
                    pe[cov], qe[cov] = tr.at(t[cov])
            else:
                ps, qs = self.static[(parent, child)]
                pe, qe = np.tile(ps, (n, 1)), np.tile(_rigid.quat_normalize(qs), (n, 1))
            if not forward:
                pe, qe = invert(pe, qe)
            pos, q = compose(pos, q, pe, qe)
        return pos, _rigid.quat_normalize(q), ok
