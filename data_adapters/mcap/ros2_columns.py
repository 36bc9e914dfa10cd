"""The fixed ROS 2 layouts (tf2_msgs/TFMessage, nav_msgs/Odometry, Autoware Tracked /
Predicted / DetectedObjects) decoded straight into row columns, a batch of messages at a time,
while the container is read (:class:`ChannelColumns`), so that their payloads are never all
held at once.

The rows are those :mod:`.ros2` documents for these types (same fields, same rules: track id
= the UUID as 32 hex digits or ``det-<stamp ns>-<index>``, the most probable class (first on
ties), the shape's size rules, the twist along the object's axes, Detected: only with
``has_twist``); :mod:`.cdr` reads the fields. The other ROS 2 types go through
``mcap-ros2-support``'s decoder and :mod:`.ros2`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from data_adapters.errors import InputError
from data_adapters.mcap.cdr import Batch, CdrError, Layout
from data_adapters.mcap.rows import Extracted
from data_adapters.mcap.schemas import (
    AUTOWARE_CLASSES,
    AW_DETECTED,
    AW_PREDICTED,
    AW_TRACKED,
    ROS_ODOM,
    ROS_TF,
)

COLUMN_SCHEMAS = (ROS_TF, ROS_ODOM, AW_TRACKED, AW_PREDICTED, AW_DETECTED)
_BATCH_MESSAGES, _BATCH_BYTES = 4096, 16 << 20

_XYZ, _XYZW = ("x", "y", "z"), ("x", "y", "z", "w")


def _vec(pre: str, keys: tuple = _XYZ) -> list[str]:
    return [f"{pre}.{k}" for k in keys]


def _pose_fields(pre: str) -> list[str]:
    return _vec(f"{pre}.position") + _vec(f"{pre}.orientation", _XYZW)


def _stack(b: Batch, paths: list[str]) -> np.ndarray:
    return np.stack([b.get(p).astype(np.float64) for p in paths], axis=1)


def _stamp(b: Batch, pre: str) -> np.ndarray:
    return b.get(f"{pre}.sec").astype(np.int64) * 10**9 + b.get(f"{pre}.nanosec")


def _kinematics(schema: str) -> tuple[str, str]:
    if schema == AW_PREDICTED:
        return ("objects[].kinematics.initial_pose_with_covariance.pose",
                "objects[].kinematics.initial_twist_with_covariance.twist.linear")
    return ("objects[].kinematics.pose_with_covariance.pose",
            "objects[].kinematics.twist_with_covariance.twist.linear")


def _wanted(schema: str) -> list[str]:
    if schema == ROS_TF:
        pre = "transforms[]"
        return ([f"{pre}.header.stamp.sec", f"{pre}.header.stamp.nanosec",
                 f"{pre}.header.frame_id", f"{pre}.child_frame_id"] +
                _vec(f"{pre}.transform.translation") + _vec(f"{pre}.transform.rotation", _XYZW))
    head = ["header.stamp.sec", "header.stamp.nanosec", "header.frame_id"]
    if schema == ROS_ODOM:
        return head + ["child_frame_id"] + _pose_fields("pose.pose") + \
            _vec("twist.twist.linear")
    pose, twist = _kinematics(schema)
    out = head + _pose_fields(pose) + _vec(twist) + [
        "objects[].classification[].label", "objects[].classification[].probability",
        "objects[].shape.type"] + _vec("objects[].shape.dimensions") + \
        ["objects[].shape.footprint.points[].x", "objects[].shape.footprint.points[].y"]
    if schema != AW_DETECTED:
        out.append("objects[].object_id.uuid")
    if schema != AW_PREDICTED:  # its twist is always read
        out.append("objects[].kinematics.has_twist")
    return out


class ChannelColumns:
    """The rows of one channel of a fixed layout, decoded a batch at a time as messages are
    added; the first bad message stops decoding, and :meth:`rows` raises its error."""

    def __init__(self, path: str, channel_id: int, topic: str, schema: str, raw_name: str,
                 schema_data: bytes) -> None:
        self.path, self.topic, self.schema = path, topic, schema
        self.label = f"channel {channel_id} '{topic}'"
        self.out = Extracted()
        self.error: InputError | None = None
        self._times: list[int] = []
        self._data: list[bytes] = []
        self._bytes = 0
        self._ids: dict[str, str] = {}
        try:
            self.layout = Layout(raw_name, schema_data.decode(), _wanted(schema),
                                 optional=("objects[].kinematics.has_twist",))
        except ImportError:
            self.layout = None
            self.error = InputError(f"{self.label}: message encoding 'cdr' (ROS 2) needs the "
                                    f"package mcap-ros2-support (pip install "
                                    f"'navsim-lite[ros2]')", file=path)
        except Exception as exc:  # noqa: BLE001 - bad message definition text
            self.layout = None
            self.error = InputError(f"{self.label}: cannot parse the ROS 2 message definition "
                                    f"of '{raw_name}' ({exc})", file=path,
                                    field=getattr(exc, "field", None) or None)

    def add(self, log_time: int, data: bytes) -> None:
        if self.error is not None or self.layout is None:
            return
        self._times.append(log_time)
        self._data.append(data)
        self._bytes += len(data)
        if len(self._data) >= _BATCH_MESSAGES or self._bytes >= _BATCH_BYTES:
            self._flush()

    def _flush(self) -> None:
        times, data = self._times, self._data
        self._times, self._data, self._bytes = [], [], 0
        if not data or self.error is not None:
            return
        try:
            b = self.layout.decode(data)
            if self.schema == ROS_TF:
                self._tf(b)
            elif self.schema == ROS_ODOM:
                self._odom(b)
            else:
                self._objects(b)
        except CdrError as exc:
            fld = exc.field or "(header)"
            self.error = InputError(
                f"{self.label}: cannot decode the message at log time {times[exc.index]} ns: "
                f"{exc}", file=self.path, field=fld)

    def rows(self, role: str = "", label_key: str = "") -> Extracted:
        """All rows (static flags False); InputError for a bad message or definition.
        (``role`` and ``label_key`` do not apply to these layouts.)"""
        self._flush()
        if self.error is not None:
            raise self.error
        return self.out

    def _tf(self, b: Batch) -> None:
        pre = "transforms[]"
        n = b.count(pre)
        self.out.transforms.extend(
            t_ns=_stamp(b, f"{pre}.header.stamp"), parent=b.get(f"{pre}.header.frame_id"),
            child=b.get(f"{pre}.child_frame_id"),
            pos=_stack(b, _vec(f"{pre}.transform.translation")),
            quat=_stack(b, _vec(f"{pre}.transform.rotation", _XYZW)),
            static=np.zeros(n, dtype=bool))

    def _odom(self, b: Batch) -> None:
        n = b.count("")
        p = _stack(b, _pose_fields("pose.pose"))
        self.out.ego.extend(t_ns=_stamp(b, "header.stamp"), parent=b.get("header.frame_id"),
                            child=b.get("child_frame_id"), pos=p[:, :3], quat=p[:, 3:],
                            vel_body=_stack(b, _vec("twist.twist.linear")),
                            has_vel_body=np.ones(n, dtype=bool))

    def _objects(self, b: Batch) -> None:
        t_msg = _stamp(b, "header.stamp")
        self.out.box_msg_times.extend(t_msg.tolist())
        g = "objects[]"
        msg = b.message(g)
        n = msg.size
        if n == 0:
            return
        t = t_msg[msg]
        pose, twist = _kinematics(self.schema)
        p = _stack(b, _pose_fields(pose))
        vel = _stack(b, _vec(twist))
        if self.layout.has(f"{g}.kinematics.has_twist"):
            vel[b.get(f"{g}.kinematics.has_twist") == 0] = np.nan
        if self.schema == AW_DETECTED:
            first = np.searchsorted(msg, msg)  # rows are in message order
            tid = [f"det-{tt}-{i}" for tt, i in zip(t.tolist(), (np.arange(n) - first))]
        else:
            hexes = b.get(f"{g}.object_id.uuid").astype(np.uint8).tobytes().hex()
            ids = self._ids
            tid = [ids.setdefault(s, s) for s in
                   (hexes[i:i + 32] for i in range(0, 32 * n, 32))]
        self.out.boxes.extend(
            t_ns=t, frame=b.get("header.frame_id")[msg], track_id=tid, label=_labels(b, n),
            center=p[:, :3], quat=p[:, 3:], size=_sizes(b, n), vel=vel,
            source=[None] * n, yaw_hint=np.full(n, np.nan), missing=[""] * n,
            vel_in_box_axes=np.ones(n, dtype=bool))


def _labels(b: Batch, n: int) -> list[str]:
    """The class of the most probable classification of each object (the first on ties;
    ``unknown`` without one whose probability is a number above −inf)."""
    g = "objects[].classification[]"
    par = b.parent(g)
    prob = b.get(f"{g}.probability").astype(np.float64)
    lab = b.get(f"{g}.label")
    best = np.full(n, -1, dtype=np.int64)
    ok = prob > -np.inf
    if np.any(ok):
        pv = np.where(ok, prob, -np.inf)
        top = np.full(n, -np.inf)
        np.maximum.at(top, par, pv)
        cand = np.flatnonzero(ok & (pv == top[par]))
        objs, first = np.unique(par[cand], return_index=True)
        best[objs] = cand[first]
    names: dict[int, str] = {}
    out = []
    for k in best.tolist():
        if k < 0:
            out.append("unknown")
            continue
        v = int(lab[k])
        name = names.get(v)
        if name is None:
            name = names[v] = AUTOWARE_CLASSES.get(v, f"label_{v}")
        out.append(name)
    return out


def _sizes(b: Batch, n: int) -> np.ndarray:
    """(length, width, height) per object: the dimensions; a CYLINDER's x is its diameter; a
    POLYGON without positive x and y dimensions uses its footprint's extent; height NaN
    unless positive."""
    d = _stack(b, _vec("objects[].shape.dimensions"))
    kind = b.get("objects[].shape.type").astype(np.int64)
    out = d.copy()
    out[:, 2] = np.where(d[:, 2] > 0, d[:, 2], np.nan)
    cyl = kind == 1
    out[cyl, 1] = d[cyl, 0]
    poly = np.flatnonzero((kind == 2) & ~((d[:, 0] > 0) & (d[:, 1] > 0)))
    if poly.size:
        g = "objects[].shape.footprint.points[]"
        par = b.parent(g)
        xy = np.stack([b.get(f"{g}.x"), b.get(f"{g}.y")], axis=1).astype(np.float64)
        for i in poly.tolist():
            pts = xy[par == i]
            if pts.shape[0] == 0:
                pts = np.zeros((1, 2))
            out[i, :2] = pts.max(axis=0) - pts.min(axis=0)
    return out


def is_column_schema(encoding: str, schema_base: str) -> bool:
    return encoding == "cdr" and schema_base in COLUMN_SCHEMAS


def open_channel(path: str, ch: Any, schema: Any, schema_base: str) -> ChannelColumns | None:
    """The column decoder of a cdr channel of a fixed layout (``schema``: its MCAP schema
    record); None without a ros2msg schema (the plain path reports that)."""
    if schema is None or schema.encoding != "ros2msg":
        return None
    return ChannelColumns(path, ch.id, ch.topic, schema_base, schema.name, schema.data)
