"""MCAP driving logs ↔ canonical clips (one MCAP file per clip).

Layout (topics and frame names are configurable through :class:`McapLayout`; defaults shown):

- ``/ego/pose``: ``foxglove.PoseInFrame`` in ``world`` (rear-axle pose), or
  ``foxglove.FrameTransform`` ``world → rig``. When the pose topic is absent the reader falls back
  to ``/tf`` (``foxglove.FrameTransform``, parent ``world``, child ``rig``).
- ``/ego/state`` (optional): ``navsim.EgoState`` (JSON): ``t_us``, ``yaw``, world-frame ``vx``,
  ``vy``, ``speed`` (nullable). Joined to the poses on ``t_us``.
- ``/obstacles`` (optional): ``foxglove.SceneUpdate``; one entity per box (``id`` = track id,
  ``timestamp`` = box time, ``frame_id`` = ``world`` or ``rig`` — the rig frame at the box's own
  timestamp, lifted with the ego pose interpolated there), ``cubes[0]`` = centre, orientation and
  size (length, width, height); entity metadata ``label_class``, ``source``.
- Metadata records ``navsim.clip`` (``clip_id``, ``source``, ``time_offset_ns``, ``labels``,
  ``label_t_min_us``, ``label_t_max_us``, ``attrs``) and ``navsim.vehicle`` (``length``,
  ``width``, ``wheelbase``, ``rear_axle_to_bbox_center``, ``height``; ``available=false`` for a
  clip without vehicle metadata).

Time: MCAP times are unsigned ns, the clip clock is signed µs, so every stored time is
``t_us·1000 + time_offset_ns`` with the offset in ``navsim.clip``. Payload time stamps are used
(not ``log_time``) and rounded to the nearest µs.

Encodings: JSON (with jsonschema) needs only the ``mcap`` package; protobuf (the foxglove
schemas) needs ``mcap-protobuf-support`` for reading and also ``foxglove-schemas-protobuf`` for
writing. Any other encoding on a topic we read is reported per channel.

The reader scans the file once, record by record, so unindexed files (no summary) and messages
out of log-time order are both fine; a file that ends before its footer is reported as truncated.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from . import _rigid
from .canonical import Clip, EgoPoses, Obstacles, VehicleGeometry
from .errors import InputError

CLIP_RECORD = "navsim.clip"
VEHICLE_RECORD = "navsim.vehicle"
EGO_STATE_SCHEMA = "navsim.EgoState"
POSE_SCHEMA = "foxglove.PoseInFrame"
TF_SCHEMA = "foxglove.FrameTransform"
SCENE_SCHEMA = "foxglove.SceneUpdate"
DEFAULT_TIME_OFFSET_NS = 3600 * 10**9
_YAW_TOL = 1e-6  # rad; an explicit yaw must agree with the quaternion's yaw
_VEHICLE_KEYS = ("length", "width", "wheelbase", "rear_axle_to_bbox_center")


@dataclass(frozen=True)
class McapLayout:
    """Topic and frame names. Defaults are those written by :func:`write_clip`."""

    pose_topic: str = "/ego/pose"
    state_topic: str = "/ego/state"
    tf_topic: str = "/tf"
    obstacles_topic: str = "/obstacles"
    world_frame: str = "world"
    rig_frame: str = "rig"

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> McapLayout:
        names = {f.name for f in fields(cls)}
        return cls(**{k: options.pop(k) for k in list(options) if k in names})


# --------------------------------------------------------------------------------------------
# JSON schemas (subset of the foxglove schemas; enough for Foxglove to recognise the messages)

_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
JSON_SCHEMAS: dict[str, dict] = {
    POSE_SCHEMA: {"title": POSE_SCHEMA, "type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE}},
    TF_SCHEMA: {"title": TF_SCHEMA, "type": "object", "properties": {
        "timestamp": _TIME, "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT}},
    SCENE_SCHEMA: {"title": SCENE_SCHEMA, "type": "object", "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": _TIME, "frame_locked": {"type": "boolean"},
            "metadata": {"type": "array", "items": {"type": "object", "properties": {
                "key": {"type": "string"}, "value": {"type": "string"}}}},
            "cubes": {"type": "array", "items": {"type": "object", "properties": {
                "pose": _POSE, "size": _VEC3, "color": {"type": "object"}}}}}}}}},
    EGO_STATE_SCHEMA: {"title": EGO_STATE_SCHEMA, "type": "object", "properties": {
        "timestamp": _TIME,
        "t_us": {"type": "integer", "description": "clip clock, µs (may be negative)"},
        "yaw": {"type": "number", "description": "rad, world frame"},
        "vx": {"type": ["number", "null"], "description": "m/s, world frame"},
        "vy": {"type": ["number", "null"], "description": "m/s, world frame"},
        "speed": {"type": ["number", "null"], "description": "m/s"},
        "pose_z_valid": {"type": "boolean",
                         "description": "false: the pose's z is a placeholder"}},
        "required": ["t_us"]},
}


def protobuf_available() -> tuple[bool, bool]:
    """(can read protobuf, can write protobuf)."""
    try:
        import mcap_protobuf.decoder  # noqa: F401
    except ImportError:
        return False, False
    try:
        import foxglove_schemas_protobuf  # noqa: F401
    except ImportError:
        return True, False
    return True, True


# --------------------------------------------------------------------------------------------
# Reading


def _get(o: Any, key: str, default: Any = None) -> Any:
    if isinstance(o, dict):
        return o.get(key, default)
    return getattr(o, key, default)


def _time_ns(o: Any) -> int:
    """A foxglove time (JSON ``{sec, nsec}`` or ``google.protobuf.Timestamp``) in ns."""
    if o is None:
        return 0
    if isinstance(o, dict):
        return int(o.get("sec", 0)) * 10**9 + int(o.get("nsec", 0))
    return int(o.seconds) * 10**9 + int(o.nanos)


def _xyz(o: Any) -> tuple[float, float, float]:
    return (float(_get(o, "x", 0.0) or 0.0), float(_get(o, "y", 0.0) or 0.0),
            float(_get(o, "z", 0.0) or 0.0))


def _xyzw(o: Any) -> tuple[float, float, float, float]:
    if o is None:
        return (0.0, 0.0, 0.0, 1.0)
    w = _get(o, "w", None)
    x, y, z = _xyz(o)
    if isinstance(o, dict) and w is None:
        w = 1.0  # foxglove's default orientation is the identity
    return (x, y, z, float(w))


def _ns_to_us(ns: int, off: int) -> int:
    d = int(ns) - off
    return (d + 500) // 1000


class _Decoders:
    """Per-channel decoders; unsupported encodings are collected, one message per channel."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._pb_factory = None
        self.errors: list[str] = []
        self._cache: dict[int, Any] = {}

    def get(self, channel, schema) -> Any:
        if channel.id in self._cache:
            return self._cache[channel.id]
        enc = channel.message_encoding
        dec = None
        if enc == "json":
            dec = json.loads
        elif enc == "protobuf":
            try:
                from mcap_protobuf.decoder import DecoderFactory
            except ImportError:
                self.errors.append(
                    f"channel {channel.id} '{channel.topic}': message encoding 'protobuf' needs "
                    f"the package mcap-protobuf-support (pip install mcap-protobuf-support)")
            else:
                if self._pb_factory is None:
                    self._pb_factory = DecoderFactory()
                try:
                    dec = self._pb_factory.decoder_for(enc, schema)
                    if dec is None:
                        self.errors.append(f"channel {channel.id} '{channel.topic}': protobuf "
                                           f"messages without a protobuf schema")
                except Exception as exc:  # noqa: BLE001 - bad descriptor data
                    self.errors.append(f"channel {channel.id} '{channel.topic}': cannot build "
                                       f"the protobuf decoder ({exc})")
                    dec = None
        else:
            self.errors.append(
                f"channel {channel.id} '{channel.topic}': unsupported message encoding "
                f"'{enc}' (supported: json, protobuf)")
        self._cache[channel.id] = dec
        return dec


