"""ROS 2 (CDR) MCAP files written in tests with ``mcap-ros2-support``'s writer.

Message definitions come from the ``rosbags`` typestore (ROS 2 Humble), with the Autoware
``autoware_perception_msgs`` and ``vision_msgs`` types registered from the .msg texts below
(written here; they follow the upstream packages). Messages are plain dicts; fields left out
are written as their defaults.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from data_adapters import _rigid
from data_adapters.canonical import Clip

AUTOWARE_MSGS = {
    "autoware_perception_msgs/msg/ObjectClassification": """
uint8 UNKNOWN=0
uint8 CAR=1
uint8 TRUCK=2
uint8 BUS=3
uint8 TRAILER=4
uint8 MOTORCYCLE=5
uint8 BICYCLE=6
uint8 PEDESTRIAN=7
uint8 label
float32 probability
""",
    "autoware_perception_msgs/msg/Shape": """
uint8 BOUNDING_BOX=0
uint8 CYLINDER=1
uint8 POLYGON=2
uint8 type
geometry_msgs/Polygon footprint
geometry_msgs/Vector3 dimensions
""",
    "autoware_perception_msgs/msg/TrackedObjectKinematics": """
uint8 UNAVAILABLE=0
uint8 SIGN_UNKNOWN=1
uint8 AVAILABLE=2
geometry_msgs/PoseWithCovariance pose_with_covariance
geometry_msgs/TwistWithCovariance twist_with_covariance
geometry_msgs/AccelWithCovariance acceleration_with_covariance
uint8 orientation_availability
bool is_stationary
""",
    "autoware_perception_msgs/msg/TrackedObject": """
unique_identifier_msgs/UUID object_id
float32 existence_probability
autoware_perception_msgs/ObjectClassification[] classification
autoware_perception_msgs/TrackedObjectKinematics kinematics
autoware_perception_msgs/Shape shape
""",
    "autoware_perception_msgs/msg/TrackedObjects": """
std_msgs/Header header
autoware_perception_msgs/TrackedObject[] objects
""",
    "autoware_perception_msgs/msg/PredictedPath": """
geometry_msgs/Pose[] path
builtin_interfaces/Duration time_step
float32 confidence
""",
    "autoware_perception_msgs/msg/PredictedObjectKinematics": """
geometry_msgs/PoseWithCovariance initial_pose_with_covariance
geometry_msgs/TwistWithCovariance initial_twist_with_covariance
geometry_msgs/AccelWithCovariance initial_acceleration_with_covariance
autoware_perception_msgs/PredictedPath[] predicted_paths
""",
    "autoware_perception_msgs/msg/PredictedObject": """
unique_identifier_msgs/UUID object_id
float32 existence_probability
autoware_perception_msgs/ObjectClassification[] classification
autoware_perception_msgs/PredictedObjectKinematics kinematics
autoware_perception_msgs/Shape shape
""",
    "autoware_perception_msgs/msg/PredictedObjects": """
std_msgs/Header header
autoware_perception_msgs/PredictedObject[] objects
""",
    "autoware_perception_msgs/msg/DetectedObjectKinematics": """
geometry_msgs/PoseWithCovariance pose_with_covariance
bool has_position_covariance
uint8 orientation_availability
geometry_msgs/TwistWithCovariance twist_with_covariance
bool has_twist
bool has_twist_covariance
""",
    "autoware_perception_msgs/msg/DetectedObject": """
float32 existence_probability
autoware_perception_msgs/ObjectClassification[] classification
autoware_perception_msgs/DetectedObjectKinematics kinematics
autoware_perception_msgs/Shape shape
""",
    "autoware_perception_msgs/msg/DetectedObjects": """
std_msgs/Header header
autoware_perception_msgs/DetectedObject[] objects
""",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": """
vision_msgs/ObjectHypothesis hypothesis
geometry_msgs/PoseWithCovariance pose
""",
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/Detection3D": """
std_msgs/Header header
vision_msgs/ObjectHypothesisWithPose[] results
vision_msgs/BoundingBox3D bbox
string id
""",
    "vision_msgs/msg/Detection3DArray": """
