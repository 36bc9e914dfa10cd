"""Ego self-detections: obstacle tracks that are the ego vehicle itself (docs/protocol.md,
"Ego self-detections").

Real machine labels can contain the ego as an obstacle; such a track sits on the ego box and
would become an NC/TTC failure of the expert itself. Before any engine sees a clip, a track is
removed when it has at least ``self_detection_min_obs`` observations at times inside the
egomotion span and, at strictly more than ``self_detection_share`` of them, its box centre lies
within ``self_detection_radius_m`` (inclusive) of the ego box centre: the rear-axle pose
interpolated at the box's own time (:func:`navsim_lite.scene.interp_pose`, vectorised here with
the same arithmetic) moved ℓr forward along its heading. World frame, metres, int64 µs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from data_adapters.canonical import Clip, EgoPoses, Obstacles
from metrics.config import DEFAULT, ProtocolConfig
from metrics.geometry import lerp_angle, wrap_angle

from . import check_kernels as kern
from .results import SELF_DETECTIONS_COLUMN

__all__ = ["interp_poses", "remove_self_detections", "self_detection_tracks",
           "set_removed_column", "count_removed", "removed_by_clip", "LIST_MAX"]

LIST_MAX = 50  # clips listed with their removed track ids in summary.json


def interp_poses(ego: EgoPoses, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rear-axle (x, y, yaw) at each of ``t_us`` (all inside [t_first, t_last]), with exactly
    the arithmetic of :func:`navsim_lite.scene.interp_pose` (position linear, yaw on the
    shortest arc; a query at the last sample returns that sample)."""
    t = ego.t_us
    q = np.asarray(t_us, dtype=np.int64)
    n = len(t)
    if n == 1:
        return (np.full(q.size, float(ego.x[0])), np.full(q.size, float(ego.y[0])),
                np.full(q.size, float(ego.yaw[0])))
    j = np.searchsorted(t, q, side="right") - 1
    a = np.minimum(j, n - 2)
    w = (q - t[a]) / (t[a + 1] - t[a])
    x0, y0, yaw0 = ego.x[a], ego.y[a], ego.yaw[a]
    x = x0 + w * (ego.x[a + 1] - x0)
    y = y0 + w * (ego.y[a + 1] - y0)
    yaw = lerp_angle(yaw0, ego.yaw[a + 1], w)
    last = j == n - 1
    if last.any():
        x[last], y[last], yaw[last] = ego.x[-1], ego.y[-1], ego.yaw[-1]
    return x, y, yaw


