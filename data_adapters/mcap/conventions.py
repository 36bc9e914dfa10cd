"""Layouts, presets and their auto-detection; Autoware ``vehicle_info.param.yaml``.

A :class:`McapLayout` names the topics and frames to read. A preset (``navsim``, ``nuscenes``,
``foxglove``, ``autoware``) fills the fields the user did not set; ``auto`` (the default) picks
the preset from the file's metadata, schemas and encodings (:func:`detect_preset`). Frame fields
may list candidates separated by commas (the first one present in the file is used), and
``label_key`` lists the entity-metadata keys tried for the class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from data_adapters.canonical import VehicleGeometry
from data_adapters.errors import InputError
from data_adapters.mcap.container import Scan
from data_adapters.mcap.schemas import (
    CLIP_RECORD,
    EGO_STATE_SCHEMA,
    KNOWN_SCHEMAS,
    SCENE_SCHEMA,
    base_name,
)
from data_adapters.mcap.streamed import split_keys

PRESETS = ("navsim", "nuscenes", "foxglove", "autoware")


@dataclass(frozen=True)
class McapLayout:
    """Topic and frame names (defaults: the navsim layout written by ``write_clip``).

    ``pose_topic``: ego poses (PoseInFrame, FrameTransform, Odometry, PoseStamped); empty or
    absent → the ego comes from the tf chain ``world_frame → rig_frame``. ``obstacles_topic``:
    boxes (SceneUpdate, Autoware objects, MarkerArray, Detection3DArray). ``duplicate_ids``:
    ``error`` or ``split`` (two boxes of one id at one time become distinct tracks)."""

    pose_topic: str = "/ego/pose"
    state_topic: str = "/ego/state"
    tf_topic: str = "/tf"
    tf_static_topic: str = "/tf_static"
    obstacles_topic: str = "/obstacles"
    world_frame: str = "world"
    rig_frame: str = "rig"
    label_key: str = "label_class"
    duplicate_ids: str = "error"

    @classmethod
    def from_options(cls, options: dict[str, Any]) -> McapLayout:
        """Pop the layout fields out of ``options``; unset fields stay None in the result's
        ``_given`` (see :func:`resolve_layout`)."""
        names = {f.name for f in fields(cls)}
        given = {k: options.pop(k) for k in list(options) if k in names}
        for k, v in given.items():
            if not isinstance(v, str):
                raise ValueError(f"reader option {k} must be a string, got {v!r}")
        if given.get("duplicate_ids", "error") not in ("error", "split"):
            raise ValueError("reader option duplicate_ids must be 'error' or 'split'")
        return cls(**given)


@dataclass(frozen=True)
class Preset:
    layout: McapLayout
    pose_topics: tuple[str, ...]  # tried in order when layout.pose_topic is absent
    box_topics: tuple[str, ...]
    any_topic: bool  # also accept any topic whose schema fits (heterogeneous layouts)
    summary: str  # for docs and error messages


PRESET_DEFS: dict[str, Preset] = {
    "navsim": Preset(McapLayout(), ("/ego/pose",), ("/obstacles",), False,
                     "/ego/pose (foxglove.PoseInFrame) or /tf world→rig, /obstacles "
                     "(foxglove.SceneUpdate), navsim.clip / navsim.vehicle records"),
    "nuscenes": Preset(McapLayout(pose_topic="", world_frame="map", rig_frame="base_link",
                                  obstacles_topic="/markers/annotations",
                                  label_key="category,label_class,class",
                                  duplicate_ids="split"),
                       (), ("/markers/annotations",), False,
                       "Foxglove's nuscenes2mcap: /tf map→base_link, /markers/annotations "
                       "(foxglove.SceneUpdate, class in entity metadata 'category')"),
    "foxglove": Preset(McapLayout(pose_topic="", world_frame="world,map,odom",
                                  rig_frame="base_link,rig", obstacles_topic="",
                                  label_key="label_class,category,class,label"),
                       (), (), True,
                       "Foxglove SDK: /tf (FrameTransform(s)), foxglove.Odometry or "
                       "PoseInFrame, foxglove.SceneUpdate boxes"),
    "autoware": Preset(McapLayout(pose_topic="/localization/kinematic_state",
                                  world_frame="map,world,odom", rig_frame="base_link",
                                  obstacles_topic="/perception/object_recognition/tracking/"
                                                  "objects"),
                       ("/localization/kinematic_state",),
                       ("/perception/object_recognition/tracking/objects",
                        "/perception/object_recognition/objects",
                        "/perception/object_recognition/detection/objects"), True,
                       "ROS 2 (cdr): /tf + /tf_static map→base_link or "
                       "/localization/kinematic_state (nav_msgs/Odometry), Autoware "
                       "TrackedObjects / PredictedObjects / DetectedObjects, MarkerArray, "
                       "vision_msgs Detection3DArray"),
}


def label_candidates(given: McapLayout) -> tuple[str, ...]:
    """Every entity-metadata key a box's class may be read from: the caller's ``label_key``
    and every preset's (the preset may be settled only once the file is read)."""
    keys = [k for lay in (given, *(p.layout for p in PRESET_DEFS.values()))
            for k in split_keys(lay.label_key)]
    return tuple(dict.fromkeys(keys))


