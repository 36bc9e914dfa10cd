"""MCAP driving logs ↔ canonical clips (one MCAP file, or one rosbag2 directory, per clip).

Reads the navsim layout written by :func:`write_clip`, Foxglove SDK files, Foxglove's nuScenes
converter layout and ROS 2 (CDR) recordings (tf, Odometry, PoseStamped, Autoware perception
objects, MarkerArray, vision_msgs Detection3DArray), with presets that set topics, frames and
label keys, detected from the file when not given. See docs/adapters.md.

Modules, by concern:

- :mod:`.container`: records, chunks (compression, CRC), truncation, metadata, whole-file
  ``.mcap.zstd`` / ``.mcap.lz4``.
- :mod:`.decoding`: decoders per encoding (json + schema check, protobuf, cdr), strict fields.
- :mod:`.foxglove`, :mod:`.ros2`: message types → intermediate rows (:mod:`.rows`, columns).
- :mod:`.ros2_columns`, :mod:`.cdr`: the fixed ROS 2 layouts (tf, Odometry, Autoware objects)
  decoded into row columns during the pass, a batch of messages at a time.
- :mod:`.frames`: the tf tree; :mod:`.assemble`: rows → world-frame ego poses and boxes.
- :mod:`.conventions`: layouts, presets, detection, Autoware vehicle_info; :mod:`.select`:
  the topics in use (from the summary when there is one, so unused payloads are not kept).
- :mod:`.reader`: one clip; :mod:`.dataset`: a folder of clips; :mod:`.writer`: clip → MCAP.
"""

from __future__ import annotations

from data_adapters import _rigid  # noqa: F401  (tests and callers use mcap._rigid)
from data_adapters.mcap.conventions import PRESETS, McapLayout, detect_preset, vehicle_from_autoware
from data_adapters.mcap.dataset import McapDataset
from data_adapters.mcap.reader import read_clip
from data_adapters.mcap.schemas import (
    CLIP_RECORD,
    EGO_STATE_SCHEMA,
    FOX_ODOM_SCHEMA,
    JSON_SCHEMAS,
    POSE_SCHEMA,
    SCENE_SCHEMA,
    TF_SCHEMA,
    TFS_SCHEMA,
    VEHICLE_RECORD,
)
from data_adapters.mcap.writer import (
    DEFAULT_TIME_OFFSET_NS,
    clip_id_from_file_name,
    default_time_offset_ns,
    file_name_for,
    protobuf_available,
    write_clip,
)

__all__ = [
    "CLIP_RECORD", "DEFAULT_TIME_OFFSET_NS", "EGO_STATE_SCHEMA", "FOX_ODOM_SCHEMA",
    "JSON_SCHEMAS", "POSE_SCHEMA", "PRESETS", "SCENE_SCHEMA", "TFS_SCHEMA", "TF_SCHEMA",
    "VEHICLE_RECORD", "McapDataset", "McapLayout", "clip_id_from_file_name",
    "default_time_offset_ns", "detect_preset", "file_name_for",
    "protobuf_available", "read_clip", "vehicle_from_autoware", "write_clip",
]
