"""The clips of one engine call as flat arrays for the kernels: egomotion of all clips
concatenated (clip c owns rows ``ego_lo[c]:ego_hi[c]``), tracks of all clips concatenated in
each clip's track order (``scene.clip_tracks``: sorted track id, rows by time), per-clip
vehicle, label coverage and track gap limit (``scene.track_gap_limit_us``), and the clips' maps
(one index per distinct map, ``map_index``)."""

from __future__ import annotations

from collections import namedtuple

import numpy as np
import pyarrow as pa

from data_adapters.canonical import Clip, string_codes
from metrics.config import ProtocolConfig
from navsim_lite.engines.fast.kernels import ego as ke
from navsim_lite.engines.fast.kernels import tracks as kt
from navsim_lite.engines.fast.kernels.contacts import Tracks
from navsim_lite.engines.fast.map_index import MapIndex, map_index
from navsim_lite.protocol.scene import clip_map, vehicle_skip_reason

_I64 = np.int64
BUCKET_US = 1_000_000  # the broad phase's time buckets of each track (µs of the clip clock)
EGO_BLOCK = 16  # egomotion rows per block of EP's pruned projection


# The egomotion of several clips concatenated: time (µs), rear-axle x, y, yaw (world frame),
# speed per sample (m/s, ``scene.sample_speeds``), cumulative world-frame arc length per clip
# (m, 0 at its first sample; None when not asked for); clip c owns rows ``lo[c]:hi[c]``.
FlatEgo = namedtuple("FlatEgo", ("t", "x", "y", "yaw", "v", "arc", "lo", "hi"))


def flat_egomotion(clips: list[Clip], arc: bool) -> FlatEgo:
    """The clips' egomotion as the kernels' flat arrays (with the arc length if ``arc``)."""
    n_ego = np.array([len(c.ego) for c in clips], dtype=_I64)
    lo = _starts(n_ego)
    t = _cat([c.ego.t_us for c in clips], _I64)
    x, y, yaw = (_cat([getattr(c.ego, k) for c in clips], np.float64) for k in ("x", "y", "yaw"))
    v = np.empty(len(t))
    arcs = np.empty(len(t)) if arc else None
    for c, a in zip(clips, lo):
        e, rows = c.ego, slice(a, a + len(c.ego))
        f64 = [np.zeros(0) if u is None else np.asarray(u, dtype=np.float64)
               for u in (e.speed, e.vx, e.vy)]
        has = (e.speed is not None, e.vx is not None and e.vy is not None)
        if arc:
            ke.ego_profile(t[rows], x[rows], y[rows], *f64, *has, int(a), v, arcs)
        else:
            ke.ego_speeds(t[rows], x[rows], y[rows], *f64, *has, int(a), v)
    return FlatEgo(t, x, y, yaw, v, arcs, lo, lo + n_ego)


