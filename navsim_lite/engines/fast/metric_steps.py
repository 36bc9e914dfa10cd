"""The fast engine's metric steps over one window (``engine.py``): each runs its kernel on the
window's scored observations and writes the metric's value, reason and facts into the window's
:class:`~navsim_lite.engines.fast.columns.Columns`, and its values (NaN: unavailable) into
``ScoredWindow.values`` for PDMS and the failure rows.

Steps, in the order ``FastEngine._window`` calls them: ADE/FDE, EP, C, NC and TTC, the map
terms (DAC, DDC, PDMS+map), the void of non-finite rollouts, PDMS and the failure rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from metrics.comfort import CHECKS
from metrics.config import ProtocolConfig
from metrics.entries import BY_NAME, ENTRIES, FAILURE_METRICS, ROLLOUT_FACTS
from metrics.map_terms import CORNERS, NO_AREAS, NO_LANES, NO_MAP, STARTS_OUTSIDE, ddc_window_steps
from metrics.pdms import NO_ADDITIVE, combine_pdms_arrays, combine_pdms_map_arrays
from metrics.progress import ep_stayed_reason
from metrics.types import ROLLOUT_NOT_FINITE
from navsim_lite.engines.fast.columns import Columns, FailureRows
from navsim_lite.engines.fast.failure_rows import failure_table
from navsim_lite.engines.fast.flat import EGO_BLOCK, FlatClips
from navsim_lite.engines.fast.kernels import comfort as kc
from navsim_lite.engines.fast.kernels import contacts as kn
from navsim_lite.engines.fast.kernels import ego as ke
from navsim_lite.engines.fast.kernels import map_terms as km
from navsim_lite.engines.fast.kernels import progress as kp
from navsim_lite.engines.fast.kernels.rollout import RolloutStates
from navsim_lite.protocol.scene import EGO_SHORT_H, EGO_SHORT_PATH

SCRATCH_BYTES = 64 << 20  # the broad phase's per-candidate grids at most, per window
FAILURE_CHUNK = 256  # failure detail rows built at a time (their boxes: alive tracks each)
_NO_LABELS = "no obstacle labels"
_NC_COVER = "labels do not cover [t0, t0+H]"
_TTC_COVER = "labels do not cover [t0, t0+H+0.9 s]"
_EP_STILL = "expert did not move (reference path shorter than {} m)"
_C_SHORT = "rollout shorter than the comfort filter window"
_CORNERS = np.array([c[0] for c in CORNERS], dtype=object)
_KINDS = np.array([None, "ahead", "stopped", "ahead+stopped"], dtype=object)
_FAILED = np.array([",".join(c for b, c in zip((1, 2, 4, 8), CHECKS) if m & b)
                    for m in range(16)], dtype=object)


@dataclass
class ScoredWindow:
    """A window's scored observations (the others were skipped): their rows in the call's
    columns, clips, t0 (µs), t0 poses (x, y, yaw, v; world frame), their clips' egomotion rows,
    waypoints (ego frame), the rollout and whether it is finite; ``values``: each metric's
    value (NaN: unavailable), as the steps compute them."""

    rows: np.ndarray
    clip: np.ndarray
    t0: np.ndarray
    pose: np.ndarray
    ego_lo: np.ndarray
    ego_hi: np.ndarray
    path: np.ndarray
    speed: np.ndarray
    roll: RolloutStates | None = None
    finite: np.ndarray | None = None
    values: dict[str, np.ndarray] | None = None

    @property
    def m(self) -> int:
        return len(self.rows)


def displacement(fc: FlatClips, w: ScoredWindow, cols: Columns, cfg: ProtocolConfig) -> None:
    """ADE/FDE of the speed and path waypoints against the recorded future."""
    de = np.empty((w.m, 4))
    ke.displacement(fc.E_t, fc.E_x, fc.E_y, fc.E_yaw, fc.E_arc, w.ego_lo, w.ego_hi,
                    np.ones(w.m, dtype=np.bool_), w.t0, w.pose, cfg.dt_us, w.speed, w.path,
                    cfg.num_path, cfg.path_spacing_m, de)
    for j, name in enumerate(("ade_speed", "fde_speed", "ade_path", "fde_path")):
        cols.set_float(name, w.rows, de[:, j], ~np.isnan(de[:, j]))
        w.values[name] = de[:, j]
    cols.choose(BY_NAME["ade_speed"].reason, w.rows, [(np.isnan(de[:, 0]), EGO_SHORT_H)])
    cols.choose(BY_NAME["ade_path"].reason, w.rows, [(np.isnan(de[:, 2]), EGO_SHORT_PATH)])


def progress(fc: FlatClips, w: ScoredWindow, cols: Columns, cfg: ProtocolConfig) -> None:
    """EP: the rollout's progress along the recorded future."""
    code = np.zeros(w.m, dtype=np.int64)
    out = np.empty((w.m, 3))  # EP, progress m, reference length m
    kp.ego_progress(fc.E_t, fc.E_x, fc.E_y, fc.E_yaw, fc.E_arc, fc.E_box, EGO_BLOCK,
                    w.ego_lo, w.ego_hi, np.ones(w.m, dtype=np.bool_), w.t0, w.pose,
                    cfg.num_speed * cfg.dt_us, w.roll.rear_x, w.roll.rear_y,
                    0 if cfg.ep_start == "origin" else 1, cfg.ep_min_reference_m,
                    cfg.ep_min_recorded_motion_m or 0.0, code, out)
    ok = code == kp.EP_OK
    w.values["ep"] = np.where(ok, out[:, 0], np.nan)
    cols.set_float("ep", w.rows, w.values["ep"], ok)
    cols.set_float("ep_progress_m", w.rows, out[:, 1], ok)
    cols.set_float("ep_reference_length_m", w.rows, out[:, 2], code != kp.EP_SHORT_H)
    cases = [(ok, None), (code == kp.EP_SHORT_H, EGO_SHORT_H)]
    if cfg.ep_min_recorded_motion_m is not None:
        cases.append((code == kp.EP_STAYED, ep_stayed_reason(cfg)))
    cols.choose("ep_reason", w.rows, cases, _EP_STILL.format(cfg.ep_min_reference_m))


