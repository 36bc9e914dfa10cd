"""Argoverse 2 sensor-dataset logs, read from their on-disk layout with pyarrow's feather reader
(no ``av2`` package).

Layout (any of the three levels may be given as the root)::

    <dataset root>/<split>/<log_id>/city_SE3_egovehicle.feather
                                   /annotations.feather   (or annotations_with_ego.feather)
                                   /calibration/ map/ sensors/   (not read)

One log = one clip; clip id = log id (the folder name). Conversion to the canonical clip
(docs/adapters.md#0-the-canonical-dataset, docs/protocol.md#4-recorded-traffic), documented in
docs/adapters.md#4-argoverse-2-data_adaptersav2:

- clock: ``timestamp_ns`` floored to integer µs (the clip clock is the Unix-epoch µs clock of
  the log). Egomotion rows that fall in the same microsecond (the files hold ~200 Hz poses, some
  1 ns apart) keep the first row when the poses agree within 1 mm and 1 mrad; otherwise the log
  is an input error naming the file and rows. Rows are never reordered or averaged: an
  egomotion file out of time order is an input error.
- ego: ``tx_m, ty_m, tz_m`` (the rear-axle centre in the city frame), yaw from ``qw, qx, qy, qz``
  (egovehicle → city). No velocities are recorded: the scorer differentiates positions.
- obstacles: every cuboid is lifted from the egovehicle frame at its own sweep time stamp to the
  city frame with the ego pose interpolated at that time (position linear, orientation slerp on
  the shortest arc, :mod:`data_adapters._rigid`): ``c = R(q_ego)·c_ego + p_ego``,
  ``q = q_ego ⊗ q_box``; yaw from the lifted quaternion; ``length_m, width_m, height_m``;
  class = ``category`` lower-cased; track id = ``track_uuid``. ``EGO_VEHICLE`` rows (present in
  ``annotations_with_ego.feather``) are the ego itself and are dropped (counted).
- label coverage = [first, last] annotated sweep time (``EGO_VEHICLE`` rows included: they mark
  annotated sweeps). An annotation file with zero rows marks no sweep, so the clip has **no
  labels** (NC and TTC unavailable), never an empty road.
- vehicle: the dataset records none; :data:`FORD_FUSION_HYBRID` unless the ``vehicle`` option
  overrides it.
- map: ``map/log_map_archive_*.json`` when the log has one (:mod:`data_adapters.av2_map`), in
  the city frame like the poses; a map no ego pose comes near is an input error.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.feather as feather

from data_adapters import _rigid
from data_adapters.av2_map import find_map_file, read_av2_map
from data_adapters.canonical import Clip, EgoPoses, Obstacles, VehicleGeometry
from data_adapters.canonical.map_geometry import check_map_frame
from data_adapters.errors import InputError
from data_adapters.hashing import update_with_file
from data_adapters.int_columns import int_column
from data_adapters.vehicle_option import parse_vehicle_option

SOURCE = "av2"
EGO_FILE = "city_SE3_egovehicle.feather"
ANNOTATION_FILES = ("annotations.feather", "annotations_with_ego.feather")  # first one wins
EGO_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
ANNOTATION_COLUMNS = ("timestamp_ns", "track_uuid", "category", "length_m", "width_m",
                      "height_m", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
EGO_CATEGORY = "EGO_VEHICLE"
LOG_MARKERS = (EGO_FILE, *ANNOTATION_FILES, "calibration", "sensors", "map")
DUP_POSITION_TOL_M = 1e-3  # same-microsecond egomotion rows must agree within these
DUP_ANGLE_TOL_RAD = 1e-3

# The Argoverse 2 fleet vehicle, a 2nd-generation Ford Fusion Hybrid. Length 4.869 m, body width
# 1.852 m, height 1.476 m and wheelbase 2.850 m are the manufacturer figures (Wikipedia, "Ford
# Fusion Hybrid", second generation); the width adds 0.275 m of side mirrors (2.127 m, the
# convention of nuPlan/NAVSIM ego boxes) and rear axle → bbox centre = 1.339 m is estimated from
# the LiDAR point cloud; both as in the Argoverse 2 converter of py123d (autonomousvision).
# Cross-check: the EGO_VEHICLE cuboid of annotations_with_ego.feather measures 4.877 × 2.000 ×
# 1.473 m.
FORD_FUSION_HYBRID = VehicleGeometry(length=4.869, width=2.127, wheelbase=2.850,
                                     rear_axle_to_bbox_center=1.339, height=1.476)
DEFAULT_VEHICLE_NAME = "Ford Fusion Hybrid (Argoverse 2 default)"


def is_log_dir(p: Path) -> bool:
    """A folder that looks like one Argoverse 2 log (one of its files or sub-folders)."""
    return p.is_dir() and any((p / m).exists() for m in LOG_MARKERS)


def find_logs(root: Path) -> list[tuple[str, Path, str]]:
    """(log_id, folder, split) of every log under ``root``: a log folder itself, a split folder
    of logs, or a dataset root of split folders. Other folders at that level are ignored."""
    if is_log_dir(root):
        return [(root.name, root, root.parent.name)]
    kids = sorted(p for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
    logs = [(p.name, p, root.name) for p in kids if is_log_dir(p)]
    if logs:
        return logs
    for split in kids:
        logs += [(p.name, p, split.name) for p in sorted(split.iterdir()) if is_log_dir(p)]
    return logs


def looks_like_av2(path: str | os.PathLike) -> bool:
    """True when ``path`` holds at least one Argoverse 2 log with one of its feather files
    (format auto-detection; a folder that merely has a ``map/`` sub-folder is not enough)."""
    p = Path(path)
    return p.is_dir() and any((folder / f).is_file() for _, folder, _ in find_logs(p)
                              for f in (EGO_FILE, *ANNOTATION_FILES))


class AV2Dataset:
    """Argoverse 2 sensor logs under ``root``, with the reading interface of
    :class:`~data_adapters.canonical.CanonicalDataset` (``clip_ids``, ``iter_clips``,
    ``read_clip``, ``fingerprint``).

    Options:
      ``vehicle``: ego geometry, ``"L,W,WB,LR"`` or a JSON object (default
        :data:`FORD_FUSION_HYBRID`).
      ``strict``: a log missing its egomotion or annotation file is an error instead of being
        skipped (``skipped`` lists the skipped logs and why).
    """

    def __init__(self, root: str | os.PathLike, *, vehicle=None, strict: bool = False) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError("Argoverse 2 path is not a directory", file=str(self.root))
        self.vehicle = FORD_FUSION_HYBRID if vehicle is None else parse_vehicle_option(vehicle)
        self.vehicle_source = "default" if vehicle is None else "option"
        self.options = {"vehicle": _vehicle_tuple(self.vehicle), "strict": bool(strict)}
        self.logs: dict[str, tuple[Path, str, str]] = {}  # log_id -> (folder, split, ann file)
        self.skipped: dict[str, str] = {}
        for log_id, folder, split in find_logs(self.root):
            if log_id in self.logs or log_id in self.skipped:
                raise InputError(f"log '{log_id}' appears twice under the root (another "
                                 f"copy at {folder})", file=str(self.root))
            why = None
            ann = next((n for n in ANNOTATION_FILES if (folder / n).is_file()), None)
            if not (folder / EGO_FILE).is_file():
                why = f"{EGO_FILE} is missing"
            elif ann is None:
                why = f"no {' or '.join(ANNOTATION_FILES)}"
            if why is not None:
                if strict:
                    raise InputError(f"Argoverse 2 log: {why}", file=str(folder))
                self.skipped[log_id] = why
                continue
            self.logs[log_id] = (folder, split, ann)
        if not self.logs:
            detail = "; ".join(f"{k}: {v}" for k, v in sorted(self.skipped.items())[:3])
            raise InputError("no readable Argoverse 2 log (a folder with "
                             f"{EGO_FILE} and annotations.feather)"
                             + (f"; skipped {detail}" if detail else ""), file=str(self.root))
        self.clip_ids: list[str] = sorted(self.logs)
        self.stats: dict[str, dict[str, int]] = {}  # per log read: dropped-row counts
        self.maps_read: dict[str, str | None] = {}  # per log read: its map file (None: none)

    def __len__(self) -> int:
        return len(self.clip_ids)

    def describe(self) -> dict:
        """What the reader assumed, for run summaries: the vehicle and the skipped logs."""
        v = self.vehicle
        return {"format": SOURCE,
                "vehicle": {"source": DEFAULT_VEHICLE_NAME if self.vehicle_source == "default"
                            else "vehicle option", "length": v.length, "width": v.width,
                            "wheelbase": v.wheelbase,
                            "rear_axle_to_bbox_center": v.rear_axle_to_bbox_center},
                "skipped_logs": dict(sorted(self.skipped.items()))}

    def iter_clips(self, clip_ids: Iterable[str] | None = None) -> Iterator[Clip]:
        """Yield clips in clip_id order, one log read at a time."""
        wanted = None if clip_ids is None else set(clip_ids)
        for cid in self.clip_ids:
            if wanted is None or cid in wanted:
                yield self.read_clip(cid)

    def read_clip(self, clip_id: str) -> Clip:
        if clip_id not in self.logs:
            why = self.skipped.get(clip_id)
            raise InputError(f"unknown log '{clip_id}'" + (f" (skipped: {why})" if why else ""),
                             file=str(self.root), field="clip_id")
        folder, split, ann_name = self.logs[clip_id]
        t, pos, quat, n_dup = read_egomotion(folder / EGO_FILE)
        ego = EgoPoses(t_us=t, x=pos[:, 0].copy(), y=pos[:, 1].copy(),
                       yaw=_rigid.yaw_from_quat(quat), z=pos[:, 2].copy())
        track = _rigid.PoseTrack(t, pos, quat)
        obstacles, span, n_ego_rows = read_annotations(folder / ann_name, track)
        self.stats[clip_id] = {"ego_duplicates_dropped": n_dup,
                               "ego_vehicle_rows_dropped": n_ego_rows}
        map_file = find_map_file(folder)
        clip_map = None if map_file is None else read_av2_map(map_file)
        if clip_map is not None:
            check_map_frame(clip_map, ego.x, ego.y)
        self.maps_read[clip_id] = None if clip_map is None else map_file.name
        attrs = {"split": split, "annotations_file": ann_name,
                 "vehicle_source": self.vehicle_source, **self.stats[clip_id]}
        return Clip(clip_id=clip_id, source=SOURCE, ego=ego, obstacles=obstacles,
                    vehicle=self.vehicle, label_t_min_us=None if span is None else span[0],
                    label_t_max_us=None if span is None else span[1], attrs=attrs,
                    map=clip_map)

    def conversion_report(self) -> list[str]:
        """Human-readable lines on what was assumed, skipped and dropped (after reading)."""
        v = self.vehicle
        name = DEFAULT_VEHICLE_NAME if self.vehicle_source == "default" else "vehicle option"
        lines = [f"vehicle: {name}: length {v.length} m, width {v.width} m, wheelbase "
                 f"{v.wheelbase} m, rear axle to bbox centre {v.rear_axle_to_bbox_center} m"]
        dup = sum(s["ego_duplicates_dropped"] for s in self.stats.values())
        ego = sum(s["ego_vehicle_rows_dropped"] for s in self.stats.values())
        lines.append(f"{len(self.stats)} log(s) read: {dup} egomotion row(s) dropped as "
                     f"same-microsecond duplicates (poses within 1 mm and 1 mrad of the kept "
                     f"row), {ego} EGO_VEHICLE annotation row(s) dropped")
        with_map = sum(m is not None for m in self.maps_read.values())
        lines.append(f"maps: {with_map} of {len(self.maps_read)} log(s) read have one "
                     f"(map/log_map_archive_*.json)")
        for log_id, why in sorted(self.skipped.items()):
            lines.append(f"skipped log '{log_id}': {why}")
        return lines

    def fingerprint(self) -> str:
        """sha256 over the reading options and, per log, the relative paths and contents of
        the files read (egomotion, annotations, the map where there is one)."""
        h = hashlib.sha256()
        h.update(repr(sorted(self.options.items())).encode())
        for cid in self.clip_ids:
            folder, _, ann = self.logs[cid]
            map_file = find_map_file(folder)
            names = (EGO_FILE, ann) + (() if map_file is None else
                                       (str(map_file.relative_to(folder)),))
            for name in names:
                p = folder / name
                h.update(str(p.relative_to(self.root)).encode())
                update_with_file(h, p)
        h.update(repr(sorted(self.skipped)).encode())
        return h.hexdigest()


def _vehicle_tuple(v: VehicleGeometry) -> tuple:
    return (v.length, v.width, v.wheelbase, v.rear_axle_to_bbox_center, v.height)


# ------------------------------------------------------------------------------------------
# Files


def _read(path: Path, columns: tuple[str, ...]) -> pa.Table:
    """Only ``columns`` of a feather file; a missing column or an unreadable file is an
    InputError naming the file (and the column)."""
    try:
        names = _feather_columns(path)  # the schema alone (Arrow IPC footer)
    except (pa.ArrowInvalid, OSError):
        names = None  # not an IPC file (feather v1?): let the feather reader try
    try:
        if names is not None:
            _require(path, names, columns)
            return feather.read_table(str(path), columns=list(columns))
        tbl = feather.read_table(str(path))
    except (pa.ArrowInvalid, OSError) as exc:
        raise InputError(f"cannot read feather file ({exc})", file=str(path)) from exc
    _require(path, tbl.column_names, columns)
    return tbl.select(list(columns))


def _require(path: Path, names: list[str], columns: tuple[str, ...]) -> None:
    for col in columns:
        if col not in names:
            raise InputError(f"missing column '{col}'", file=str(path), field=col)


def _feather_columns(path: Path) -> list[str]:
    import pyarrow.ipc as ipc

    with pa.memory_map(str(path)) as src:
        return ipc.open_file(src).schema.names


def _ints(tbl: pa.Table, col: str, where: str) -> np.ndarray:
    vals, valid = int_column(tbl, col, where, unit="nanoseconds")
    if not valid.all():
        raise InputError("null value", file=where, row=int(np.flatnonzero(~valid)[0]),
                         field=col)
    return vals


def _floats(tbl: pa.Table, col: str, where: str) -> np.ndarray:
    arr = tbl.column(col)
    if not (pa.types.is_floating(arr.type) or pa.types.is_integer(arr.type)):
        raise InputError(f"expected a number, got {arr.type}", file=where, field=col)
    out = arr.cast(pa.float64()).to_numpy(zero_copy_only=False).astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(out))
    if bad.size:
        raise InputError(f"missing or non-finite value {out[bad[0]]}", file=where,
                         row=int(bad[0]), field=col)
    return out


def _strings(tbl: pa.Table, col: str, where: str) -> np.ndarray:
    arr = tbl.column(col)
    if pa.types.is_dictionary(arr.type):
        arr = arr.cast(arr.type.value_type)
    if arr.null_count:
        raise InputError("null value", file=where, row=pc.index(pc.is_null(arr), True).as_py(),
                         field=col)
    return np.array([str(v) for v in arr.to_pylist()], dtype=object)


def _quats(tbl: pa.Table, where: str) -> np.ndarray:
    """(n, 4) unit quaternions (x, y, z, w) from the AV2 columns qw, qx, qy, qz."""
    q = np.stack([_floats(tbl, k, where) for k in ("qx", "qy", "qz", "qw")], axis=1)
    n = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(n < 1e-9)
    if bad.size:
        raise InputError("zero quaternion", file=where, row=int(bad[0]), field="qw")
    return q / n[:, None]


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions, row by row (sign-insensitive)."""
    d = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    return 2.0 * np.arccos(d)


