"""Reference engine: the protocol as written, one observation at a time.

It is slow on purpose: every step reads like docs/protocol.md, and the fast engine must agree with it
exactly (``tests/engines/test_engines_differential.py``)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from data_adapters.canonical import Clip
from metrics.comfort_navsim import comfort_navsim, recorded_history
from metrics.config import ProtocolConfig
from metrics.displacement import displacement_errors, path_ground_truth
from metrics.entries import ENTRIES
from metrics.map_terms import dac, ddc
from metrics.pdms import pdms, pdms_map
from metrics.types import MetricResult, Rollout
from navsim_lite.engines.fast.columns import Columns, FailureRows
from navsim_lite.protocol.lqr import tracker
from navsim_lite.protocol.scene import (
    EGO_SHORT_PATH,
    ObservationSkipped,
    build_scene,
    clip_tracks,
    sample_speeds,
    track_gap_limit_us,
)
from navsim_lite.results import failure_row, is_failure
from navsim_lite.run.timing import StageTimer


class ReferenceEngine:
    name = "reference"

    def __init__(self, config: ProtocolConfig) -> None:
        self.config = config
        self.timer = StageTimer()

    def score_clips(self, jobs, model: str | None) -> list[tuple[pa.Table, FailureRows]]:
        """:meth:`score_clip` of each (clip, t0_us, path_xy, speed_xy) job."""
        return [self.score_clip(*job, model) for job in jobs]

    def score_clip(self, clip: Clip, t0_us: np.ndarray, path_xy: np.ndarray,
                   speed_xy: np.ndarray, model: str | None) -> tuple[pa.Table, FailureRows]:
        """Score the observations of one clip. ``path_xy`` (n, Np, 2), ``speed_xy`` (n, Ns, 2),
        ego frame. Returns (scores table, failure detail rows), in the order of ``t0_us``."""
        cfg = self.config
        tm = self.timer
        tm.start()
        tracks = clip_tracks(clip)
        gap_us = track_gap_limit_us(tracks, cfg)  # one value per clip
        speeds = sample_speeds(clip.ego) if len(clip.ego) else np.zeros(0)
        cols = Columns(len(t0_us))
        cols["t0_us"][:] = np.asarray(t0_us, dtype=np.int64)
        cols.set_str("clip_id", slice(None), clip.clip_id)
        cols.set_str("model", slice(None), model)
        failures = FailureRows()
        for i, t0 in enumerate(t0_us):
            try:
                scene = build_scene(clip, tracks, int(t0), speeds, cfg, gap_us)
            except ObservationSkipped as skip:
                cols.set_skipped(i, skip.reason)
                continue
            tm.lap("box preparation")
            rollout = tracker(cfg)(path_xy[i], speed_xy[i], scene.speed0, scene.vehicle, cfg)
            tm.lap("rollout")
            res = pdms(rollout, scene.boxes, scene.ep_reference_xy, cfg,
                       reference_reason=scene.ep_reference_reason,
                       comfort_result=_navsim_comfort(clip, speeds, scene, rollout, cfg))
            tm.lap("metrics (NC, TTC, EP, C)")
            ade_s, fde_s = displacement_errors(speed_xy[i], scene.expert_speed_xy,
                                               scene.expert_speed_reason)
            gt_path = path_ground_truth(scene.path_polyline_xy, cfg.num_path, cfg.path_spacing_m)
            ade_p, fde_p = displacement_errors(path_xy[i], gt_path, EGO_SHORT_PATH)
            m, pose0 = scene.map, (scene.pose0.x, scene.pose0.y, scene.pose0.yaw)
            r_dac = dac(rollout, None if m is None else m.areas, pose0, cfg)
            r_ddc = ddc(rollout, None if m is None else m.lanes, pose0, cfg)
            results = {"nc": res.nc, "ttc": res.ttc, "ep": res.ep, "comfort": res.comfort,
                       "pdms": res.pdms, "ade_speed": ade_s, "fde_speed": fde_s,
                       "ade_path": ade_p, "fde_path": fde_p, "dac": r_dac, "ddc": r_ddc,
                       "pdms_map": pdms_map(res, r_dac, r_ddc, cfg)}
            for entry in ENTRIES:
                cols.write_result(i, entry, results[entry.name], scene.boxes.track_id,
                                  scene.boxes.label_class)
            cols.set_str("map_id", i, None if m is None else m.map_id)
            cols.set_float("speed_t0", i, float(scene.speed0))
            row = cols.row(i)
            if is_failure(row):
                failures.add([failure_row(scene, row, rollout, path_xy[i], speed_xy[i], cfg)])
            tm.lap("ADE/FDE, rows")
        return cols.table(), failures


def _navsim_comfort(clip: Clip, speeds: np.ndarray, scene, rollout: Rollout,
                    cfg: ProtocolConfig) -> MetricResult | None:
    """C under a NAVSIM comfort rule (None under the paper's: ``pdms`` computes it), with the
    recorded ego history before t0 for ``navsim_v2``."""
    if cfg.comfort_rule == "paper":
        return None
    history = None
    if cfg.comfort_rule == "navsim_v2":
        history = recorded_history(clip.ego.t_us, clip.ego.yaw, speeds, scene.t0_us)
    return comfort_navsim(rollout, scene.vehicle.wheelbase,
                          scene.vehicle.rear_axle_to_bbox_center, cfg, history)