def comfort(w: ScoredWindow, cols: Columns, cfg: ProtocolConfig,
            settings: kc.ComfortSettings) -> None:
    """C: the comfort checks on the rollout (unavailable when it is shorter than the
    filter window)."""
    res = kc.comfort_results(w.m)
    if cfg.num_speed >= cfg.comfort_window:
        kc.comfort(np.ones(w.m, dtype=np.bool_), w.roll.yaw, w.roll.v,
                   settings, res)
        for name in ("a_long_min", "a_long_max", "a_lat_max_abs"):
            cols.set_float(f"comfort_{name}", w.rows, getattr(res, name))
        cols.set_float("comfort_yaw_rate_max_abs", w.rows, res.yaw_rate_max_abs,
                       ~np.isnan(res.yaw_rate_max_abs))
        cols.set_indexed("comfort_failed", w.rows, res.failed, _FAILED)
        cols.set_str("comfort_reason", w.rows, None)
    else:
        cols.set_str("comfort_reason", w.rows, _C_SHORT)
    cols.set_float("comfort", w.rows, res.value, ~np.isnan(res.value))
    w.values["comfort"] = res.value


def contacts(fc: FlatClips, w: ScoredWindow, cols: Columns, cfg: ProtocolConfig,
             settings: kn.ContactSettings) -> kn.TrackWindow:
    """NC and TTC (available where the labels cover the horizon, for TTC plus the largest
    Δt); returns the tracks alive in the window (the failure rows draw them)."""
    H_us = cfg.num_speed * cfg.dt_us
    has_lab = fc.has_labels[w.clip]
    lab_lo, lab_hi = fc.label_lo[w.clip] - w.t0, fc.label_hi[w.clip] - w.t0
    nc_ok = has_lab & (lab_lo <= 0) & (lab_hi >= H_us)
    ttc_ok = nc_ok & (lab_hi >= H_us + max(cfg.ttc_offsets_us))
    alive, a_lo, a_hi = fc.alive_tracks(w.clip, w.t0, int(settings.offsets[0]),
                                         int(settings.offsets[-1]))
    window = kn.TrackWindow(alive, a_lo, a_hi, fc.gap_us[w.clip])
    r = w.roll
    ego = kn.EgoStates(w.t0, w.pose[:, 0], w.pose[:, 1], w.pose[:, 2], r.cg_x, r.cg_y,
                       r.cos_yaw, r.sin_yaw, r.v, fc.length[w.clip], fc.width[w.clip])
    res = kn.contact_results(w.m)
    cap = SCRATCH_BYTES // (80 * len(settings.offsets))  # ~80 B a candidate grid cell
    kn.nc_ttc(fc.tracks, window, ego, settings, nc_ok, cap, res)
    over = nc_ok & (res.need_rows > 0)
    if over.any():  # observations with more candidates than that: room for them
        again = kn.contact_results(w.m)
        kn.nc_ttc(fc.tracks, window, ego, settings, over,
                  int(res.need_rows[over].max()), again)
        for mine, theirs in zip(res, again):
            mine[over] = theirs[over]
    w.values["nc"] = np.where(nc_ok, res.nc.astype(np.float64), np.nan)
    w.values["ttc"] = np.where(ttc_ok, res.ttc.astype(np.float64), np.nan)
    cols.set_float("nc", w.rows, w.values["nc"], nc_ok)
    cols.set_float("ttc", w.rows, w.values["ttc"], ttc_ok)
    cols.choose("nc_reason", w.rows, [(nc_ok, None), (has_lab, _NC_COVER)], _NO_LABELS)
    cols.choose("ttc_reason", w.rows, [(ttc_ok, None), (has_lab, _TTC_COVER)], _NO_LABELS)
    _contact_facts(cols, w.rows, res, nc_ok, ttc_ok, fc)
    return window


