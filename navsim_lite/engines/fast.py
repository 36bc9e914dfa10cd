"""Fast engine: a whole clip at once, vectorised over observations, steps and tracks.

It performs the reference engine's floating-point operations in the same order, elementwise over
batches, so the rollout, the boxes and therefore every NC/TTC/C decision are bit-identical to the
reference; EP/ADE/FDE/PDMS agree to ~1e-12 (different reductions). The differential test in
``tests/test_engines_differential.py`` holds it to that.

Shapes: m scored observations, K = Ns rollout steps, M box time offsets, N tracks, D TTC offsets.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from data_adapters.canonical import Clip
from metrics.comfort import CHECKS, comfort_channels
from metrics.config import ProtocolConfig
from metrics.geometry import boxes_intersect, wrap_angle
from metrics.pdms import NO_ADDITIVE, combine_pdms_arrays
from metrics.types import ROLLOUT_NOT_FINITE, Boxes, Rollout, rollout_states_finite

from ..results import SCORES_SCHEMA, failure_row
from ..scene import (
    EGO_SHORT_H,
    EGO_SHORT_PATH,
    SKIP_NO_EGO_T0,
    SKIP_NO_SPEED,
    Pose,
    Scene,
    box_time_offsets,
    clip_tracks,
    sample_speeds,
    track_gap_limit_us,
    vehicle_skip_reason,
)
from ..timing import StageTimer

_NO_LABELS = "no obstacle labels"
_NC_COVER = "labels do not cover [t0, t0+H]"
_TTC_COVER = "labels do not cover [t0, t0+H+0.9 s]"
_EP_STILL = "expert did not move (reference path shorter than {} m)"


# Vectorised interpolation (same operations as navsim_lite.scene) ---------------------------------
def _interp_index(t: np.ndarray, q: np.ndarray):
    """Segment index j (t_j ≤ q), whether q is at/after the last sample, and the weight."""
    j = np.searchsorted(t, q, side="right") - 1
    last = j >= len(t) - 1
    jj = np.clip(j, 0, max(len(t) - 2, 0))
    if len(t) < 2:
        return j, last, jj, np.zeros(q.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = (q - t[jj]) / (t[jj + 1] - t[jj])
    return j, last, jj, w


def _lerp(v: np.ndarray, j, last, jj, w):
    if len(v) < 2:
        return v[np.clip(j, 0, len(v) - 1)]
    return np.where(last, v[np.clip(j, 0, len(v) - 1)], v[jj] + w * (v[jj + 1] - v[jj]))


def _lerp_yaw(v: np.ndarray, j, last, jj, w):
    if len(v) < 2:
        return v[np.clip(j, 0, len(v) - 1)]
    return np.where(last, v[np.clip(j, 0, len(v) - 1)],
                    v[jj] + w * wrap_angle(v[jj + 1] - v[jj]))


def _to_frame(x, y, x0, y0, c, s):
    dx = x - x0
    dy = y - y0
    return c * dx + s * dy, -s * dx + c * dy


class FastEngine:
    name = "fast"

    def __init__(self, config: ProtocolConfig) -> None:
        self.config = config
        self.timer = StageTimer()  # box preparation, rollout, collision+TTC, comfort/EP/ADE

    # ---------------------------------------------------------------------------------------
    def score_clip(self, clip: Clip, t0_us: np.ndarray, path_xy: np.ndarray,
                   speed_xy: np.ndarray, model: str | None) -> tuple[pa.Table, list[dict]]:
        return self.score_clips([(clip, t0_us, path_xy, speed_xy)], model)[0]

    def score_clips(self, jobs, model: str | None) -> list[tuple[pa.Table, list[dict]]]:
        """Score several clips together: per-clip preparation, then one rollout batched over
        all their observations (the rollout costs per numpy call, not per element), then the
        per-clip metrics. ``jobs``: (clip, t0_us, path_xy, speed_xy) tuples. Results are the
        same as scoring each clip alone."""
        states = []
        requests = []
        for clip, t0_us, path_xy, speed_xy in jobs:
            cols, ok = self._columns(clip, np.asarray(t0_us, dtype=np.int64))
            cols["model"][:] = model
            gen = None
            if ok.size:
                gen = self._score(clip, ok, cols["t0_us"][ok], path_xy[ok], speed_xy[ok],
                                  cols, model)
                requests.append(next(gen))  # runs up to the rollout
            states.append((cols, gen))
        rolls = iter(self._rollout_many(requests))
        out = []
        for cols, gen in states:
            failures: list[dict] = []
            if gen is not None:
                try:
                    gen.send(next(rolls))
                except StopIteration as done:
                    failures = done.value
            out.append((_to_table(cols), failures))
        return out

    def _columns(self, clip: Clip, t0_us: np.ndarray):
        """Output columns with the skipped observations filled in; indices of the others."""
        n = len(t0_us)
        cols = _empty_columns(n)
        cols["clip_id"][:] = clip.clip_id
        cols["t0_us"] = t0_us
        ego = clip.ego
        skip = np.full(n, None, dtype=object)
        if clip.vehicle is None:
            skip[:] = vehicle_skip_reason(clip)
        else:
            covered = (len(ego) > 0) & (t0_us >= (ego.t_us[0] if len(ego) else 0)) & \
                (t0_us <= (ego.t_us[-1] if len(ego) else -1))
            skip[~covered] = SKIP_NO_EGO_T0
            if len(ego) == 1 and not np.isfinite(sample_speeds(ego)[0]):
                skip[covered] = SKIP_NO_SPEED
        cols["skip_reason"] = skip
        for m_ in ("nc", "ttc", "ep", "comfort", "pdms"):
            cols[f"{m_}_reason"] = skip.copy()
        cols["speed_de_reason"] = skip.copy()
        cols["path_de_reason"] = skip.copy()
        return cols, np.flatnonzero(skip == None)  # noqa: E711

    def _rollout_many(self, requests):
        """One batched rollout for the requests (path, speed, v0, vehicle) of several clips."""
        if not requests:
            return []
        tm = self.timer
        tm.start()
        sizes = [len(r[2]) for r in requests]
        path = np.concatenate([r[0] for r in requests])
        speed = np.concatenate([r[1] for r in requests])
        v0 = np.concatenate([r[2] for r in requests])
        L = np.concatenate([np.full(n, r[3].wheelbase) for r, n in zip(requests, sizes)])
        lr = np.concatenate([np.full(n, r[3].rear_axle_to_bbox_center)
                             for r, n in zip(requests, sizes)])
        with np.errstate(over="ignore", invalid="ignore"):  # absurd inputs: see _void_rollouts
            roll = self._rollout(path, speed, v0, L, lr)
        bounds = np.cumsum([0] + sizes)
        tm.lap("rollout")
        return [tuple(a[lo:hi] for a in roll) for lo, hi in zip(bounds[:-1], bounds[1:])]

    # ---------------------------------------------------------------------------------------
    def _score(self, clip: Clip, rows: np.ndarray, t0: np.ndarray, path: np.ndarray,
               speed: np.ndarray, cols: dict, model):
        """Generator: prepares the clip, yields its rollout request, receives the rollout and
        finishes the metrics; returns the failure rows."""
        cfg = self.config
        tm = self.timer
        tm.start()
        ego, veh = clip.ego, clip.vehicle
        m, K = len(t0), cfg.num_speed
        dt_us = cfg.dt_us
        H_us = K * dt_us

        # Ego at t0 and the recorded future ------------------------------------------------
        speeds = sample_speeds(ego)
        j, last, jj, w = _interp_index(ego.t_us, t0)
        x0 = _lerp(ego.x, j, last, jj, w)
        y0 = _lerp(ego.y, j, last, jj, w)
        yaw0 = _lerp_yaw(ego.yaw, j, last, jj, w)
        v0 = _lerp(speeds, j, last, jj, w)
        c0, s0 = np.cos(yaw0), np.sin(yaw0)
        cols["speed_t0"][rows] = v0

        t_last = int(ego.t_us[-1])
        has_h = t0 + H_us <= t_last
        steps_us = np.arange(1, K + 1, dtype=np.int64) * dt_us
        q = np.where(has_h[:, None], t0[:, None] + steps_us[None, :], t0[:, None])
        jq = _interp_index(ego.t_us, q)
        ex_w, ey_w = _lerp(ego.x, *jq), _lerp(ego.y, *jq)
        exp_x, exp_y = _to_frame(ex_w, ey_w, x0[:, None], y0[:, None], c0[:, None], s0[:, None])

        tm.lap("comfort/EP/ADE")
        # Rollout (batched across clips by score_clips) ------------------------------------------
        roll = yield (path, speed, v0, veh)
        tm.start()
        finite = rollout_states_finite(*roll)
        if not finite.all():  # scored as unavailable below; zeros keep the batch arithmetic quiet
            roll = tuple(np.where(finite[:, None], a, 0.0) for a in roll)
        rear_x, rear_y, yaw, cg_x, cg_y, v = roll

        # ADE/FDE --------------------------------------------------------------------------
        err = np.hypot(speed[:, :, 0] - exp_x, speed[:, :, 1] - exp_y)
        cols["ade_speed"][rows] = np.where(has_h, err.mean(axis=1), np.nan)
        cols["fde_speed"][rows] = np.where(has_h, err[:, -1], np.nan)
        cols["speed_de_reason"][rows] = np.where(has_h, None, EGO_SHORT_H)

        gt_ok, gt_x, gt_y, polys = self._path_targets(ego, t0, x0, y0, c0, s0, j)
        e = np.hypot(path[:, :, 0] - gt_x, path[:, :, 1] - gt_y)
        ade_p = np.where(gt_ok, e.mean(axis=1), np.nan)
        fde_p = np.where(gt_ok, e[:, -1], np.nan)
        cols["ade_path"][rows] = ade_p
        cols["fde_path"][rows] = fde_p
        cols["path_de_reason"][rows] = np.where(np.isnan(ade_p), EGO_SHORT_PATH, None)

        # EP ---------------------------------------------------------------------------------
        ep_ref, ep_len, ep_n = self._ep_reference(ego, t0, x0, y0, c0, s0, has_h)
        ep, prog, ep_reason = self._ep(ep_ref, ep_len, has_h, rear_x, rear_y)
        cols["ep"][rows] = ep
        cols["ep_progress_m"][rows] = prog
        cols["ep_reference_length_m"][rows] = np.where(has_h, ep_len, np.nan)
        cols["ep_reason"][rows] = ep_reason

        # Comfort ------------------------------------------------------------------------------
        c_val, c_facts = self._comfort(v[:, 1:], yaw[:, 1:])
        cols["comfort"][rows] = c_val
        if np.isnan(c_val).all():
            cols["comfort_reason"][rows] = "rollout shorter than the comfort filter window"
        else:
            for k_, val in c_facts.items():
                cols[k_][rows] = val

        tm.lap("comfort/EP/ADE")
        # Boxes, NC, TTC -----------------------------------------------------------------------
        nc = np.full(m, np.nan)
        ttc = np.full(m, np.nan)
        tracks = clip_tracks(clip)
        boxes = self._world_boxes(tracks, t0)
        tm.lap("box preparation")
        if not clip.has_labels:
            cols["nc_reason"][rows] = _NO_LABELS
            cols["ttc_reason"][rows] = _NO_LABELS
        else:
            lo = int(clip.label_t_min_us) - t0
            hi = int(clip.label_t_max_us) - t0
            nc_ok = (lo <= 0) & (hi >= H_us)
            ttc_ok = (lo <= 0) & (hi >= H_us + max(cfg.ttc_offsets_us))
            res = self._collisions(boxes, roll, veh, nc_ok, ttc_ok, x0, y0, yaw0, c0, s0)
            nc, ttc = res["nc"], res["ttc"]
            cols["nc_reason"][rows] = np.where(nc_ok, None, _NC_COVER)
            cols["ttc_reason"][rows] = np.where(ttc_ok, None, _TTC_COVER)
            for k_, val in res["cols"].items():
                cols[k_][rows] = val
        cols["nc"][rows] = nc
        cols["ttc"][rows] = ttc
        tm.lap("collision+TTC")

        if not finite.all():
            nc, ep, ttc, c_val = _void_rollouts(cols, rows, ~finite, nc, ep, ttc, c_val)

        # PDMS ---------------------------------------------------------------------------------
        p = combine_pdms_arrays(nc, ep, ttc, c_val, cfg)
        cols["pdms"][rows] = p
        cols["pdms_reason"][rows] = np.where(~finite, ROLLOUT_NOT_FINITE,
                                             np.where(np.isnan(p), NO_ADDITIVE, None))

        # Failure details: per failing observation, from the batch arrays -------------------------
        fail = (nc == 0.0) | (ttc == 0.0) | (c_val == 0.0)
        out = []
        for i in np.flatnonzero(fail):
            out.append(self._failure(clip, rows[i], i, cols, t0, x0, y0, yaw0, v0, roll, boxes,
                                     polys, ep_ref, ep_n, has_h, exp_x, exp_y, path, speed))
        tm.lap("comfort/EP/ADE")
        return out

    # ---------------------------------------------------------------------------------------
    def _rollout(self, path, speed, v0, L, lr):
        """Batched copy of ``navsim_lite.rollout.simulate`` (same operation order); wheelbase
        ``L`` and ℓr ``lr`` per observation."""
        cfg = self.config
        m, K = speed.shape[0], speed.shape[1]
        h = cfg.speed_dt_s / cfg.substeps
        prev = np.concatenate([np.zeros((m, 1, 2)), speed[:, :-1]], axis=1)
        targets = np.hypot(speed[:, :, 0] - prev[:, :, 0], speed[:, :, 1] - prev[:, :, 1]) \
            / cfg.speed_dt_s
        rear_x = np.zeros((m, K + 1))
        rear_y = np.zeros((m, K + 1))
        cg_x = np.zeros((m, K + 1))
        cg_y = np.zeros((m, K + 1))
        yaw = np.zeros((m, K + 1))
        vel = np.zeros((m, K + 1))
        psi = np.zeros(m)
        v = np.asarray(v0, dtype=np.float64).copy()
        cgx = np.broadcast_to(lr, (m,)).astype(np.float64)
        cgy = np.zeros(m)
        cg_x[:, 0] = cgx
        vel[:, 0] = v
        errors: list[np.ndarray] = []
        win = cfg.integral_window
        path_w, speed_w = self._waypoints(path), self._waypoints(speed)
        for i in range(K):
            cp, sp = np.cos(psi), np.sin(psi)
            rx, ry = cgx - lr * cp, cgy - lr * sp
            delta = self._steering(path_w, speed_w, rx, ry, cp, sp, v, L)
            tan_d = np.tan(delta)
            beta = np.arctan(lr * tan_d / L)
            cos_b = np.cos(beta)
            for _ in range(cfg.substeps):
                e = targets[:, i] - v
                errors.append(e)
                window = errors[-win:]
                acc = window[0]
                for x in window[1:]:
                    acc = acc + x
                integral = acc / len(window)
                derivative = e - errors[-2] if len(errors) > 1 else 0.0
                a = cfg.kp * e + cfg.ki * integral + cfg.kd * derivative
                if cfg.max_accel_mps2 is not None:
                    a = np.minimum(a, cfg.max_accel_mps2)
                if cfg.max_decel_mps2 is not None:
                    a = np.maximum(a, -cfg.max_decel_mps2)
                heading = psi + beta
                cgx = cgx + h * v * np.cos(heading)
                cgy = cgy + h * v * np.sin(heading)
                psi = psi + h * v * cos_b * tan_d / L
                v = np.maximum(0.0, v + a * h)
            rear_x[:, i + 1] = cgx - lr * np.cos(psi)
            rear_y[:, i + 1] = cgy - lr * np.sin(psi)
            cg_x[:, i + 1], cg_y[:, i + 1] = cgx, cgy
            yaw[:, i + 1] = psi
            vel[:, i + 1] = v
        return rear_x, rear_y, yaw, cg_x, cg_y, vel

    @staticmethod
    def _waypoints(wps: np.ndarray):
        """(x, y, finite) as contiguous (m, K) arrays, prepared once per rollout."""
        wx = np.ascontiguousarray(wps[:, :, 0])
        wy = np.ascontiguousarray(wps[:, :, 1])
        return wx, wy, np.isfinite(wx) & np.isfinite(wy)

    @staticmethod
    def _pursuit(wps, x, y, c, s, lookahead):
        """Batched ``pure_pursuit_target`` for rear axles (x, y) with heading (cos, sin) = (c, s):
        (found, alpha, d). Same arithmetic as the reference (``c·dy − s·dx`` equals
        ``−s·dx + c·dy`` exactly); a finite waypoint gives a finite vehicle-frame point."""
        wx, wy, finite = wps
        dx = wx - x[:, None]
        dy = wy - y[:, None]
        cc, ss = c[:, None], s[:, None]
        lx = cc * dx + ss * dy
        ly = cc * dy - ss * dx
        usable = finite & (lx > 0.0)
        dist = np.hypot(lx, ly)
        reach = usable & (dist >= lookahead[:, None])
        r = np.arange(wx.shape[0])
        jsel = np.argmax(reach, axis=1)
        far = ~reach[r, jsel]  # nothing reaches the lookahead: the farthest usable one
        if far.any():
            jf = np.argmax(np.where(usable[far], dist[far], -np.inf), axis=1)
            jsel[far] = jf
        alpha = np.arctan2(ly[r, jsel], lx[r, jsel])
        return usable.any(axis=1), alpha, dist[r, jsel]

    def _steering(self, path, speed, x, y, c, s, v, L):
        cfg = self.config
        lookahead = np.maximum(cfg.min_lookahead_m, cfg.lookahead_time_s * v)
        f1, alpha, d = self._pursuit(path, x, y, c, s, lookahead)
        f2 = f1.copy()
        if not f1.all():  # fall back to the speed waypoints where the path has no usable point
            r = np.flatnonzero(~f1)
            sub = tuple(a[r] for a in speed)
            f2[r], alpha[r], d[r] = self._pursuit(sub, x[r], y[r], c[r], s[r], lookahead[r])
        delta = np.arctan(2.0 * L * np.sin(alpha) / np.maximum(d, cfg.min_lookahead_m))
        delta = np.where(f1 | f2, delta, 0.0)
        if cfg.max_steer_rad is not None:
            delta = np.clip(delta, -cfg.max_steer_rad, cfg.max_steer_rad)
        return delta

    # ---------------------------------------------------------------------------------------
    def _path_targets(self, ego, t0, x0, y0, c0, s0, j):
        """Path ground truth for all observations (``metrics.path_ground_truth`` batched): the
        t0 position then every later sample in the ego frame, padded by repeating the last
        sample (zero-length segments change neither the arc length nor the interpolation).
        Returns (valid (m,), x (m, Np), y (m, Np), (padded polylines (m, L, 2), true lengths))."""
        cfg = self.config
        n = len(ego)
        start = j + 1  # first sample strictly after t0
        L = int(n - start.min()) + 1
        k = np.arange(L - 1)
        idx = np.clip(start[:, None] + k[None, :], 0, n - 1)
        wx = np.concatenate([x0[:, None], ego.x[idx]], axis=1)
        wy = np.concatenate([y0[:, None], ego.y[idx]], axis=1)
        px, py = _to_frame(wx, wy, x0[:, None], y0[:, None], c0[:, None], s0[:, None])
        wpx, wpy = px, py  # whole polylines (for the failure rows)
        seg = np.hypot(np.diff(px, axis=1), np.diff(py, axis=1))
        s = np.concatenate([np.zeros((len(t0), 1)), np.cumsum(seg, axis=1)], axis=1)
        q = cfg.path_spacing_m * np.arange(1, cfg.num_path + 1, dtype=np.float64)
        valid = s[:, -1] >= q[-1]
        # Only the points up to the first one at arc length ≥ Np·spacing can matter.
        reach = np.where(valid, np.argmax(s >= q[-1], axis=1), L - 1)
        L = int(reach.max()) + 1 if len(t0) else L
        s, px, py = s[:, :L], px[:, :L], py[:, :L]
        if L < 2:  # every polyline is a single point: nothing is valid
            z = np.full((len(t0), len(q)), np.nan)
            return valid, z, z.copy(), (np.stack([wpx, wpy], axis=-1), n - start + 1)
        jq = np.count_nonzero(s[:, :, None] <= q[None, None, :], axis=1) - 1  # (m, Np)
        end = jq >= L - 1
        jq = np.minimum(jq, L - 2)
        r = np.arange(len(t0))[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):  # w is unused where ``end``
            w = (q[None, :] - s[r, jq]) / (s[r, jq + 1] - s[r, jq])
            gx = np.where(end, px[:, -1:], px[r, jq] + w * (px[r, jq + 1] - px[r, jq]))
            gy = np.where(end, py[:, -1:], py[r, jq] + w * (py[r, jq + 1] - py[r, jq]))
        return valid, gx, gy, (np.stack([wpx, wpy], axis=-1), n - start + 1)

    def _ep_reference(self, ego, t0, x0, y0, c0, s0, has_h):
        """Padded (m, P, 2) reference polylines [t0, samples inside, t0+H] and their lengths."""
        cfg = self.config
        m = len(t0)
        t_end = t0 + cfg.num_speed * cfg.dt_us
        first_in = np.searchsorted(ego.t_us, t0, side="right")
        end_in = np.searchsorted(ego.t_us, t_end, side="left")  # samples < t_end
        n_in = np.where(has_h, end_in - first_in, 0)
        P = int(n_in.max()) + 2 if m else 2
        je = _interp_index(ego.t_us, np.where(has_h, t_end, t0))
        xe, ye = _lerp(ego.x, *je), _lerp(ego.y, *je)
        k = np.arange(P - 2)
        idx = np.clip(first_in[:, None] + k[None, :], 0, len(ego) - 1)
        inside = k[None, :] < n_in[:, None]
        wx = np.where(inside, ego.x[idx], xe[:, None])
        wy = np.where(inside, ego.y[idx], ye[:, None])
        wx = np.concatenate([x0[:, None], wx, xe[:, None]], axis=1)
        wy = np.concatenate([y0[:, None], wy, ye[:, None]], axis=1)
        px, py = _to_frame(wx, wy, x0[:, None], y0[:, None], c0[:, None], s0[:, None])
        # Padding repeats the t0+H point: zero-length segments add nothing to the length.
        seg = np.hypot(np.diff(px, axis=1), np.diff(py, axis=1))
        length = np.cumsum(seg, axis=1)[:, -1] if P > 1 else np.zeros(m)
        return np.stack([px, py], axis=-1), length, n_in + 2

    def _ep(self, ref, length, has_h, rear_x, rear_y):
        cfg = self.config
        m = ref.shape[0]
        first = 0 if cfg.ep_start == "origin" else 1
        s0 = _project(ref, rear_x[:, first], rear_y[:, first])
        s1 = _project(ref, rear_x[:, -1], rear_y[:, -1])
        still = length < cfg.ep_min_reference_m
        valid = has_h & ~still
        prog = np.maximum(0.0, s1 - s0)
        with np.errstate(invalid="ignore", divide="ignore"):
            ep = np.minimum(1.0, np.maximum(0.0, prog / length))
        reason = np.full(m, None, dtype=object)
        reason[~has_h] = EGO_SHORT_H
        reason[has_h & still] = _EP_STILL.format(cfg.ep_min_reference_m)
        return np.where(valid, ep, np.nan), np.where(valid, prog, np.nan), reason

    def _comfort(self, speed, heading):
        cfg = self.config
        m = speed.shape[0]
        if speed.shape[1] < cfg.comfort_window:
            return np.full(m, np.nan), {}
        ch = comfort_channels(speed, heading, cfg.speed_dt_s, cfg)
        gated = ch["speed"] > cfg.comfort_yaw_rate_min_speed
        viol = {
            "a_long_lower": np.count_nonzero(ch["a_long"] < cfg.comfort_a_long_min, axis=1),
            "a_long_upper": np.count_nonzero(ch["a_long"] > cfg.comfort_a_long_max, axis=1),
            "a_lat": np.count_nonzero(np.abs(ch["a_lat"]) > cfg.comfort_a_lat_max, axis=1),
            "yaw_rate": np.count_nonzero(gated & (np.abs(ch["yaw_rate"])
                                                  > cfg.comfort_yaw_rate_max), axis=1),
        }
        failed = np.full(m, "", dtype=object)
        any_fail = np.zeros(m, dtype=bool)
        for c in CHECKS:
            f = viol[c] > cfg.comfort_max_violations
            any_fail |= f
            failed = np.where(f, np.where(failed == "", c, failed + "," + c), failed)
        yaw_abs = np.where(gated, np.abs(ch["yaw_rate"]), -np.inf)
        ymax = yaw_abs.max(axis=1)
        facts = {
            "comfort_a_long_min": ch["a_long"].min(axis=1),
            "comfort_a_long_max": ch["a_long"].max(axis=1),
            "comfort_a_lat_max_abs": np.abs(ch["a_lat"]).max(axis=1),
            "comfort_yaw_rate_max_abs": np.where(np.isfinite(ymax), ymax, np.nan),
            "comfort_failed": failed,
        }
        return np.where(any_fail, 0.0, 1.0), facts

    # ---------------------------------------------------------------------------------------
    def _world_boxes(self, tracks, t0):
        """Every track interpolated once per unique absolute time the observations need
        (world frame): arrays (U, N), and ``inv`` (m, M) mapping (observation, offset) → row."""
        cfg = self.config
        offsets = box_time_offsets(cfg)
        m, M = len(t0), len(offsets)
        uniq, inv = np.unique(t0[:, None] + offsets[None, :], return_inverse=True)
        W = _tracks_at(tracks, uniq, track_gap_limit_us(tracks, cfg))
        W["inv"] = inv.reshape(m, M)
        W["t_us"] = offsets
        W["track_id"] = np.array([t.track_id for t in tracks], dtype=object)
        W["label_class"] = np.array([t.label_class for t in tracks], dtype=object)
        return W

    def _ego_frame(self, W, obs, trk, x0, y0, yaw0, c0, s0):
        """Boxes of (observation, track) pairs at all offsets in each observation's ego frame:
        arrays (P, M). Same operations as ``scene.boxes_for_observation``."""
        N = W["x"].shape[1]
        flat = W["inv"][obs] * N + trk[:, None]  # (P, M) indices into the (U, N) arrays
        take = lambda k: W[k].ravel().take(flat)  # noqa: E731
        bx, by = _to_frame(take("x"), take("y"), x0[obs, None], y0[obs, None], c0[obs, None],
                           s0[obs, None])
        byaw = take("yaw") - yaw0[obs, None]
        return {"present": take("present"), "x": bx, "y": by, "yaw": byaw,
                "c": np.cos(byaw), "s": np.sin(byaw), "length": take("length"),
                "width": take("width"), "speed": take("speed")}

    def _candidate_pairs(self, W, roll, veh, x0, y0, c0, s0):
        """(observation, track) pairs whose boxes can come near the ego at all: world-frame
        bounding boxes of the ego sweep (rollout and TTC projections) against each track's
        positions over the observation's times, with a safety margin. A cheap broad phase only:
        every pair that survives gets the exact test."""
        cfg = self.config
        rear_x, rear_y, yaw, cg_x, cg_y, v = roll
        far = max(cfg.ttc_offsets_s)
        ex = np.concatenate([cg_x, cg_x + v * far * np.cos(yaw)], axis=1)
        ey = np.concatenate([cg_y, cg_y + v * far * np.sin(yaw)], axis=1)
        wx = x0[:, None] + c0[:, None] * ex - s0[:, None] * ey
        wy = y0[:, None] + s0[:, None] * ex + c0[:, None] * ey
        r_ego = float(np.hypot(0.5 * veh.length, 0.5 * veh.width))
        inv = W["inv"]
        # Each observation's times lie in the uniq rows [first, last] of its offsets; a range
        # min/max over all of them is a (conservative) bound of where each track can be.
        lo, hi = inv.min(axis=1), inv.max(axis=1)
        with np.errstate(invalid="ignore"):
            r_obs = np.fmax.reduce(np.hypot(0.5 * W["length"], 0.5 * W["width"]), axis=0)
            xmin, xmax = _range_extremes(W["x"], lo, hi)
            ymin, ymax = _range_extremes(W["y"], lo, hi)
            pad = (r_ego + r_obs)[None, :] * (1 + 1e-9) + 1e-6
            keep = ((xmin - pad <= wx.max(axis=1)[:, None])
                    & (xmax + pad >= wx.min(axis=1)[:, None])
                    & (ymin - pad <= wy.max(axis=1)[:, None])
                    & (ymax + pad >= wy.min(axis=1)[:, None]))
        return np.nonzero(keep)

    def _collisions(self, W, roll, veh, nc_ok, ttc_ok, x0, y0, yaw0, c0, s0):
        """NC and TTC for all observations from the candidate (observation, track) pairs."""
        cfg = self.config
        rear_x, rear_y, yaw, cg_x, cg_y, v = roll
        m, K1 = yaw.shape
        K = K1 - 1
        N = len(W["track_id"])
        D = len(cfg.ttc_offsets_s)
        L_e, W_e = veh.length, veh.width
        row_of = {int(o): i for i, o in enumerate(W["t_us"])}
        pm, pn = self._candidate_pairs(W, roll, veh, x0, y0, c0, s0)
        B = self._ego_frame(W, pm, pn, x0, y0, yaw0, c0, s0)
        ec_all, es_all = np.cos(yaw), np.sin(yaw)

        r_ego = float(np.hypot(0.5 * L_e, 0.5 * W_e))
        r_obs = np.hypot(0.5 * B["length"], 0.5 * B["width"])

        def hits(ex, ey, ec, es, rows_):
            """(P, R) closed-box hits of ego boxes (P, R) against the pairs' boxes at rows: a
            centre-distance bound first (with a safety margin), then the exact test."""
            ox, oy = B["x"][:, rows_], B["y"][:, rows_]
            reach = (r_ego + r_obs[:, rows_]) * (1 + 1e-9) + 1e-6
            with np.errstate(invalid="ignore"):
                cand = B["present"][:, rows_] & ((ox - ex) ** 2 + (oy - ey) ** 2 <= reach * reach)
            out = np.zeros(cand.shape, dtype=bool)
            i = np.nonzero(cand)
            if i[0].size:
                out[i] = boxes_intersect(ex[i], ey[i], ec[i], es[i], L_e, W_e, ox[i], oy[i],
                                         B["c"][:, rows_][i], B["s"][:, rows_][i],
                                         B["length"][:, rows_][i], B["width"][:, rows_][i])
            return out

        def ahead(rows_, ex, ey, ec, es):
            return (B["x"][:, rows_] - ex) * ec + (B["y"][:, rows_] - ey) * es > 0.0

        # Exclusion at t0: the ego box at (ℓr, 0), heading 0.
        r0 = [row_of[0]]
        P = len(pm)
        z = np.zeros((P, 1))
        excl = hits(cg_x[pm, :1], z, np.cos(z), np.sin(z), r0)[:, 0]
        steps = _as_slice([row_of[k * cfg.dt_us] for k in range(1, K + 1)])
        ex, ey = cg_x[pm, 1:], cg_y[pm, 1:]
        ec, es = ec_all[pm, 1:], es_all[pm, 1:]
        contact = hits(ex, ey, ec, es, steps) & ~excl[:, None]  # (P, K)

        # NC: a pair's first contact decides whether that track is at fault or ignored.
        has_c = contact.any(axis=1)
        kf = np.argmax(contact, axis=1)
        pr = np.arange(P)
        ah = ahead(steps, ex, ey, ec, es)[pr, kf]
        st = (B["speed"][:, steps] < cfg.stopped_speed_mps)[pr, kf]
        at_fault = has_c & (ah | st)
        big = (K + 1) * N + N
        key_c = np.where(has_c, kf * N + pn, big)
        key_f = np.where(at_fault, kf * N + pn, big)
        best_c = np.full(m, big)
        best_f = np.full(m, big)
        np.minimum.at(best_c, pm, key_c)
        np.minimum.at(best_f, pm, key_f)
        n_excl = np.zeros(m, dtype=np.int64)
        np.add.at(n_excl, pm, excl.astype(np.int64))
        win_c = has_c & (key_c == best_c[pm])  # the pair holding each observation's first contact
        win_f = at_fault & (key_f == best_f[pm])
        c_fault = np.zeros(m, dtype=bool)
        c_fault[pm[win_c]] = at_fault[win_c]
        kind = np.full(m, None, dtype=object)
        kind[pm[win_f]] = np.where(ah[win_f] & st[win_f], "ahead+stopped",
                                   np.where(ah[win_f], "ahead", "stopped"))
        nc_zero = best_f < big
        nc = np.where(nc_ok, np.where(nc_zero, 0.0, 1.0), np.nan)

        # TTC: projections along the heading; skip excluded and already-touched tracks.
        skip = excl[:, None] | (np.cumsum(contact, axis=1) > 0)
        live = (v[pm, 1:] >= cfg.ttc_min_speed_mps) & ~skip  # (P, K)
        viol = np.zeros((P, K, D), dtype=bool)
        for d_, (dts, dtu) in enumerate(zip(cfg.ttc_offsets_s, cfg.ttc_offsets_us)):
            rows_d = _as_slice([row_of[k * cfg.dt_us + dtu] for k in range(1, K + 1)])
            vk = v[pm, 1:]
            px = ex + vk * dts * ec
            py = ey + vk * dts * es
            viol[:, :, d_] = live & hits(px, py, ec, es, rows_d) & ahead(rows_d, ex, ey, ec, es)
        vflat = viol.reshape(P, K * D)
        has_v = vflat.any(axis=1)
        key_t = np.where(has_v, np.argmax(vflat, axis=1) * N + pn, big * D)
        best_t = np.full(m, big * D)
        np.minimum.at(best_t, pm, key_t)
        ttc_zero = best_t < big * D
        ttc = np.where(ttc_ok, np.where(ttc_zero, 0.0, 1.0), np.nan)

        tid, cls = W["track_id"], W["label_class"]
        dt = cfg.speed_dt_s
        nN = max(N, 1)
        c_ok = nc_ok & (best_c < big)
        f_ok = nc_ok & nc_zero
        t_ok = ttc_ok & ttc_zero
        kc, nc_n = best_c // nN, best_c % nN
        kfa, nf_n = best_f // nN, best_f % nN
        kd, nt_n = best_t // nN, best_t % nN
        vk_, vd = kd // D, kd % D
        cf = np.full(m, None, dtype=object)
        cf[c_ok] = c_fault[c_ok]
        kind[~f_ok] = None
        cols = {
            "n_excluded_t0": np.where(nc_ok, n_excl, -1),
            "nc_contact_step": np.where(c_ok, kc + 1, -1),
            "nc_contact_time_s": np.where(c_ok, (kc + 1) * dt, np.nan),
            "nc_contact_track": _pick(tid, nc_n, c_ok),
            "nc_contact_class": _pick(cls, nc_n, c_ok),
            "nc_contact_at_fault": cf,
            "nc_fault_step": np.where(f_ok, kfa + 1, -1),
            "nc_fault_time_s": np.where(f_ok, (kfa + 1) * dt, np.nan),
            "nc_fault_track": _pick(tid, nf_n, f_ok),
            "nc_fault_class": _pick(cls, nf_n, f_ok),
            "nc_fault_kind": kind,
            "ttc_step": np.where(t_ok, vk_ + 1, -1),
            "ttc_time_s": np.where(t_ok, (vk_ + 1) * dt, np.nan),
            "ttc_dt_s": np.where(t_ok, np.asarray(cfg.ttc_offsets_s)[np.clip(vd, 0, D - 1)],
                                 np.nan),
            "ttc_track": _pick(tid, nt_n, t_ok),
            "ttc_class": _pick(cls, nt_n, t_ok),
        }
        return {"nc": nc, "ttc": ttc, "cols": cols}

    # ---------------------------------------------------------------------------------------
    def _failure(self, clip, row, i, cols, t0, x0, y0, yaw0, v0, roll, B, polys, ep_ref, ep_n,
                 has_h, exp_x, exp_y, path, speed) -> dict:
        """Failure detail row through the shared ``results.failure_row``."""
        cfg = self.config
        rear_x, rear_y, yaw, cg_x, cg_y, v = roll
        nanv = np.full(yaw.shape[1], np.nan)
        r = Rollout(cfg.speed_dt_s, np.stack([rear_x[i], rear_y[i]], -1), yaw[i],
                    np.stack([cg_x[i], cg_y[i]], -1), v[i], nanv, nanv, clip.vehicle.length,
                    clip.vehicle.width)
        N = len(B["track_id"])
        ob = self._ego_frame(B, np.full(N, i), np.arange(N), x0, y0, yaw0, np.cos(yaw0),
                             np.sin(yaw0))
        boxes = Boxes(B["t_us"], B["track_id"], B["label_class"], ob["present"].T, ob["x"].T,
                      ob["y"].T, ob["yaw"].T, ob["length"].T, ob["width"].T, ob["speed"].T, None)
        ref = None
        if has_h[i]:  # drop the padding: [t0, the samples inside, t0+H]
            ref = np.concatenate([ep_ref[i, :ep_n[i] - 1], ep_ref[i, -1:]])
        scene = Scene(clip.clip_id, int(t0[i]), Pose(x0[i], y0[i], yaw0[i]), float(v0[i]),
                      clip.vehicle, boxes,
                      np.stack([exp_x[i], exp_y[i]], -1) if has_h[i] else None, None,
                      polys[0][i, :polys[1][i]], ref, None)
        rowd = {k: _py(cols[k][row], k in _INT_COLS) for k in cols}
        return failure_row(scene, rowd, r, path[i], speed[i], cfg)


def _project(ref: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Batched ``project_to_polyline``: arc length of the nearest point, first minimum."""
    a = ref[:, :-1]
    b = ref[:, 1:]
    abx, aby = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    denom = abx**2 + aby**2
    apx, apy = px[:, None] - a[..., 0], py[:, None] - a[..., 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(denom > 0, (apx * abx + apy * aby) / denom, 0.0)
    u = np.clip(u, 0.0, 1.0)
    qx = a[..., 0] + u * abx
    qy = a[..., 1] + u * aby
    d2 = (qx - px[:, None]) ** 2 + (qy - py[:, None]) ** 2
    seg = np.sqrt(denom)
    s = np.concatenate([np.zeros((ref.shape[0], 1)), np.cumsum(seg, axis=1)], axis=1)
    k = np.argmin(d2, axis=1)
    r = np.arange(ref.shape[0])
    return s[r, k] + u[r, k] * seg[r, k]


def _tracks_at(tracks, q: np.ndarray, gap_us: float) -> dict[str, np.ndarray]:
    """Vectorised ``scene.track_state`` of every track at sorted times ``q`` (world frame):
    arrays (U, N). One search over all tracks: each row is keyed by (track, time)."""
    U, N = len(q), len(tracks)
    W = {k: np.full((U, N), np.nan) for k in ("x", "y", "yaw", "length", "width", "speed")}
    W["present"] = np.zeros((U, N), dtype=bool)
    if N == 0:
        return W
    cat = lambda name: np.concatenate([getattr(tr, name) for tr in tracks])  # noqa: E731
    T, X, Y, YAW, LEN, WID, VX, VY = (cat(k) for k in ("t_us", "x", "y", "yaw", "length",
                                                       "width", "vx", "vy"))
    cnt = np.array([len(tr.t_us) for tr in tracks], dtype=np.int64)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    t_min = int(T.min())
    span = 1 << 40  # relative times stay below 2**40 µs (≈ 12.7 days) per clip
    trk = np.repeat(np.arange(N, dtype=np.int64), cnt)
    key = trk * span + (T - t_min)
    q_rel = np.clip(q.astype(np.int64) - t_min, -1, span // 2)
    qkey = np.arange(N, dtype=np.int64)[None, :] * span + q_rel[:, None]
    j = np.searchsorted(key, qkey, side="right") - 1 - start[None, :]  # index within track
    n_ = cnt[None, :]
    jc = np.clip(j, 0, n_ - 1)
    gc = start[None, :] + jc
    qq = q[:, None]
    inside = (j >= 0) & ~((j == n_ - 1) & (qq > T[gc]))
    exact = inside & (qq == T[gc])
    ga = start[None, :] + np.clip(np.minimum(jc, n_ - 2), 0, None)
    gb = start[None, :] + np.minimum(ga - start[None, :] + 1, n_ - 1)  # = ga for 1-row tracks
    g1 = start[None, :] + np.minimum(jc + 1, n_ - 1)
    with np.errstate(invalid="ignore", divide="ignore"):  # unused where a track has 1 row
        pos_speed = np.hypot(X[gb] - X[ga], Y[gb] - Y[ga]) / ((T[gb] - T[ga]) * 1e-6)
        wv = (qq - T[ga]) / (T[gb] - T[ga])
        vel_speed = np.hypot(VX[ga] + wv * (VX[gb] - VX[ga]), VY[ga] + wv * (VY[gb] - VY[ga]))
        has_v = np.isfinite(VX[ga]) & np.isfinite(VY[ga]) & np.isfinite(VX[gb]) \
            & np.isfinite(VY[gb])
        speed = np.where(has_v, vel_speed, pos_speed)
        single = np.hypot(VX[ga], VY[ga])
        speed = np.where(n_ == 1, np.where(np.isfinite(single), single, 0.0), speed)
        between = inside & ~exact & ((T[g1] - T[gc]) <= gap_us)
        w = (qq - T[gc]) / (T[g1] - T[gc])
        ix = X[gc] + w * (X[g1] - X[gc])
        iy = Y[gc] + w * (Y[g1] - Y[gc])
        iyaw = YAW[gc] + w * wrap_angle(YAW[g1] - YAW[gc])
    near = np.where((qq - T[gc]) <= (T[g1] - qq), gc, g1)
    keep = exact | between
    W["present"] = keep
    W["x"] = np.where(exact, X[gc], np.where(between, ix, np.nan))
    W["y"] = np.where(exact, Y[gc], np.where(between, iy, np.nan))
    W["yaw"] = np.where(exact, YAW[gc], np.where(between, iyaw, np.nan))
    W["length"] = np.where(exact, LEN[gc], np.where(between, LEN[near], np.nan))
    W["width"] = np.where(exact, WID[gc], np.where(between, WID[near], np.nan))
    W["speed"] = np.where(keep, speed, np.nan)
    return W


# Every column computed from the rollout: null, with the reason, when a rollout is not finite.
_ROLLOUT_FACTS = tuple(n for n in SCORES_SCHEMA.names if n.startswith(
    ("nc_contact_", "nc_fault_", "n_excluded_", "ttc_", "comfort_", "ep_"))
    and not n.endswith("_reason"))


def _void_rollouts(cols: dict, rows: np.ndarray, bad: np.ndarray, nc, ep, ttc, c_val):
    """NC, TTC, EP, C unavailable (``rollout not finite``) for the observations ``bad`` (a mask
    over ``rows``), with their diagnostics null; returns the four value arrays."""
    r = rows[bad]
    for name in _ROLLOUT_FACTS:
        a = cols[name]
        a[r] = -1 if name in _INT_COLS else (None if a.dtype == object else np.nan)
    out = []
    for name, val in (("nc", nc), ("ep", ep), ("ttc", ttc), ("comfort", c_val)):
        val = np.where(bad, np.nan, val)
        cols[name][rows] = val
        cols[f"{name}_reason"][r] = ROLLOUT_NOT_FINITE
        out.append(val)
    return out


def _as_slice(rows: list[int]):
    """A slice (a view, no copy) when the rows are consecutive, else the list itself."""
    if rows and rows == list(range(rows[0], rows[0] + len(rows))):
        return slice(rows[0], rows[0] + len(rows))
    return rows


def _range_extremes(a: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """NaN-ignoring min and max of ``a`` (U, N) over the row ranges [lo_i, hi_i] (inclusive),
    for each i and column: (len(lo), N) each, by a sparse table (O(U·N·log U) to build)."""
    mins, maxs = [a], [a]
    span = 1
    while 2 * span <= a.shape[0]:
        mins.append(np.fmin(mins[-1][:-span], mins[-1][span:]))
        maxs.append(np.fmax(maxs[-1][:-span], maxs[-1][span:]))
        span *= 2
    length = hi - lo + 1
    k = np.floor(np.log2(length)).astype(int)
    k = np.minimum(k, len(mins) - 1)
    out_min = np.empty((len(lo), a.shape[1]))
    out_max = np.empty_like(out_min)
    for level in np.unique(k):
        i = np.flatnonzero(k == level)
        w = 1 << int(level)
        tmin, tmax = mins[level], maxs[level]
        out_min[i] = np.fmin(tmin[lo[i]], tmin[hi[i] - w + 1])
        out_max[i] = np.fmax(tmax[lo[i]], tmax[hi[i] - w + 1])
    return out_min, out_max


def _pick(values: np.ndarray, idx: np.ndarray, ok: np.ndarray) -> np.ndarray:
    out = np.full(len(idx), None, dtype=object)
    if len(values):
        out[ok] = values[idx[ok]]
    return out


_INT_COLS = ("nc_contact_step", "nc_fault_step", "n_excluded_t0", "ttc_step")
_OBJ_COLS = tuple(f.name for f in SCORES_SCHEMA if pa.types.is_string(f.type)
                  or pa.types.is_boolean(f.type))


def _empty_columns(n: int) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {}
    for f in SCORES_SCHEMA:
        if f.name in _INT_COLS:
            cols[f.name] = np.full(n, -1, dtype=np.int64)
        elif f.name in _OBJ_COLS:
            cols[f.name] = np.full(n, None, dtype=object)
        elif f.name == "t0_us":
            cols[f.name] = np.zeros(n, dtype=np.int64)
        else:
            cols[f.name] = np.full(n, np.nan)
    return cols


def _to_table(cols: dict[str, np.ndarray]) -> pa.Table:
    arrays = []
    for f in SCORES_SCHEMA:
        a = cols[f.name]
        if f.name in _INT_COLS:
            arrays.append(pa.array(a, type=f.type, mask=a < 0))
        elif f.name in _OBJ_COLS:
            arrays.append(pa.array(a.tolist(), type=f.type))
        elif f.name == "t0_us":
            arrays.append(pa.array(a, type=f.type))
        else:
            arrays.append(pa.array(a, type=f.type, mask=np.isnan(a)))
    return pa.Table.from_arrays(arrays, schema=SCORES_SCHEMA)


def _py(v, sentinel_int: bool = False):
    """numpy scalar → Python value with the table's null conventions (for failure rows)."""
    if v is None:
        return None
    if isinstance(v, np.integer):
        return None if sentinel_int and v < 0 else int(v)
    if isinstance(v, (float, np.floating)):
        return None if np.isnan(v) else float(v)
    if isinstance(v, np.bool_):
        return bool(v)
    return v
