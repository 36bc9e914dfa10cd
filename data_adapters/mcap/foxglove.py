"""Foxglove schemas (JSON or protobuf) → intermediate rows: ``PoseInFrame``, ``FrameTransform``,
``FrameTransforms``, ``Odometry`` and ``SceneUpdate`` (entity = box: ``id`` track,
``timestamp`` box time, ``frame_id``, ``cubes[0]`` centre/orientation/size, metadata
``label_key`` class and ``source``, ``yaw`` / ``missing`` as written by navsim-lite)."""

from __future__ import annotations

import math
from typing import Any

from .decoding import Ctx, get, num, pose, quat, text, time_ns, vec3
from .rows import BoxRow, EgoRow, Extracted, Transform
from .schemas import FOX_ODOM_SCHEMA, POSE_SCHEMA, SCENE_SCHEMA, TF_SCHEMA, TFS_SCHEMA


def _tf(m: Any, ctx: Ctx, where: str = "") -> Transform:
    pre = f"{where}." if where else ""
    return Transform(time_ns(get(m, "timestamp", ctx, where), ctx, pre + "timestamp"),
                     text(m, "parent_frame_id", ctx, where), text(m, "child_frame_id", ctx, where),
                     vec3(get(m, "translation", ctx, where), ctx, pre + "translation"),
                     quat(get(m, "rotation", ctx, where), ctx, pre + "rotation"))


def extract(schema: str, msgs: list[tuple[int, Any]], path: str, topic: str, rig_frame: str,
            label_key: str, out: Extracted, role: str) -> None:
    """Append the rows of ``msgs`` (one channel, ``schema``) to ``out``. ``role``: ``tf``,
    ``ego`` or ``boxes`` (the same schema can serve either, e.g. FrameTransform)."""
    for log_time, m in msgs:
        ctx = Ctx(path, topic, log_time)
        if schema == TF_SCHEMA:
            tr = _tf(m, ctx)
            if role == "ego":
                out.ego.append(EgoRow(tr.t_ns, tr.parent, tr.child, tr.pos, tr.quat))
            else:
                out.transforms.append(tr)
        elif schema == TFS_SCHEMA:
            for i, item in enumerate(get(m, "transforms", ctx) or []):
                out.transforms.append(_tf(item, ctx, f"transforms[{i}]"))
        elif schema == POSE_SCHEMA:
            p, q = pose(get(m, "pose", ctx), ctx, "pose")
            out.ego.append(EgoRow(time_ns(get(m, "timestamp", ctx), ctx, "timestamp"),
                                  text(m, "frame_id", ctx), rig_frame, p, q))
        elif schema == FOX_ODOM_SCHEMA:
            p, q = pose(get(m, "pose", ctx), ctx, "pose")
            lv = get(m, "linear_velocity", ctx, required=False)
            out.ego.append(EgoRow(time_ns(get(m, "timestamp", ctx), ctx, "timestamp"),
                                  text(m, "frame_id", ctx),
                                  text(m, "body_frame_id", ctx) or rig_frame, p, q,
                                  None if lv is None else vec3(lv, ctx, "linear_velocity")))
        elif schema == SCENE_SCHEMA:
            out.box_msg_times.append(log_time)
            _scene(m, ctx, label_key, out)
        else:  # pragma: no cover - dispatch guarantees the schema
            raise ValueError(schema)


def _scene(m: Any, ctx: Ctx, label_key: str, out: Extracted) -> None:
    label_keys = [k.strip() for k in label_key.split(",") if k.strip()]
    for k, ent in enumerate(get(m, "entities", ctx, required=False, default=[]) or []):
        where = f"entities[{k}]"
        cubes = get(ent, "cubes", ctx, where, required=False, default=[]) or []
        if not len(cubes):
            continue  # texts, arrows...: not a box
        eid = str(get(ent, "id", ctx, where, required=False, default="") or "")
        if not eid:
            raise ctx.error(f"scene entity {k} has no id", f"{where}.id")
        meta = {}
        for j, kv in enumerate(get(ent, "metadata", ctx, where, required=False,
                                   default=[]) or []):
            meta[text(kv, "key", ctx, f"{where}.metadata[{j}]")] = text(
                kv, "value", ctx, f"{where}.metadata[{j}]")
        cube = cubes[0]
        cw = f"{where}.cubes[0]"
        c, q = pose(get(cube, "pose", ctx, cw), ctx, f"{cw}.pose")
        size = vec3(get(cube, "size", ctx, cw), ctx, f"{cw}.size")
        yaw_hint = None
        if "yaw" in meta:
            try:
                yaw_hint = float(meta["yaw"])
            except ValueError as exc:
                raise ctx.error(f"entity '{eid}' metadata yaw '{meta['yaw']}' is not a number",
                                f"{where}.metadata.yaw") from exc
            if not math.isfinite(yaw_hint):
                raise ctx.error(f"entity '{eid}' metadata yaw is not finite",
                                f"{where}.metadata.yaw")
        vel = None
        if "vx" in meta or "vy" in meta:
            try:
                vel = (float(meta["vx"]), float(meta["vy"]), 0.0)
            except (KeyError, ValueError) as exc:
                raise ctx.error(f"entity '{eid}' metadata vx/vy must both be numbers, got "
                                f"{meta.get('vx')!r}, {meta.get('vy')!r}",
                                f"{where}.metadata.vx") from exc
        label = next((meta[k] for k in label_keys if k in meta), "unknown")
        out.boxes.append(BoxRow(
            time_ns(get(ent, "timestamp", ctx, where), ctx, f"{where}.timestamp"),
            text(ent, "frame_id", ctx, where, required=False), eid,
            label, c, q, size, vel, meta.get("source"), yaw_hint, meta.get("missing", "")))


def num_or_nan(o: Any, key: str, ctx: Ctx, where: str = "") -> float:
    v = get(o, key, ctx, where, required=False, default=None)
    return math.nan if v is None else num(o, key, ctx, where)
