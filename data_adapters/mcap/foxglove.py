"""Foxglove schemas (JSON or protobuf) → intermediate rows: ``PoseInFrame``, ``FrameTransform``,
``FrameTransforms``, ``Odometry`` and ``SceneUpdate`` (entity = box: ``id`` track,
``timestamp`` box time, ``frame_id``, ``cubes[0]`` centre/orientation/size, metadata
``label_key`` class and ``source``, ``yaw`` / ``missing`` as written by navsim-lite)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from data_adapters.mcap.decoding import Ctx, get, num, pose, quat, submessage, text, time_ns, vec3
from data_adapters.mcap.rows import BoxRow, EgoRow, Extracted, Transform
from data_adapters.mcap.schemas import (
    FOX_ODOM_SCHEMA,
    POSE_SCHEMA,
    SCENE_SCHEMA,
    TF_SCHEMA,
    TFS_SCHEMA,
)


def _tf(m: Any, ctx: Ctx, where: str = "") -> Transform:
    pre = f"{where}." if where else ""
    return Transform(time_ns(get(m, "timestamp", ctx, where), ctx, pre + "timestamp"),
                     text(m, "parent_frame_id", ctx, where), text(m, "child_frame_id", ctx, where),
                     vec3(get(m, "translation", ctx, where), ctx, pre + "translation"),
                     quat(get(m, "rotation", ctx, where), ctx, pre + "rotation"))


def extract(schema: str, msgs: Iterable[tuple[int, Any]], path: str, topic: str,
            label_keys: tuple[str, ...], out: Extracted) -> None:
    """Append the rows of ``msgs`` (one channel, ``schema``) to ``out``. A FrameTransform is a
    transform row (:mod:`.streamed` makes it an ego row when its topic is the ego's); a box's
    ``label`` is the tuple of its metadata values for ``label_keys`` (None where absent), so
    that the class key can be chosen after the file is read."""
    for log_time, m in msgs:
        ctx = Ctx(path, topic, log_time)
        if schema == TF_SCHEMA:
            out.transforms.add(_tf(m, ctx))
        elif schema == TFS_SCHEMA:
            for i, item in enumerate(get(m, "transforms", ctx) or []):
                out.transforms.add(_tf(item, ctx, f"transforms[{i}]"))
        elif schema == POSE_SCHEMA:
            p, q = pose(submessage(m, "pose", ctx), ctx, "pose")
            out.ego.add(EgoRow(time_ns(get(m, "timestamp", ctx), ctx, "timestamp"),
                                  text(m, "frame_id", ctx), "", p, q))
        elif schema == FOX_ODOM_SCHEMA:
            p, q = pose(submessage(m, "pose", ctx), ctx, "pose")
            lv = get(m, "linear_velocity", ctx, required=False)
            out.ego.add(EgoRow(time_ns(get(m, "timestamp", ctx), ctx, "timestamp"),
                                  text(m, "frame_id", ctx),
                                  text(m, "body_frame_id", ctx), p, q,
                                  None if lv is None else vec3(lv, ctx, "linear_velocity")))
        elif schema == SCENE_SCHEMA:
            out.box_msg_times.append(log_time)
            _scene(m, ctx, label_keys, out)
        else:  # pragma: no cover - dispatch guarantees the schema
            raise ValueError(schema)


_NUM = (int, float)


def _fast(ent: Any) -> tuple | None:
    """(time ns, frame, id, metadata pairs, centre, quat, size) read without checks along the
    way; None when anything is off (the strict path then names the field)."""
    try:
        if isinstance(ent, dict):
            cube = ent["cubes"][0]
            p, sz, ts = cube["pose"], cube["size"], ent["timestamp"]
            pos, o = p["position"], p["orientation"]
            vals = (pos["x"], pos["y"], pos["z"], o["x"], o["y"], o["z"], o["w"], sz["x"],
                    sz["y"], sz["z"])
            sec, nsec = ts["sec"], ts["nsec"]
            if type(sec) is not int or type(nsec) is not int or \
                    any(type(v) not in _NUM for v in vals):
                return None
            meta = [(kv["key"], kv["value"]) for kv in ent.get("metadata") or ()]
            if any(type(a) is not str or type(b) is not str for a, b in meta):
                return None
            eid, frame, t = ent["id"], ent.get("frame_id") or "", sec * 10**9 + nsec
            if type(eid) is not str or type(frame) is not str:
                return None
        else:
            cube = ent.cubes[0]
            if not (cube.HasField("pose") and cube.HasField("size")):
                return None
            pos, o, sz = cube.pose.position, cube.pose.orientation, cube.size
            vals = (pos.x, pos.y, pos.z, o.x, o.y, o.z, o.w, sz.x, sz.y, sz.z)
            meta = [(kv.key, kv.value) for kv in ent.metadata]
            eid, frame = ent.id, ent.frame_id
            t = int(ent.timestamp.seconds) * 10**9 + int(ent.timestamp.nanos)
    except (KeyError, IndexError, TypeError, AttributeError):
        return None
    v = [float(x) for x in vals]
    return t, frame, eid, meta, tuple(v[:3]), tuple(v[3:7]), tuple(v[7:])


def _strict(ent: Any, k: int, ctx: Ctx) -> tuple:
    where = f"entities[{k}]"
    eid = get(ent, "id", ctx, where, required=False, default="")
    if not isinstance(eid, str):
        raise ctx.error(f"field '{where}.id' must be a string", f"{where}.id")
    meta = []
    for j, kv in enumerate(get(ent, "metadata", ctx, where, required=False, default=[]) or []):
        meta.append((text(kv, "key", ctx, f"{where}.metadata[{j}]"),
                     text(kv, "value", ctx, f"{where}.metadata[{j}]")))
    cw = f"{where}.cubes[0]"
    cube = get(ent, "cubes", ctx, where)[0]
    c, q = pose(submessage(cube, "pose", ctx, cw), ctx, f"{cw}.pose")
    size = vec3(submessage(cube, "size", ctx, cw), ctx, f"{cw}.size")
    return (time_ns(get(ent, "timestamp", ctx, where), ctx, f"{where}.timestamp"),
            text(ent, "frame_id", ctx, where, required=False), eid, meta, c, q, size)


def _meta_float(meta: dict, key: str, eid: str, k: int, ctx: Ctx) -> float:
    try:
        v = float(meta[key])
    except (KeyError, ValueError) as exc:
        raise ctx.error(f"entity '{eid}' metadata {key} {meta.get(key)!r} is not a number",
                        f"entities[{k}].metadata.{key}") from exc
    if not math.isfinite(v):
        raise ctx.error(f"entity '{eid}' metadata {key} is not finite",
                        f"entities[{k}].metadata.{key}")
    return v


def _scene(m: Any, ctx: Ctx, label_keys: tuple[str, ...], out: Extracted) -> None:
    for k, ent in enumerate(get(m, "entities", ctx, required=False, default=[]) or []):
        cubes = get(ent, "cubes", ctx, f"entities[{k}]", required=False, default=[]) or []
        if not len(cubes):
            continue  # texts, arrows...: not a box
        row = _fast(ent) or _strict(ent, k, ctx)
        t, frame, eid, pairs, c, q, size = row
        if not eid:
            raise ctx.error(f"scene entity {k} has no id", f"entities[{k}].id")
        meta = dict(pairs)
        yaw_hint = _meta_float(meta, "yaw", eid, k, ctx) if "yaw" in meta else None
        vel = None
        if "vx" in meta or "vy" in meta:
            vel = (_meta_float(meta, "vx", eid, k, ctx), _meta_float(meta, "vy", eid, k, ctx),
                   0.0)
        label = tuple(meta.get(key) for key in label_keys)
        out.boxes.add(BoxRow(t, frame, eid, label, c, q, size, vel, meta.get("source"),
                                yaw_hint, meta.get("missing", "")))


def num_or_nan(o: Any, key: str, ctx: Ctx, where: str = "") -> float:
    v = get(o, key, ctx, where, required=False, default=None)
    return math.nan if v is None else num(o, key, ctx, where)
