"""Fast engine: the protocol as compiled kernels (``engines/kernels``), one observation at a
time inside each kernel, observations in windows.

A part's clips are flattened once (egomotion, tracks as flat arrays); the observations are then
scored in windows of ``window_obs`` observations, each with only the tracks alive in it (first
observation ≤ the window's last t0 + H + max Δt and last observation ≥ its first t0), so memory
is bounded by the window, not by the clip's length or track count. The kernels perform the
reference engine's floating-point operations in the same order, so NC/TTC/C decisions and all
facts are bit-identical to ``engines/reference.py``; EP, ADE/FDE and PDMS agree within 1e-9
(``tests/test_engines_differential.py``).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from data_adapters.canonical import Clip
from metrics.comfort import CHECKS, savgol_coefficients
from metrics.config import ProtocolConfig
from metrics.pdms import NO_ADDITIVE, combine_pdms_arrays
from metrics.types import ROLLOUT_NOT_FINITE

from ..arrays import joined
from ..results import SCORES_SCHEMA
from ..scene import (
    EGO_SHORT_H,
    EGO_SHORT_PATH,
    SKIP_NO_EGO_T0,
    SKIP_NO_SPEED,
    box_time_offsets,
)
from ..timing import StageTimer
from .columns import Columns, FailureRows
from .failure_rows import failure_table
from .flat import BUCKET_US, EGO_BLOCK, FlatClips
from .kernels import comfort as kc
from .kernels import contacts as kn
from .kernels import ego as ke
from .kernels.rollout import simulate_batch, states_finite

SCRATCH_BYTES = 64 << 20  # the broad phase's per-candidate grids at most, per window
FAILURE_CHUNK = 256  # failure detail rows built at a time (their boxes: alive tracks each)
DEFAULT_WINDOW_OBS = 4096  # observations per window: bounds the per-window arrays; one window
# holds a default part (docs/runs.md: 2,000 observations or more, whole clips)
_NO_LABELS = "no obstacle labels"
_NC_COVER = "labels do not cover [t0, t0+H]"
_TTC_COVER = "labels do not cover [t0, t0+H+0.9 s]"
_EP_STILL = "expert did not move (reference path shorter than {} m)"
_C_SHORT = "rollout shorter than the comfort filter window"
_KINDS = np.array([None, "ahead", "stopped", "ahead+stopped"], dtype=object)
_FAILED = np.array([",".join(c for b, c in zip((1, 2, 4, 8), CHECKS) if m & b)
                    for m in range(16)], dtype=object)


class FastEngine:
    name = "fast"

    def __init__(self, config: ProtocolConfig, window_obs: int = DEFAULT_WINDOW_OBS) -> None:
        self.config = config
        self.window_obs = max(1, int(window_obs))
        self._buffers: dict = {}  # FlatClips' track arrays, reused from call to call
        self.timer = StageTimer()  # box preparation, rollout, collision+TTC, comfort/EP/ADE, rows
        cfg = config
        self._offsets = box_time_offsets(cfg).astype(np.int64)
        K = cfg.num_speed
        steps = np.arange(K + 1, dtype=np.int64) * cfg.dt_us
        self._step_row = np.searchsorted(self._offsets, steps).astype(np.int64)
        offs = np.asarray(cfg.ttc_offsets_us, dtype=np.int64)
        self._ttc_row = np.searchsorted(self._offsets, steps[:, None] + offs[None, :]) \
            .astype(np.int64)
        self._ttc_dt = np.asarray(cfg.ttc_offsets_s, dtype=np.float64)
        w, p, dt = cfg.comfort_window, cfg.comfort_order, cfg.speed_dt_s
        self._taps_s = np.ascontiguousarray(savgol_coefficients(w, p, 0, dt))
        self._taps_d = np.ascontiguousarray(savgol_coefficients(w, p, 1, dt))

    # ---------------------------------------------------------------------------------------
    def score_clip(self, clip: Clip, t0_us: np.ndarray, path_xy: np.ndarray,
                   speed_xy: np.ndarray, model: str | None) -> tuple[pa.Table, FailureRows]:
        """Score the observations of one clip (``path_xy`` (n, Np, 2), ``speed_xy`` (n, Ns, 2),
        ego frame): (scores table in the order of ``t0_us``, failure detail rows — a sequence
        of ``results.failure_row`` dicts, held as Arrow, with ``.table``)."""
        return self.score_clips([(clip, t0_us, path_xy, speed_xy)], model)[0]

    def score_clips(self, jobs, model: str | None) -> list[tuple[pa.Table, FailureRows]]:
        """Score several clips ((clip, t0_us, path_xy, speed_xy) tuples) in one pass of windows;
        results are the same as scoring each clip alone."""
        tm = self.timer
        tm.start()
        fc = FlatClips([j[0] for j in jobs], self.config, self._buffers)
        sizes = [len(j[1]) for j in jobs]
        bounds = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        n = int(bounds[-1])
        cols = Columns(n)
        obs_clip = np.repeat(np.arange(len(jobs)), sizes)
        t0 = np.concatenate([np.asarray(j[1], dtype=np.int64) for j in jobs]) if n else \
            np.zeros(0, np.int64)
        cols["t0_us"][:] = t0
        cols.set_indexed("clip_id", slice(None), obs_clip, fc.clip_ids)
        cols.set_str("model", slice(None), model)
        failures = [FailureRows() for _ in jobs]
        tm.lap("box preparation")
        for lo in range(0, n, self.window_obs):
            hi = min(n, lo + self.window_obs)
            self._window(fc, jobs, bounds, obs_clip, t0, lo, hi, cols, failures)
        table = cols.table()  # one conversion for the call, a zero-copy slice per clip
        out = [(table.slice(int(bounds[c]), sizes[c]), failures[c]) for c in range(len(jobs))]
        tm.lap("rows")
        return out

    # ---------------------------------------------------------------------------------------
    def _window(self, fc: FlatClips, jobs, bounds, obs_clip, t0_all, lo, hi, cols: Columns,
                failures) -> None:
        cfg = self.config
        tm = self.timer
        tm.start()
        idx = np.arange(lo, hi)
        oc = obs_clip[lo:hi]
        t0 = t0_all[lo:hi]
        in_window = np.unique(oc)
        path = joined([jobs[c][2][max(lo, bounds[c]) - bounds[c]:
                                  min(hi, bounds[c + 1]) - bounds[c]] for c in in_window])
        speed = joined([jobs[c][3][max(lo, bounds[c]) - bounds[c]:
                                   min(hi, bounds[c + 1]) - bounds[c]] for c in in_window])
        # Ego at t0 and skips (vehicle first, then egomotion, then speed) ------------------
        pose = np.zeros((len(t0), 4))
        code = np.zeros(len(t0), dtype=np.int64)
        ke.ego_at_t0(fc.E_t, fc.E_x, fc.E_y, fc.E_yaw, fc.E_v, fc.ego_lo[oc], fc.ego_hi[oc], t0,
                     pose, code)
        no_veh = ~fc.has_vehicle[oc]
        # the skip reason: no vehicle metadata first (the clip's reason), then egomotion
        reason = np.where(no_veh, oc, len(fc.clip_ids))  # clip index, or a code below
        reason[~no_veh & (code == ke.NO_EGO_T0)] = len(fc.clip_ids) + 1
        reason[~no_veh & (code == ke.NO_SPEED)] = len(fc.clip_ids) + 2
        words = np.concatenate([fc.vehicle_reason, [None, SKIP_NO_EGO_T0, SKIP_NO_SPEED]])
        for name in ("skip_reason", "nc_reason", "ttc_reason", "ep_reason", "comfort_reason",
                     "pdms_reason", "speed_de_reason", "path_de_reason"):
            cols.set_indexed(name, idx, reason, words)
        ok = np.flatnonzero(reason == len(fc.clip_ids))
        if ok.size == 0:
            return
        rows = idx[ok]
        sc = oc[ok]
        st0 = t0[ok]
        spose = np.ascontiguousarray(pose[ok])
        ego_lo, ego_hi = fc.ego_lo[sc], fc.ego_hi[sc]
        cols.set_float("speed_t0", rows, spose[:, 3])
        tm.lap("comfort/EP/ADE")

        # Rollout ------------------------------------------------------------------------------
        if ok.size == len(t0):  # once per window (also for failure rows)
            path_ok, speed_ok = path, speed
        else:
            path_ok, speed_ok = path[ok], speed[ok]
        roll = simulate_batch(path_ok, speed_ok, spose[:, 3], fc.wheelbase[sc], fc.lr[sc], cfg)
        rear_x, rear_y, yaw, cg_x, cg_y, v, accel, steer, cos_yaw, sin_yaw = roll
        # docs/protocol.md: a rollout with any non-finite state scores no NC, TTC, EP, C, PDMS
        finite = np.empty(len(ok), dtype=np.bool_)
        states_finite(rear_x, rear_y, yaw, cg_x, cg_y, v, finite)
        tm.lap("rollout")

        # ADE/FDE, EP, comfort ---------------------------------------------------------------
        m = len(ok)
        act = np.ones(m, dtype=np.bool_)
        de = np.empty((m, 4))
        ke.displacement(fc.E_t, fc.E_x, fc.E_y, fc.E_yaw, fc.E_arc, ego_lo, ego_hi, act, st0, spose,
                        cfg.dt_us, speed_ok, path_ok, cfg.num_path, cfg.path_spacing_m, de)
        has_h = ~np.isnan(de[:, 0])
        for j, name in enumerate(("ade_speed", "fde_speed", "ade_path", "fde_path")):
            cols.set_float(name, rows, de[:, j], ~np.isnan(de[:, j]))
        cols.choose("speed_de_reason", rows, [(~has_h, EGO_SHORT_H)])
        cols.choose("path_de_reason", rows, [(np.isnan(de[:, 2]), EGO_SHORT_PATH)])

        ep_code = np.zeros(m, dtype=np.int64)
        ep_out = np.empty((m, 3))
        ke.ego_progress(fc.E_t, fc.E_x, fc.E_y, fc.E_yaw, fc.E_arc, fc.E_box, EGO_BLOCK, ego_lo,
                        ego_hi, act, st0, spose,
                        cfg.num_speed * cfg.dt_us, rear_x, rear_y,
                        0 if cfg.ep_start == "origin" else 1, cfg.ep_min_reference_m, ep_code,
                        ep_out)
        ep_ok = ep_code == ke.EP_OK
        ep = np.where(ep_ok, ep_out[:, 0], np.nan)
        cols.set_float("ep", rows, ep, ep_ok)
        cols.set_float("ep_progress_m", rows, ep_out[:, 1], ep_ok)
        cols.set_float("ep_reference_length_m", rows, ep_out[:, 2], ep_code != ke.EP_SHORT_H)
        cols.choose("ep_reason", rows, [(ep_ok, None), (ep_code == ke.EP_SHORT_H, EGO_SHORT_H)],
                    _EP_STILL.format(cfg.ep_min_reference_m))

        c_val = np.full(m, np.nan)
        if cfg.num_speed >= cfg.comfort_window:
            c_failed = np.zeros(m, dtype=np.int64)
            c_facts = np.empty((m, 4))
            kc.comfort(act, yaw, v, self._taps_s, self._taps_d, cfg.comfort_a_long_min,
                       cfg.comfort_a_long_max, cfg.comfort_a_lat_max, cfg.comfort_yaw_rate_max,
                       cfg.comfort_yaw_rate_min_speed, cfg.comfort_max_violations, c_val,
                       c_failed, c_facts)
            for j, name in enumerate(("comfort_a_long_min", "comfort_a_long_max",
                                      "comfort_a_lat_max_abs")):
                cols.set_float(name, rows, c_facts[:, j])
            cols.set_float("comfort_yaw_rate_max_abs", rows, c_facts[:, 3],
                           ~np.isnan(c_facts[:, 3]))
            cols.set_indexed("comfort_failed", rows, c_failed, _FAILED)
            cols.set_str("comfort_reason", rows, None)
        else:
            cols.set_str("comfort_reason", rows, _C_SHORT)
        cols.set_float("comfort", rows, c_val, ~np.isnan(c_val))
        tm.lap("comfort/EP/ADE")

        # NC and TTC -------------------------------------------------------------------------
        has_lab = fc.has_labels[sc]
        H_us = cfg.num_speed * cfg.dt_us
        lab_lo = fc.label_lo[sc] - st0
        lab_hi = fc.label_hi[sc] - st0
        nc_ok = has_lab & (lab_lo <= 0) & (lab_hi >= H_us)
        ttc_ok = nc_ok & (lab_hi >= H_us + max(cfg.ttc_offsets_us))
        alive, a_lo, a_hi = fc.alive_tracks(sc, st0, int(self._offsets[0]),
                                             int(self._offsets[-1]))
        res = np.empty((m, 12), dtype=np.int64)
        args = (fc.T, fc.X, fc.Y, fc.YAW, fc.LEN, fc.WID, fc.VX, fc.VY, fc.start, fc.cnt,
                fc.t_first, fc.t_last, fc.r_track, fc.b_first, fc.b_slot, fc.BX0, fc.BX1,
                fc.BY0, fc.BY1, BUCKET_US, fc.gap_us[sc], alive, a_lo, a_hi)
        rest = (st0, spose[:, 0], spose[:, 1], spose[:, 2], cg_x, cg_y, cos_yaw, sin_yaw, v,
                fc.length[sc], fc.width[sc], self._offsets, self._step_row, self._ttc_row,
                self._ttc_dt, cfg.stopped_speed_mps, cfg.ttc_min_speed_mps)
        rows_cap = SCRATCH_BYTES // (80 * len(self._offsets))  # ~80 B a candidate grid cell
        kn.nc_ttc(*args, nc_ok, *rest, rows_cap, res)
        over = nc_ok & (res[:, 0] == kn.OVERFLOW)
        if over.any():  # observations with more candidates than that: room for them
            again = np.empty_like(res)
            kn.nc_ttc(*args, over, *rest, int(res[over, 1].max()), again)
            res[over] = again[over]
        nc = np.where(nc_ok, res[:, 1].astype(np.float64), np.nan)
        ttc = np.where(ttc_ok, res[:, 8].astype(np.float64), np.nan)
        cols.set_float("nc", rows, nc, nc_ok)
        cols.set_float("ttc", rows, ttc, ttc_ok)
        cols.choose("nc_reason", rows, [(nc_ok, None), (has_lab, _NC_COVER)], _NO_LABELS)
        cols.choose("ttc_reason", rows, [(ttc_ok, None), (has_lab, _TTC_COVER)], _NO_LABELS)
        self._contact_facts(cols, rows, res, nc_ok, ttc_ok, fc)
        tm.lap("collision+TTC")

        if not finite.all():
            nc, ep, ttc, c_val = _void_rollouts(cols, rows[~finite], ~finite, nc, ep, ttc,
                                                c_val)

        # PDMS and failure details -----------------------------------------------------------
        p = combine_pdms_arrays(nc, ep, ttc, c_val, cfg)
        cols.set_float("pdms", rows, p, ~np.isnan(p))
        cols.choose("pdms_reason", rows, [(~finite, ROLLOUT_NOT_FINITE),
                                          (np.isnan(p), NO_ADDITIVE)])
        fail = np.flatnonzero((nc == 0.0) | (ttc == 0.0) | (c_val == 0.0))
        for lo_f in range(0, fail.size, FAILURE_CHUNK):  # chunks bound the snapshot boxes
            chunk = fail[lo_f:lo_f + FAILURE_CHUNK]
            tab = failure_table(fc, cols, cfg, rows, chunk, sc, spose, roll, path_ok, speed_ok,
                                alive, a_lo, a_hi, st0)
            clip_of = sc[chunk]  # observations are in clip order
            for c in np.unique(clip_of):
                at = np.flatnonzero(clip_of == c)
                failures[c].add_table(tab.slice(int(at[0]), len(at)))
        tm.lap("rows")

    @staticmethod
    def _contact_facts(cols: Columns, rows, res, nc_ok, ttc_ok, fc: FlatClips) -> None:
        n_excl, _, c_step, c_track, c_fault, f_step, f_track, f_kind = res[:, :8].T
        _, t_step, t_d, t_track = res[:, 8:].T
        c_ok = nc_ok & (c_step > 0)
        f_ok = nc_ok & (f_step > 0)
        t_ok = ttc_ok & (t_step > 0)
        cols["n_excluded_t0"][rows] = np.where(nc_ok, n_excl, -1)
        cols["nc_contact_step"][rows] = np.where(c_ok, c_step, -1)
        cols["nc_fault_step"][rows] = np.where(f_ok, f_step, -1)
        cols["ttc_step"][rows] = np.where(t_ok, t_step, -1)
        dt_s = fc.config.speed_dt_s
        cols.set_float("nc_contact_time_s", rows, c_step * dt_s, c_ok)
        cols.set_float("nc_fault_time_s", rows, f_step * dt_s, f_ok)
        cols.set_float("ttc_time_s", rows, t_step * dt_s, t_ok)
        dts = np.asarray(fc.config.ttc_offsets_s, dtype=np.float64)
        cols.set_float("ttc_dt_s", rows, dts[np.clip(t_d, 0, None)] if len(dts) else 0.0, t_ok)
        for name, trk, ok_ in (("nc_contact", c_track, c_ok), ("nc_fault", f_track, f_ok),
                               ("ttc", t_track, t_ok)):
            if not ok_.any():  # the columns hold null already
                continue
            sel = np.where(ok_, trk, -1)
            cols.set_indexed(f"{name}_track", rows, sel, fc.track_id)
            cols.set_indexed(f"{name}_class", rows, sel, fc.label_class)
        cols["nc_contact_at_fault"][rows] = np.where(c_ok, c_fault == 1, -1)
        cols.set_indexed("nc_fault_kind", rows, np.where(f_ok, f_kind, -1), _KINDS)

# Every column computed from the rollout: null, with the reason, when a rollout is not finite.
_ROLLOUT_FACTS = tuple(n for n in SCORES_SCHEMA.names if n.startswith(
    ("nc_contact_", "nc_fault_", "n_excluded_", "ttc_", "comfort_", "ep_"))
    and not n.endswith("_reason"))


def _void_rollouts(cols: Columns, bad_rows, bad, nc, ep, ttc, c_val):
    """NC, TTC, EP, C unavailable (``rollout not finite``) at ``bad_rows`` (``bad``: the same
    as a mask over the window's scored observations), their diagnostics null; returns the four
    value arrays."""
    for name in _ROLLOUT_FACTS:
        if name in cols.valid:
            cols.valid[name][bad_rows] = False
        else:  # integer, string code or boolean: −1 is null
            cols[name][bad_rows] = -1
    out = []
    for name, val in (("nc", nc), ("ep", ep), ("ttc", ttc), ("comfort", c_val)):
        cols.valid[name][bad_rows] = False
        cols.set_str(f"{name}_reason", bad_rows, ROLLOUT_NOT_FINITE)
        out.append(np.where(bad, np.nan, val))
    return out
