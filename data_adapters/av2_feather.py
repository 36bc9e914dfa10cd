"""The two feather files of an Argoverse 2 log that make its clip (:mod:`data_adapters.av2`),
read with pyarrow and checked, every problem an InputError naming the file, row and field
(docs/adapters.md#4-argoverse-2-data_adaptersav2):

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
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.feather as feather

from data_adapters import _rigid
from data_adapters.canonical import Obstacles
from data_adapters.errors import InputError
from data_adapters.int_columns import int_column

EGO_COLUMNS = ("timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
ANNOTATION_COLUMNS = ("timestamp_ns", "track_uuid", "category", "length_m", "width_m",
                      "height_m", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
EGO_CATEGORY = "EGO_VEHICLE"
DUP_POSITION_TOL_M = 1e-3  # same-microsecond egomotion rows must agree within these
DUP_ANGLE_TOL_RAD = 1e-3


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
