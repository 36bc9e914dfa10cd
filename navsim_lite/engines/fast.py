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
from metrics.displacement import path_ground_truth
from metrics.geometry import boxes_intersect, wrap_angle
from metrics.pdms import NO_ADDITIVE, combine_pdms_arrays
from metrics.types import Boxes, Rollout

from ..results import SCORES_SCHEMA, failure_row
from ..scene import (
    EGO_SHORT_H,
    EGO_SHORT_PATH,
    SKIP_NO_EGO_T0,
    SKIP_NO_SPEED,
    SKIP_NO_VEHICLE,
    Pose,
    Scene,
    box_time_offsets,
    clip_tracks,
    sample_speeds,
)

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

    # ---------------------------------------------------------------------------------------
    def score_clip(self, clip: Clip, t0_us: np.ndarray, path_xy: np.ndarray,
                   speed_xy: np.ndarray, model: str | None) -> tuple[pa.Table, list[dict]]:
        n = len(t0_us)
        t0_us = np.asarray(t0_us, dtype=np.int64)
        cols = _empty_columns(n)
        cols["clip_id"][:] = clip.clip_id
        cols["t0_us"] = t0_us
        cols["model"][:] = model
        ego = clip.ego
        skip = np.full(n, None, dtype=object)
        if clip.vehicle is None:
            skip[:] = SKIP_NO_VEHICLE
        else:
            covered = (len(ego) > 0) & (t0_us >= (ego.t_us[0] if len(ego) else 0)) & \
                (t0_us <= (ego.t_us[-1] if len(ego) else -1))
            skip[~covered] = SKIP_NO_EGO_T0
            if len(ego) < 2:
                skip[covered] = SKIP_NO_SPEED
        cols["skip_reason"] = skip
        for m_ in ("nc", "ttc", "ep", "comfort", "pdms"):
            cols[f"{m_}_reason"] = skip.copy()
        cols["speed_de_reason"] = skip.copy()
        cols["path_de_reason"] = skip.copy()
        ok = np.flatnonzero(skip == None)  # noqa: E711
        failures: list[dict] = []
        if ok.size:
            failures = self._score(clip, ok, t0_us[ok], path_xy[ok], speed_xy[ok], cols, model)
        return _to_table(cols), failures

    # ---------------------------------------------------------------------------------------
    def _score(self, clip: Clip, rows: np.ndarray, t0: np.ndarray, path: np.ndarray,
               speed: np.ndarray, cols: dict, model) -> list[dict]:
        cfg = self.config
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

        # Rollout ----------------------------------------------------------------------------
        roll = self._rollout(path, speed, v0, veh)
        rear_x, rear_y, yaw, cg_x, cg_y, v = roll

        # ADE/FDE --------------------------------------------------------------------------
        err = np.hypot(speed[:, :, 0] - exp_x, speed[:, :, 1] - exp_y)
        cols["ade_speed"][rows] = np.where(has_h, err.mean(axis=1), np.nan)
        cols["fde_speed"][rows] = np.where(has_h, err[:, -1], np.nan)
        cols["speed_de_reason"][rows] = np.where(has_h, None, EGO_SHORT_H)

        polys = self._path_polylines(ego, t0, x0, y0, c0, s0, j)
        ade_p = np.full(m, np.nan)
        fde_p = np.full(m, np.nan)
        for i, poly in enumerate(polys):
            gt = path_ground_truth(poly, cfg.num_path, cfg.path_spacing_m)
            if gt is not None:
                e = np.hypot(path[i, :, 0] - gt[:, 0], path[i, :, 1] - gt[:, 1])
                ade_p[i], fde_p[i] = e.mean(), e[-1]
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

        # Boxes, NC, TTC -----------------------------------------------------------------------
        nc = np.full(m, np.nan)
        ttc = np.full(m, np.nan)
        tracks = clip_tracks(clip)
        boxes = self._boxes(tracks, t0, x0, y0, yaw0, c0, s0)
        if not clip.has_labels:
            cols["nc_reason"][rows] = _NO_LABELS
            cols["ttc_reason"][rows] = _NO_LABELS
        else:
            lo = int(clip.label_t_min_us) - t0
            hi = int(clip.label_t_max_us) - t0
            nc_ok = (lo <= 0) & (hi >= H_us)
            ttc_ok = (lo <= 0) & (hi >= H_us + max(cfg.ttc_offsets_us))
            res = self._collisions(boxes, roll, veh, nc_ok, ttc_ok, tracks)
            nc, ttc = res["nc"], res["ttc"]
            cols["nc_reason"][rows] = np.where(nc_ok, None, _NC_COVER)
            cols["ttc_reason"][rows] = np.where(ttc_ok, None, _TTC_COVER)
            for k_, val in res["cols"].items():
                cols[k_][rows] = val
        cols["nc"][rows] = nc
        cols["ttc"][rows] = ttc

        # PDMS ---------------------------------------------------------------------------------
        p = combine_pdms_arrays(nc, ep, ttc, c_val, cfg)
        cols["pdms"][rows] = p
        cols["pdms_reason"][rows] = np.where(np.isnan(p), NO_ADDITIVE, None)

        # Failure details: per failing observation, from the batch arrays -------------------------
        fail = (nc == 0.0) | (ttc == 0.0) | (c_val == 0.0)
        out = []
        for i in np.flatnonzero(fail):
            out.append(self._failure(clip, rows[i], i, cols, t0, x0, y0, yaw0, v0, roll, boxes,
                                     tracks, polys, ep_ref, ep_n, has_h, exp_x, exp_y, path,
                                     speed, model))
        return out

    # ---------------------------------------------------------------------------------------
    def _rollout(self, path, speed, v0, veh):
        """Batched copy of ``navsim_lite.rollout.simulate`` (same operation order)."""
        cfg = self.config
        m, K = speed.shape[0], speed.shape[1]
        L, lr = veh.wheelbase, veh.rear_axle_to_bbox_center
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
        cgx = np.full(m, lr)
        cgy = np.zeros(m)
        cg_x[:, 0] = cgx
        vel[:, 0] = v
        errors: list[np.ndarray] = []
        win = cfg.integral_window
        for i in range(K):
            rx, ry = cgx - lr * np.cos(psi), cgy - lr * np.sin(psi)
            delta = self._steering(path, speed, rx, ry, psi, v, L)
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

    def _pursuit(self, wps, x, y, yaw, lookahead):
        """Batched ``pure_pursuit_target``: (found, alpha, d)."""
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        dx = wps[:, :, 0] - x[:, None]
        dy = wps[:, :, 1] - y[:, None]
        lx = c * dx + s * dy
        ly = -s * dx + c * dy
        usable = np.isfinite(lx) & np.isfinite(ly) & (lx > 0.0)
        dist = np.hypot(lx, ly)
        reach = usable & (dist >= lookahead[:, None])
        any_reach = reach.any(axis=1)
        j_reach = np.argmax(reach, axis=1)
        j_far = np.argmax(np.where(usable, dist, -np.inf), axis=1)
        jsel = np.where(any_reach, j_reach, j_far)
        r = np.arange(wps.shape[0])
        alpha = np.arctan2(ly[r, jsel], lx[r, jsel])
        return usable.any(axis=1), alpha, dist[r, jsel]

    def _steering(self, path, speed, x, y, yaw, v, L):
        cfg = self.config
        lookahead = np.maximum(cfg.min_lookahead_m, cfg.lookahead_time_s * v)
        f1, a1, d1 = self._pursuit(path, x, y, yaw, lookahead)
        f2, a2, d2 = self._pursuit(speed, x, y, yaw, lookahead)
        alpha = np.where(f1, a1, a2)
        d = np.where(f1, d1, d2)
        delta = np.arctan(2.0 * L * np.sin(alpha) / np.maximum(d, cfg.min_lookahead_m))
        delta = np.where(f1 | f2, delta, 0.0)
        if cfg.max_steer_rad is not None:
            delta = np.clip(delta, -cfg.max_steer_rad, cfg.max_steer_rad)
        return delta

    # ---------------------------------------------------------------------------------------
    def _path_polylines(self, ego, t0, x0, y0, c0, s0, j):
        """Per observation: the t0 position then every later sample, ego frame."""
        out = []
        n = len(ego)
        for i in range(len(t0)):
            start = int(j[i]) + 1  # first sample strictly after t0
            xs = np.concatenate([[x0[i]], ego.x[start:n]])
            ys = np.concatenate([[y0[i]], ego.y[start:n]])
            px, py = _to_frame(xs, ys, x0[i], y0[i], c0[i], s0[i])
            out.append(np.stack([px, py], axis=-1))
        return out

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
    def _boxes(self, tracks, t0, x0, y0, yaw0, c0, s0):
        """Boxes of all tracks at every needed time of every observation, ego frames.

        Interpolation happens once per unique absolute time (world frame), then each
        observation gathers its times and transforms them."""
        cfg = self.config
        offsets = box_time_offsets(cfg)
        m, M, N = len(t0), len(offsets), len(tracks)
        q = t0[:, None] + offsets[None, :]
        uniq, inv = np.unique(q, return_inverse=True)
        inv = inv.reshape(m, M)
        U = len(uniq)
        gap_us = int(round(cfg.max_track_gap_s * 1e6))
        W = {k: np.full((U, N), np.nan) for k in ("x", "y", "yaw", "length", "width", "speed")}
        present = np.zeros((U, N), dtype=bool)
        for n_, tr in enumerate(tracks):
            _track_at(tr, uniq, gap_us, present[:, n_], {k: a[:, n_] for k, a in W.items()})
        P = present[inv]  # (m, M, N)
        bx, by = _to_frame(W["x"][inv], W["y"][inv], x0[:, None, None], y0[:, None, None],
                           c0[:, None, None], s0[:, None, None])
        byaw = W["yaw"][inv] - yaw0[:, None, None]
        return {"t_us": offsets, "present": P, "x": bx, "y": by, "yaw": byaw,
                "c": np.cos(byaw), "s": np.sin(byaw), "length": W["length"][inv],
                "width": W["width"][inv], "speed": W["speed"][inv],
                "track_id": np.array([t.track_id for t in tracks], dtype=object),
                "label_class": np.array([t.label_class for t in tracks], dtype=object)}

    def _collisions(self, B, roll, veh, nc_ok, ttc_ok, tracks):
        cfg = self.config
        rear_x, rear_y, yaw, cg_x, cg_y, v = roll
        m, K1 = yaw.shape
        K = K1 - 1
        N = len(tracks)
        L_e, W_e = veh.length, veh.width
        row_of = {int(o): i for i, o in enumerate(B["t_us"])}
        ec_all, es_all = np.cos(yaw), np.sin(yaw)
        r_ego = np.hypot(0.5 * L_e, 0.5 * W_e)
        r_obs = np.hypot(0.5 * B["length"], 0.5 * B["width"])  # (m, M, N)

        def hits(ex, ey, ec, es, rows_):
            """(m, R, N) SAT hits of ego boxes (m, R) against boxes at grid rows ``rows_``."""
            P = B["present"][:, rows_]
            ox, oy = B["x"][:, rows_], B["y"][:, rows_]
            d2 = (ox - ex[..., None]) ** 2 + (oy - ey[..., None]) ** 2
            reach = r_ego + r_obs[:, rows_]
            cand = P & (d2 <= reach * reach * (1 + 1e-9) + 1e-9)
            out = np.zeros(cand.shape, dtype=bool)
            idx = np.nonzero(cand)
            if idx[0].size:
                i0, i1 = idx[0], idx[1]
                out[idx] = boxes_intersect(
                    ex[i0, i1], ey[i0, i1], ec[i0, i1], es[i0, i1], L_e, W_e,
                    ox[idx], oy[idx], B["c"][:, rows_][idx], B["s"][:, rows_][idx],
                    B["length"][:, rows_][idx], B["width"][:, rows_][idx])
            return out

        # Exclusion at t0: ego box at (ℓr, 0), heading 0.
        r0 = [row_of[0]]
        lr = veh.rear_axle_to_bbox_center
        one = np.ones((m, 1))
        excl = hits(np.full((m, 1), cg_x[0, 0] if m else lr), np.zeros((m, 1)),
                    np.cos(np.zeros((m, 1))) * one, np.sin(np.zeros((m, 1))), r0)[:, 0, :]
        step_rows = [row_of[k * cfg.dt_us] for k in range(1, K + 1)]
        ex, ey = cg_x[:, 1:], cg_y[:, 1:]
        ec, es = ec_all[:, 1:], es_all[:, 1:]
        contact = hits(ex, ey, ec, es, step_rows) & ~excl[:, None, :]  # (m, K, N)

        # NC ------------------------------------------------------------------------------
        ox = B["x"][:, step_rows]
        oy = B["y"][:, step_rows]
        ahead = (ox - ex[..., None]) * ec[..., None] + (oy - ey[..., None]) * es[..., None] > 0.0
        stopped = B["speed"][:, step_rows] < cfg.stopped_speed_mps
        fault = ahead | stopped
        has_c = contact.any(axis=1)  # (m, N)
        k_first = np.argmax(contact, axis=1)  # first contact step index per track
        mi = np.arange(m)[:, None]
        ni = np.arange(N)[None, :]
        fault_first = has_c & fault[mi, k_first, ni]
        big = K + 1
        kf = np.where(fault_first, k_first, big)
        n_fault = np.argmin(kf, axis=1) if N else np.zeros(m, dtype=int)
        k_fault = kf[np.arange(m), n_fault] if N else np.full(m, big)
        nc_zero = k_fault < big
        nc = np.where(nc_ok, np.where(nc_zero, 0.0, 1.0), np.nan)
        flat = contact.reshape(m, K * N)
        any_c = flat.any(axis=1)
        first = np.argmax(flat, axis=1)
        kc, nc_n = first // max(N, 1), first % max(N, 1)

        tid, cls = B["track_id"], B["label_class"]
        dt = cfg.speed_dt_s
        c_ok = nc_ok & any_c
        f_ok = nc_ok & nc_zero
        colsd: dict[str, np.ndarray] = {}
        colsd["n_excluded_t0"] = np.where(nc_ok, excl.sum(axis=1), -1)
        colsd["nc_contact_step"] = np.where(c_ok, kc + 1, -1)
        colsd["nc_contact_time_s"] = np.where(c_ok, (kc + 1) * dt, np.nan)
        colsd["nc_contact_track"] = _pick(tid, nc_n, c_ok)
        colsd["nc_contact_class"] = _pick(cls, nc_n, c_ok)
        cf = np.zeros(m, dtype=object)
        cf[:] = None
        if N:
            cf[c_ok] = fault[np.arange(m), kc, nc_n][c_ok]
        colsd["nc_contact_at_fault"] = cf
        colsd["nc_fault_step"] = np.where(f_ok, k_fault + 1, -1)
        colsd["nc_fault_time_s"] = np.where(f_ok, (k_fault + 1) * dt, np.nan)
        colsd["nc_fault_track"] = _pick(tid, n_fault, f_ok)
        colsd["nc_fault_class"] = _pick(cls, n_fault, f_ok)
        kind = np.full(m, None, dtype=object)
        if N:
            kk = np.clip(k_fault, 0, K - 1)
            a_ = ahead[np.arange(m), kk, n_fault]
            s_ = stopped[np.arange(m), kk, n_fault]
            kind_all = np.where(a_ & s_, "ahead+stopped", np.where(a_, "ahead", "stopped"))
            kind[f_ok] = kind_all[f_ok]
        colsd["nc_fault_kind"] = kind

        # TTC -----------------------------------------------------------------------------
        offs_s = cfg.ttc_offsets_s
        D = len(offs_s)
        touched = np.cumsum(contact, axis=1) > 0  # (m, K, N)
        skipm = excl[:, None, :] | touched
        moving = v[:, 1:] >= cfg.ttc_min_speed_mps  # (m, K)
        viol = np.zeros((m, K, D, N), dtype=bool)
        for d_, (dts, dtu) in enumerate(zip(offs_s, cfg.ttc_offsets_us)):
            rows_d = [row_of[k * cfg.dt_us + dtu] for k in range(1, K + 1)]
            px = ex + v[:, 1:] * dts * ec
            py = ey + v[:, 1:] * dts * es
            hd = hits(px, py, ec, es, rows_d)
            oxd, oyd = B["x"][:, rows_d], B["y"][:, rows_d]
            ah = (oxd - ex[..., None]) * ec[..., None] + (oyd - ey[..., None]) * es[..., None] \
                > 0.0
            viol[:, :, d_, :] = hd & ah & ~skipm & moving[..., None]
        vflat = viol.reshape(m, K * D * N)
        any_v = vflat.any(axis=1)
        fv = np.argmax(vflat, axis=1)
        vk = fv // max(D * N, 1)
        vd = (fv // max(N, 1)) % D
        vn = fv % max(N, 1)
        ttc = np.where(ttc_ok, np.where(any_v, 0.0, 1.0), np.nan)
        t_ok = ttc_ok & any_v
        colsd["ttc_step"] = np.where(t_ok, vk + 1, -1)
        colsd["ttc_time_s"] = np.where(t_ok, (vk + 1) * dt, np.nan)
        colsd["ttc_dt_s"] = np.where(t_ok, np.asarray(offs_s)[vd], np.nan)
        colsd["ttc_track"] = _pick(tid, vn, t_ok)
        colsd["ttc_class"] = _pick(cls, vn, t_ok)
        return {"nc": nc, "ttc": ttc, "cols": colsd}

    # ---------------------------------------------------------------------------------------
    def _failure(self, clip, row, i, cols, t0, x0, y0, yaw0, v0, roll, B, tracks, polys, ep_ref,
                 ep_n, has_h, exp_x, exp_y, path, speed, model) -> dict:
        """Failure detail row through the shared ``results.failure_row``."""
        cfg = self.config
        rear_x, rear_y, yaw, cg_x, cg_y, v = roll
        nanv = np.full(yaw.shape[1], np.nan)
        r = Rollout(cfg.speed_dt_s, np.stack([rear_x[i], rear_y[i]], -1), yaw[i],
                    np.stack([cg_x[i], cg_y[i]], -1), v[i], nanv, nanv, clip.vehicle.length,
                    clip.vehicle.width)
        boxes = Boxes(B["t_us"], B["track_id"], B["label_class"], B["present"][i], B["x"][i],
                      B["y"][i], B["yaw"][i], B["length"][i], B["width"][i], B["speed"][i], None)
        ref = None
        if has_h[i]:  # drop the padding: [t0, the samples inside, t0+H]
            ref = np.concatenate([ep_ref[i, :ep_n[i] - 1], ep_ref[i, -1:]])
        scene = Scene(clip.clip_id, int(t0[i]), Pose(x0[i], y0[i], yaw0[i]), float(v0[i]),
                      clip.vehicle, boxes,
                      np.stack([exp_x[i], exp_y[i]], -1) if has_h[i] else None, None,
                      polys[i], ref, None)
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


def _track_at(tr, q: np.ndarray, gap_us: int, present: np.ndarray, out: dict) -> None:
    """Vectorised ``scene.track_state`` of one track at sorted times ``q`` (world frame)."""
    t = tr.t_us
    n = len(t)
    j = np.searchsorted(t, q, side="right") - 1
    inside = (j >= 0) & ~((j == n - 1) & (q > t[np.clip(j, 0, n - 1)]))
    jc = np.clip(j, 0, n - 1)
    exact = inside & (q == t[jc])
    if n == 1:
        speed = np.zeros(len(q))
    else:
        a = np.minimum(jc, n - 2)
        speed = np.hypot(tr.x[a + 1] - tr.x[a], tr.y[a + 1] - tr.y[a]) / ((t[a + 1] - t[a]) * 1e-6)
    between = inside & ~exact
    if n > 1:
        j1 = np.clip(jc + 1, 0, n - 1)
        between &= (t[j1] - t[jc]) <= gap_us
        with np.errstate(invalid="ignore", divide="ignore"):  # w is unused where j1 == jc
            w = (q - t[jc]) / (t[j1] - t[jc])
            ix = tr.x[jc] + w * (tr.x[j1] - tr.x[jc])
            iy = tr.y[jc] + w * (tr.y[j1] - tr.y[jc])
            iyaw = tr.yaw[jc] + w * wrap_angle(tr.yaw[j1] - tr.yaw[jc])
        near = np.where((q - t[jc]) <= (t[j1] - q), jc, j1)
    else:
        between &= False
        near = jc
        ix, iy, iyaw = tr.x[jc], tr.y[jc], tr.yaw[jc]
    keep = exact | between
    present[:] = keep
    out["x"][:] = np.where(exact, tr.x[jc], np.where(between, ix, np.nan))
    out["y"][:] = np.where(exact, tr.y[jc], np.where(between, iy, np.nan))
    out["yaw"][:] = np.where(exact, tr.yaw[jc], np.where(between, iyaw, np.nan))
    out["length"][:] = np.where(exact, tr.length[jc], np.where(between, tr.length[near], np.nan))
    out["width"][:] = np.where(exact, tr.width[jc], np.where(between, tr.width[near], np.nan))
    out["speed"][:] = np.where(keep, speed, np.nan)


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
