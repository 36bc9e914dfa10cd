"""ROS 2 messages (decoded from CDR by ``mcap-ros2-support``) → intermediate rows.

The reader reads tf, Odometry and the Autoware objects with :mod:`.ros2_columns` (the same
rows, decoded into columns); their branches here are its plain reference, held to it by
``tests/adapters/test_mcap_cdr_columns.py``. The other types are read here.

- ``tf2_msgs/msg/TFMessage`` (``/tf``, ``/tf_static``): one transform per ``TransformStamped``.
- ``nav_msgs/msg/Odometry``: pose of ``child_frame_id`` in ``header.frame_id``, twist in the
  child (body) frame; ``geometry_msgs/msg/PoseStamped`` / ``PoseWithCovarianceStamped``: pose
  of the rig in ``header.frame_id``.
- ``autoware_perception_msgs/msg/{TrackedObjects, PredictedObjects, DetectedObjects}`` (and the
  older ``autoware_auto_perception_msgs``): track id = the 16-byte UUID ``object_id`` as 32 hex
  digits (DetectedObjects have none: ``det-<stamp ns>-<index>``); class = the classification
  with the highest probability (first on ties), named as in :data:`AUTOWARE_CLASSES`; size =
  ``shape.dimensions`` (x length, y width, z height; a CYLINDER's x is its diameter; a POLYGON
  without dimensions uses its footprint's extent); velocity = the object's linear twist, which
  Autoware expresses in the object's own frame, rotated by the object's orientation (Detected:
  only when ``has_twist``).
- ``visualization_msgs/msg/MarkerArray``: CUBE markers (type 1) with action ADD are boxes,
  track = ``<ns>/<id>``, class = ``ns`` (``unknown`` when empty); other markers are ignored.
- ``vision_msgs/msg/Detection3DArray``: ``bbox.center`` / ``bbox.size`` in the detection's
  header frame; track = ``id`` (or ``det-…`` when empty); class = the result with the highest
  score (``hypothesis.class_id``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from data_adapters.mcap.decoding import Ctx, time_ns
from data_adapters.mcap.rows import BoxRow, EgoRow, Extracted, Transform
from data_adapters.mcap.schemas import (
    AUTOWARE_CLASSES,
    AW_DETECTED,
    AW_PREDICTED,
    AW_TRACKED,
    ROS_DET3D,
    ROS_MARKERS,
    ROS_ODOM,
    ROS_POSE,
    ROS_POSE_COV,
    ROS_TF,
)

_CUBE, _ADD = 1, 0


def _v3(o: Any) -> tuple:
    return (float(o.x), float(o.y), float(o.z))


def _q(o: Any) -> tuple:
    return (float(o.x), float(o.y), float(o.z), float(o.w))


def _pose(p: Any) -> tuple[tuple, tuple]:
    return _v3(p.position), _q(p.orientation)


def _uuid_hex(u: Any) -> str:
    raw = getattr(u, "uuid", u)
    return bytes(bytearray(int(b) & 0xFF for b in raw)).hex()


def _best_class(classes: list, key_label, key_prob) -> str:
    best, best_p = None, -math.inf
    for c in classes:
        p = float(key_prob(c))
        if p > best_p:
            best, best_p = c, p
    return "unknown" if best is None else key_label(best)


def extract(schema: str, msgs: Iterable[tuple[int, Any]], path: str, topic: str, out: Extracted,
            static: bool = False) -> None:
    """Append the rows of ``msgs`` (one channel) to ``out``."""
    for log_time, m in msgs:
        ctx = Ctx(path, topic, log_time)
        if schema == ROS_TF:
            for tr in m.transforms:
                out.transforms.add(Transform(
                    time_ns(tr.header.stamp, ctx, "header.stamp"), tr.header.frame_id,
                    tr.child_frame_id, _v3(tr.transform.translation), _q(tr.transform.rotation),
                    static))
        elif schema == ROS_ODOM:
            p, q = _pose(m.pose.pose)
            out.ego.add(EgoRow(time_ns(m.header.stamp, ctx, "header.stamp"),
                                  m.header.frame_id, m.child_frame_id, p, q,
                                  _v3(m.twist.twist.linear)))
        elif schema in (ROS_POSE, ROS_POSE_COV):
            pp = m.pose.pose if schema == ROS_POSE_COV else m.pose
            p, q = _pose(pp)
            out.ego.add(EgoRow(time_ns(m.header.stamp, ctx, "header.stamp"),
                                  m.header.frame_id, "", p, q))
        elif schema in (AW_TRACKED, AW_PREDICTED, AW_DETECTED):
            _autoware(schema, m, ctx, out)
        elif schema == ROS_MARKERS:
            _markers(m, ctx, out)
        elif schema == ROS_DET3D:
            _det3d(m, ctx, out)
        else:  # pragma: no cover - dispatch guarantees the schema
            raise ValueError(schema)


def _size_of(shape: Any) -> tuple:
    d = _v3(shape.dimensions)
    if int(shape.type) == 2 and not (d[0] > 0 and d[1] > 0):  # POLYGON
        pts = np.array([_v3(p) for p in shape.footprint.points] or [(0, 0, 0)])
        ext = pts.max(axis=0) - pts.min(axis=0)
        return (float(ext[0]), float(ext[1]), d[2] if d[2] > 0 else math.nan)
    if int(shape.type) == 1:  # CYLINDER: x = diameter
        return (d[0], d[0], d[2] if d[2] > 0 else math.nan)
    return (d[0], d[1], d[2] if d[2] > 0 else math.nan)


def _autoware(schema: str, m: Any, ctx: Ctx, out: Extracted) -> None:
    t = time_ns(m.header.stamp, ctx, "header.stamp")
    out.box_msg_times.append(t)
    frame = m.header.frame_id
    for i, ob in enumerate(m.objects):
        k = ob.kinematics
        if schema == AW_PREDICTED:
            pw, tw, has_tw = k.initial_pose_with_covariance, k.initial_twist_with_covariance, True
        else:
            pw, tw = k.pose_with_covariance, k.twist_with_covariance
            has_tw = bool(getattr(k, "has_twist", True))
        c, q = _pose(pw.pose)
        vel = _v3(tw.twist.linear) if has_tw else None  # object axes: rotated in assembly
        tid = f"det-{t}-{i}" if schema == AW_DETECTED else _uuid_hex(ob.object_id)
        label = _best_class(ob.classification,
                            lambda c_: AUTOWARE_CLASSES.get(int(c_.label), f"label_{c_.label}"),
                            lambda c_: c_.probability)
        out.boxes.add(BoxRow(t, frame, tid, label, c, q, _size_of(ob.shape), vel,
                                vel_in_box_axes=True))


def _markers(m: Any, ctx: Ctx, out: Extracted) -> None:
    times = set()
    for mk in m.markers:
        if int(mk.type) != _CUBE or int(mk.action) != _ADD:
            continue
        t = time_ns(mk.header.stamp, ctx, "markers.header.stamp")
        times.add(t)
        c, q = _pose(mk.pose)
        out.boxes.add(BoxRow(t, mk.header.frame_id, f"{mk.ns}/{int(mk.id)}",
                                mk.ns or "unknown", c, q, _v3(mk.scale)))
    out.box_msg_times.extend(sorted(times) or [ctx.log_time])


def _det3d(m: Any, ctx: Ctx, out: Extracted) -> None:
    t_msg = time_ns(m.header.stamp, ctx, "header.stamp")
    out.box_msg_times.append(t_msg)
    for i, d in enumerate(m.detections):
        t = time_ns(d.header.stamp, ctx, f"detections[{i}].header.stamp") or t_msg
        frame = d.header.frame_id or m.header.frame_id
        label = _best_class(d.results, lambda r: str(r.hypothesis.class_id) or "unknown",
                            lambda r: r.hypothesis.score)
        c, q = _pose(d.bbox.center)
        tid = str(d.id) if d.id else f"det-{t}-{i}"
        out.boxes.add(BoxRow(t, frame, tid, label, c, q, _v3(d.bbox.size)))
