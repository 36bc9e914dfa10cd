"""One MCAP file (or one rosbag2 directory of split files) → a canonical :class:`Clip`.

Steps: pick the preset and the topics in use (:mod:`.select`, :mod:`.conventions`) while
scanning the container(s) once (:mod:`.container`), which decodes the channels every read uses
into rows as it goes (:mod:`.ros2_columns`, :mod:`.streamed`, :mod:`.foxglove`, :mod:`.ros2`);
decode the other channels in use the same way, build the tf tree (:mod:`.frames`) and assemble
the ego track and the boxes (:mod:`.assemble`).
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from data_adapters.canonical import Clip, VehicleGeometry
from data_adapters.canonical.files import READ_VERSIONS
from data_adapters.errors import InputError
from data_adapters.mcap.assemble import assemble_boxes, assemble_ego, ns_to_us
from data_adapters.mcap.container import Scan, stem
from data_adapters.mcap.conventions import (
    PRESETS,
    McapLayout,
    hints,
    pick_frame,
    vehicle_from_autoware,
)
from data_adapters.mcap.decoding import encoding_problems
from data_adapters.mcap.frames import TfTree
from data_adapters.mcap.rows import Extracted, Table
from data_adapters.mcap.schemas import (
    CLIP_RECORD,
    EGO_STATE_SCHEMA,
    VEHICLE_RECORD,
    base_name,
)
from data_adapters.mcap.select import Plan, read_plan
from data_adapters.mcap.streamed import StreamedChannel
from data_adapters.vehicle_option import parse_vehicle_option

_VEHICLE_KEYS = ("length", "width", "wheelbase", "rear_axle_to_bbox_center")


def given_fields(layout: McapLayout | dict | None) -> tuple[McapLayout, set[str]]:
    """A layout and the names of its fields the caller set (dict keys, or fields that differ
    from the defaults)."""
    if layout is None:
        return McapLayout(), set()
    if isinstance(layout, dict):
        opts = dict(layout)
        lay = McapLayout.from_options(opts)
        if opts:
            raise TypeError(f"unknown MCAP layout fields: {sorted(opts)}")
        return lay, set(layout)
    d = McapLayout()
    return layout, {f.name for f in fields(McapLayout) if getattr(layout, f.name) !=
                    getattr(d, f.name)}


def _extract(sc: Scan, topic: str, role: str, plan: Plan, out: Extracted,
              static: bool = False) -> None:
    """The rows of ``topic`` (in the ``role`` ego, boxes, tf or state) appended to ``out``."""
    for ch in sc.topics().get(topic, []):
        cols = sc.columns.get(ch.id)
        if cols is None:  # payloads kept undecoded: decoded now, the same way
            cols = StreamedChannel(sc.path, ch, sc.schemas.get(ch.schema_id),
                                   base_name(sc.schema_name(ch)), plan.label_keys)
            for t, data in sc.messages.pop(ch.id, []):
                cols.add(t, data)
        _append(out, cols.rows(role, plan.layout.label_key), static)


def _append(out: Extracted, rows: Extracted, static: bool) -> None:
    """The rows of one channel appended to ``out`` (its transforms marked ``static``)."""
    out.transforms.take(rows.transforms, static=static)
    out.ego.take(rows.ego)
    out.boxes.take(rows.boxes)
    out.box_msg_times.extend(rows.box_msg_times)
    out.states.take(rows.states)


def parse_vehicle(path: str, rec: dict[str, str]) -> VehicleGeometry | None:
    if rec.get("available", "true").lower() == "false":
        return None
    vals: dict[str, float | None] = {}
    for key in (*_VEHICLE_KEYS, "height"):
        raw = rec.get(key)
        if raw is None or raw == "":
            if key == "height":
                vals[key] = None
                continue
            raise InputError(f"metadata record '{VEHICLE_RECORD}' lacks '{key}'", file=path,
                             field=f"{VEHICLE_RECORD}.{key}")
        try:
            v = float(raw)
        except ValueError as exc:
            raise InputError(f"'{raw}' is not a number", file=path,
                             field=f"{VEHICLE_RECORD}.{key}") from exc
        ok = math.isfinite(v) and (v > 0 or key == "rear_axle_to_bbox_center")
        if not ok:
            what = "finite" if key == "rear_axle_to_bbox_center" else "positive finite"
            raise InputError(f"vehicle {key} must be a {what} number, got {raw}", file=path,
                             field=f"{VEHICLE_RECORD}.{key}")
        vals[key] = v
    return VehicleGeometry(vals["length"], vals["width"], vals["wheelbase"],
                           vals["rear_axle_to_bbox_center"], vals["height"])


def _parse_int(path: str, rec: dict[str, str], key: str) -> int:
    """The integer field ``key`` of the clip record; it must fit in int64 (times are int64)."""
    try:
        v = int(rec[key])
    except KeyError as exc:
        raise InputError(f"metadata record '{CLIP_RECORD}' lacks '{key}'", file=path,
                         field=f"{CLIP_RECORD}.{key}") from exc
    except ValueError as exc:
        raise InputError(f"'{rec[key]:.40}' is not an integer", file=path,
                         field=f"{CLIP_RECORD}.{key}") from exc
    if not -(2**63) <= v < 2**63:
        raise InputError(f"{rec[key]:.40} is out of the int64 range", file=path,
                         field=f"{CLIP_RECORD}.{key}")
    return v


def read_clip(path: str | os.PathLike, *, layout: McapLayout | dict | None = None,
              preset: str = "auto", vehicle: VehicleGeometry | dict | None = None,
              vehicle_info: str | os.PathLike | None = None,
              clip_defaults: dict | None = None, allow_truncated: bool = False,
              files: list[str] | None = None) -> Clip:
    """Read one MCAP file (or the split ``files`` of one rosbag2 recording at ``path``) as a
    canonical :class:`Clip`.

    ``preset``: ``auto`` (detect), ``navsim``, ``nuscenes``, ``foxglove`` or ``autoware``;
    ``layout`` fields override the preset's. ``vehicle`` / ``vehicle_info`` (Autoware's
    ``vehicle_info.param.yaml``) stand in for a missing ``navsim.vehicle`` record;
    ``clip_defaults`` (``clip_id``, ``source``, ``time_offset_ns``) for a missing
    ``navsim.clip`` (default: the file or directory name, offset 0 = the log's own clock in
    µs). ``allow_truncated`` keeps the messages read before a truncation."""
    path = str(path)
    given, given_names = given_fields(layout)
    if preset not in ("auto", *PRESETS):
        raise ValueError(f"unknown MCAP preset {preset!r} (choose auto, {', '.join(PRESETS)})")
    plan = read_plan(path, files or [path], given, given_names, preset, allow_truncated)
    sc, lay = plan.scan, plan.layout
    rows, boxes, states, seen = _decode_topics(path, plan)
    sc.messages.clear()  # payloads and decoders no longer needed
    sc.columns.clear()
    # frames
    tf = rows.transforms.columns()
    present = set(tf["parent"]) | set(tf["child"]) | seen
    world = pick_frame(lay.world_frame, present)
    rig = pick_frame(lay.rig_frame, present)

    # metadata records
    off, crec = _clip_record(path, sc, clip_defaults, files)
    _check_offset(path, off, rows, boxes)
    tree = _tf_tree(rows, off)
    clip_id, attrs = _clip_id_attrs(path, crec)

    ego, notes = assemble_ego(path, rows.ego, tree, states, world, rig, off,
                              plan.ego_topic or lay.tf_topic, hints(sc))
    veh = _vehicle(path, sc, vehicle, vehicle_info)
    obstacles, span, more = assemble_boxes(path, boxes, tree, world, off, plan.box_topic or "",
                                           lay.duplicate_ids)
    for w in notes + more + rows.warnings + boxes.warnings:
        warnings.warn(f"{path}: {w}", stacklevel=2)
    lo, hi = _label_span(path, crec, span)
    return Clip(clip_id=clip_id, source=crec.get("source") or "mcap", ego=ego,
                obstacles=obstacles, vehicle=veh, label_t_min_us=lo, label_t_max_us=hi,
                attrs=attrs)


def _decode_topics(path: str, plan: Plan) -> tuple[Extracted, Extracted, Table, set[str]]:
    """The rows of the topics in use: ego poses (and tf, only when the poses or boxes need
    it), boxes, ego states; and the frame names the poses and boxes name."""
    sc, lay = plan.scan, plan.layout
    ego_topic, box_topic, state_topic = plan.ego_topic, plan.box_topic, plan.state_topic
    problems = encoding_problems(sc, [ch for t in (ego_topic, box_topic, state_topic) if t
                                      for ch in sc.topics().get(t, [])])
    if problems:
        raise InputError("cannot decode: " + "; ".join(problems), file=path)
    rows = Extracted()
    if ego_topic is not None:
        _extract(sc, ego_topic, "ego", plan, rows)
    boxes = Extracted()
    if box_topic is not None:
        _extract(sc, box_topic, "boxes", plan, boxes)
    states = Extracted()
    if state_topic is not None:
        for ch in sc.topics()[state_topic]:
            if ch.message_encoding != "json":
                raise InputError(f"channel {ch.id} '{state_topic}': {EGO_STATE_SCHEMA} must be "
                                 f"json, got '{ch.message_encoding}'", file=path)
        _extract(sc, state_topic, "state", plan, states)
    ego, box = rows.ego.columns(), boxes.boxes.columns()
    ego_frames, box_frames = set(ego["parent"]), set(box["frame"])
    seen = ego_frames | box_frames | (set(ego["child"]) - {""})
    world0, rig0 = pick_frame(lay.world_frame, seen), pick_frame(lay.rig_frame, seen)
    need_tf = not rows.ego or bool((ego_frames | box_frames) - {world0, rig0})
    if need_tf:
        problems = encoding_problems(sc, [ch for t in plan.tf_topics for ch in sc.topics()[t]])
        if problems:
            raise InputError("cannot decode: " + "; ".join(problems), file=path)
        for t in plan.tf_topics:
            _extract(sc, t, "tf", plan, rows, static=(t == lay.tf_static_topic))
    return rows, boxes, states.states, seen


def _check_offset(path: str, off: int, rows: Extracted, boxes: Extracted) -> None:
    """Every message time minus ``off`` (ns) must stay in int64, or the µs times wrap."""
    tf = rows.transforms.columns()
    parts = [rows.ego.columns()["t_ns"], tf["t_ns"][~tf["static"]],
             boxes.boxes.columns()["t_ns"], np.asarray(boxes.box_msg_times, dtype=np.int64)]
    parts = [p for p in parts if p.size]
    if not parts:
        return
    lo, hi = min(int(p.min()) for p in parts), max(int(p.max()) for p in parts)
    if not (-(2**63) <= lo - off and hi - off + 500 < 2**63):
        raise InputError(f"{off} puts the message times ({lo}..{hi} ns) out "
                         f"of the int64 range", file=path, field=f"{CLIP_RECORD}.time_offset_ns")


def _tf_tree(rows: Extracted, off: int) -> TfTree:
    """The transforms of ``rows`` as a tree, times in µs on the clip clock (``off``: the clip's
    time offset, ns)."""
    tree = TfTree()
    tf = rows.transforms.pop_columns()  # (the tree keeps its own arrays)
    static = tf["static"]
    for i in np.flatnonzero(static):  # in file order: a later static transform replaces one
        tree.add_static(tf["parent"][i], tf["child"][i], tf["pos"][i], tf["quat"][i])
    dyn = np.flatnonzero(~static)
    if dyn.size:
        edges: dict[tuple[str, str], list[int]] = {}
        for i, key in zip(dyn.tolist(), zip(tf["parent"][dyn], tf["child"][dyn])):
            edges.setdefault(key, []).append(i)
        t_us = ns_to_us(tf["t_ns"], off)
        for (parent, child), idx in edges.items():
            sel = slice(None) if len(idx) == len(t_us) else idx  # one edge: no copies
            tree.add(parent, child, t_us[sel], tf["pos"][sel], tf["quat"][sel])
    return tree


def _clip_id_attrs(path: str, crec: dict[str, str]) -> tuple[str, dict[str, Any]]:
    """The clip id and attributes of the clip record."""
    clip_id = crec.get("clip_id") or ""
    if not clip_id:
        raise InputError(f"metadata record '{CLIP_RECORD}' has an empty clip_id", file=path,
                         field=f"{CLIP_RECORD}.clip_id")
    attrs: dict[str, Any] = {}
    if crec.get("attrs"):
        try:
            attrs = json.loads(crec["attrs"])
        except ValueError as exc:
            raise InputError("attrs is not a JSON object", file=path,
                             field=f"{CLIP_RECORD}.attrs") from exc
    return clip_id, attrs


def _label_span(path: str, crec: dict[str, str], span: tuple[int, int] | None
                ) -> tuple[int | None, int | None]:
    """The label span (µs): from the clip record, else the span of the boxes (``span``)."""
    labels = crec.get("labels")
    if labels == "absent":
        lo = hi = None
    elif labels == "present":
        lo = _parse_int(path, crec, "label_t_min_us")
        hi = _parse_int(path, crec, "label_t_max_us")
        if hi < lo:
            raise InputError("label_t_max_us < label_t_min_us", file=path,
                             field=f"{CLIP_RECORD}.label_t_max_us")
    elif labels is None:
        lo, hi = span if span is not None else (None, None)
    else:
        raise InputError(f"labels must be 'present' or 'absent', got '{labels}'", file=path,
                         field=f"{CLIP_RECORD}.labels")
    return lo, hi


def _clip_record(path: str, sc: Scan, clip_defaults: dict | None,
                 files: list[str] | None) -> tuple[int, dict[str, str]]:
    if CLIP_RECORD in sc.metadata:
        crec = dict(sc.metadata[CLIP_RECORD])
        if clip_defaults:
            for k, v in clip_defaults.items():
                crec.setdefault(k, str(v))
    else:
        crec = {"clip_id": Path(path).name if files else stem(Path(path)),
                "time_offset_ns": "0"}
        crec.update({k: str(v) for k, v in (clip_defaults or {}).items()})
    version = crec.get("schema_version")
    if version is not None and version not in READ_VERSIONS:
        raise InputError(f"schema version '{version:.40}' is not one this toolkit reads (it "
                         f"reads {', '.join(READ_VERSIONS)}): another version of navsim-lite "
                         f"wrote it", file=path, field=f"{CLIP_RECORD}.schema_version")
    return _parse_int(path, crec, "time_offset_ns"), crec


def _vehicle(path: str, sc: Scan, vehicle: Any, vehicle_info: Any) -> VehicleGeometry | None:
    if VEHICLE_RECORD in sc.metadata:
        return parse_vehicle(path, sc.metadata[VEHICLE_RECORD])
    if vehicle is not None:
        return parse_vehicle_option(vehicle, f"{path} (vehicle option)")
    if vehicle_info is not None:
        return vehicle_from_autoware(vehicle_info)
    raise InputError(f"missing metadata record '{VEHICLE_RECORD}' (ego length, width, "
                     f"wheelbase, rear_axle_to_bbox_center): give -o vehicle=L,W,WB,LR "
                     f"(metres: length, width, wheelbase, rear axle to box centre) or "
                     f"-o vehicle_info=vehicle_info.param.yaml (Autoware)", file=path)