@dataclass
class _Scan:
    schemas: dict[int, Any]
    channels: dict[int, Any]
    metadata: dict[str, dict[str, str]]
    messages: dict[str, list[tuple[int, Any]]]  # topic → [(log_time, decoded)]
    truncated: str | None


def _scan(path: str, topics: set[str], allow_truncated: bool) -> _Scan:
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import CRCValidationError, StreamReader

    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    metadata: dict[str, dict[str, str]] = {}
    messages: dict[str, list[tuple[int, Any]]] = {t: [] for t in topics}
    decoders = _Decoders(path)
    bad_decode: dict[int, str] = {}
    truncated = None
    seen_footer = False
    try:
        with open(path, "rb") as fh:
            for rec in StreamReader(fh, validate_crcs=True).records:
                if isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        raise InputError(f"message on unknown channel id {rec.channel_id}",
                                         file=path)
                    if ch.topic not in topics:
                        continue
                    dec = decoders.get(ch, schemas.get(ch.schema_id))
                    if dec is None:
                        continue
                    try:
                        messages[ch.topic].append((rec.log_time, dec(rec.data)))
                    except Exception as exc:  # noqa: BLE001 - any decoder failure
                        bad_decode.setdefault(ch.id, f"channel {ch.id} '{ch.topic}': cannot "
                                                     f"decode a message ({exc})")
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Metadata):
                    metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Footer):
                    seen_footer = True
    except FileNotFoundError as exc:
        raise InputError("MCAP file does not exist", file=path) from exc
    except (McapError, CRCValidationError, struct.error, EOFError, ValueError,
            UnicodeDecodeError) as exc:
        if isinstance(exc, InputError):
            raise
        truncated = f"{type(exc).__name__}: {exc}".rstrip(": ")
    if truncated is None and not seen_footer:
        truncated = "no footer record"
    if truncated is not None and not allow_truncated:
        raise InputError(f"truncated or corrupt MCAP file ({truncated}); the reader option "
                         f"allow_truncated=true keeps the messages before the damage",
                         file=path)
    errors = decoders.errors + list(bad_decode.values())
    if errors:
        raise InputError("cannot decode: " + "; ".join(errors), file=path)
    return _Scan(schemas, channels, metadata, messages, truncated)


def _topic_schemas(scan: _Scan, topic: str) -> list[str]:
    out = []
    for ch in scan.channels.values():
        if ch.topic == topic:
            sc = scan.schemas.get(ch.schema_id)
            out.append("" if sc is None else sc.name)
    return out


