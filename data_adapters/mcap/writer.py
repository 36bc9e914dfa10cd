"""Canonical clip → MCAP (the navsim layout, viewable in Foxglove), JSON or protobuf.

Layout: ``/ego/pose`` ``foxglove.PoseInFrame`` in ``world`` (rear axle), ``/ego/state``
``navsim.EgoState`` (JSON: ``t_us``, ``yaw``, world-frame ``vx``, ``vy``, ``speed``),
``/tf`` ``foxglove.FrameTransform`` world→rig, ``/obstacles`` ``foxglove.SceneUpdate`` (one
entity per box; metadata ``label_class``, ``source``, ``yaw``, ``missing``, and ``vx``/``vy``
when the clip records obstacle velocities), metadata records ``navsim.clip`` and
``navsim.vehicle``. Every time is ``t_us·1000 + time_offset_ns``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from data_adapters import _rigid
from data_adapters.canonical import SCHEMA_VERSION, Clip, VehicleGeometry
from data_adapters.mcap.conventions import McapLayout
from data_adapters.mcap.schemas import (
    CLIP_RECORD,
    EGO_STATE_SCHEMA,
    JSON_SCHEMAS,
    POSE_SCHEMA,
    SCENE_SCHEMA,
    TF_SCHEMA,
    VEHICLE_RECORD,
)

DEFAULT_TIME_OFFSET_NS = 3600 * 10**9
_VEHICLE_KEYS = ("length", "width", "wheelbase", "rear_axle_to_bbox_center")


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




def _ts_json(ns: int) -> dict[str, int]:
    return {"sec": ns // 10**9, "nsec": ns % 10**9}


def _fnum(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


_SAFE = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789.-")
_MAX_NAME = 200  # bytes of the escaped id before it is shortened (file names: ≤ 255 bytes)


def file_name_for(clip_id: str) -> str:
    """A unique, reversible file name for a clip id: letters, digits, ``.`` and ``-`` are
    kept, every other byte of the UTF-8 id (``_`` included, and a leading ``.``) becomes
    ``_XX`` (hex), so distinct ids never share a name and :func:`clip_id_from_file_name`
    inverts it. The empty id is ``_.mcap``. An escaped id longer than 200 bytes is cut to 150
    and suffixed with ``~`` + 16 hex digits of its sha256 (the real id stays in the file's
    ``navsim.clip`` record)."""
    import hashlib

    if clip_id == "":
        return "_.mcap"
    out = []
    for i, b in enumerate(clip_id.encode("utf-8")):
        ch = chr(b)
        out.append(ch if ch in _SAFE and not (i == 0 and ch == ".") else f"_{b:02X}")
    name = "".join(out)
    if len(name) > _MAX_NAME:
        name = name[:150] + "~" + hashlib.sha256(clip_id.encode("utf-8")).hexdigest()[:16]
    return name + ".mcap"


def clip_id_from_file_name(name: str) -> str | None:
    """Inverse of :func:`file_name_for` (None for a shortened name: read the file's record)."""
    stem = name[:-5] if name.endswith(".mcap") else name
    if stem == "_":
        return ""
    if "~" in stem:
        return None
    raw, i = bytearray(), 0
    while i < len(stem):
        if stem[i] == "_":
            raw.append(int(stem[i + 1:i + 3], 16))
            i += 3
        else:
            raw.append(ord(stem[i]))
            i += 1
    return raw.decode("utf-8")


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
    off, codec = _check_write_options(clip, encoding, box_frame, time_offset_ns)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE}[compression]
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        w = Writer(fh, compression=comp)
        w.start(profile="", library="navsim-lite")
        ch_pose = codec.channel(w, lay.pose_topic, POSE_SCHEMA)
        ch_state = codec.channel(w, lay.state_topic, EGO_STATE_SCHEMA)
        ch_tf = codec.channel(w, lay.tf_topic, TF_SCHEMA) if write_tf else None
        ch_obs = (codec.channel(w, lay.obstacles_topic, SCENE_SCHEMA) if len(clip.obstacles)
                  else None)
        w.add_metadata(CLIP_RECORD, _clip_record(clip, off))
        w.add_metadata(VEHICLE_RECORD, _vehicle_record(clip.vehicle))

        out = _ego_messages(clip, off, lay, codec, ch_pose, ch_state, ch_tf)
        if ch_obs is not None:
            for ns, msg in _scene_updates(clip, off, lay, box_frame, obstacle_batch_us,
                                          box_lifetime_s):
                out.append((ns, 3, ch_obs, codec.encode(SCENE_SCHEMA, msg)))
        out.sort(key=lambda r: (r[0], r[1]))
        for ns, _, ch, data in out:
            w.add_message(ch, log_time=ns, publish_time=ns, data=data)
        w.finish()
    os.replace(tmp, path)
    return path