class FlatClips:
    def __init__(self, clips: list[Clip], config: ProtocolConfig,
                 buffers: dict | None = None) -> None:
        """``buffers``: a dict the flat track arrays are taken from and kept in, reused across
        calls (fresh memory costs page faults); the arrays are valid until the next call."""
        self.config = config
        self.clip_ids = np.array([c.clip_id for c in clips], dtype=object)
        self._vehicles(clips)
        self._egomotion(clips)
        parts = [_clip_tracks(c) for c in clips]
        self._track_rows(clips, parts, {} if buffers is None else buffers)
        self._track_bounds()
        self.track_id = np.concatenate([p["track_id"] for p in parts]) if clips else \
            np.zeros(0, object)
        self.label_class = np.concatenate([p["label_class"] for p in parts]) if clips else \
            np.zeros(0, object)
        self.gap_us = np.array([config.gap_limit_for_median_us(
            float(np.median(p["intervals"])) if len(p["intervals"]) else None) for p in parts],
            dtype=np.float64)
        self._arrow_names: dict[str, pa.Array] = {}
        self._maps(clips)
        self.tracks = Tracks(self.T, self.X, self.Y, self.YAW, self.LEN, self.WID, self.VX,
                             self.VY, self.start, self.cnt, self.t_first, self.t_last,
                             self.r_track, self.b_first, self.b_slot, self.BX0, self.BX1,
                             self.BY0, self.BY1, BUCKET_US)

    def _vehicles(self, clips: list[Clip]) -> None:
        """Per clip: vehicle geometry (NaN without), its skip reason, label coverage (µs)."""
        self.has_vehicle = np.array([c.vehicle is not None for c in clips], dtype=bool)
        self.vehicle_reason = np.array([None if c.vehicle is not None else
                                        vehicle_skip_reason(c) for c in clips], dtype=object)
        veh = [c.vehicle for c in clips]
        self.wheelbase = np.array([v.wheelbase if v else np.nan for v in veh], dtype=float)
        self.lr = np.array([v.rear_axle_to_bbox_center if v else np.nan for v in veh],
                           dtype=float)
        self.length = np.array([v.length if v else np.nan for v in veh], dtype=float)
        self.width = np.array([v.width if v else np.nan for v in veh], dtype=float)
        self.has_labels = np.array([c.has_labels for c in clips], dtype=bool)
        self.label_lo = np.array([int(c.label_t_min_us) if c.has_labels else 0 for c in clips],
                                 dtype=_I64)
        self.label_hi = np.array([int(c.label_t_max_us) if c.has_labels else 0 for c in clips],
                                 dtype=_I64)

    def _maps(self, clips: list[Clip]) -> None:
        """The distinct maps of the clips (``maps``: their indexes, ``map_ids``) and each
        clip's slot among them (``map_slot``, −1: no map)."""
        slots: dict[int, int] = {}
        self.maps: list[MapIndex] = []
        self.map_slot = np.full(len(clips), -1, dtype=_I64)
        for c, clip in enumerate(clips):
            m = clip_map(clip)
            if m is None:
                continue
            if id(m) not in slots:
                slots[id(m)] = len(self.maps)
                self.maps.append(map_index(m))
            self.map_slot[c] = slots[id(m)]
        self.map_ids = np.array([idx.map_id for idx in self.maps], dtype=object)

    def _egomotion(self, clips: list[Clip]) -> None:
        """The egomotion of all clips (:func:`flat_egomotion`) and the bounding boxes of its
        EGO_BLOCK-row blocks (a block may reach into the next clip: a larger box, still a
        bound)."""
        e = flat_egomotion(clips, arc=True)
        self.E_t, self.E_x, self.E_y, self.E_yaw, self.E_v, self.E_arc = e.t, e.x, e.y, e.yaw, \
            e.v, e.arc
        self.ego_lo, self.ego_hi = e.lo, e.hi
        ne = len(self.E_t)
        self.E_box = np.empty((4, (ne + EGO_BLOCK - 1) // EGO_BLOCK))
        kt.row_blocks(self.E_x, self.E_y, 0, ne, EGO_BLOCK, 0, *self.E_box)

    def _track_rows(self, clips: list[Clip], parts: list[dict], pool: dict) -> None:
        """Each clip's obstacle rows gathered in track order straight into the flat arrays
        (taken from ``pool``); per track its first row and count."""
        n_tr = np.array([len(p["cnt"]) for p in parts], dtype=_I64)
        self.track_lo = _starts(n_tr)
        self.track_hi = self.track_lo + n_tr
        self._track_clip = np.repeat(np.arange(len(clips), dtype=_I64), n_tr)
        rows = np.array([len(p["order"]) for p in parts], dtype=_I64)
        row0 = _starts(rows)
        total = int(rows.sum())
        flat = {}
        for k in ("T", "X", "Y", "YAW", "LEN", "WID", "VX", "VY"):
            dtype = _I64 if k == "T" else np.float64
            buf = pool.get(k)
            if buf is None or len(buf) < total:
                buf = pool[k] = np.empty(max(total, 1024), dtype=dtype)
            flat[k] = buf[:total]
            setattr(self, k, flat[k])
        for c, p, r in zip(clips, parts, row0):
            o = c.obstacles
            if len(p["order"]) == 0:
                continue
            has_v = o.vx is not None and o.vy is not None
            f64 = [np.asarray(a, dtype=np.float64) for a in (o.x, o.y, o.yaw, o.length, o.width)]
            vx, vy = (np.asarray(o.vx, dtype=np.float64), np.asarray(o.vy, dtype=np.float64)) \
                if has_v else (f64[0], f64[0])
            kt.gather(p["order"], int(r), np.asarray(o.t_us, dtype=_I64), *f64, vx, vy, has_v,
                      *flat.values())
        self.cnt = _cat([p["cnt"] for p in parts], _I64)
        self.start = _cat([p["start"] + r for p, r in zip(parts, row0)], _I64)

    def _track_bounds(self) -> None:
        """Per track: first and last time, largest half-diagonal (the broad phase pads it by a
        relative margin) and the world-frame bounding boxes of its time buckets of BUCKET_US."""
        has = len(self.cnt) > 0
        self.t_first = self.T[self.start] if has else np.zeros(0, _I64)
        self.t_last = self.T[self.start + self.cnt - 1] if has else np.zeros(0, _I64)
        self.r_track = np.empty(len(self.cnt))
        kt.extents(self.LEN, self.WID, self.start, self.cnt, self.r_track)
        self.b_first = np.empty(len(self.cnt), dtype=_I64)
        n_b = np.empty(len(self.cnt), dtype=_I64)
        kt.bucket_counts(self.T, self.start, self.cnt, BUCKET_US, self.b_first, n_b)
        self.b_slot = _starts(n_b)
        self.BX0, self.BX1, self.BY0, self.BY1 = (np.empty(int(n_b.sum())) for _ in range(4))
        kt.bucket_boxes(self.T, self.X, self.Y, self.start, self.cnt, BUCKET_US, self.b_first,
                        self.b_slot, self.BX0, self.BX1, self.BY0, self.BY1)

    def arrow_names(self, field: str) -> pa.Array:
        """``track_id`` or ``label_class`` of every track as one Arrow string array, converted
        once per call's clips (the failure details of each window take their boxes' names
        from it)."""
        arr = self._arrow_names.get(field)
        if arr is None:
            arr = self._arrow_names[field] = pa.array(getattr(self, field), type=pa.string())
        return arr

    def clip_of_track(self, tracks: np.ndarray) -> int:
        """The clip index of tracks (all of one clip); 0 when there are none."""
        return int(self._track_clip[tracks[0]]) if len(tracks) else 0

    def alive_tracks(self, obs_clip: np.ndarray, t0: np.ndarray, t_min: int, t_max: int):
        """Tracks alive in a window of observations, per clip of the window: first observation
        ≤ the clip's last t0 + ``t_max`` and last ≥ its first t0 + ``t_min`` (the box grid's
        first and last offsets). Returns (tracks in track order per clip, and per observation
        the range [lo, hi) of its clip's tracks)."""
        a_lo = np.zeros(len(t0), dtype=_I64)
        a_hi = np.zeros(len(t0), dtype=_I64)
        pieces = []
        pos = 0
        for c in np.unique(obs_clip):
            sel = obs_clip == c
            lo_t, hi_t = int(t0[sel].min()) + t_min, int(t0[sel].max()) + t_max
            tr = np.arange(self.track_lo[c], self.track_hi[c], dtype=_I64)
            tr = tr[(self.t_first[tr] <= hi_t) & (self.t_last[tr] >= lo_t)]
            pieces.append(tr)
            a_lo[sel], a_hi[sel] = pos, pos + len(tr)
            pos += len(tr)
        alive = np.concatenate(pieces) if pieces else np.zeros(0, _I64)
        return np.ascontiguousarray(alive, dtype=_I64), a_lo, a_hi


def _starts(sizes: np.ndarray) -> np.ndarray:
    """The first index of each of consecutive blocks of ``sizes``."""
    return np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(_I64) if len(sizes) else \
        np.zeros(0, _I64)


def _cat(arrs: list[np.ndarray], dtype) -> np.ndarray:
    return np.ascontiguousarray(np.concatenate(arrs) if arrs else np.zeros(0), dtype)


def _clip_tracks(clip: Clip) -> dict:
    """``scene.clip_tracks`` as an ordering: ``order`` puts the clip's obstacle rows in sorted
    track-id order, each track's rows by time; per track its first row (``start``), row count,
    id and class (the most frequent, ties: alphabetically first); the same-track intervals."""
    o = clip.obstacles
    n = len(o)
    if n == 0:
        return {"order": np.zeros(0, _I64), "cnt": np.zeros(0, _I64),
                "start": np.zeros(0, _I64),
                "track_id": np.zeros(0, object), "label_class": np.zeros(0, object),
                "intervals": np.zeros(0, _I64)}
    tnames, codes = string_codes(o, "track_id")  # the order scene.clip_tracks uses
    classes, cls_code = string_codes(o, "label_class")
    t = np.asarray(o.t_us, dtype=_I64)
    if n > 1 and not bool(np.all(t[1:] >= t[:-1])):  # rows out of time order: sort them
        keep = np.lexsort((t, codes))
        t, codes, cls_code = t[keep], codes[keep], cls_code[keep]
    else:
        keep = None
    order = np.empty(n, dtype=_I64)
    starts, cnt, label = (np.empty(min(n, len(tnames)), dtype=_I64) for _ in range(3))
    intervals = np.empty(n, dtype=_I64)
    n_tr, n_iv = kt.track_layout(np.ascontiguousarray(codes, dtype=_I64), t,
                                 np.ascontiguousarray(cls_code, dtype=_I64), len(tnames),
                                 len(classes), order, starts, cnt, label, intervals)
    starts, cnt, label = starts[:n_tr], cnt[:n_tr], label[:n_tr]
    track_codes = codes[order[starts]]
    if keep is not None:  # back to the clip's own row numbers
        order = keep[order]
    return {"order": order, "cnt": cnt, "start": starts,
            "track_id": np.array([str(v) for v in tnames[track_codes]], dtype=object),
            "label_class": np.array([str(c) for c in classes[label]], dtype=object),
            "intervals": intervals[:n_iv]}
