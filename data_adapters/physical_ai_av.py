"""NVIDIA PhysicalAI-Autonomous-Vehicles (PAI), read from its on-disk layout with pyarrow and
zipfile (no hub, no devkit).

Layout under the dataset root (a local copy of the Hugging Face repository)::

    clip_index.parquet                                    clip_id (index or column), chunk
    labels/egomotion/egomotion.chunk_XXXX.zip             {clip_id}.egomotion.parquet
    labels/obstacle.offline/obstacle.offline.chunk_XXXX.zip   {clip_id}.obstacle.offline.parquet
    calibration/vehicle_dimensions/vehicle_dimensions.chunk_XXXX.parquet   one row per clip

``features.csv``, when present, overrides those chunk paths and member names (its ``chunk_path``
and ``clip_files_in_zip`` columns). Only clips whose egomotion chunk zip is present are listed,
so a partial local copy (some chunks) works.

Conversion to the canonical clip (docs/adapters.md#0-the-canonical-dataset, docs/protocol.md#4-recorded-traffic):

- clip clock: the integer-µs PAI clock as is (negative history included);
- ego: ``timestamp, x, y, z, qx, qy, qz, qw`` (rig → anchor; quaternions are x, y, z, w), yaw
  from the quaternion; ``vx, vy`` converted to the world (anchor) frame after a per-clip check
  against finite differences (:func:`velocity_frame`);
- obstacles: every box is lifted from the rig frame at its ``reference_frame_timestamp_us`` to the
  world with the ego pose interpolated at that time (position linear, orientation slerp on the
  shortest arc): ``c = R(q_ego)·c_rig + p_ego``, ``q = q_ego ⊗ q_box``; length, width, height =
  ``size_x, size_y, size_z``. A reference frame other than ``rig`` is an input error;
- label coverage = [min, max] of the obstacle ``timestamp_us``; a clip without an obstacle file in
  its chunk zip (≈2 % of clips) has no labels (``label_t_min_us = None``), never an empty road.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import zipfile
from collections import OrderedDict
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from . import _rigid
from .canonical import Clip, EgoPoses, Obstacles, VehicleGeometry, vehicle_from_row
from .errors import InputError

SOURCE = "physical-ai-av"
OBSTACLE_COLUMNS = (
    "timestamp_us", "track_id", "label_class", "center_x", "center_y", "center_z",
    "size_x", "size_y", "size_z", "orientation_x", "orientation_y", "orientation_z",
    "orientation_w", "reference_frame", "reference_frame_timestamp_us", "source")
EGO_REQUIRED = ("timestamp", "x", "y", "qx", "qy", "qz", "qw")
VEHICLE_REQUIRED = ("length", "width", "wheelbase", "rear_axle_to_bbox_center")

# feature → (chunk path template, member template)
DEFAULT_FEATURES = {
    "egomotion": ("labels/egomotion/egomotion.chunk_{chunk_id:04d}.zip",
                  "{clip_id}.egomotion.parquet"),
    "egomotion.offline": ("labels/egomotion.offline/egomotion.offline.chunk_{chunk_id:04d}.zip",
                          "{clip_id}.egomotion.offline.parquet"),
    "obstacle.offline": ("labels/obstacle.offline/obstacle.offline.chunk_{chunk_id:04d}.zip",
                         "{clip_id}.obstacle.offline.parquet"),
    "vehicle_dimensions": (
        "calibration/vehicle_dimensions/vehicle_dimensions.chunk_{chunk_id:04d}.parquet", None),
}
# Velocity frame decision thresholds (see velocity_frame()).
_MOVING_MPS = 0.5
_DISCRIMINATES_MPS = 0.2


def _member_path(zip_path: Path, member: str) -> str:
    return f"{zip_path}!{member}"


def velocity_frame(t_us: np.ndarray, pos: np.ndarray, quat: np.ndarray,
                   v: np.ndarray) -> tuple[str, float, float]:
    """Which frame are recorded velocities in? Compares ``v`` (n, 3) with the central finite
    difference of the positions, read as world-frame vectors and as rig-frame vectors rotated to
    the world. Returns (``"world"`` | ``"body"`` | ``"undetermined"``, median world-frame residual,
    median body-frame residual) in m/s over the samples moving faster than 0.5 m/s.
    ``undetermined``: too few moving samples, or the two readings differ by less than 0.2 m/s
    (a clip driving along the anchor x axis cannot tell them apart)."""
    if t_us.size < 3:
        return "undetermined", float("nan"), float("nan")
    ts = (t_us - t_us[0]) * 1e-6
    fd = np.stack([np.gradient(pos[:, k], ts) for k in range(2)], axis=1)
    moving = np.hypot(fd[:, 0], fd[:, 1]) > _MOVING_MPS
    moving &= np.isfinite(v).all(axis=1)
    if moving.sum() < 3:
        return "undetermined", float("nan"), float("nan")
    v_body_world = _rigid.quat_rotate(quat, v)[:, :2]
    res_w = float(np.median(np.hypot(*(v[moving, :2] - fd[moving]).T)))
    res_b = float(np.median(np.hypot(*(v_body_world[moving] - fd[moving]).T)))
    sep = float(np.median(np.hypot(*(v_body_world[moving] - v[moving, :2]).T)))
    if sep < _DISCRIMINATES_MPS:
        return "undetermined", res_w, res_b
    return ("world" if res_w <= res_b else "body"), res_w, res_b


class PhysicalAIAVDataset:
    """A local copy of the PAI dataset, with the reading interface of
    :class:`~data_adapters.canonical.CanonicalDataset` (``clip_ids``, ``iter_clips``,
    ``read_clip``, ``fingerprint``).

    Options:
      ``egomotion``: ``"egomotion"`` (default) or ``"egomotion.offline"``.
      ``labels``: read ``obstacle.offline`` (default True). False: every clip has no labels
        (for copies downloaded without the obstacle zips).
      ``velocity_frame``: ``"auto"`` (default: check each clip against finite differences;
        undetermined clips are taken as world frame, as documented by NVIDIA), ``"world"`` or
        ``"body"``.
      ``split``: keep only clips of this split (needs a ``split`` column in clip_index).
    """

    def __init__(self, root: str | os.PathLike, *, egomotion: str = "egomotion",
                 labels: bool = True, velocity_frame: str = "auto",
                 split: str | None = None) -> None:
        self.root = Path(root)
        if egomotion not in ("egomotion", "egomotion.offline"):
            raise ValueError("egomotion must be 'egomotion' or 'egomotion.offline'")
        if velocity_frame not in ("auto", "world", "body"):
            raise ValueError("velocity_frame must be 'auto', 'world' or 'body'")
        self.options = {"egomotion": egomotion, "labels": bool(labels),
                        "velocity_frame": velocity_frame, "split": split}
        index_path = self.root / "clip_index.parquet"
        if not index_path.is_file():
            raise InputError("not a Physical AI AV copy: clip_index.parquet is missing",
                             file=str(self.root))
        self.index_path = index_path
        self.features = self._features()
        chunk_of = self._read_index(index_path, split)
        self.missing_chunks: list[int] = []
        present: dict[int, bool] = {}
        self.chunk_of: dict[str, int] = {}
        for cid, ch in chunk_of.items():
            if ch not in present:
                present[ch] = self._chunk_file(egomotion, ch).is_file()
                if not present[ch]:
                    self.missing_chunks.append(ch)
            if present[ch]:
                self.chunk_of[cid] = ch
        self.missing_chunks.sort()
        if not self.chunk_of:
            raise InputError(
                f"no clip has its egomotion chunk here (looked for e.g. "
                f"{self._chunk_file(egomotion, next(iter(chunk_of.values()), 0))})",
                file=str(self.root))
        self.clip_ids: list[str] = sorted(self.chunk_of)
        self._vehicle_cache: OrderedDict[int, dict[str, dict]] = OrderedDict()

    # ---------------------------------------------------------------------------------------
    def _features(self) -> dict[str, tuple[str, str | None]]:
        feats = dict(DEFAULT_FEATURES)
        path = self.root / "features.csv"
        if not path.is_file():
            return feats
        with open(path, newline="") as fh:
            for i, row in enumerate(csv.DictReader(fh)):
                name = (row.get("feature") or "").strip()
                if name not in feats:
                    continue
                chunk_path = (row.get("chunk_path") or "").strip() or feats[name][0]
                member = feats[name][1]
                raw = (row.get("clip_files_in_zip") or "").strip()
                if raw and member is not None:
                    try:
                        mapping = json.loads(raw)
                    except ValueError as exc:
                        raise InputError("clip_files_in_zip is not JSON", file=str(path),
                                         row=i, field="clip_files_in_zip") from exc
                    if isinstance(mapping, dict) and len(mapping) == 1:
                        member = str(next(iter(mapping.values())))
                feats[name] = (chunk_path, member)
        return feats

    def _chunk_file(self, feature: str, chunk: int) -> Path:
        return self.root / self.features[feature][0].format(chunk_id=int(chunk))

    def _member(self, feature: str, clip_id: str) -> str:
        return self.features[feature][1].format(clip_id=clip_id)

    @staticmethod
    def _read_index(path: Path, split: str | None) -> dict[str, int]:
        try:
            tbl = pq.read_table(path)
        except (pa.ArrowInvalid, OSError) as exc:
            raise InputError(f"cannot read parquet ({exc})", file=str(path)) from exc
        names = tbl.column_names
        id_col = "clip_id" if "clip_id" in names else (
            "__index_level_0__" if "__index_level_0__" in names else None)
        if id_col is None:
            raise InputError("clip_index has no clip_id column or index", file=str(path),
                             field="clip_id")
        if "chunk" not in names:
            raise InputError("clip_index has no 'chunk' column", file=str(path), field="chunk")
        if split is not None:
            if "split" not in names:
                raise InputError("clip_index has no 'split' column", file=str(path),
                                 field="split")
            tbl = tbl.filter(pc.equal(tbl.column("split"), split))
        ids = tbl.column(id_col).to_pylist()
        chunks = tbl.column("chunk").to_pylist()
        out: dict[str, int] = {}
        for i, (cid, ch) in enumerate(zip(ids, chunks)):
            if cid is None or ch is None:
                raise InputError("null clip_id or chunk", file=str(path), row=i,
                                 field="clip_id" if cid is None else "chunk")
            if str(cid) in out:
                raise InputError(f"clip '{cid}' is listed twice", file=str(path), row=i,
                                 field="clip_id")
            out[str(cid)] = int(ch)
        return out

    def __len__(self) -> int:
        return len(self.clip_ids)

    # ---------------------------------------------------------------------------------------
    def iter_clips(self, clip_ids: Iterable[str] | None = None) -> Iterator[Clip]:
        """Yield clips in clip_id order (only those of ``clip_ids`` when given)."""
        wanted = None if clip_ids is None else set(clip_ids)
        for cid in self.clip_ids:
            if wanted is None or cid in wanted:
                yield self.read_clip(cid)

    def read_clip(self, clip_id: str) -> Clip:
        if clip_id not in self.chunk_of:
            raise InputError(f"unknown clip '{clip_id}'", file=str(self.index_path),
                             field="clip_id")
        chunk = self.chunk_of[clip_id]
        t, pos, quat, v, ego_file = self._read_ego(clip_id, chunk)
        frame = self.options["velocity_frame"]
        frame_note = f"{frame} (forced)"
        if v is None:
            frame_note = "none"
        elif frame == "auto":
            found, _, _ = velocity_frame(t, pos, quat, v)
            frame = "body" if found == "body" else "world"
            frame_note = frame if found != "undetermined" else "world (assumed)"
        vx = vy = None
        if v is not None:
            vw = _rigid.quat_rotate(quat, v) if frame == "body" else v
            vx, vy = vw[:, 0].copy(), vw[:, 1].copy()
        z = pos[:, 2].copy() if np.isfinite(pos[:, 2]).any() else None
        ego = EgoPoses(t_us=t, x=pos[:, 0].copy(), y=pos[:, 1].copy(),
                       yaw=_rigid.yaw_from_quat(quat), z=z, vx=vx, vy=vy, speed=None)
        track = _rigid.PoseTrack(t, np.nan_to_num(pos), quat)
        obstacles, span = Obstacles.empty(), None
        if self.options["labels"]:
            obstacles, span = self._read_obstacles(clip_id, chunk, track)
        attrs = {"chunk": int(chunk), "velocity_frame": frame_note}
        vehicle, issue = self._vehicle(clip_id, chunk)
        return Clip(clip_id=clip_id, source=SOURCE, ego=ego, obstacles=obstacles,
                    vehicle=vehicle, label_t_min_us=None if span is None else span[0],
                    label_t_max_us=None if span is None else span[1], attrs=attrs,
                    vehicle_issue=issue)

    # ---------------------------------------------------------------------------------------
    def _open_member(self, feature: str, clip_id: str, chunk: int,
                     required: bool) -> tuple[pa.Table | None, str]:
        zpath = self._chunk_file(feature, chunk)
        member = self._member(feature, clip_id)
        where = _member_path(zpath, member)
        if not zpath.is_file():
            hint = " (or read with labels=False)" if feature == "obstacle.offline" else ""
            raise InputError(f"chunk zip for '{feature}' is missing{hint}", file=str(zpath))
        try:
            with zipfile.ZipFile(zpath) as zf:
                try:
                    data = zf.read(member)
                except KeyError:
                    if required:
                        raise InputError(f"zip has no member '{member}'",
                                         file=str(zpath)) from None
                    return None, where
        except zipfile.BadZipFile as exc:
            raise InputError(f"not a valid zip file ({exc})", file=str(zpath)) from exc
        try:
            return pq.read_table(io.BytesIO(data)), where
        except (pa.ArrowInvalid, OSError) as exc:
            raise InputError(f"cannot read parquet ({exc})", file=where) from exc

    def _read_ego(self, clip_id: str, chunk: int):
        feature = self.options["egomotion"]
        tbl, where = self._open_member(feature, clip_id, chunk, required=True)
        for col in EGO_REQUIRED:
            if col not in tbl.column_names:
                raise InputError(f"egomotion lacks column '{col}'", file=where, field=col)
        t = _int_col(tbl, "timestamp", where)
        cols = {c: _float_col(tbl, c, where, required=True) for c in EGO_REQUIRED[1:]}
        zc = _float_col(tbl, "z", where, required=False) if "z" in tbl.column_names else \
            np.full(t.size, np.nan)
        if t.size == 0:
            raise InputError("egomotion has no rows", file=where)
        order = np.argsort(t, kind="stable")
        t = t[order]
        dup = np.flatnonzero(np.diff(t) == 0)
        if dup.size:
            raise InputError(f"two egomotion rows at timestamp {t[dup[0]]}", file=where,
                             row=int(order[dup[0] + 1]), field="timestamp")
        pos = np.stack([cols["x"], cols["y"], zc], axis=1)[order]
        quat = np.stack([cols[k] for k in ("qx", "qy", "qz", "qw")], axis=1)[order]
        norms = np.linalg.norm(quat, axis=1)
        if np.any(norms < 1e-9):
            i = int(order[np.flatnonzero(norms < 1e-9)[0]])
            raise InputError("zero quaternion", file=where, row=i, field="qw")
        quat /= norms[:, None]
        v = None
        if "vx" in tbl.column_names and "vy" in tbl.column_names:
            vz = _float_col(tbl, "vz", where, False) if "vz" in tbl.column_names else \
                np.zeros(t.size)
            v = np.stack([_float_col(tbl, "vx", where, False),
                          _float_col(tbl, "vy", where, False), np.nan_to_num(vz)],
                         axis=1)[order]
        return t, pos, quat, v, where

    def _read_obstacles(self, clip_id: str, chunk: int, track: _rigid.PoseTrack):
        tbl, where = self._open_member("obstacle.offline", clip_id, chunk, required=False)
        if tbl is None:
            return Obstacles.empty(), None  # no obstacle file: no labels
        for col in OBSTACLE_COLUMNS:
            if col not in tbl.column_names and col != "source":
                raise InputError(f"obstacle table lacks column '{col}'", file=where, field=col)
        if tbl.num_rows == 0:
            return Obstacles.empty(), None
        frames = _str_col(tbl, "reference_frame", where)
        bad = np.flatnonzero(frames != "rig")
        if bad.size:
            raise InputError(f"unknown reference_frame '{frames[bad[0]]}' (only 'rig', the "
                             f"capture-time rig frame, is supported)", file=where,
                             row=int(bad[0]), field="reference_frame")
        t = _int_col(tbl, "timestamp_us", where)
        t_ref = _int_col(tbl, "reference_frame_timestamp_us", where)
        f = {c: _float_col(tbl, c, where, required=True) for c in OBSTACLE_COLUMNS
             if c.startswith(("center_", "size_", "orientation_"))}
        outside = np.flatnonzero(~track.covers(t_ref))
        if outside.size:
            i = int(outside[0])
            raise InputError(
                f"reference_frame_timestamp_us {t_ref[i]} is outside the egomotion span "
                f"[{track.t_us[0]}, {track.t_us[-1]}]; the box cannot be lifted", file=where,
                row=i, field="reference_frame_timestamp_us")
        c_rig = np.stack([f["center_x"], f["center_y"], f["center_z"]], axis=1)
        q_rig = np.stack([f[f"orientation_{k}"] for k in "xyzw"], axis=1)
        qn = np.linalg.norm(q_rig, axis=1)
        if np.any(qn < 1e-9):
            i = int(np.flatnonzero(qn < 1e-9)[0])
            raise InputError("zero box quaternion", file=where, row=i, field="orientation_w")
        for name in ("size_x", "size_y"):
            badsz = np.flatnonzero(~(f[name] > 0))
            if badsz.size:
                raise InputError(f"box size must be positive, got {f[name][badsz[0]]}",
                                 file=where, row=int(badsz[0]), field=name)
        c, q = _rigid.lift_to_world(track, t_ref, c_rig, q_rig)
        track_id = _str_col(tbl, "track_id", where)
        order = np.lexsort((t, track_id))
        dup = (track_id[order][1:] == track_id[order][:-1]) & (np.diff(t[order]) == 0)
        if np.any(dup):
            i = int(order[np.flatnonzero(dup)[0] + 1])
            raise InputError(f"track '{track_id[i]}' has two boxes at {t[i]}", file=where,
                             row=i, field="timestamp_us")
        source = _str_col(tbl, "source", where, nullable=True) \
            if "source" in tbl.column_names else None
        obs = Obstacles(t_us=t, track_id=track_id,
                        label_class=_str_col(tbl, "label_class", where), x=c[:, 0], y=c[:, 1],
                        yaw=_rigid.yaw_from_quat(q), length=f["size_x"], width=f["size_y"],
                        z=c[:, 2], height=f["size_z"], source=source)
        return obs, (int(t.min()), int(t.max()))

    def _vehicle(self, clip_id: str, chunk: int) -> tuple[VehicleGeometry | None, str | None]:
        rows = self._vehicle_cache.get(chunk)
        path = self._chunk_file("vehicle_dimensions", chunk)
        if rows is None:
            if not path.is_file():
                raise InputError("vehicle_dimensions chunk parquet is missing", file=str(path))
            try:
                tbl = pq.read_table(path)
            except (pa.ArrowInvalid, OSError) as exc:
                raise InputError(f"cannot read parquet ({exc})", file=str(path)) from exc
            id_col = "clip_id" if "clip_id" in tbl.column_names else "__index_level_0__"
            if id_col not in tbl.column_names:
                raise InputError("no clip_id column or index", file=str(path), field="clip_id")
            for col in VEHICLE_REQUIRED:
                if col not in tbl.column_names:
                    raise InputError(f"vehicle_dimensions lacks column '{col}'",
                                     file=str(path), field=col)
            rows = {}
            for i, r in enumerate(tbl.to_pylist()):
                r["_row"] = i
                rows[str(r[id_col])] = r
            self._vehicle_cache[chunk] = rows
            while len(self._vehicle_cache) > 8:
                self._vehicle_cache.popitem(last=False)
        r = rows.get(clip_id)
        if r is None:
            return None, None  # the scorer skips the clip and says why
        return vehicle_from_row(r, str(path), r["_row"])

    # ---------------------------------------------------------------------------------------
    def fingerprint(self) -> str:
        """sha256 over clip_index.parquet and features.csv (content), each used chunk's vehicle
        parquet (content) and zips (member names, sizes and CRC-32s from the central directory,
        so a 60 MB obstacle zip is not re-read), and the reading options."""
        h = hashlib.sha256()
        h.update(repr(sorted(self.options.items())).encode())
        for p in (self.index_path, self.root / "features.csv"):
            if p.is_file():
                h.update(p.name.encode())
                h.update(p.read_bytes())
        feats = [self.options["egomotion"], "vehicle_dimensions"]
        if self.options["labels"]:
            feats.append("obstacle.offline")
        for chunk in sorted(set(self.chunk_of.values())):
            for feat in feats:
                p = self._chunk_file(feat, chunk)
                h.update(str(p.relative_to(self.root)).encode())
                if not p.is_file():
                    h.update(b"<missing>")
                elif p.suffix == ".zip":
                    with zipfile.ZipFile(p) as zf:
                        for info in sorted(zf.infolist(), key=lambda i: i.filename):
                            h.update(f"{info.filename}:{info.file_size}:{info.CRC}".encode())
                else:
                    h.update(p.read_bytes())
        h.update("\n".join(self.clip_ids).encode())
        return h.hexdigest()


def _int_col(tbl: pa.Table, col: str, where: str) -> np.ndarray:
    arr = tbl.column(col)
    if arr.null_count:
        raise InputError("null value", file=where, row=pc.index(pc.is_null(arr), True).as_py(),
                         field=col)
    if not pa.types.is_integer(arr.type):
        raise InputError(f"expected integer microseconds, got {arr.type}", file=where,
                         field=col)
    return arr.to_numpy().astype(np.int64)


def _float_col(tbl: pa.Table, col: str, where: str, required: bool) -> np.ndarray:
    arr = tbl.column(col)
    if not (pa.types.is_floating(arr.type) or pa.types.is_integer(arr.type)):
        raise InputError(f"expected a number, got {arr.type}", file=where, field=col)
    out = arr.cast(pa.float64()).to_numpy(zero_copy_only=False).astype(np.float64)
    if required:
        bad = np.flatnonzero(~np.isfinite(out))
        if bad.size:
            raise InputError(f"missing or non-finite value {out[bad[0]]}", file=where,
                             row=int(bad[0]), field=col)
    return out


def _str_col(tbl: pa.Table, col: str, where: str, nullable: bool = False) -> np.ndarray:
    arr = tbl.column(col)
    if pa.types.is_dictionary(arr.type):
        arr = arr.cast(arr.type.value_type)
    if arr.null_count and not nullable:
        raise InputError("null value", file=where, row=pc.index(pc.is_null(arr), True).as_py(),
                         field=col)
    vals = arr.to_pylist()
    return np.array([None if v is None else str(v) for v in vals], dtype=object)