def read_egomotion(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(t_us, positions (n, 3), quaternions (n, 4, x y z w), rows dropped) of
    ``city_SE3_egovehicle.feather``: egovehicle (rear axle) → city poses, one row per µs."""
    where = str(path)
    tbl = _read(path, EGO_COLUMNS)
    if tbl.num_rows == 0:
        raise InputError("egomotion has no rows", file=where)
    t_ns = _ints(tbl, "timestamp_ns", where)
    back = np.flatnonzero(np.diff(t_ns) < 0)
    if back.size:
        i = int(back[0])
        raise InputError(f"rows are not in time order (row {i + 1} at {t_ns[i + 1]} ns "
                         f"follows row {i} at {t_ns[i]} ns); they are never reordered",
                         file=where, row=i + 1, field="timestamp_ns")
    pos = np.stack([_floats(tbl, k, where) for k in ("tx_m", "ty_m", "tz_m")], axis=1)
    quat = _quats(tbl, where)
    t_us = np.floor_divide(t_ns, 1000)
    # group rows by microsecond; compare every later row of a group with its first row
    first = np.concatenate([[True], np.diff(t_us) != 0])
    head = np.maximum.accumulate(np.where(first, np.arange(t_us.size), 0))
    later = np.flatnonzero(~first)
    if later.size:
        dp = np.linalg.norm(pos[later] - pos[head[later]], axis=1)
        da = quat_angle(quat[later], quat[head[later]])
        bad = np.flatnonzero((dp > DUP_POSITION_TOL_M) | (da > DUP_ANGLE_TOL_RAD))
        if bad.size:
            i, j = int(head[later[bad[0]]]), int(later[bad[0]])
            raise InputError(
                f"rows {i} and {j} fall in the same microsecond ({t_us[i]} µs: {t_ns[i]} and "
                f"{t_ns[j]} ns) but their poses differ by {dp[bad[0]]:.4g} m and "
                f"{da[bad[0]]:.4g} rad (more than 1 mm / 1 mrad); not averaged or reordered",
                file=where, row=j, field="timestamp_ns")
    return t_us[first], pos[first], quat[first], int(later.size)


def read_annotations(path: Path, track: _rigid.PoseTrack
                     ) -> tuple[Obstacles, tuple[int, int] | None, int]:
    """(world-frame boxes, label coverage [first, last] sweep µs or None, EGO_VEHICLE rows
    dropped) of an annotation file; boxes lifted with the ego pose at their own sweep time."""
    where = str(path)
    tbl = _read(path, ANNOTATION_COLUMNS)
    if tbl.num_rows == 0:
        return Obstacles.empty(), None, 0  # no sweep is marked annotated: no labels
    t_all = np.floor_divide(_ints(tbl, "timestamp_ns", where), 1000)
    span = (int(t_all.min()), int(t_all.max()))
    category = _strings(tbl, "category", where)
    keep = category != EGO_CATEGORY
    n_ego = int((~keep).sum())
    rows = np.flatnonzero(keep)  # file row numbers of the kept boxes (for error messages)
    if rows.size == 0:
        return Obstacles.empty(), span, n_ego  # annotated sweeps, nothing but the ego
    tbl = tbl.take(pa.array(rows))
    t = t_all[rows]
    outside = np.flatnonzero(~track.covers(t))
    if outside.size:
        i = int(outside[0])
        raise InputError(f"annotation time {t[i]} µs is outside the egomotion span "
                         f"[{track.t_us[0]}, {track.t_us[-1]}] µs; the box cannot be lifted",
                         file=where, row=int(rows[i]), field="timestamp_ns")

    def floats(col: str) -> np.ndarray:
        try:
            return _floats(tbl, col, where)
        except InputError as exc:  # report the file row, not the row among kept boxes
            raise InputError(exc.detail, file=where, row=int(rows[exc.row]), field=col) from None

    size = {k: floats(k) for k in ("length_m", "width_m", "height_m")}
    for k in ("length_m", "width_m"):
        bad = np.flatnonzero(~(size[k] > 0))
        if bad.size:
            raise InputError(f"box size must be positive, got {size[k][bad[0]]}", file=where,
                             row=int(rows[bad[0]]), field=k)
    c_ego = np.stack([floats(k) for k in ("tx_m", "ty_m", "tz_m")], axis=1)
    try:
        q_ego = _quats(tbl, where)
    except InputError as exc:
        raise InputError(exc.detail, file=where, row=int(rows[exc.row]), field="qw") from None
    c, q = _rigid.lift_to_world(track, t, c_ego, q_ego)
    track_id = _strings(tbl, "track_uuid", where)
    order = np.lexsort((t, track_id))
    dup = (track_id[order][1:] == track_id[order][:-1]) & (np.diff(t[order]) == 0)
    if np.any(dup):
        i = int(order[np.flatnonzero(dup)[0] + 1])
        raise InputError(f"track '{track_id[i]}' has two boxes at {t[i]} µs", file=where,
                         row=int(rows[i]), field="timestamp_ns")
    cls = np.array([s.lower() for s in category[rows]], dtype=object)
    o = np.lexsort((track_id, t))  # the canonical row order: time, then track
    obs = Obstacles(t_us=t[o], track_id=track_id[o], label_class=cls[o], x=c[o, 0],
                    y=c[o, 1], yaw=_rigid.yaw_from_quat(q[o]), length=size["length_m"][o],
                    width=size["width_m"][o], z=c[o, 2], height=size["height_m"][o])
    return obs, span, n_ego
