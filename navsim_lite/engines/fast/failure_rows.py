"""The fast engine's failure detail rows (docs/outputs.md, ``failures.parquet``): the rows of
``results.failure_row`` for every failing observation of a window, built as Arrow columns.

The snapshot moment and the explanation come from ``results.failure_row``'s own
``failure_snapshot``; the recorded future (the EP reference polyline, ``kernels.progress``'s) and
the boxes at the snapshot time from kernels, one failure after the other."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from metrics.config import ProtocolConfig
from navsim_lite.engines.fast.kernels import progress as kp
from navsim_lite.engines.fast.kernels.boxes import snapshot_boxes
from navsim_lite.results import FAILURE_SCORES, FAILURES_SCHEMA, NO_LOCAL_MAP, failure_snapshot

# the score-row cells ``failure_snapshot`` reads
SNAPSHOT_FIELDS = ("nc", "ttc", "nc_fault_step", "nc_fault_kind", "nc_fault_track",
                   "nc_fault_class", "ttc_step", "ttc_dt_s", "ttc_track", "ttc_class",
                   "comfort_failed", "comfort_a_long_min", "comfort_a_long_max",
                   "comfort_a_lat_max_abs", "comfort_yaw_rate_max_abs", "dac",
                   "dac_outside_step", "dac_outside_corner", "ddc", "ddc_first_against_step",
                   "ddc_against_m")


def _lists(values: np.ndarray, sizes: np.ndarray, typ: pa.DataType, null=None) -> pa.Array:
    """A list column from the flat ``values`` and each row's size (null where ``null``)."""
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32)
    mask = None if null is None else pa.array(null)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(values, type=typ.value_type),
                                    type=typ, mask=mask)


def _string_lists(names: pa.Array, idx: np.ndarray, sizes: np.ndarray,
                  typ: pa.DataType) -> pa.Array:
    """A list-of-strings column of ``names[idx]`` (row sizes ``sizes``), taken from the names
    already in Arrow (no Python string and no fixed-width numpy copy per box)."""
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int32)
    values = names.take(pa.array(idx, pa.int64()))
    return pa.ListArray.from_arrays(pa.array(offsets), values, type=typ)


def _fixed(a: np.ndarray, typ: pa.DataType) -> pa.Array:
    """A list column of an (n, k) array's rows."""
    return _lists(np.ascontiguousarray(a).ravel(), np.full(a.shape[0], a.shape[1]), typ)


def _local_maps(fc, clips: np.ndarray, pose: np.ndarray) -> dict[str, list]:
    """The map columns of each failure row (``results.local_map``): the clip's map index's
    ``local_map`` at the t0 pose, null without a map."""
    out: dict[str, list] = {k: [] for k in NO_LOCAL_MAP}
    for c, (x0, y0, yaw0) in zip(clips, pose[:, :3].tolist()):
        s = fc.map_slot[c]
        cells = NO_LOCAL_MAP if s < 0 else fc.maps[s].local_map(x0, y0, yaw0)
        for k in out:
            out[k].append(cells[k])
    return out