def _check_schema(path: str, scan: _Scan, topic: str, allowed: tuple[str, ...]) -> str | None:
    """The schema name of ``topic`` (None when the topic is absent); InputError if unexpected."""
    names = _topic_schemas(scan, topic)
    if not names:
        return None
    for name in names:
        if name not in allowed:
            raise InputError(f"topic '{topic}' has schema '{name or '(none)'}', expected "
                             f"{' or '.join(repr(a) for a in allowed)}", file=path)
    if len(set(names)) > 1:
        raise InputError(f"topic '{topic}' mixes schemas {sorted(set(names))}", file=path)
    return names[0]


def _parse_int(path: str, rec: dict[str, str], key: str) -> int:
    try:
        return int(rec[key])
    except KeyError as exc:
        raise InputError(f"metadata record '{CLIP_RECORD}' lacks '{key}'", file=path,
                         field=f"{CLIP_RECORD}.{key}") from exc
    except ValueError as exc:
        raise InputError(f"'{rec[key]}' is not an integer", file=path,
                         field=f"{CLIP_RECORD}.{key}") from exc


def _parse_vehicle(path: str, rec: dict[str, str]) -> VehicleGeometry | None:
    if rec.get("available", "true").lower() == "false":
        return None
    vals: dict[str, float | None] = {}
    for key in (*_VEHICLE_KEYS, "height"):
        raw = rec.get(key)
        if raw is None or raw == "":
            if key == "height":
                vals[key] = None
                continue
            raise InputError(f"metadata record '{VEHICLE_RECORD}' lacks '{key}'", file=path,
                             field=f"{VEHICLE_RECORD}.{key}")
        try:
            v = float(raw)
        except ValueError as exc:
            raise InputError(f"'{raw}' is not a number", file=path,
                             field=f"{VEHICLE_RECORD}.{key}") from exc
        ok = math.isfinite(v) and (v > 0 or key == "rear_axle_to_bbox_center")
        if not ok:
            what = "finite" if key == "rear_axle_to_bbox_center" else "positive finite"
            raise InputError(f"vehicle {key} must be a {what} number, got {raw}", file=path,
                             field=f"{VEHICLE_RECORD}.{key}")
        vals[key] = v
    return VehicleGeometry(vals["length"], vals["width"], vals["wheelbase"],
                           vals["rear_axle_to_bbox_center"], vals["height"])


def read_clip(path: str | os.PathLike, *, layout: McapLayout | None = None,
              vehicle: VehicleGeometry | dict | None = None, clip_defaults: dict | None = None,
              allow_truncated: bool = False) -> Clip:
    """Read one MCAP file as a canonical :class:`Clip`.

    ``vehicle`` and ``clip_defaults`` (``clip_id``, ``source``, ``time_offset_ns``) stand in for
    the ``navsim.vehicle`` / ``navsim.clip`` records of files that lack them; without them a
    missing record is an :class:`InputError`. ``allow_truncated`` keeps the messages read
    before a truncation instead of failing."""
    path = str(path)
    lay = layout or McapLayout()
    topics = {lay.pose_topic, lay.state_topic, lay.tf_topic, lay.obstacles_topic}
    scan = _scan(path, topics, allow_truncated)

    # metadata records
    if CLIP_RECORD in scan.metadata:
        crec = scan.metadata[CLIP_RECORD]
    elif clip_defaults is not None:
        crec = {"clip_id": Path(path).stem, "time_offset_ns": "0"}
        crec.update({k: str(v) for k, v in clip_defaults.items()})
    else:
        raise InputError(f"missing metadata record '{CLIP_RECORD}' (clip id and time offset)",
                         file=path)
    if VEHICLE_RECORD in scan.metadata:
        veh = _parse_vehicle(path, scan.metadata[VEHICLE_RECORD])
    elif vehicle is not None:
        veh = vehicle if isinstance(vehicle, VehicleGeometry) else _parse_vehicle(
            f"{path} (vehicle option)", {k: str(v) for k, v in dict(vehicle).items()})
    else:
        raise InputError(f"missing metadata record '{VEHICLE_RECORD}' (ego length, width, "
                         f"wheelbase, rear_axle_to_bbox_center)", file=path)
    clip_id = crec.get("clip_id") or ""
    if not clip_id:
        raise InputError(f"metadata record '{CLIP_RECORD}' has an empty clip_id", file=path,
                         field=f"{CLIP_RECORD}.clip_id")
    off = _parse_int(path, crec, "time_offset_ns")
    attrs: dict[str, Any] = {}
    if crec.get("attrs"):
        try:
            attrs = json.loads(crec["attrs"])
        except ValueError as exc:
            raise InputError("attrs is not a JSON object", file=path,
                             field=f"{CLIP_RECORD}.attrs") from exc

    ego, track = _read_ego(path, scan, lay, off)
    obstacles, msg_span = _read_obstacles(path, scan, lay, off, track)

    labels = crec.get("labels")
    if labels == "absent":
        lo = hi = None
    elif labels == "present":
        lo = _parse_int(path, crec, "label_t_min_us")
        hi = _parse_int(path, crec, "label_t_max_us")
        if hi < lo:
            raise InputError("label_t_max_us < label_t_min_us", file=path,
                             field=f"{CLIP_RECORD}.label_t_max_us")
    elif labels is None:
        lo, hi = msg_span if msg_span is not None else (None, None)
    else:
        raise InputError(f"labels must be 'present' or 'absent', got '{labels}'", file=path,
                         field=f"{CLIP_RECORD}.labels")
    return Clip(clip_id=clip_id, source=crec.get("source") or "mcap", ego=ego,
                obstacles=obstacles, vehicle=veh, label_t_min_us=lo, label_t_max_us=hi,
                attrs=attrs)


