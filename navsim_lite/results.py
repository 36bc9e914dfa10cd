"""Rows of ``scores.parquet`` and ``failures.parquet`` (docs/outputs.md), built from one scored
observation. Both engines produce their rows through :func:`score_row`, so the columns and the
unavailable/reason conventions live in one place."""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa

from metrics.config import ProtocolConfig
from metrics.pdms import PDMSResult
from metrics.types import MetricResult, Rollout

from .scene import Scene

_S, _F, _I, _B = pa.string(), pa.float64(), pa.int64(), pa.bool_()
_LF, _LS = pa.list_(pa.float64()), pa.list_(pa.string())

SCORES_SCHEMA = pa.schema([
    ("clip_id", _S), ("t0_us", _I), ("model", _S), ("skip_reason", _S),
    ("nc", _F), ("ttc", _F), ("ep", _F), ("comfort", _F), ("pdms", _F),
    ("nc_reason", _S), ("ttc_reason", _S), ("ep_reason", _S), ("comfort_reason", _S),
    ("pdms_reason", _S),
    ("ade_speed", _F), ("fde_speed", _F), ("ade_path", _F), ("fde_path", _F),
    ("speed_de_reason", _S), ("path_de_reason", _S),
    ("nc_contact_step", _I), ("nc_contact_time_s", _F), ("nc_contact_track", _S),
    ("nc_contact_class", _S), ("nc_contact_at_fault", _B),
    ("nc_fault_step", _I), ("nc_fault_time_s", _F), ("nc_fault_track", _S),
    ("nc_fault_class", _S), ("nc_fault_kind", _S), ("n_excluded_t0", _I),
    ("self_detections_removed", _I),
    ("ttc_step", _I), ("ttc_time_s", _F), ("ttc_dt_s", _F), ("ttc_track", _S), ("ttc_class", _S),
    ("comfort_a_long_min", _F), ("comfort_a_long_max", _F), ("comfort_a_lat_max_abs", _F),
    ("comfort_yaw_rate_max_abs", _F), ("comfort_failed", _S),
    ("ep_progress_m", _F), ("ep_reference_length_m", _F), ("speed_t0", _F),
])

FAILURES_SCHEMA = pa.schema([
    ("clip_id", _S), ("t0_us", _I), ("model", _S),
    ("nc", _F), ("ttc", _F), ("comfort", _F), ("ep", _F), ("pdms", _F),
    ("ego_length", _F), ("ego_width", _F), ("ego_rear_axle_to_center", _F),
    ("rollout_x", _LF), ("rollout_y", _LF), ("rollout_yaw", _LF),
    ("rollout_cg_x", _LF), ("rollout_cg_y", _LF), ("rollout_speed", _LF),
    ("pred_path_x", _LF), ("pred_path_y", _LF), ("pred_speed_x", _LF), ("pred_speed_y", _LF),
    ("expert_x", _LF), ("expert_y", _LF),
    ("snapshot_time_s", _F), ("snapshot_ego_x", _F), ("snapshot_ego_y", _F),
    ("snapshot_ego_yaw", _F),
    ("box_track", _LS), ("box_class", _LS), ("box_x", _LF), ("box_y", _LF), ("box_yaw", _LF),
    ("box_length", _LF), ("box_width", _LF), ("highlight_track", _S), ("explanation", _S),
])

# Filled by the pipeline, not the engines: the clip's number of ego self-detection tracks
# removed before scoring (docs/protocol.md), null when the rule was not applied.
SELF_DETECTIONS_COLUMN = "self_detections_removed"

METRIC_COLUMNS = ("nc", "ttc", "ep", "comfort", "pdms", "ade_speed", "fde_speed", "ade_path",
                  "fde_path")
# The column that says why each metric is null (ADE and FDE share one).
REASON_COLUMNS = {"nc": "nc_reason", "ttc": "ttc_reason", "ep": "ep_reason",
                  "comfort": "comfort_reason", "pdms": "pdms_reason",
                  "ade_speed": "speed_de_reason", "fde_speed": "speed_de_reason",
                  "ade_path": "path_de_reason", "fde_path": "path_de_reason"}