def _contact_facts(cols: Columns, rows, res: kn.ContactResults, nc_ok, ttc_ok,
                   fc: FlatClips) -> None:
    """NC's and TTC's fact columns from the kernel's results (steps as times, tracks as ids
    and classes, Δt indices as seconds)."""
    c_ok = nc_ok & (res.contact_step > 0)
    f_ok = nc_ok & (res.fault_step > 0)
    t_ok = ttc_ok & (res.ttc_step > 0)
    cols["n_excluded_t0"][rows] = np.where(nc_ok, res.n_excluded, -1)
    cols["nc_contact_step"][rows] = np.where(c_ok, res.contact_step, -1)
    cols["nc_fault_step"][rows] = np.where(f_ok, res.fault_step, -1)
    cols["ttc_step"][rows] = np.where(t_ok, res.ttc_step, -1)
    dt_s = fc.config.speed_dt_s
    cols.set_float("nc_contact_time_s", rows, res.contact_step * dt_s, c_ok)
    cols.set_float("nc_fault_time_s", rows, res.fault_step * dt_s, f_ok)
    cols.set_float("ttc_time_s", rows, res.ttc_step * dt_s, t_ok)
    dts = np.asarray(fc.config.ttc_offsets_s, dtype=np.float64)
    cols.set_float("ttc_dt_s", rows, dts[np.clip(res.ttc_dt_index, 0, None)] if len(dts)
                   else 0.0, t_ok)
    for name, trk, ok_ in (("nc_contact", res.contact_track, c_ok),
                           ("nc_fault", res.fault_track, f_ok), ("ttc", res.ttc_track, t_ok)):
        if not ok_.any():  # the columns hold null already
            continue
        sel = np.where(ok_, trk, -1)
        cols.set_indexed(f"{name}_track", rows, sel, fc.track_id)
        cols.set_indexed(f"{name}_class", rows, sel, fc.label_class)
    cols["nc_contact_at_fault"][rows] = np.where(c_ok, res.contact_at_fault == 1, -1)
    cols.set_indexed("nc_fault_kind", rows, np.where(f_ok, res.fault_kind, -1), _KINDS)