def _read_ego(path: str, scan: _Scan, lay: McapLayout,
              off: int) -> tuple[EgoPoses, _rigid.PoseTrack]:
    pose_schema = _check_schema(path, scan, lay.pose_topic, (POSE_SCHEMA, TF_SCHEMA))
    topic = lay.pose_topic
    if pose_schema is None:
        pose_schema = _check_schema(path, scan, lay.tf_topic, (TF_SCHEMA,))
        topic = lay.tf_topic
        if pose_schema is None:
            raise InputError(f"no ego pose: neither topic '{lay.pose_topic}' "
                             f"({POSE_SCHEMA}) nor '{lay.tf_topic}' ({TF_SCHEMA} "
                             f"{lay.world_frame}→{lay.rig_frame}) is in the file", file=path)
    rows = []
    for k, (_, m) in enumerate(scan.messages[topic]):
        if pose_schema == POSE_SCHEMA:
            if (_get(m, "frame_id", "") or "") != lay.world_frame:
                raise InputError(f"ego pose message {k} on '{topic}' is in frame "
                                 f"'{_get(m, 'frame_id', '')}', expected '{lay.world_frame}'",
                                 file=path, row=k, field="frame_id")
            pose = _get(m, "pose")
            pos, q = _xyz(_get(pose, "position")), _xyzw(_get(pose, "orientation"))
        else:
            if (_get(m, "parent_frame_id") != lay.world_frame
                    or _get(m, "child_frame_id") != lay.rig_frame):
                continue  # other transforms (sensor extrinsics...)
            pos, q = _xyz(_get(m, "translation")), _xyzw(_get(m, "rotation"))
        rows.append((_ns_to_us(_time_ns(_get(m, "timestamp")), off), *pos, *q))
    if not rows:
        raise InputError(f"no ego pose messages on '{topic}'", file=path)
    arr = np.array(rows, dtype=np.float64)
    t = np.array([r[0] for r in rows], dtype=np.int64)
    order = np.argsort(t, kind="stable")
    t, arr = t[order], arr[order]
    dup = np.flatnonzero(np.diff(t) == 0)
    if dup.size:
        same = np.all(arr[dup, 1:] == arr[dup + 1, 1:], axis=1)
        if not np.all(same):
            raise InputError(f"two different ego poses at t_us={t[dup[~same][0]]} on '{topic}'",
                             file=path, field="timestamp")
        keep = np.ones(t.size, dtype=bool)
        keep[dup + 1] = False
        t, arr = t[keep], arr[keep]
    pos, quat = arr[:, 1:4], arr[:, 4:8]
    norms = np.linalg.norm(quat, axis=1)
    if np.any(~np.isfinite(arr[:, 1:])) or np.any(norms < 1e-9):
        i = int(np.flatnonzero(~np.isfinite(arr[:, 1:]).all(axis=1) | (norms < 1e-9))[0])
        raise InputError(f"non-finite ego pose or zero quaternion at t_us={t[i]}", file=path,
                         field=topic)
    quat = quat / norms[:, None]
    yaw = _rigid.yaw_from_quat(quat)
    z = pos[:, 2].copy()
    vx = vy = speed = None

    # optional ego state, joined on t_us
    st_schema = _check_schema(path, scan, lay.state_topic, (EGO_STATE_SCHEMA,))
    if st_schema is not None and scan.messages[lay.state_topic]:
        idx = {int(tt): i for i, tt in enumerate(t)}
        vx, vy, speed = (np.full(t.size, np.nan) for _ in range(3))
        for k, (_, m) in enumerate(scan.messages[lay.state_topic]):
            tu = _get(m, "t_us")
            tu = _ns_to_us(_time_ns(_get(m, "timestamp")), off) if tu is None else int(tu)
            i = idx.get(tu)
            if i is None:
                continue  # a state without a pose at the same time carries nothing we use
            for arr_, key in ((vx, "vx"), (vy, "vy"), (speed, "speed")):
                v = _get(m, key)
                arr_[i] = np.nan if v is None else float(v)
            if _get(m, "yaw") is not None:
                yw = float(_get(m, "yaw"))
                if abs(_rigid.wrap_angle(yw - yaw[i])) > _YAW_TOL:
                    raise InputError(f"ego state yaw {yw} disagrees with the pose orientation "
                                     f"(yaw {yaw[i]}) at t_us={tu}", file=path, row=k,
                                     field="yaw")
                yaw[i] = yw
            if _get(m, "pose_z_valid") is False:
                z[i] = np.nan
        vx, vy, speed = (None if np.all(np.isnan(a)) else a for a in (vx, vy, speed))
    ego = EgoPoses(t_us=t, x=pos[:, 0].copy(), y=pos[:, 1].copy(), yaw=yaw,
                   z=None if np.all(np.isnan(z)) else z, vx=vx, vy=vy, speed=speed)
    return ego, _rigid.PoseTrack(t, pos, quat)


