"""Schema names and the JSON schemas the writer registers (messages are checked against the
schema their channel claims by :mod:`.json_check`)."""

from __future__ import annotations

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