def skipped_row(clip_id: str, t0_us: int, model: str | None, reason: str) -> dict[str, Any]:
    row = dict.fromkeys(SCORES_SCHEMA.names)
    row.update(clip_id=clip_id, t0_us=int(t0_us), model=model, skip_reason=reason)
    for m in ("nc", "ttc", "ep", "comfort", "pdms"):
        row[f"{m}_reason"] = reason
    row["speed_de_reason"] = row["path_de_reason"] = reason
    return row


def _track(scene: Scene, n: int | None) -> tuple[str | None, str | None]:
    if n is None:
        return None, None
    return str(scene.boxes.track_id[n]), str(scene.boxes.label_class[n])


def score_row(scene: Scene, model: str | None, res: PDMSResult,
              ade_speed: MetricResult, fde_speed: MetricResult,
              ade_path: MetricResult, fde_path: MetricResult) -> dict[str, Any]:
    """One ``scores.parquet`` row from the metric results of a scored observation."""
    row = dict.fromkeys(SCORES_SCHEMA.names)
    row.update(clip_id=scene.clip_id, t0_us=int(scene.t0_us), model=model,
               speed_t0=float(scene.speed0))
    for name in ("nc", "ttc", "ep", "comfort", "pdms"):
        r: MetricResult = getattr(res, name)
        row[name] = r.value
        row[f"{name}_reason"] = r.reason
    row.update(ade_speed=ade_speed.value, fde_speed=fde_speed.value, ade_path=ade_path.value,
               fde_path=fde_path.value, speed_de_reason=ade_speed.reason,
               path_de_reason=ade_path.reason)
    f = res.nc.facts
    row["n_excluded_t0"] = f.get("n_excluded_t0")
    if "contact_step" in f:
        tid, cls = _track(scene, f["contact_track_index"])
        row.update(nc_contact_step=f["contact_step"], nc_contact_time_s=f["contact_time_s"],
                   nc_contact_track=tid, nc_contact_class=cls,
                   nc_contact_at_fault=bool(f["contact_at_fault"]))
    if "fault_step" in f:
        tid, cls = _track(scene, f["fault_track_index"])
        row.update(nc_fault_step=f["fault_step"], nc_fault_time_s=f["fault_time_s"],
                   nc_fault_track=tid, nc_fault_class=cls, nc_fault_kind=f["fault_kind"])
    t = res.ttc.facts
    if "step" in t:
        tid, cls = _track(scene, t["track"])
        row.update(ttc_step=t["step"], ttc_time_s=t["time_s"], ttc_dt_s=t["dt_s"],
                   ttc_track=tid, ttc_class=cls)
    c = res.comfort.facts
    if c:
        row.update(comfort_a_long_min=c["a_long_min"], comfort_a_long_max=c["a_long_max"],
                   comfort_a_lat_max_abs=c["a_lat_max_abs"],
                   comfort_yaw_rate_max_abs=c["yaw_rate_max_abs"],
                   comfort_failed=",".join(c["failed"]))
    e = res.ep.facts
    row["ep_progress_m"] = e.get("progress_m")
    row["ep_reference_length_m"] = e.get("reference_length_m")
    return row


def is_failure(row: dict[str, Any]) -> bool:
    return any(row[m] == 0.0 for m in ("nc", "ttc", "comfort"))