def _read_obstacles(path: str, scan: _Scan, lay: McapLayout, off: int,
                    track: _rigid.PoseTrack) -> tuple[Obstacles, tuple[int, int] | None]:
    topic = lay.obstacles_topic
    if _check_schema(path, scan, topic, (SCENE_SCHEMA,)) is None:
        return Obstacles.empty(), None
    msgs = scan.messages[topic]
    if not msgs:
        return Obstacles.empty(), None
    t_l, tid_l, cls_l, src_l, frame_l, c_l, q_l, size_l, yaw_l, miss_l = ([] for _ in range(10))
    span_lo, span_hi = None, None
    for k, (log_time, m) in enumerate(msgs):
        tl = _ns_to_us(log_time, off)
        for ent in _get(m, "entities", []) or []:
            cubes = _get(ent, "cubes", []) or []
            if not len(cubes):
                continue  # texts, arrows...: not a box
            eid = str(_get(ent, "id", "") or "")
            if not eid:
                raise InputError(f"scene entity without an id in message {k} on '{topic}'",
                                 file=path, row=k, field="id")
            meta = {str(_get(kv, "key")): str(_get(kv, "value"))
                    for kv in (_get(ent, "metadata", []) or [])}
            frame = _get(ent, "frame_id", "") or ""
            if frame not in (lay.world_frame, lay.rig_frame):
                raise InputError(f"box of track '{eid}' in message {k} on '{topic}' is in "
                                 f"unknown frame '{frame}' (expected '{lay.world_frame}' or "
                                 f"'{lay.rig_frame}')", file=path, row=k, field="frame_id")
            cube = cubes[0]
            pose = _get(cube, "pose")
            t_l.append(_ns_to_us(_time_ns(_get(ent, "timestamp")), off))
            tid_l.append(eid)
            cls_l.append(meta.get("label_class", "unknown"))
            src_l.append(meta.get("source"))
            frame_l.append(frame == lay.rig_frame)
            c_l.append(_xyz(_get(pose, "position")))
            q_l.append(_xyzw(_get(pose, "orientation")))
            size_l.append(_xyz(_get(cube, "size")))
            yaw_l.append(float(meta["yaw"]) if "yaw" in meta else np.nan)
            miss_l.append(meta.get("missing", ""))
        span_lo = tl if span_lo is None else min(span_lo, tl)
        span_hi = tl if span_hi is None else max(span_hi, tl)
    if not t_l:
        return Obstacles.empty(), (span_lo, span_hi)
    t = np.array(t_l, dtype=np.int64)
    c = np.array(c_l, dtype=np.float64)
    q = np.array(q_l, dtype=np.float64)
    size = np.array(size_l, dtype=np.float64)
    rig = np.array(frame_l, dtype=bool)
    norms = np.linalg.norm(q, axis=1)
    bad = ~np.isfinite(c).all(axis=1) | ~np.isfinite(q).all(axis=1) | (norms < 1e-9)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"non-finite box pose or zero quaternion (track '{tid_l[i]}', "
                         f"t_us={t[i]}) on '{topic}'", file=path, field="pose")
    q = q / norms[:, None]
    explicit_yaw = np.array(yaw_l)
    if np.any(rig):
        outside = rig & ~track.covers(t)
        if np.any(outside):
            i = int(np.flatnonzero(outside)[0])
            raise InputError(f"box of track '{tid_l[i]}' at t_us={t[i]} is in the rig frame "
                             f"but the ego poses do not cover that time", file=path,
                             field="timestamp")
        c[rig], q[rig] = _rigid.lift_to_world(track, t[rig], c[rig], q[rig])
        explicit_yaw[rig] = np.nan  # a yaw hint is only meaningful in the world frame
    yaw = _rigid.yaw_from_quat(q)
    has = np.isfinite(explicit_yaw)
    if np.any(has):
        diff = np.abs(_rigid.wrap_angle(explicit_yaw[has] - yaw[has]))
        if np.any(diff > _YAW_TOL):
            i = int(np.flatnonzero(has)[np.argmax(diff)])
            raise InputError(f"box yaw metadata {explicit_yaw[i]} disagrees with the cube "
                             f"orientation (track '{tid_l[i]}', t_us={t[i]})", file=path,
                             field="yaw")
        yaw[has] = explicit_yaw[has]
    z = c[:, 2].copy()
    height = size[:, 2].copy()
    for i, miss in enumerate(miss_l):
        if miss:
            parts = set(miss.split(","))
            if "z" in parts:
                z[i] = np.nan
            if "height" in parts:
                height[i] = np.nan
    tid = np.array(tid_l, dtype=object)
    order = np.lexsort((t, tid))
    dup = (tid[order][1:] == tid[order][:-1]) & (np.diff(t[order]) == 0)
    if np.any(dup):
        i = order[int(np.flatnonzero(dup)[0]) + 1]
        raise InputError(f"track '{tid[i]}' has two boxes at t_us={t[i]} on '{topic}'",
                         file=path, field="id")
    for key, col in (("length", 0), ("width", 1)):
        badsz = ~(size[:, col] > 0)
        if np.any(badsz):
            i = int(np.flatnonzero(badsz)[0])
            raise InputError(f"box {key} must be positive, got {size[i, col]} (track "
                             f"'{tid[i]}', t_us={t[i]})", file=path, field="size")
    src = np.array(src_l, dtype=object)
    obs = Obstacles(t_us=t, track_id=tid, label_class=np.array(cls_l, dtype=object),
                    x=c[:, 0], y=c[:, 1], yaw=yaw, length=size[:, 0].copy(),
                    width=size[:, 1].copy(), z=None if np.all(np.isnan(z)) else z,
                    height=None if np.all(np.isnan(height)) else height,
                    source=None if all(s is None for s in src_l) else src)
    return obs, (min(span_lo, int(t.min())), max(span_hi, int(t.max())))