def _check_write_options(clip: Clip, encoding: str, box_frame: str,
                         time_offset_ns: int | None) -> tuple[int, _Codec]:
    """The time offset (ns) and the message codec, once the options and the clip are checked."""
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
    return off, _Codec(pb)


class _Codec:
    """Channels and message bytes: protobuf for the foxglove schemas when ``pb`` is given,
    JSON otherwise (``navsim.EgoState`` is always JSON)."""

    def __init__(self, pb: _ProtobufBuilder | None) -> None:
        self.pb = pb

    def channel(self, w: Any, topic: str, schema: str) -> int:
        """Register ``schema`` and a channel on ``topic`` with the MCAP writer ``w``."""
        if self.pb is not None and schema != EGO_STATE_SCHEMA:
            sid = w.register_schema(name=schema, encoding="protobuf",
                                    data=self.pb.descriptor(schema))
            return w.register_channel(topic=topic, message_encoding="protobuf",
                                      schema_id=sid)
        sid = w.register_schema(name=schema, encoding="jsonschema",
                                data=json.dumps(JSON_SCHEMAS[schema]).encode())
        return w.register_channel(topic=topic, message_encoding="json", schema_id=sid)

    def encode(self, schema: str, msg: dict) -> bytes:
        if self.pb is not None and schema != EGO_STATE_SCHEMA:
            return self.pb.encode(schema, msg)
        return json.dumps(msg, allow_nan=False).encode()


def _ego_messages(clip: Clip, off: int, lay: McapLayout, codec: _Codec, ch_pose: int,
                  ch_state: int, ch_tf: int | None) -> list[tuple[int, int, int, bytes]]:
    """(log_time ns, order at that time, channel, data) of the ego pose, state and (with
    ``ch_tf``) world→rig transform messages, one of each per ego sample."""
    out: list[tuple[int, int, int, bytes]] = []
    e = clip.ego
    quat = _rigid.quat_from_yaw(e.yaw)
    for i in range(len(e)):
        ns = int(e.t_us[i]) * 1000 + off
        z = float(e.z[i]) if e.z is not None and np.isfinite(e.z[i]) else 0.0
        pos = {"x": float(e.x[i]), "y": float(e.y[i]), "z": z}
        ori = dict(zip("xyzw", (float(v) for v in quat[i])))
        out.append((ns, 0, ch_pose, codec.encode(POSE_SCHEMA, {
            "timestamp": _ts_json(ns), "frame_id": lay.world_frame,
            "pose": {"position": pos, "orientation": ori}})))
        state = {"timestamp": _ts_json(ns), "t_us": int(e.t_us[i]), "yaw": float(e.yaw[i])}
        for key in ("vx", "vy", "speed"):
            a = getattr(e, key)
            state[key] = None if a is None else _fnum(a[i])
        state["pose_z_valid"] = bool(e.z is not None and np.isfinite(e.z[i]))
        out.append((ns, 1, ch_state, codec.encode(EGO_STATE_SCHEMA, state)))
        if ch_tf is not None:
            out.append((ns, 2, ch_tf, codec.encode(TF_SCHEMA, {
                "timestamp": _ts_json(ns), "parent_frame_id": lay.world_frame,
                "child_frame_id": lay.rig_frame, "translation": pos, "rotation": ori})))
    return out


def _clip_record(clip: Clip, off: int) -> dict[str, str]:
    rec = {"clip_id": clip.clip_id, "source": clip.source, "schema_version": SCHEMA_VERSION,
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
    vel = None
    if getattr(o, "vx", None) is not None and getattr(o, "vy", None) is not None:
        vel = np.stack([o.vx, o.vy, np.zeros(n)], axis=1)
        if box_frame == "rig":  # the velocity's axes follow the box's frame
            _, qe = track.at(o.t_us)
            vel = _rigid.quat_rotate(_rigid.quat_conj(qe), vel)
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
            if vel is not None and np.all(np.isfinite(vel[j, :2])):
                meta.append({"key": "vx", "value": repr(float(vel[j, 0]))})
                meta.append({"key": "vy", "value": repr(float(vel[j, 1]))})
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
