"""The canonical clip form: the table schemas and the in-memory types
(docs/adapters.md#0-the-canonical-dataset).

Units: metres, radians, m/s; time stamps are int64 microseconds on the clip clock (may be
negative). Poses and boxes are in the clip's world frame: ego poses are the rear-axle point, boxes
are centred on the box centre.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyarrow as pa

from data_adapters.errors import InputError

SCHEMA_VERSION = "1"
SCHEMA_VERSION_KEY = b"navsim_lite.schema_version"
TABLES = ("clips", "vehicle", "ego_poses", "obstacles")

# (name, arrow type) — required then optional, per table.
_STR = pa.string()
_I64 = pa.int64()
_F64 = pa.float64()
REQUIRED: dict[str, list[tuple[str, pa.DataType]]] = {
    "clips": [("clip_id", _STR), ("source", _STR)],
    "vehicle": [
        ("clip_id", _STR),
        ("length", _F64),
        ("width", _F64),
        ("wheelbase", _F64),
        ("rear_axle_to_bbox_center", _F64),
    ],
    "ego_poses": [("clip_id", _STR), ("t_us", _I64), ("x", _F64), ("y", _F64), ("yaw", _F64)],
    "obstacles": [
        ("clip_id", _STR),
        ("t_us", _I64),
        ("track_id", _STR),
        ("label_class", _STR),
        ("x", _F64),
        ("y", _F64),
        ("yaw", _F64),
        ("length", _F64),
        ("width", _F64),
    ],
}
OPTIONAL: dict[str, list[tuple[str, pa.DataType]]] = {
    "clips": [("label_t_min_us", _I64), ("label_t_max_us", _I64), ("map_id", _STR)],
    "vehicle": [("height", _F64)],
    "ego_poses": [("z", _F64), ("vx", _F64), ("vy", _F64), ("speed", _F64)],
    "obstacles": [("z", _F64), ("height", _F64), ("vx", _F64), ("vy", _F64), ("source", _STR)],
}
# A recorded ego `speed` is a magnitude (m/s): outside [-EGO_SPEED_NOISE_MPS, MAX_EGO_SPEED_MPS]
# it is bad input (sensor noise around standstill may dip just below 0).
MAX_EGO_SPEED_MPS = 150.0
EGO_SPEED_NOISE_MPS = 0.1


@dataclass(frozen=True)
class VehicleGeometry:
    """Ego vehicle geometry in metres. ``rear_axle_to_bbox_center`` is ℓr, the forward offset of
    the bounding-box centre (which stands in for the centre of gravity) from the rear axle."""

    length: float
    width: float
    wheelbase: float
    rear_axle_to_bbox_center: float
    height: float | None = None


@dataclass
class EgoPoses:
    """Recorded ego rear-axle poses, world frame. Optional columns are ``None`` when absent from
    the table; a null value inside a present column is NaN."""

    t_us: np.ndarray  # int64, strictly increasing
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    z: np.ndarray | None = None
    vx: np.ndarray | None = None  # world frame, m/s
    vy: np.ndarray | None = None
    speed: np.ndarray | None = None  # m/s

    def __len__(self) -> int:
        return int(self.t_us.shape[0])


@dataclass
class Obstacles:
    """Recorded obstacle boxes, world frame, one row per (track, observation time)."""

    t_us: np.ndarray  # int64
    track_id: np.ndarray  # object array of str (a reader may give ``CodedStrings``)
    label_class: np.ndarray  # object array of str (likewise)
    x: np.ndarray  # box centre
    y: np.ndarray
    yaw: np.ndarray
    length: np.ndarray  # along the box heading
    width: np.ndarray
    z: np.ndarray | None = None
    height: np.ndarray | None = None
    vx: np.ndarray | None = None  # recorded world-frame velocity, m/s (NaN where null)
    vy: np.ndarray | None = None
    source: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    @staticmethod
    def empty() -> Obstacles:
        f = np.zeros(0, dtype=np.float64)
        s = np.zeros(0, dtype=object)
        return Obstacles(np.zeros(0, dtype=np.int64), s, s.copy(), f, f.copy(), f.copy(),
                         f.copy(), f.copy())


@dataclass(frozen=True)
class MapArea:
    """One drivable-area polygon of a map, in the clip's world frame (metres): ``outer`` (k, 2),
    k ≥ 3 vertices in order, the first not repeated at the end; ``holes``: inner rings alike.
    The polygon is a closed set: its boundary (outer ring and hole rings) belongs to it."""

    element_id: str
    outer: np.ndarray
    holes: tuple[np.ndarray, ...] = ()


@dataclass(frozen=True)
class MapLane:
    """One lane segment, world frame (metres): ``centerline``, ``left`` and ``right`` boundaries,
    each (k, 2) in travel order (the centreline's point order is the direction of travel). Its
    polygon is ``left`` followed by ``right`` reversed (a closed set)."""

    element_id: str
    centerline: np.ndarray
    left: np.ndarray
    right: np.ndarray
    is_intersection: bool = False

    def polygon(self) -> np.ndarray:
        """The lane's polygon ring (k, 2): the left boundary, then the right one reversed."""
        return np.concatenate([self.left, self.right[::-1]])


@dataclass(frozen=True)
class ClipMap:
    """A clip's map (docs/protocol.md, map terms): drivable areas and lane segments in the
    clip's world frame. Many clips may share one (``map_id``); ``file`` names where it was read
    from, for messages."""

    map_id: str
    areas: tuple[MapArea, ...] = ()
    lanes: tuple[MapLane, ...] = ()
    file: str | None = None

    @property
    def is_empty(self) -> bool:
        return not self.areas and not self.lanes


@dataclass
class Clip:
    """One logged clip in canonical form.

    ``label_t_min_us``/``label_t_max_us`` bound the obstacle-label coverage; both ``None`` means the
    clip has no obstacle labels at all ("unknown traffic", never "empty road"). ``vehicle`` is
    ``None`` when the clip has no vehicle metadata. ``attrs`` holds extra ``clips`` columns
    (e.g. a scenario tag) for slicing reports.
    """

    clip_id: str
    source: str
    ego: EgoPoses
    obstacles: Obstacles
    vehicle: VehicleGeometry | None
    label_t_min_us: int | None = None
    label_t_max_us: int | None = None
    attrs: dict[str, Any] = field(default_factory=dict)
    vehicle_issue: str | None = None  # why ``vehicle`` is None although a row exists
    map: ClipMap | None = None  # None: the clip has no map (map terms unavailable)

    @property
    def has_labels(self) -> bool:
        return self.label_t_min_us is not None and self.label_t_max_us is not None


VEHICLE_FIELDS = ("length", "width", "wheelbase", "rear_axle_to_bbox_center")


def vehicle_from_row(d: dict, file: str, row: int | None
                     ) -> tuple[VehicleGeometry | None, str | None]:
    """Vehicle geometry from one metadata row (any source).

    A required field that is null or NaN means the clip has no usable vehicle metadata: the
    result is ``(None, reason)`` and the scorer skips the clip with that reason (docs/protocol.md#3-rollout-kinematic-bicycle-pure-pursuit-pid).
    A present but impossible value (infinite, or a non-positive length, width or wheelbase) is
    bad input: :class:`InputError` naming the file, row and field."""
    missing = [k for k in VEHICLE_FIELDS
               if d.get(k) is None or (isinstance(d[k], float) and np.isnan(d[k]))]
    if missing:
        return None, f"{', '.join(missing)} missing"
    for key in VEHICLE_FIELDS:
        v = float(d[key])
        positive = key != "rear_axle_to_bbox_center"
        if not np.isfinite(v) or (positive and v <= 0):
            what = "a positive finite number" if positive else "finite"
            raise InputError(f"vehicle {key} must be {what}, got {v}", file=file, row=row,
                             field=key)
    h = d.get("height")
    return VehicleGeometry(float(d["length"]), float(d["width"]), float(d["wheelbase"]),
                           float(d["rear_axle_to_bbox_center"]),
                           None if h is None or not np.isfinite(h) else float(h)), None


def track_codes(track_id: np.ndarray) -> np.ndarray:
    """Integer codes of track ids that sort like the ids themselves (int64, one per row)."""
    enc = pa.array(track_id, type=pa.string()).dictionary_encode()
    names = np.array(enc.dictionary.to_pylist(), dtype=object)
    rank = np.empty(len(names), dtype=np.int64)
    rank[np.argsort(names.astype(str), kind="stable")] = np.arange(len(names))
    return rank[enc.indices.to_numpy(zero_copy_only=False)]


class CodedStrings:
    """A string column of ``Obstacles`` (``track_id``, ``label_class``) as a canonical reader
    holds it: sorted distinct strings ``names`` and an int64 code per row (``names[codes]``
    are the values; the codes sort like the strings). Given to ``Obstacles`` in place of the
    object array, it becomes that array on first access (a Python reference per row costs
    ~15 ns to make and again to free: the fast engine only needs the codes)."""

    __slots__ = ("names", "codes")

    def __init__(self, names: np.ndarray, codes: np.ndarray) -> None:
        self.names, self.codes = names, codes

    def __len__(self) -> int:
        return int(self.codes.shape[0])

    def values(self) -> np.ndarray:
        return self.names.take(self.codes)


class _StringField:
    """``Obstacles.track_id`` / ``.label_class``: always an object array of str when read. A
    :class:`CodedStrings` given instead (kept in the instance dict under the field's own name)
    is made into that array on first access."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        v = obj.__dict__[self.name]
        if type(v) is CodedStrings:
            v = obj.__dict__[self.name] = v.values()
        return v

    def __set__(self, obj, value) -> None:
        obj.__dict__[self.name] = value


Obstacles.track_id = _StringField("track_id")  # after @dataclass: its __init__ assigns them
Obstacles.label_class = _StringField("label_class")


def string_codes(obstacles: Obstacles, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(sorted names, int64 code of each row in them) of ``obstacles.track_id`` or
    ``.label_class``: ``names[codes]`` are the row values and the codes sort like the strings
    (``track_codes``). The reader's codes while the field is still the :class:`CodedStrings`
    it built (its ``names`` are shared by the clips read together, so they may hold values of
    other clips: then some codes have no row here), else computed (then the names are
    exactly the distinct values)."""
    v = obstacles.__dict__.get(name)
    if type(v) is CodedStrings:
        return v.names, v.codes
    return _sorted_codes(getattr(obstacles, name))


def _sorted_codes(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sorted distinct strings, code of each value in them), by one dictionary encoding."""
    enc = pa.array(values, type=pa.string()).dictionary_encode()
    return _ranked(enc)


def _ranked(enc: pa.DictionaryArray) -> tuple[np.ndarray, np.ndarray]:
    names = np.array(enc.dictionary.to_pylist(), dtype=object)
    order = np.argsort(names.astype(str), kind="stable")
    rank = np.empty(len(names), dtype=np.int64)
    rank[order] = np.arange(len(names))
    return names[order], rank[enc.indices.to_numpy(zero_copy_only=False)]

