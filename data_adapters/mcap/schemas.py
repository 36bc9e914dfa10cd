"""Schema names, the JSON schemas the writer registers, and a small JSON-schema checker.

The checker covers the keywords the foxglove and navsim schemas use (``type``, ``properties``,
``required``, ``items``, ``minimum``, ``enum``); it is applied to every JSON message against the
schema its channel claims, so a message of another shape is an error naming the field instead of a
traceback or silent zeros.
"""

from __future__ import annotations

import json
from typing import Any

CLIP_RECORD = "navsim.clip"
VEHICLE_RECORD = "navsim.vehicle"
EGO_STATE_SCHEMA = "navsim.EgoState"
POSE_SCHEMA = "foxglove.PoseInFrame"
TF_SCHEMA = "foxglove.FrameTransform"
TFS_SCHEMA = "foxglove.FrameTransforms"
FOX_ODOM_SCHEMA = "foxglove.Odometry"
SCENE_SCHEMA = "foxglove.SceneUpdate"

# ROS 2 (CDR) schemas read by the adapter
ROS_TF = "tf2_msgs/msg/TFMessage"
ROS_ODOM = "nav_msgs/msg/Odometry"
ROS_POSE = "geometry_msgs/msg/PoseStamped"
ROS_POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
AW_TRACKED = "autoware_perception_msgs/msg/TrackedObjects"
AW_PREDICTED = "autoware_perception_msgs/msg/PredictedObjects"
AW_DETECTED = "autoware_perception_msgs/msg/DetectedObjects"
ROS_MARKERS = "visualization_msgs/msg/MarkerArray"
ROS_DET3D = "vision_msgs/msg/Detection3DArray"
AUTOWARE_CLASSES = {0: "unknown", 1: "car", 2: "truck", 3: "bus", 4: "trailer",
                    5: "motorcycle", 6: "bicycle", 7: "pedestrian"}  # ObjectClassification

#: schemas that carry transforms (tf trees), ego poses, and boxes
TF_SCHEMAS = (TF_SCHEMA, TFS_SCHEMA, ROS_TF)
POSE_SCHEMAS = (POSE_SCHEMA, TF_SCHEMA, FOX_ODOM_SCHEMA, ROS_ODOM, ROS_POSE, ROS_POSE_COV)
BOX_SCHEMAS = (SCENE_SCHEMA, AW_TRACKED, AW_PREDICTED, AW_DETECTED, ROS_MARKERS, ROS_DET3D)
STATE_SCHEMAS = (EGO_STATE_SCHEMA,)
KNOWN_SCHEMAS = frozenset(TF_SCHEMAS + POSE_SCHEMAS + BOX_SCHEMAS + STATE_SCHEMAS)


def base_name(schema: str) -> str:
    """``autoware_auto_perception_msgs/msg/TrackedObjects`` and ``…/TrackedObjects`` spellings →
    the names above (ROS 1-style ``pkg/Type`` gets its ``/msg/``)."""
    if schema.count("/") == 1:
        pkg, typ = schema.split("/")
        schema = f"{pkg}/msg/{typ}"
    return schema.replace("autoware_auto_perception_msgs", "autoware_perception_msgs")


_TIME = {"type": "object", "properties": {"sec": {"type": "integer", "minimum": 0},
                                          "nsec": {"type": "integer", "minimum": 0}},
         "required": ["sec", "nsec"]}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"},
         "required": list("xyz")}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"},
         "required": list("xyzw")}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT},
         "required": ["position", "orientation"]}