class McapDataset:
    """A folder of MCAP files (one clip each; ``*.mcap`` found recursively) or a single file,
    with the reading interface of :class:`~data_adapters.canonical.CanonicalDataset`.

    Options: the :class:`McapLayout` fields (``pose_topic``, ``state_topic``, ``tf_topic``,
    ``obstacles_topic``, ``world_frame``, ``rig_frame``) and those of :func:`read_clip`
    (``vehicle``, ``clip_defaults``, ``allow_truncated``)."""

    def __init__(self, path: str | os.PathLike, **options: Any) -> None:
        self.root = Path(path)
        opts = dict(options)
        self.layout = McapLayout.from_options(opts)
        self._read_opts = {k: opts.pop(k) for k in ("vehicle", "clip_defaults",
                                                     "allow_truncated") if k in opts}
        if opts:
            raise TypeError(f"unknown MCAP options: {sorted(opts)}")
        if self.root.is_file():
            files = [self.root]
        elif self.root.is_dir():
            files = sorted(self.root.rglob("*.mcap"))
            if not files:
                raise InputError("no .mcap files in this folder", file=str(self.root))
        else:
            raise InputError("MCAP path does not exist", file=str(self.root))
        self.files: dict[str, Path] = {}
        for f in files:
            cid = self._clip_id(f)
            if cid in self.files:
                raise InputError(f"clip id '{cid}' also used by {self.files[cid]}", file=str(f))
            self.files[cid] = f
        self.clip_ids: list[str] = sorted(self.files)

    def _clip_id(self, f: Path) -> str:
        """The clip id from the file's navsim.clip record (read via the summary when indexed)."""
        from mcap.reader import make_reader
        try:
            with open(f, "rb") as fh:
                for m in make_reader(fh).iter_metadata():
                    if m.name == CLIP_RECORD and m.metadata.get("clip_id"):
                        return m.metadata["clip_id"]
        except Exception as exc:  # noqa: BLE001 - corrupt files are reported when read
            if not self._read_opts.get("allow_truncated"):
                raise InputError(f"truncated or corrupt MCAP file, cannot read its metadata "
                                 f"({type(exc).__name__}: {exc})", file=str(f)) from exc
        defaults = self._read_opts.get("clip_defaults") or {}
        return str(defaults.get("clip_id", f.stem)) if defaults else f.stem

    def __len__(self) -> int:
        return len(self.clip_ids)

    def read_clip(self, clip_id: str) -> Clip:
        if clip_id not in self.files:
            raise InputError(f"unknown clip '{clip_id}'", file=str(self.root), field="clip_id")
        return read_clip(self.files[clip_id], layout=self.layout, **self._read_opts)

    def iter_clips(self, clip_ids: Iterable[str] | None = None) -> Iterator[Clip]:
        wanted = None if clip_ids is None else set(clip_ids)
        for cid in self.clip_ids:
            if wanted is None or cid in wanted:
                clip = self.read_clip(cid)
                if clip.clip_id != cid:
                    raise InputError(f"clip id '{clip.clip_id}' differs from the indexed "
                                     f"'{cid}'", file=str(self.files[cid]))
                yield clip

    def fingerprint(self) -> str:
        """sha256 over each file's relative path and content, and the reading options."""
        h = hashlib.sha256()
        h.update(repr(self.layout).encode())
        h.update(repr(sorted((k, repr(v)) for k, v in self._read_opts.items())).encode())
        base = self.root if self.root.is_dir() else self.root.parent
        for cid in self.clip_ids:
            f = self.files[cid]
            h.update(str(f.relative_to(base)).encode())
            with open(f, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
        return h.hexdigest()


# --------------------------------------------------------------------------------------------
# Writing


def _ts_json(ns: int) -> dict[str, int]:
    return {"sec": ns // 10**9, "nsec": ns % 10**9}


def _fnum(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def default_time_offset_ns(clip: Clip) -> int:
    """1 h, or more (whole hours) if the clip clock starts earlier than −1 h."""
    t_min = [int(clip.ego.t_us.min())] if len(clip.ego) else []
    if len(clip.obstacles):
        t_min.append(int(clip.obstacles.t_us.min()))
    lo_ns = min(t_min, default=0) * 1000
    off = DEFAULT_TIME_OFFSET_NS
    if lo_ns + off < 0:
        off = (-lo_ns // DEFAULT_TIME_OFFSET_NS + 1) * DEFAULT_TIME_OFFSET_NS
    return off


def write_clip(clip: Clip, path: str | os.PathLike, *, encoding: str = "json",
               box_frame: str = "world", layout: McapLayout | None = None,
               time_offset_ns: int | None = None, write_tf: bool = True,
               obstacle_batch_us: int = 100_000, box_lifetime_s: float = 0.2,
               compression: str = "zstd") -> Path:
    """Write one canonical clip as an MCAP file readable by :func:`read_clip` and viewable in
    Foxglove.

    ``encoding``: ``json`` or ``protobuf`` for the foxglove messages (``/ego/state`` is always
    JSON). ``box_frame``: ``world`` (lossless) or ``rig`` (each box in the rig frame at its own
    time, as PAI stores them). Boxes are packed into one SceneUpdate per ``obstacle_batch_us``
    window. ``compression``: ``zstd``, ``lz4`` or ``none``."""
    from mcap.writer import CompressionType, Writer

    lay = layout or McapLayout()
    if encoding not in ("json", "protobuf"):
        raise ValueError(f"encoding must be 'json' or 'protobuf', got {encoding!r}")
    if box_frame not in ("world", "rig"):
        raise ValueError(f"box_frame must be 'world' or 'rig', got {box_frame!r}")
    if len(clip.ego) == 0:
        raise ValueError(f"clip '{clip.clip_id}' has no ego poses")
    off = default_time_offset_ns(clip) if time_offset_ns is None else int(time_offset_ns)
    if int(clip.ego.t_us.min()) * 1000 + off < 0 or (
            len(clip.obstacles) and int(clip.obstacles.t_us.min()) * 1000 + off < 0):
        raise ValueError("time_offset_ns too small: MCAP times must be non-negative")
    pb = None
    if encoding == "protobuf":
        if not protobuf_available()[1]:
            raise ImportError("protobuf MCAP writing needs mcap-protobuf-support and "
                              "foxglove-schemas-protobuf")
        pb = _ProtobufBuilder()

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE}[compression]
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        w = Writer(fh, compression=comp)
        w.start(profile="", library="navsim-lite")

        def channel(topic: str, schema: str) -> int:
            if pb is not None and schema != EGO_STATE_SCHEMA:
                sid = w.register_schema(name=schema, encoding="protobuf",
                                        data=pb.descriptor(schema))
                return w.register_channel(topic=topic, message_encoding="protobuf",
                                          schema_id=sid)
            sid = w.register_schema(name=schema, encoding="jsonschema",
                                    data=json.dumps(JSON_SCHEMAS[schema]).encode())
            return w.register_channel(topic=topic, message_encoding="json", schema_id=sid)

        def enc(schema: str, msg: dict) -> bytes:
            if pb is not None and schema != EGO_STATE_SCHEMA:
                return pb.encode(schema, msg)
            return json.dumps(msg, allow_nan=False).encode()

        ch_pose = channel(lay.pose_topic, POSE_SCHEMA)
        ch_state = channel(lay.state_topic, EGO_STATE_SCHEMA)
        ch_tf = channel(lay.tf_topic, TF_SCHEMA) if write_tf else None
        ch_obs = channel(lay.obstacles_topic, SCENE_SCHEMA) if len(clip.obstacles) else None
        w.add_metadata(CLIP_RECORD, _clip_record(clip, off))
        w.add_metadata(VEHICLE_RECORD, _vehicle_record(clip.vehicle))

        out: list[tuple[int, int, int, bytes]] = []  # (log_time, order, channel, data)
        e = clip.ego
        quat = _rigid.quat_from_yaw(e.yaw)
        for i in range(len(e)):
            ns = int(e.t_us[i]) * 1000 + off
            z = float(e.z[i]) if e.z is not None and np.isfinite(e.z[i]) else 0.0
            pos = {"x": float(e.x[i]), "y": float(e.y[i]), "z": z}
            ori = dict(zip("xyzw", (float(v) for v in quat[i])))
            out.append((ns, 0, ch_pose, enc(POSE_SCHEMA, {
                "timestamp": _ts_json(ns), "frame_id": lay.world_frame,
                "pose": {"position": pos, "orientation": ori}})))
            state = {"timestamp": _ts_json(ns), "t_us": int(e.t_us[i]), "yaw": float(e.yaw[i])}
            for key in ("vx", "vy", "speed"):
                a = getattr(e, key)
                state[key] = None if a is None else _fnum(a[i])
            state["pose_z_valid"] = bool(e.z is not None and np.isfinite(e.z[i]))
            out.append((ns, 1, ch_state, enc(EGO_STATE_SCHEMA, state)))
            if ch_tf is not None:
                out.append((ns, 2, ch_tf, enc(TF_SCHEMA, {
                    "timestamp": _ts_json(ns), "parent_frame_id": lay.world_frame,
                    "child_frame_id": lay.rig_frame, "translation": pos, "rotation": ori})))
        if ch_obs is not None:
            for ns, msg in _scene_updates(clip, off, lay, box_frame, obstacle_batch_us,
                                          box_lifetime_s):
                out.append((ns, 3, ch_obs, enc(SCENE_SCHEMA, msg)))
        out.sort(key=lambda r: (r[0], r[1]))
        for ns, _, ch, data in out:
            w.add_message(ch, log_time=ns, publish_time=ns, data=data)
        w.finish()
    os.replace(tmp, path)
    return path


def _clip_record(clip: Clip, off: int) -> dict[str, str]:
    rec = {"clip_id": clip.clip_id, "source": clip.source, "schema_version": "1",
           "time_offset_ns": str(off),
           "frames": "world=clip world frame (z up); rig=rear axle, x forward, y left, z up",
           "labels": "present" if clip.has_labels else "absent"}
    if clip.has_labels:
        rec["label_t_min_us"] = str(int(clip.label_t_min_us))
        rec["label_t_max_us"] = str(int(clip.label_t_max_us))
    if clip.attrs:
        rec["attrs"] = json.dumps(clip.attrs)
    return rec


def _vehicle_record(v: VehicleGeometry | None) -> dict[str, str]:
    if v is None:
        return {"available": "false"}
    rec = {k: repr(float(getattr(v, k))) for k in _VEHICLE_KEYS}
    if v.height is not None:
        rec["height"] = repr(float(v.height))
    return rec


def _scene_updates(clip: Clip, off: int, lay: McapLayout, box_frame: str, batch_us: int,
                   lifetime_s: float) -> Iterator[tuple[int, dict]]:
    o = clip.obstacles
    n = len(o)
    z = o.z if o.z is not None else np.full(n, np.nan)
    h = o.height if o.height is not None else np.full(n, np.nan)
    c = np.stack([o.x, o.y, np.where(np.isfinite(z), z, 0.0)], axis=1)
    q = _rigid.quat_from_yaw(o.yaw)
    if box_frame == "rig":
        e = clip.ego
        ez = e.z if e.z is not None else np.zeros(len(e))
        track = _rigid.PoseTrack(e.t_us, np.stack([e.x, e.y, np.nan_to_num(ez)], axis=1),
                                 _rigid.quat_from_yaw(e.yaw))
        outside = ~track.covers(o.t_us)
        if np.any(outside):
            raise ValueError(f"clip '{clip.clip_id}': boxes outside the ego span cannot be "
                             f"written in the rig frame; use box_frame='world'")
        c, q = _rigid.world_to_rig(track, o.t_us, c, q)
    order = np.lexsort((o.track_id.astype(str), o.t_us))
    t = o.t_us[order]
    lo_t = int(t[0])
    bins = (t - lo_t) // max(int(batch_us), 1)
    life = {"sec": int(lifetime_s), "nsec": int(round((lifetime_s % 1) * 1e9))}
    start = 0
    while start < n:
        stop = start
        while stop < n and bins[stop] == bins[start]:
            stop += 1
        ents = []
        for j in order[start:stop]:
            meta = [{"key": "label_class", "value": str(o.label_class[j])}]
            if o.source is not None and o.source[j] is not None:
                meta.append({"key": "source", "value": str(o.source[j])})
            if box_frame == "world":
                meta.append({"key": "yaw", "value": repr(float(o.yaw[j]))})
            missing = [k for k, a in (("z", z), ("height", h)) if not np.isfinite(a[j])]
            if missing:
                meta.append({"key": "missing", "value": ",".join(missing)})
            ns = int(o.t_us[j]) * 1000 + off
            ents.append({
                "timestamp": _ts_json(ns),
                "frame_id": lay.world_frame if box_frame == "world" else lay.rig_frame,
                "id": str(o.track_id[j]), "lifetime": life, "frame_locked": False,
                "metadata": meta,
                "cubes": [{"pose": {"position": dict(zip("xyz", map(float, c[j]))),
                                    "orientation": dict(zip("xyzw", map(float, q[j])))},
                           "size": {"x": float(o.length[j]), "y": float(o.width[j]),
                                    "z": float(h[j]) if np.isfinite(h[j]) else 0.0},
                           "color": {"r": 1.0, "g": 0.5, "b": 0.0, "a": 0.5}}]})
        yield int(t[start]) * 1000 + off, {"deletions": [], "entities": ents}
        start = stop


class _ProtobufBuilder:
    """foxglove protobuf messages from the JSON-shaped dicts the writer builds."""

    def __init__(self) -> None:
        from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
        from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        from mcap_protobuf.schema import build_file_descriptor_set

        self._cls = {POSE_SCHEMA: PoseInFrame, TF_SCHEMA: FrameTransform,
                     SCENE_SCHEMA: SceneUpdate}
        self._fds = build_file_descriptor_set

    def descriptor(self, schema: str) -> bytes:
        return self._fds(self._cls[schema]).SerializeToString()

    def encode(self, schema: str, msg: dict) -> bytes:
        out = self._cls[schema]()
        _pb_fill(out, msg)
        return out.SerializeToString()


_PB_TIME_TYPES = ("google.protobuf.Timestamp", "google.protobuf.Duration")


def _pb_fill(pb: Any, d: dict) -> None:
    """Copy a JSON-shaped foxglove dict into a protobuf message ({sec, nsec} → Timestamp)."""
    fields_by_name = pb.DESCRIPTOR.fields_by_name
    for key, val in d.items():
        if val is None:
            continue
        if isinstance(val, dict):
            sub = getattr(pb, key)
            if fields_by_name[key].message_type.full_name in _PB_TIME_TYPES:
                sub.seconds, sub.nanos = int(val["sec"]), int(val["nsec"])
            else:
                _pb_fill(sub, val)
        elif isinstance(val, list):
            rep = getattr(pb, key)
            for item in val:
                _pb_fill(rep.add(), item)
        else:
            setattr(pb, key, val)