std_msgs/Header header
vision_msgs/Detection3D[] detections
""",
}

CLASS_IDS = {"unknown": 0, "car": 1, "truck": 2, "bus": 3, "trailer": 4, "motorcycle": 5,
             "bicycle": 6, "pedestrian": 7}


def typestore():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in AUTOWARE_MSGS.items():
        types.update(get_types_from_msg(text, name))
        if name.startswith("autoware_perception_msgs/"):  # the older package, same fields
            old = "autoware_auto_perception_msgs"
            types.update(get_types_from_msg(text.replace("autoware_perception_msgs", old),
                                            name.replace("autoware_perception_msgs", old)))
    ts.register(types)
    return ts


_TS = None


def msgdef(name: str) -> str:
    global _TS
    if _TS is None:
        _TS = typestore()
    return _TS.generate_msgdef(name, ros_version=2)[0]


def stamp(ns: int) -> dict:
    return {"sec": int(ns // 10**9), "nanosec": int(ns % 10**9)}


def header(ns: int, frame: str) -> dict:
    return {"stamp": stamp(ns), "frame_id": frame}


def pose(p, q) -> dict:
    return {"position": dict(zip("xyz", map(float, p))),
            "orientation": dict(zip("xyzw", map(float, q)))}


def tf_msg(ns: int, parent: str, child: str, p, q) -> dict:
    return {"transforms": [{"header": header(ns, parent), "child_frame_id": child,
                            "transform": {"translation": dict(zip("xyz", map(float, p))),
                                          "rotation": dict(zip("xyzw", map(float, q)))}}]}


def uuid_of(track_id: str) -> list[int]:
    return list(bytes.fromhex(track_id))


class Bag:
    """One ROS 2 MCAP file; ``write(topic, type, msg, log_time_ns)``."""

    def __init__(self, path: Path, metadata: dict | None = None) -> None:
        from mcap_ros2.writer import Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")
        self._w = Writer(self._fh)
        self._schemas: dict[str, object] = {}
        for name, rec in (metadata or {}).items():
            self._w.add_metadata(name, rec)

    def write(self, topic: str, typ: str, msg: dict, t_ns: int) -> None:
        if typ not in self._schemas:
            self._schemas[typ] = self._w.register_msgdef(typ, msgdef(typ))
        self._w.write_message(topic, self._schemas[typ], msg, log_time=int(t_ns),
                              publish_time=int(t_ns))

    def close(self) -> Path:
        self._w.finish()
        self._fh.close()
        return self.path


def autoware_object(kind: str, tid: str, label: str, c, q, size, v_local=None) -> dict:
    """A Tracked/Predicted/DetectedObject dict; ``v_local``: twist in the object frame."""
    cls = [{"label": CLASS_IDS["unknown"], "probability": 0.2},
           {"label": CLASS_IDS[label], "probability": 0.7}]
    pw = {"pose": pose(c, q)}
    tw = {"twist": {"linear": dict(zip("xyz", map(float, v_local or (0, 0, 0))))}}
    shape = {"type": 0, "dimensions": dict(zip("xyz", map(float, size)))}
    if kind == "tracked":
        kin = {"pose_with_covariance": pw, "twist_with_covariance": tw}
    elif kind == "predicted":
        kin = {"initial_pose_with_covariance": pw, "initial_twist_with_covariance": tw}
    else:
        kin = {"pose_with_covariance": pw, "twist_with_covariance": tw,
               "has_twist": v_local is not None}
    out = {"existence_probability": 1.0, "classification": cls, "kinematics": kin,
           "shape": shape}
    if kind != "detected":
        out["object_id"] = {"uuid": uuid_of(tid)}
    return out


AW_TYPES = {"tracked": "autoware_perception_msgs/msg/TrackedObjects",
            "predicted": "autoware_perception_msgs/msg/PredictedObjects",
            "detected": "autoware_perception_msgs/msg/DetectedObjects"}
AW_TOPICS = {"tracked": "/perception/object_recognition/tracking/objects",
             "predicted": "/perception/object_recognition/objects",
             "detected": "/perception/object_recognition/detection/objects"}


def write_autoware_clip(clip: Clip, path: Path, *, objects: str = "tracked",
                        ego: str = "tf") -> Path:
    """An Autoware-style recording of ``clip`` (times = clip µs · 1000 ns, world = map,
    rig = base_link): ``/tf`` map→base_link per ego sample (or ``/localization/kinematic_state``
    Odometry when ``ego='odom'``, with the body-frame speed from the clip's vx, vy), a static
    base_link→lidar on ``/tf_static``, and one objects message per distinct box time (track ids
    must be 32 hex digits; classes Autoware names)."""
    bag = Bag(path)
    e = clip.ego
    q = _rigid.quat_from_yaw(e.yaw)
    z = e.z if e.z is not None else np.zeros(len(e))
    bag.write("/tf_static", "tf2_msgs/msg/TFMessage",
              tf_msg(int(e.t_us[0]) * 1000, "base_link", "lidar", (1.2, 0.0, 1.9),
                     (0.0, 0.0, 0.0, 1.0)), int(e.t_us[0]) * 1000)
    for i in range(len(e)):
        ns = int(e.t_us[i]) * 1000
        p = (e.x[i], e.y[i], z[i])
        if ego == "tf":
            bag.write("/tf", "tf2_msgs/msg/TFMessage", tf_msg(ns, "map", "base_link", p, q[i]),
                      ns)
        else:
            vb = _rigid.quat_rotate(_rigid.quat_conj(q[i:i + 1]),
                                    np.array([[e.vx[i], e.vy[i], 0.0]]))[0]
            bag.write("/localization/kinematic_state", "nav_msgs/msg/Odometry",
                      {"header": header(ns, "map"), "child_frame_id": "base_link",
                       "pose": {"pose": pose(p, q[i])},
                       "twist": {"twist": {"linear": dict(zip("xyz", map(float, vb)))}}}, ns)
    o = clip.obstacles
    if len(o):
        qo = _rigid.quat_from_yaw(o.yaw)
        zo = o.z if o.z is not None else np.zeros(len(o))
        ho = o.height if o.height is not None else np.zeros(len(o))
        for t in np.unique(o.t_us):
            ns = int(t) * 1000
            sel = np.flatnonzero(o.t_us == t)
            objs = []
            for j in sel:
                v_local = None
                if o.vx is not None and np.isfinite(o.vx[j]):
                    v_local = tuple(_rigid.quat_rotate(_rigid.quat_conj(qo[j:j + 1]), np.array(
                        [[o.vx[j], o.vy[j], 0.0]]))[0])
                objs.append(autoware_object(objects, str(o.track_id[j]), str(o.label_class[j]),
                                            (o.x[j], o.y[j], zo[j]), qo[j],
                                            (o.length[j], o.width[j], ho[j]), v_local))
            bag.write(AW_TOPICS[objects], AW_TYPES[objects],
                      {"header": header(ns, "map"), "objects": objs}, ns)
    return bag.close()


VEHICLE_INFO = """/**:
  ros__parameters:
    wheel_radius: 0.39
    wheel_width: 0.42
    wheel_base: 2.75
    wheel_tread: 1.5
    front_overhang: 1.0
    rear_overhang: 1.0
    left_overhang: 0.25
    right_overhang: 0.25
    vehicle_height: 1.5
    max_steer_angle: 0.64
"""
