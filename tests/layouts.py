"""Third-party MCAP layouts written in tests: Foxglove's nuScenes converter (nuscenes2mcap) and
a Foxglove SDK recording, in JSON or protobuf, from a canonical clip (times: clip µs · 1000 ns,
offset 0; no navsim records)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from data_adapters import _rigid
from data_adapters.canonical import Clip
from data_adapters.mcap.schemas import JSON_SCHEMAS


def _ts(ns: int) -> dict:
    return {"sec": int(ns // 10**9), "nsec": int(ns % 10**9)}


def _xyz(v) -> dict:
    return dict(zip("xyz", map(float, v)))


def _xyzw(v) -> dict:
    return dict(zip("xyzw", map(float, v)))


class _Out:
    def __init__(self, path: Path, encoding: str, metadata: dict | None = None) -> None:
        from mcap.writer import Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fh = open(self.path, "wb")
        self.w = Writer(self.fh)
        self.w.start(profile="", library="tests")
        self.enc = encoding
        self.ch: dict[str, int] = {}
        for name, rec in (metadata or {}).items():
            self.w.add_metadata(name, rec)

    def _pb_class(self, schema: str):
        import importlib

        short = schema.split(".")[1]
        return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)

    def write(self, topic: str, schema: str, msg: dict, ns: int) -> None:
        if topic not in self.ch:
            if self.enc == "protobuf":
                from mcap_protobuf.schema import build_file_descriptor_set
                data = build_file_descriptor_set(self._pb_class(schema)).SerializeToString()
                sid = self.w.register_schema(schema, "protobuf", data)
            else:
                sid = self.w.register_schema(schema, "jsonschema",
                                             json.dumps(JSON_SCHEMAS.get(schema, {})).encode())
            self.ch[topic] = self.w.register_channel(topic, self.enc, sid)
        if self.enc == "protobuf":
            from data_adapters.mcap.writer import _pb_fill
            pb = self._pb_class(schema)()
            _pb_fill(pb, msg)
            data = pb.SerializeToString()
        else:
            data = json.dumps(msg).encode()
        self.w.add_message(self.ch[topic], log_time=int(ns), publish_time=int(ns), data=data)

    def close(self) -> Path:
        self.w.finish()
        self.fh.close()
        return self.path


def _boxes(clip: Clip, label_key: str, ids=None):
    """(ns, SceneUpdate dict) per distinct box time; boxes in the world frame ``map``/``world``."""
    o = clip.obstacles
    q = _rigid.quat_from_yaw(o.yaw)
    z = o.z if o.z is not None else np.zeros(len(o))
    h = o.height if o.height is not None else np.zeros(len(o))
    for t in np.unique(o.t_us):
        ents = []
        for j in np.flatnonzero(o.t_us == t):
            ents.append({"timestamp": _ts(int(t) * 1000), "id": str(o.track_id[j]
                                                                    if ids is None else ids[j]),
                         "metadata": [{"key": label_key, "value": str(o.label_class[j])}],
                         "cubes": [{"pose": {"position": _xyz((o.x[j], o.y[j], z[j])),
                                             "orientation": _xyzw(q[j])},
                                    "size": _xyz((o.length[j], o.width[j], h[j]))}]})
        yield int(t) * 1000, ents


def write_nuscenes_layout(clip: Clip, path: Path, *, encoding: str = "json",
                          ids=None) -> Path:
    """nuscenes2mcap's layout: ``/tf`` map→base_link (foxglove.FrameTransform) per ego sample,
    ``/markers/annotations`` SceneUpdate in ``map`` with metadata ``category``; a
    ``scene-info`` metadata record. ``ids`` replaces the entity ids (e.g. 4-char prefixes)."""
    out = _Out(path, encoding, {"scene-info": {"description": "test scene", "name": "s-1"}})
    e = clip.ego
    q = _rigid.quat_from_yaw(e.yaw)
    z = e.z if e.z is not None else np.zeros(len(e))
    for i in range(len(e)):
        ns = int(e.t_us[i]) * 1000
        out.write("/tf", "foxglove.FrameTransform", {
            "timestamp": _ts(ns), "parent_frame_id": "map", "child_frame_id": "base_link",
            "translation": _xyz((e.x[i], e.y[i], z[i])), "rotation": _xyzw(q[i])}, ns)
    for ns, ents in _boxes(clip, "category", ids):
        for ent in ents:
            ent["frame_id"] = "map"
        out.write("/markers/annotations", "foxglove.SceneUpdate", {"entities": ents}, ns)
    return out.close()


def write_foxglove_sdk(clip: Clip, path: Path, *, encoding: str = "protobuf") -> Path:
    """A Foxglove SDK recording: ``/tf`` foxglove.FrameTransforms (world→base_link per ego
    sample, plus base_link→lidar), ``/scene`` SceneUpdate in ``world`` with metadata
    ``class``, and a ``/camera`` topic the adapter ignores."""
    out = _Out(path, encoding)
    e = clip.ego
    q = _rigid.quat_from_yaw(e.yaw)
    z = e.z if e.z is not None else np.zeros(len(e))
    for i in range(len(e)):
        ns = int(e.t_us[i]) * 1000
        out.write("/tf", "foxglove.FrameTransforms", {"transforms": [
            {"timestamp": _ts(ns), "parent_frame_id": "world", "child_frame_id": "base_link",
             "translation": _xyz((e.x[i], e.y[i], z[i])), "rotation": _xyzw(q[i])},
            {"timestamp": _ts(ns), "parent_frame_id": "base_link", "child_frame_id": "lidar",
             "translation": _xyz((1.0, 0.0, 1.8)), "rotation": _xyzw((0, 0, 0, 1))}]}, ns)
        if i % 10 == 0:
            out.write("/camera", "foxglove.CompressedImage",
                      {"timestamp": _ts(ns), "frame_id": "lidar", "format": "jpeg"}, ns)
    for ns, ents in _boxes(clip, "class"):
        for ent in ents:
            ent["frame_id"] = "world"
        out.write("/scene", "foxglove.SceneUpdate", {"entities": ents}, ns)
    return out.close()