def failure_table(fc, cols, cfg: ProtocolConfig, rows, i, sc, pose, roll, path, speed,
                  alive, a_lo, a_hi, t0) -> pa.Table:
    """``failures.parquet`` rows of the failing observations ``i`` (indices into the window's
    scored observations: score rows ``rows[i]``, clips ``sc[i]``, t0 poses ``pose[i]``,
    rollout arrays ``roll`` and waypoints ``path``/``speed`` row i)."""
    rear_x, rear_y, yaw, cg_x, cg_y, v = roll[:6]
    r, c = rows[i], sc[i]
    m = len(i)
    fields = {name: cols.cells(name, r) for name in SNAPSHOT_FIELDS}
    snaps = []
    for j in range(m):
        cell = {name: values[j] for name, values in fields.items()}
        f = int(i[j])
        snaps.append(failure_snapshot(cell, cg_x[f], cg_y[f], yaw[f], v[f], cfg))
    t_s, off, ex, ey, eyaw, highlight, text = (list(z) for z in zip(*snaps))
    p = np.ascontiguousarray(pose[i])
    t0_f = t0[i]
    # the recorded future (EP reference polyline)
    H_us = cfg.num_speed * cfg.dt_us
    lo, hi = fc.ego_lo[c], fc.ego_hi[c]
    n_exp = np.zeros(m, dtype=np.int64)
    kp.ep_sizes(fc.E_t, lo, hi, t0_f, H_us, n_exp)
    e_off = np.concatenate([[0], np.cumsum(n_exp)]).astype(np.int64)
    xs, ys = np.empty(int(e_off[-1])), np.empty(int(e_off[-1]))
    kp.ep_polylines(fc.E_t, fc.E_x, fc.E_y, fc.E_yaw, lo, hi, t0_f, p, H_us, e_off, xs, ys)
    # the boxes at the snapshot time
    b_lo, b_hi = a_lo[i], a_hi[i]
    b_off = np.concatenate([[0], np.cumsum(b_hi - b_lo)]).astype(np.int64)
    track = np.empty(int(b_off[-1]), dtype=np.int64)
    box = np.empty((int(b_off[-1]), 5))
    q = t0_f + np.asarray(off, dtype=np.int64)
    n_box = snapshot_boxes(fc.T, fc.X, fc.Y, fc.YAW, fc.LEN, fc.WID, fc.start, fc.cnt, alive,
                           b_lo, b_hi, q, fc.gap_us[c].astype(np.float64), p, b_off, track, box)
    keep = np.concatenate([np.arange(b_off[j], b_off[j] + n_box[j]) for j in range(m)]) \
        if m else np.zeros(0, np.int64)
    track, box = track[keep], box[keep]

    def scores(name):
        return fields[name] if name in fields else cols.cells(name, r)

    F = FAILURES_SCHEMA
    lf = F.field("rollout_x").type
    ls = F.field("box_track").type
    no_exp = n_exp == 0
    data = {
        "clip_id": scores("clip_id"), "t0_us": t0_f, "model": scores("model"),
        **{name: scores(name) for name in FAILURE_SCORES},
        "ego_length": fc.length[c], "ego_width": fc.width[c],
        "ego_rear_axle_to_center": fc.lr[c],
        "rollout_x": _fixed(rear_x[i, 1:], lf), "rollout_y": _fixed(rear_y[i, 1:], lf),
        "rollout_yaw": _fixed(yaw[i, 1:], lf), "rollout_cg_x": _fixed(cg_x[i, 1:], lf),
        "rollout_cg_y": _fixed(cg_y[i, 1:], lf), "rollout_speed": _fixed(v[i, 1:], lf),
        "pred_path_x": _fixed(path[i, :, 0], lf), "pred_path_y": _fixed(path[i, :, 1], lf),
        "pred_speed_x": _fixed(speed[i, :, 0], lf), "pred_speed_y": _fixed(speed[i, :, 1], lf),
        "expert_x": _lists(xs, n_exp, lf, no_exp), "expert_y": _lists(ys, n_exp, lf, no_exp),
        "snapshot_time_s": t_s, "snapshot_ego_x": ex, "snapshot_ego_y": ey,
        "snapshot_ego_yaw": eyaw,
        "box_track": _string_lists(fc.arrow_names("track_id"), track, n_box, ls),
        "box_class": _string_lists(fc.arrow_names("label_class"), track, n_box, ls),
        **{name: _lists(box[:, k], n_box, lf) for k, name in enumerate(
            ("box_x", "box_y", "box_yaw", "box_length", "box_width"))},
        "highlight_track": highlight, "explanation": text,
        **_local_maps(fc, c, p),
    }
    arrays = [a if isinstance(a, pa.Array) else pa.array(a, type=f.type)
              for f, a in ((f, data[f.name]) for f in F)]
    return pa.Table.from_arrays(arrays, schema=F)