_TF = {"type": "object", "properties": {
    "timestamp": _TIME, "parent_frame_id": {"type": "string"},
    "child_frame_id": {"type": "string"}, "translation": _VEC3, "rotation": _QUAT},
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]}
JSON_SCHEMAS: dict[str, dict] = {
    POSE_SCHEMA: {"title": POSE_SCHEMA, "type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
        "required": ["timestamp", "frame_id", "pose"]},
    TF_SCHEMA: {"title": TF_SCHEMA, **_TF},
    TFS_SCHEMA: {"title": TFS_SCHEMA, "type": "object", "properties": {
        "transforms": {"type": "array", "items": _TF}}, "required": ["transforms"]},
    FOX_ODOM_SCHEMA: {"title": FOX_ODOM_SCHEMA, "type": "object", "properties": {
        "timestamp": _TIME, "frame_id": {"type": "string"}, "body_frame_id": {"type": "string"},
        "pose": _POSE, "linear_velocity": _VEC3, "angular_velocity": _VEC3},
        "required": ["timestamp", "frame_id", "body_frame_id", "pose"]},
    SCENE_SCHEMA: {"title": SCENE_SCHEMA, "type": "object", "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": _TIME, "frame_locked": {"type": "boolean"},
            "metadata": {"type": "array", "items": {"type": "object", "properties": {
                "key": {"type": "string"}, "value": {"type": "string"}},
                "required": ["key", "value"]}},
            "cubes": {"type": "array", "items": {"type": "object", "properties": {
                "pose": _POSE, "size": _VEC3, "color": {"type": "object"}},
                "required": ["pose", "size"]}}},
            "required": ["timestamp", "frame_id", "id"]}}}},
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


_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool}


def _type_ok(value: Any, t: str) -> bool:
    if t == "null":
        return value is None
    if t == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if t == "number":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    cls = _TYPES.get(t)
    return cls is None or isinstance(value, cls)


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return f"number {value!r}"
    return {dict: "object", list: "array", str: "string"}.get(type(value), type(value).__name__)


def _join(key: str, sub: str) -> str:
    return key if not sub else (f"{key}{sub}" if sub.startswith("[") else f"{key}.{sub}")


_PYTYPES = {"null": (type(None),), "integer": (int,), "number": (int, float),
            "string": (str,), "object": (dict,), "array": (list,), "boolean": (bool,)}


def compile_schema(schema: Any):
    """A checker ``f(value) -> (field path, what) | None`` for ``schema``, built once per
    channel. Unknown keywords are ignored; the field path is built only on a mismatch."""
    if not isinstance(schema, dict):
        return lambda value: None
    t = schema.get("type")
    allowed = None if t is None else (t if isinstance(t, list) else [t])
    types = None
    if allowed is not None and all(a in _PYTYPES for a in allowed):
        types = frozenset(c for a in allowed for c in _PYTYPES[a])  # exact types: no bool
    enum = schema.get("enum")
    minimum = schema.get("minimum")
    props = [(k, compile_schema(v)) for k, v in (schema.get("properties") or {}).items()]
    required = list(schema.get("required", ()))
    items = compile_schema(schema["items"]) if isinstance(schema.get("items"), dict) else None

    def check(value: Any):
        if types is not None and type(value) not in types:
            return "", f"expected {' or '.join(allowed)}, got {_kind(value)}"
        if enum is not None and value not in enum:
            return "", f"{value!r} is not one of {enum}"
        if minimum is not None and type(value) in (int, float) and value < minimum:
            return "", f"{value} is below the minimum {minimum}"
        if type(value) is dict:
            for key in required:
                if key not in value:
                    return key, "missing"
            for key, sub in props:
                if key in value:
                    err = sub(value[key])
                    if err is not None:
                        return _join(key, err[0]), err[1]
        elif items is not None and type(value) is list:
            for i, item in enumerate(value):
                err = items(item)
                if err is not None:
                    return _join(f"[{i}]", err[0]), err[1]
        return None

    if types is not None and not (enum or minimum is not None or props or required or items):
        def leaf(value: Any):  # the common case: a typed scalar
            if type(value) not in types:
                return "", f"expected {' or '.join(allowed)}, got {_kind(value)}"
            return None
        return leaf
    return check


def check_json(value: Any, schema: Any) -> str | None:
    """The first mismatch between a decoded JSON ``value`` and ``schema`` as text naming the
    field, or None."""
    err = compile_schema(schema)(value)
    return None if err is None else f"field '{err[0] or '(message)'}': {err[1]}"


def parse_json_schema(data: bytes) -> dict | None:
    """A channel's jsonschema bytes → dict (None when empty or not JSON: nothing to check)."""
    try:
        out = json.loads(data.decode() or "null")
    except (ValueError, UnicodeDecodeError, RecursionError):
        return None
    return out if isinstance(out, dict) else None
