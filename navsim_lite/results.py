"""The schemas of ``scores.parquet`` (from the metric entries, ``metrics.entries``) and
``failures.parquet`` (docs/outputs.md), the rows of skipped observations and the failure detail
rows (both engines' snapshot moment and explanation). Scored rows are built by
``engines.columns.Columns``, for both engines."""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa

from metrics.config import ProtocolConfig
from metrics.entries import FAILURE_METRICS, REASON_COLUMNS, SCORE_COLUMNS
from metrics.types import Rollout
from navsim_lite.protocol.scene import Scene

_S, _F, _I, _B = pa.string(), pa.float64(), pa.int64(), pa.bool_()
_LF, _LS = pa.list_(pa.float64()), pa.list_(pa.string())
_LLF = pa.list_(_LF)
ARROW_TYPES = {"string": _S, "float64": _F, "int64": _I, "bool": _B}

# scores.parquet: the observation columns and every metric entry's columns (metrics.entries)
SCORES_SCHEMA = pa.schema([(c.name, ARROW_TYPES[c.type]) for c in SCORE_COLUMNS])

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
    ("dac", _F), ("ddc", _F), ("pdms_map", _F),
    # the local map (rings within 80 m of the t0 pose, ego frame at t0); null without a map
    ("map_areas_x", _LLF), ("map_areas_y", _LLF), ("map_lanes_x", _LLF), ("map_lanes_y", _LLF),
])
# failure rows' score cells next to NC, TTC, C, EP, PDMS
FAILURE_SCORES = ("nc", "ttc", "comfort", "ep", "pdms", "dac", "ddc", "pdms_map")
NO_LOCAL_MAP = dict.fromkeys(("map_areas_x", "map_areas_y", "map_lanes_x", "map_lanes_y"))

# Filled by the pipeline, not the engines: the clip's number of ego self-detection tracks
# removed before scoring (docs/protocol.md), null when the rule was not applied.
SELF_DETECTIONS_COLUMN = "self_detections_removed"


# The columns a skipped observation's reason fills: its skip reason and every metric's reason.
SKIP_COLUMNS = ("skip_reason", *REASON_COLUMNS)


def skipped_row(clip_id: str, t0_us: int, model: str | None, reason: str) -> dict[str, Any]:
    """A skipped observation's row: ``reason`` in every one of ``SKIP_COLUMNS``."""
    row = dict.fromkeys(SCORES_SCHEMA.names)
    row.update(clip_id=clip_id, t0_us=int(t0_us), model=model)
    row.update(dict.fromkeys(SKIP_COLUMNS, reason))
    return row


def is_failure(row: dict[str, Any]) -> bool:
    """An observation with a failure detail row: NC, TTC, C, DAC or DDC is 0."""
    return any(row[m] == 0.0 for m in FAILURE_METRICS)


def failure_snapshot(row: dict[str, Any], cg_x: np.ndarray, cg_y: np.ndarray,
                     yaw: np.ndarray, speed: np.ndarray, config: ProtocolConfig):
    """The moment a failure detail row shows and its explanation: (snapshot time s, its
    offset µs from t0, ego CG x, y and heading there (ego frame; at a TTC failure the
    projected box), highlighted track, text). ``row``: the observation's score row; the
    rollout's CG, heading and speed per step (index 0 = t0). The first failure of NC, TTC,
    DAC, DDC, C is shown."""
    dt = config.speed_dt_s
    highlight = None
    map_step = _map_failure_step(row)
    if map_step is not None and row["nc"] != 0.0 and row["ttc"] != 0.0:
        k, text = map_step
        t_s, off_us = k * dt, k * config.dt_us
        return (float(t_s), int(off_us), float(cg_x[k]), float(cg_y[k]), float(yaw[k]), None,
                text.format(t=t_s))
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
            f"{c} ({worst[c]})" if c in worst else c  # NAVSIM's jerk / yaw-accel checks
            for c in failed.split(",") if c)
    return float(t_s), int(off_us), float(ex), float(ey), float(eyaw), highlight, text


def _map_failure_step(row: dict[str, Any]) -> tuple[int, str] | None:
    """The step and text (``{t}``: its time) of a DAC or DDC failure, else None."""
    if row["dac"] == 0.0:
        k = row["dac_outside_step"]
        return k, (f"DAC = 0: the {row['dac_outside_corner'].replace('_', '-')} corner of the "
                   f"ego box leaves the drivable area at t0+{{t:.1f}} s (step {k}).")
    if row["ddc"] == 0.0:
        k = row["ddc_first_against_step"]
        return k, (f"DDC = 0: {row['ddc_against_m']:.1f} m against traffic within one DDC "
                   f"window; first against traffic at t0+{{t:.1f}} s (step {k}).")
    return None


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
        **{m: row[m] for m in FAILURE_SCORES},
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
        **local_map(scene),
    }


def local_map(scene: Scene) -> dict[str, Any]:
    """The map columns of a failure row (:data:`NO_LOCAL_MAP` without a map): the index's
    ``local_map`` at the t0 pose, as the fast engine's rows."""
    if scene.map is None:
        return NO_LOCAL_MAP
    from navsim_lite.engines.fast.map_index import map_index  # the engines import this module

    return map_index(scene.map).local_map(scene.pose0.x, scene.pose0.y, scene.pose0.yaw)
