"""Fast engine: the protocol as compiled kernels (``kernels/``), one observation at a
time inside each kernel, observations in windows.

A part's clips are flattened once (egomotion, tracks as flat arrays); the observations are then
scored in windows of ``window_obs`` observations, each with only the tracks alive in it (first
observation ≤ the window's last t0 + H + max Δt and last observation ≥ its first t0), so memory
is bounded by the window, not by the clip's length or track count. The kernels perform the
reference engine's floating-point operations in the same order, so NC/TTC/C decisions and all
facts are bit-identical to ``engines/reference.py``; EP, ADE/FDE and PDMS agree within 1e-9
(``tests/engines/test_engines_differential.py``).

This module assembles a window's batch (the skips, the ego at t0, the waypoints, the
rollout); each metric's step, from its kernel call to its columns, is ``metric_steps``.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from data_adapters.canonical import Clip
from metrics.config import ProtocolConfig
from navsim_lite.engines.fast import metric_steps as steps
from navsim_lite.engines.fast.columns import Columns, FailureRows
from navsim_lite.engines.fast.flat import FlatClips
from navsim_lite.engines.fast.kernels import comfort as kc
from navsim_lite.engines.fast.kernels import contacts as kn
from navsim_lite.engines.fast.kernels import ego as ke
from navsim_lite.engines.fast.kernels.rollout import simulate_batch, states_finite
from navsim_lite.engines.fast.metric_steps import ScoredWindow
from navsim_lite.engines.fast.navsim_variants import lqr_rollout, navsim_comfort
from navsim_lite.protocol.scene import SKIP_NO_EGO_T0, SKIP_NO_SPEED, box_time_offsets
from navsim_lite.results import SKIP_COLUMNS
from navsim_lite.run.timing import StageTimer

DEFAULT_WINDOW_OBS = 4096  # observations per window: bounds the per-window arrays; one window
# holds a default part (docs/runs.md: 2,000 observations or more, whole clips)
# why an observation is not scored, in the order the protocol checks: the clip's vehicle
# metadata first (its own reason), then the egomotion at t0
SCORED, NO_VEHICLE, NO_EGO_T0, NO_SPEED = 0, 1, 2, 3
_EGO_SKIPS = {NO_EGO_T0: SKIP_NO_EGO_T0, NO_SPEED: SKIP_NO_SPEED}


class FastEngine:
    """The ``Engine`` of the compiled kernels (``engines/__init__.py``)."""

    name = "fast"

    def __init__(self, config: ProtocolConfig, window_obs: int = DEFAULT_WINDOW_OBS) -> None:
        self.config = config
        self.window_obs = max(1, int(window_obs))
        self._buffers: dict = {}  # FlatClips' track arrays, reused from call to call
        self.timer = StageTimer()  # box preparation, rollout, collision+TTC, comfort/EP/ADE, rows
        cfg = config
        offsets = box_time_offsets(cfg).astype(np.int64)
        step_us = np.arange(cfg.num_speed + 1, dtype=np.int64) * cfg.dt_us
        offs = np.asarray(cfg.ttc_offsets_us, dtype=np.int64)
        self._contact_settings = kn.ContactSettings(
            offsets, np.searchsorted(offsets, step_us).astype(np.int64),
            np.searchsorted(offsets, step_us[:, None] + offs[None, :]).astype(np.int64),
            np.asarray(cfg.ttc_offsets_s, dtype=np.float64), float(cfg.stopped_speed_mps),
            float(cfg.ttc_min_speed_mps),
            float(cfg.stopped_speed_mps) if cfg.stopped_ego_not_at_fault else -np.inf)
        self._comfort_settings = kc.comfort_settings(cfg)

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
        """Observations [lo, hi) of the call: skips, rollout, each metric's step
        (``metric_steps``), failure rows."""
        tm = self.timer
        cfg = self.config
        tm.start()
        w = self._ego_and_skips(fc, jobs, bounds, obs_clip, t0_all, lo, hi, cols)
        tm.lap("comfort/EP/ADE")
        if w is None:
            return
        self._rollout(fc, w)
        tm.lap("rollout")
        w.values = {}
        steps.displacement(fc, w, cols, cfg)
        steps.progress(fc, w, cols, cfg)
        if cfg.comfort_rule == "paper":
            steps.comfort(w, cols, cfg, self._comfort_settings)
        else:
            w.values["comfort"] = navsim_comfort(fc, w, cols, cfg)
        tm.lap("comfort/EP/ADE")
        alive = steps.contacts(fc, w, cols, cfg, self._contact_settings)
        tm.lap("collision+TTC")
        if steps.map_terms(fc, w, cols, cfg):
            tm.lap("map terms")
        if not w.finite.all():
            steps.void_rollouts(cols, w)
        steps.pdms_and_failures(fc, w, alive, cols, failures, cfg)
        tm.lap("rows")

    def _ego_and_skips(self, fc: FlatClips, jobs, bounds, obs_clip, t0_all, lo, hi,
                       cols: Columns) -> ScoredWindow | None:
        """The ego pose at t0 of the window's observations and their skips (vehicle first,
        then egomotion, then speed: every reason column holds the skip reason); the scored
        ones (None: none)."""
        idx = np.arange(lo, hi)
        oc = obs_clip[lo:hi]
        t0 = t0_all[lo:hi]
        pose = np.zeros((len(t0), 4))
        code = np.zeros(len(t0), dtype=np.int64)
        ke.ego_at_t0(fc.E_t, fc.E_x, fc.E_y, fc.E_yaw, fc.E_v, fc.ego_lo[oc], fc.ego_hi[oc], t0,
                     pose, code)
        skip = np.full(len(t0), SCORED)
        skip[code == ke.NO_EGO_T0] = NO_EGO_T0
        skip[code == ke.NO_SPEED] = NO_SPEED
        skip[~fc.has_vehicle[oc]] = NO_VEHICLE
        veh = np.flatnonzero(skip == NO_VEHICLE)
        for name in SKIP_COLUMNS:
            cols.set_indexed(name, idx[veh], oc[veh], fc.vehicle_reason)
            for why, reason in _EGO_SKIPS.items():
                cols.set_str(name, idx[skip == why], reason)
        ok = np.flatnonzero(skip == SCORED)
        if ok.size == 0:
            return None
        in_window = np.unique(oc)
        path = np.concatenate([jobs[c][2][max(lo, bounds[c]) - bounds[c]:
                                          min(hi, bounds[c + 1]) - bounds[c]]
                               for c in in_window], dtype=np.float64)
        speed = np.concatenate([jobs[c][3][max(lo, bounds[c]) - bounds[c]:
                                           min(hi, bounds[c + 1]) - bounds[c]]
                                for c in in_window], dtype=np.float64)
        if ok.size < len(t0):  # else the window's own arrays (also for failure rows)
            path, speed = path[ok], speed[ok]
        sc = oc[ok]
        w = ScoredWindow(idx[ok], sc, t0[ok], np.ascontiguousarray(pose[ok]), fc.ego_lo[sc],
                    fc.ego_hi[sc], path, speed)
        cols.set_float("speed_t0", w.rows, w.pose[:, 3])
        return w

    def _rollout(self, fc: FlatClips, w: ScoredWindow) -> None:
        """The rollout of each scored observation and whether every state is finite
        (docs/protocol.md: one that is not scores no NC, TTC, EP, C, PDMS)."""
        simulate = lqr_rollout if self.config.tracker == "navsim_lqr" else simulate_batch
        args = () if self.config.tracker == "navsim_lqr" else (w.path,)
        w.roll = r = simulate(*args, w.speed, w.pose[:, 3], fc.wheelbase[w.clip],
                              fc.lr[w.clip], self.config)
        w.finite = np.empty(w.m, dtype=np.bool_)
        states_finite(r.rear_x, r.rear_y, r.yaw, r.cg_x, r.cg_y, r.v, w.finite)