def map_terms(fc: FlatClips, w: ScoredWindow, cols: Columns, cfg: ProtocolConfig) -> bool:
    """DAC, DDC and PDMS+map (docs/protocol.md, "Map terms"), one kernel call per map of
    the window (rollouts not finite are voided after); whether any observation has a map."""
    slot = fc.map_slot[w.clip]
    has_map = slot >= 0
    res = km.map_results(w.m)
    r = w.roll
    n_areas = np.array([ix.n_areas for ix in fc.maps] + [0], dtype=np.int64)[slot]
    n_lanes = np.array([ix.n_lanes for ix in fc.maps] + [0], dtype=np.int64)[slot]
    dist = np.empty(cfg.num_speed)
    for s in np.unique(slot[has_map]):
        ix = fc.maps[s]
        obs = np.flatnonzero((slot == s) & w.finite)
        if ix.n_areas:
            km.dac(ix.arrays, obs, w.pose, r.cg_x, r.cg_y, r.cos_yaw, r.sin_yaw,
                   fc.length[w.clip], fc.width[w.clip], res)
        if ix.n_lanes:
            km.ddc(ix.arrays, obs, w.pose, r.cg_x, r.cg_y, r.cos_yaw, r.sin_yaw,
                   cfg.ddc_direction_tolerance_rad, ddc_window_steps(cfg), cfg.ddc_full_m,
                   cfg.ddc_half_m, dist, res)
    code = res.dac_code
    out = code == km.DAC_OUTSIDE
    v = w.values
    v["dac"] = np.where(code == km.DAC_OK, 1.0, np.where(out, 0.0, np.nan))
    v["ddc"] = res.ddc
    cols.set_float("dac", w.rows, v["dac"], ~np.isnan(v["dac"]))
    cols.set_float("ddc", w.rows, v["ddc"], ~np.isnan(v["ddc"]))
    cols.choose("dac_reason", w.rows, [(~np.isnan(v["dac"]), None), (~has_map, NO_MAP),
                                       (n_areas == 0, NO_AREAS),
                                       (code == km.DAC_STARTS_OUTSIDE, STARTS_OUTSIDE)],
                ROLLOUT_NOT_FINITE)
    cols.choose("ddc_reason", w.rows, [(~np.isnan(res.ddc), None), (~has_map, NO_MAP),
                                       (n_lanes == 0, NO_LANES)], ROLLOUT_NOT_FINITE)
    cols["dac_outside_step"][w.rows] = np.where(out, res.dac_step, -1)
    cols.set_float("dac_outside_time_s", w.rows, res.dac_step * cfg.speed_dt_s, out)
    cols.set_indexed("dac_outside_corner", w.rows, np.where(out, res.dac_corner, -1),
                     _CORNERS)
    cols.set_float("ddc_against_m", w.rows, res.ddc_against_m, ~np.isnan(res.ddc))
    cols["ddc_first_against_step"][w.rows] = res.ddc_first
    cols.set_indexed("map_id", w.rows, slot, fc.map_ids)
    p = combine_pdms_map_arrays(v["nc"], v["dac"], v["ddc"], v["ep"], v["ttc"],
                                v["comfort"], cfg)
    v["pdms_map"] = p = np.where(has_map & w.finite, p, np.nan)
    cols.set_float("pdms_map", w.rows, p, ~np.isnan(p))
    cols.choose("pdms_map_reason", w.rows, [(~w.finite, ROLLOUT_NOT_FINITE),
                                            (~has_map, NO_MAP), (np.isnan(p), NO_ADDITIVE)])
    return bool(has_map.any())


def pdms_and_failures(fc: FlatClips, w: ScoredWindow, window: kn.TrackWindow, cols: Columns,
                      failures: list[FailureRows], cfg: ProtocolConfig) -> None:
    """PDMS from the four terms, and the failure detail rows of the observations with a
    failing binary metric, in chunks (their snapshot boxes are bounded by a chunk)."""
    v = w.values
    p = combine_pdms_arrays(v["nc"], v["ep"], v["ttc"], v["comfort"], cfg)
    cols.set_float("pdms", w.rows, p, ~np.isnan(p))
    cols.choose("pdms_reason", w.rows, [(~w.finite, ROLLOUT_NOT_FINITE),
                                        (np.isnan(p), NO_ADDITIVE)])
    fail = np.flatnonzero(np.logical_or.reduce([v[m] == 0.0 for m in FAILURE_METRICS]))
    for lo_f in range(0, fail.size, FAILURE_CHUNK):
        chunk = fail[lo_f:lo_f + FAILURE_CHUNK]
        tab = failure_table(fc, cols, cfg, w.rows, chunk, w.clip, w.pose, w.roll, w.path,
                            w.speed, window.alive, window.lo, window.hi, w.t0)
        clip_of = w.clip[chunk]  # observations are in clip order
        for c in np.unique(clip_of):
            at = np.flatnonzero(clip_of == c)
            failures[c].add_table(tab.slice(int(at[0]), len(at)))


def void_rollouts(cols: Columns, w: ScoredWindow) -> None:
    """Every metric computed from the rollout unavailable (``rollout not finite``) where the
    rollout is not finite, its facts null."""
    bad = ~w.finite
    bad_rows = w.rows[bad]
    for name in ROLLOUT_FACTS:
        if name in cols.valid:
            cols.valid[name][bad_rows] = False
        else:  # integer, string code or boolean: −1 is null
            cols[name][bad_rows] = -1
    for e in ENTRIES:
        if e.from_rollout:
            cols.valid[e.name][bad_rows] = False
            cols.set_str(e.reason, bad_rows, ROLLOUT_NOT_FINITE)
            w.values[e.name] = np.where(bad, np.nan, w.values[e.name])