def detect_preset(scan: Scan) -> str | None:
    """The preset whose conventions the file follows, or None (no driving topics)."""
    topics = scan.topics()
    schemas = {base_name(scan.schema_name(c)) for c in scan.channels.values()}
    encodings = {c.message_encoding for c in scan.channels.values()}
    if not schemas & KNOWN_SCHEMAS and "/ego/pose" not in topics:
        return None
    if CLIP_RECORD in scan.metadata or EGO_STATE_SCHEMA in schemas or "/ego/pose" in topics:
        return "navsim"
    if "cdr" in encodings:
        return "autoware"
    if "scene-info" in scan.metadata or any(
            scan.schema_name(c) == SCENE_SCHEMA for c in topics.get("/markers/annotations", [])):
        return "nuscenes"
    if any(s.startswith("foxglove.") for s in schemas):
        return "foxglove"
    return None


def resolve_layout(given: McapLayout, given_names: set[str], preset: str) -> McapLayout:
    """The preset's layout with the user's explicitly given fields on top."""
    base = PRESET_DEFS[preset].layout
    return replace(base, **{k: getattr(given, k) for k in given_names})


def pick_frame(candidates: str, present: set[str]) -> str:
    """The first of the comma-separated ``candidates`` present (else the first candidate)."""
    names = [c.strip() for c in candidates.split(",") if c.strip()]
    for c in names:
        if c in present:
            return c
    return names[0] if names else candidates


def hints(scan: Scan) -> str:
    """What the user can do with a file the adapter could not read as a driving log."""
    return ("; presets: " + "; ".join(f"preset={k}: {p.summary}" for k, p in PRESET_DEFS.items())
            + "; or name the topics and frames: -o pose_topic=… -o obstacles_topic=… "
              "-o world_frame=… -o rig_frame=… (see docs/adapters.md)")


# --------------------------------------------------------------------------------------------
# Vehicle geometry from Autoware's vehicle_info.param.yaml

_AW_KEYS = ("wheel_base", "front_overhang", "rear_overhang", "wheel_tread", "left_overhang",
            "right_overhang")


def _find_params(doc: Any) -> dict | None:
    if isinstance(doc, dict):
        if "wheel_base" in doc:
            return doc
        for v in doc.values():
            found = _find_params(v)
            if found is not None:
                return found
    return None


def vehicle_from_autoware(path: str | Path) -> VehicleGeometry:
    """Autoware ``vehicle_info.param.yaml`` → geometry (base_link = rear-axle centre):

    - length = front_overhang + wheel_base + rear_overhang
    - width = wheel_tread + left_overhang + right_overhang
    - wheelbase = wheel_base
    - rear_axle_to_bbox_center = (wheel_base + front_overhang − rear_overhang) / 2
      (the box spans x ∈ [−rear_overhang, wheel_base + front_overhang] from the rear axle)
    - height = vehicle_height (when given)

    A lateral asymmetry (left ≠ right overhang) is not represented: the canonical box is
    centred on the rear axle's centre line."""
    import yaml

    p = str(path)
    try:
        doc = yaml.safe_load(Path(p).read_text())
    except FileNotFoundError as exc:
        raise InputError("vehicle_info file does not exist", file=p) from exc
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise InputError(f"vehicle_info is not YAML ({exc})".splitlines()[0], file=p) from exc
    params = _find_params(doc)
    if params is None:
        raise InputError("no 'wheel_base' in the vehicle_info file (expected Autoware's "
                         "vehicle_info.param.yaml: /**: ros__parameters: wheel_base: …)", file=p)
    vals = {}
    for key in (*_AW_KEYS, "vehicle_height"):
        v = params.get(key)
        if v is None:
            if key == "vehicle_height":
                continue
            raise InputError(f"vehicle_info lacks '{key}'", file=p, field=key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or (
                v < 0 or (v == 0 and key in ("wheel_base", "wheel_tread", "vehicle_height"))):
            raise InputError(f"vehicle_info {key} must be a non-negative finite number "
                             f"(positive for wheel_base, wheel_tread, vehicle_height), got {v!r}",
                             file=p, field=key)
        vals[key] = float(v)
    length = vals["front_overhang"] + vals["wheel_base"] + vals["rear_overhang"]
    width = vals["wheel_tread"] + vals["left_overhang"] + vals["right_overhang"]
    lr = (vals["wheel_base"] + vals["front_overhang"] - vals["rear_overhang"]) / 2.0
    return VehicleGeometry(length, width, vals["wheel_base"], lr, vals.get("vehicle_height"))