def _centres_and_reach(ego: EgoPoses, lr: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ego box centre at each ego sample (x, y), and how far it can move before the next
    sample, |Δp| + ℓr·|Δyaw| (0 at the last): the cheap bound of :func:`_close_rows`."""
    n = len(ego)
    cxs = ego.x + lr * np.cos(ego.yaw)
    cys = ego.y + lr * np.sin(ego.yaw)
    reach = np.zeros(n)
    if n > 1:
        reach[:-1] = np.hypot(np.diff(ego.x), np.diff(ego.y)) + \
            lr * np.abs(wrap_angle(np.diff(ego.yaw)))
    return cxs, cys, reach


def _close_rows(ego: EgoPoses, lr: float, t_us: np.ndarray, x: np.ndarray, y: np.ndarray,
                radius: float) -> np.ndarray:
    """Which boxes (centres x, y at ``t_us``, all inside the egomotion span) lie within
    ``radius`` of the ego box centre interpolated at their time (:func:`interp_poses`).

    A cheap bound first: between two ego samples the interpolated box centre stays within
    |Δp| + ℓr·|Δyaw| of the centre at the earlier sample, so a box farther than that (plus
    ``radius``) from it cannot be close; only the remaining few rows are interpolated."""
    t = ego.t_us
    n = len(t)
    cxs, cys, reach = _centres_and_reach(ego, lr)
    a = np.clip(np.searchsorted(t, t_us, side="right") - 1, 0, n - 1)
    bound = radius + reach[a] + 1e-6  # slack for rounding; the exact test decides
    dx, dy = x - cxs[a], y - cys[a]
    cand = np.flatnonzero(dx * dx + dy * dy <= bound * bound)
    close = np.zeros(t_us.size, dtype=bool)
    if cand.size:
        ex, ey, eyaw = interp_poses(ego, t_us[cand])
        close[cand] = np.hypot(x[cand] - (ex + lr * np.cos(eyaw)),
                               y[cand] - (ey + lr * np.sin(eyaw))) <= radius
    return close


def self_detection_tracks(clip: Clip, config: ProtocolConfig = DEFAULT) -> list[str] | None:
    """Sorted ids of the clip's self-detection tracks, or None when the rule cannot be applied
    (no vehicle geometry: the scorer skips every observation of such a clip anyway; or no
    egomotion)."""
    ids = _self_detection_ids(clip, config)
    return None if ids is None else [str(t) for t in ids]


def _self_detection_ids(clip: Clip, config: ProtocolConfig) -> list | None:
    """:func:`self_detection_tracks` with the ids as stored in the clip."""
    if clip.vehicle is None or len(clip.ego) == 0:
        return None
    o = clip.obstacles
    if len(o) == 0:
        return []
    lr = float(clip.vehicle.rear_axle_to_bbox_center)
    ego = clip.ego
    # the usual clip: no box centre is anywhere near the ego (one compiled pass decides)
    f64 = np.float64
    if not kern.any_near_ego(np.ascontiguousarray(ego.t_us, dtype=np.int64),
                             np.ascontiguousarray(ego.x, dtype=f64),
                             np.ascontiguousarray(ego.y, dtype=f64),
                             np.ascontiguousarray(ego.yaw, dtype=f64), lr,
                             np.ascontiguousarray(o.t_us, dtype=np.int64),
                             np.ascontiguousarray(o.x, dtype=f64),
                             np.ascontiguousarray(o.y, dtype=f64),
                             float(config.self_detection_radius_m)):
        return []
    t0, t1 = int(clip.ego.t_us[0]), int(clip.ego.t_us[-1])
    inside = (o.t_us >= t0) & (o.t_us <= t1)
    rows = slice(None) if inside.all() else np.flatnonzero(inside)
    t_in = o.t_us[rows]
    if t_in.size == 0:
        return []
    close = _close_rows(clip.ego, float(clip.vehicle.rear_axle_to_bbox_center), t_in,
                        o.x[rows], o.y[rows], config.self_detection_radius_m)
    if not close.any():  # the usual case: no box centre near the ego at all
        return []
    ids = o.track_id[rows]
    out = []
    for tid in set(ids[close].tolist()):  # only tracks with a close observation
        mine = ids == tid
        n_in = int(mine.sum())
        if n_in >= config.self_detection_min_obs and \
                int((close & mine).sum()) > config.self_detection_share * n_in:
            out.append(tid)
    return sorted(out, key=str)


def remove_self_detections(clip: Clip, config: ProtocolConfig = DEFAULT
                           ) -> tuple[Clip, list[str] | None]:
    """The clip without its self-detection tracks (every row of a removed track, also rows
    outside the egomotion span), and the removed track ids (sorted; None when the rule was not
    applied, see :func:`self_detection_tracks`). The label coverage is unchanged: the clip was
    labelled there, the ego's own box is simply not traffic. The input clip is not modified."""
    found = _self_detection_ids(clip, config)
    if not found:
        return clip, found
    o = clip.obstacles
    keep = np.ones(len(o), dtype=bool)
    for tid in found:
        keep &= o.track_id != tid
    kept = Obstacles(**{f.name: (None if getattr(o, f.name) is None
                                 else getattr(o, f.name)[keep])
                        for f in dataclasses.fields(Obstacles)})
    return dataclasses.replace(clip, obstacles=kept), [str(t) for t in found]


# Reporting (scores column, summary.json) -------------------------------------------------------
def set_removed_column(table: pa.Table, removed: list[str] | None) -> pa.Table:
    """Fill a clip's scores rows' ``self_detections_removed`` (null: rule not applied)."""
    i = table.schema.get_field_index(SELF_DETECTIONS_COLUMN)
    col = pa.array([None if removed is None else len(removed)] * table.num_rows, pa.int64())
    return table.set_column(i, SELF_DETECTIONS_COLUMN, col)


def count_removed(scores: pa.Table) -> dict[str, int] | None:
    """Removed self-detection tracks over the clips of a scores table (each clip counted
    once): tracks removed, clips affected, clips the rule was applied to. A pure function of
    the rows (``verify`` recomputes it); None for outputs without the column."""
    if SELF_DETECTIONS_COLUMN not in scores.column_names or "clip_id" not in \
            scores.column_names:
        return None
    clip, col = scores.column("clip_id"), scores.column(SELF_DETECTIONS_COLUMN)
    if pa.types.is_string(clip.type) and not clip.null_count and pa.types.is_integer(col.type):
        # each clip's max by its dictionary code (no group-by); -1: rule not applied (null)
        codes = (clip.combine_chunks() if clip.num_chunks != 1 else clip.chunk(0)) \
            .dictionary_encode().indices.to_numpy(zero_copy_only=False)
        vals = np.asarray(pc.fill_null(col, -1).to_numpy(), dtype=np.int64)
        if codes.size > 1 and bool(np.any(codes[1:] < codes[:-1])):  # not in clip order
            order = np.argsort(codes, kind="stable")
            codes, vals = codes[order], vals[order]
        # codes are 0..k-1, each present: one max per run of equal codes
        starts = np.flatnonzero(np.concatenate([[True], codes[1:] != codes[:-1]])) \
            if codes.size else np.zeros(0, np.int64)
        n = np.maximum.reduceat(vals, starts) if codes.size else np.zeros(0, np.int64)
    else:  # outputs verify is checking, whatever their types
        per_clip = scores.select(["clip_id", SELF_DETECTIONS_COLUMN]).group_by("clip_id") \
            .aggregate([(SELF_DETECTIONS_COLUMN, "max")]).column(f"{SELF_DETECTIONS_COLUMN}_max")
        n = np.asarray(pc.fill_null(per_clip, -1).to_numpy(), dtype=np.int64)
    return {"tracks_removed": int(n[n > 0].sum()), "clips_affected": int((n > 0).sum()),
            "clips_checked": int((n >= 0).sum())}


def removed_by_clip(part_metas: Iterable[dict | None]) -> dict[str, list[str]]:
    """{clip_id: removed track ids} from the scored parts' metadata (``self_detections``), in
    clip_id order, for at most LIST_MAX clips (the counts of :func:`count_removed` are
    complete)."""
    found: dict[str, list[str]] = {}
    for meta in part_metas:
        found.update((meta or {}).get("self_detections") or {})
    return {c: found[c] for c in sorted(found)[:LIST_MAX]}
