"""Argoverse 2 sensor-dataset logs, read from their on-disk layout with pyarrow's feather reader
(no ``av2`` package).

Layout (any of the three levels may be given as the root)::

    <dataset root>/<split>/<log_id>/city_SE3_egovehicle.feather
                                   /annotations.feather   (or annotations_with_ego.feather)
                                   /calibration/ map/ sensors/   (not read)

One log = one clip; clip id = log id (the folder name). Conversion to the canonical clip
(docs/adapters.md#0-the-canonical-dataset, docs/protocol.md#4-recorded-traffic), documented in
docs/adapters.md#4-argoverse-2-data_adaptersav2:

- the egomotion (``city_SE3_egovehicle.feather``) and the annotations: the clock, the ego
  pose, the boxes lifted to the city frame and the label coverage
  (:mod:`data_adapters.av2_feather`).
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

from data_adapters import _rigid
from data_adapters.av2_feather import read_annotations, read_egomotion
from data_adapters.av2_map import find_map_file, read_av2_map
from data_adapters.canonical import Clip, EgoPoses, VehicleGeometry
from data_adapters.canonical.map_geometry import check_map_frame
from data_adapters.errors import InputError
from data_adapters.hashing import update_with_file
from data_adapters.vehicle_option import parse_vehicle_option

SOURCE = "av2"
EGO_FILE = "city_SE3_egovehicle.feather"
ANNOTATION_FILES = ("annotations.feather", "annotations_with_ego.feather")  # first one wins
LOG_MARKERS = (EGO_FILE, *ANNOTATION_FILES, "calibration", "sensors", "map")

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