def failure_snapshot(row: dict[str, Any], cg_x: np.ndarray, cg_y: np.ndarray,
                     yaw: np.ndarray, speed: np.ndarray, config: ProtocolConfig):
    """The moment a failure detail row shows and its explanation: (snapshot time s, its
    offset µs from t0, ego CG x, y and heading there (ego frame; at a TTC failure the
    projected box), highlighted track, text). ``row``: the observation's score row; the
    rollout's CG, heading and speed per step (index 0 = t0)."""
    dt = config.speed_dt_s
    highlight = None
    if row["nc"] == 0.0:
        k = row["nc_fault_step"]
        t_s, off_us = k * dt, k * config.dt_us
        ex, ey = cg_x[k], cg_y[k]
        eyaw = yaw[k]
        highlight = row["nc_fault_track"]
        text = (f"NC = 0: at-fault contact ({row['nc_fault_kind']}) with track {highlight} "
                f"({row['nc_fault_class']}) at t0+{t_s:.1f} s (step {k}).")
    elif row["ttc"] == 0.0:
        k, dts = row["ttc_step"], row["ttc_dt_s"]
        t_s = k * dt + dts
        off_us = k * config.dt_us + int(round(dts * 1e6))
        v, eyaw = speed[k], yaw[k]
        ex = cg_x[k] + v * dts * np.cos(eyaw)
        ey = cg_y[k] + v * dts * np.sin(eyaw)
        highlight = row["ttc_track"]
        text = (f"TTC = 0: at step {k} (t0+{k * dt:.1f} s, {v:.1f} m/s) the ego box projected "
                f"{dts:.1f} s ahead overlaps track {highlight} ({row['ttc_class']}) ahead.")
    else:
        failed = row["comfort_failed"]
        worst = {"a_long_lower": f"min a_long {row['comfort_a_long_min']:.2f} m/s²",
                 "a_long_upper": f"max a_long {row['comfort_a_long_max']:.2f} m/s²",
                 "a_lat": f"max |a_lat| {row['comfort_a_lat_max_abs']:.2f} m/s²",
                 "yaw_rate": f"max |yaw rate| {row['comfort_yaw_rate_max_abs'] or 0:.2f} rad/s"}
        k = config.num_speed
        t_s, off_us = k * dt, k * config.dt_us
        ex, ey = cg_x[k], cg_y[k]
        eyaw = yaw[k]
        text = "C = 0: comfort checks failed: " + "; ".join(
            f"{c} ({worst[c]})" for c in failed.split(",") if c)
    return float(t_s), int(off_us), float(ex), float(ey), float(eyaw), highlight, text


def failure_row(scene: Scene, row: dict[str, Any], rollout: Rollout, path_xy: np.ndarray,
                speed_xy: np.ndarray, config: ProtocolConfig) -> dict[str, Any]:
    """Detail row for the report's bird's-eye view of a failing observation."""
    b = scene.boxes
    t_s, off_us, ex, ey, eyaw, highlight, text = failure_snapshot(
        row, rollout.cg_xy[:, 0], rollout.cg_xy[:, 1], rollout.yaw, rollout.speed, config)
    i = b.row(off_us)
    keep = b.present[i]
    return {
        "clip_id": row["clip_id"], "t0_us": row["t0_us"], "model": row["model"],
        **{m: row[m] for m in ("nc", "ttc", "comfort", "ep", "pdms")},
        "ego_length": scene.vehicle.length, "ego_width": scene.vehicle.width,
        "ego_rear_axle_to_center": scene.vehicle.rear_axle_to_bbox_center,
        "rollout_x": rollout.rear_xy[1:, 0].tolist(), "rollout_y": rollout.rear_xy[1:, 1].tolist(),
        "rollout_yaw": rollout.yaw[1:].tolist(), "rollout_cg_x": rollout.cg_xy[1:, 0].tolist(),
        "rollout_cg_y": rollout.cg_xy[1:, 1].tolist(), "rollout_speed": rollout.speed[1:].tolist(),
        "pred_path_x": path_xy[:, 0].tolist(), "pred_path_y": path_xy[:, 1].tolist(),
        "pred_speed_x": speed_xy[:, 0].tolist(), "pred_speed_y": speed_xy[:, 1].tolist(),
        "expert_x": None if scene.ep_reference_xy is None else scene.ep_reference_xy[:, 0].tolist(),
        "expert_y": None if scene.ep_reference_xy is None else scene.ep_reference_xy[:, 1].tolist(),
        "snapshot_time_s": float(t_s), "snapshot_ego_x": float(ex), "snapshot_ego_y": float(ey),
        "snapshot_ego_yaw": float(eyaw),
        "box_track": [str(s) for s in b.track_id[keep]],
        "box_class": [str(s) for s in b.label_class[keep]],
        "box_x": b.x[i, keep].tolist(), "box_y": b.y[i, keep].tolist(),
        "box_yaw": b.yaw[i, keep].tolist(), "box_length": b.length[i, keep].tolist(),
        "box_width": b.width[i, keep].tolist(), "highlight_track": highlight,
        "explanation": text,
    }
