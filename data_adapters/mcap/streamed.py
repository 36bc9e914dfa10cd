"""Channels decoded one message at a time while the container is read: JSON and protobuf
(the foxglove schemas, ``navsim.EgoState``) and the ROS 2 types without a fixed column layout
(:mod:`.ros2_columns` has those), so that a long clip's payloads are never all held at once.

A :class:`StreamedChannel` reduces each message to rows (:mod:`.foxglove`, :mod:`.ros2`) as it
arrives. What is settled only once the whole file is read is settled in :meth:`rows`: whether
a FrameTransform topic is the ego's (ego rows) or part of the tf tree (transforms), and which
entity-metadata key gives a box's class (the preset may be known only at the end). The first
bad message stops decoding, and :meth:`rows` raises its error, so that a broken channel the
clip does not use is never reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from data_adapters.errors import InputError
from data_adapters.mcap import foxglove, ros2
from data_adapters.mcap.decoding import Ctx, get, message_decoder, num, time_ns
from data_adapters.mcap.rows import Extracted, StateRow
from data_adapters.mcap.schemas import (
    EGO_STATE_SCHEMA,
    FOX_ODOM_SCHEMA,
    KNOWN_SCHEMAS,
    POSE_SCHEMA,
    ROS_MARKERS,
    SCENE_SCHEMA,
    TF_SCHEMA,
    TFS_SCHEMA,
)

FOXGLOVE_SCHEMAS = (TF_SCHEMA, TFS_SCHEMA, POSE_SCHEMA, FOX_ODOM_SCHEMA, SCENE_SCHEMA)
_STATE_NUMBERS = ("vx", "vy", "speed", "yaw")


@dataclass(frozen=True)
class Streaming:
    """Which kept channels of a schema the adapter reads are decoded during the pass:
    those of ``topics``, or with ``topics`` None all of them but MarkerArray topics not asked
    for (often debug drawings). ``label_keys``: see :class:`StreamedChannel`.
    Channels of a fixed ROS 2 layout are always decoded during the pass."""

    label_keys: tuple[str, ...]
    topics: frozenset[str] | None = None

    def wants(self, topic: str, schema: str, asked: set[str]) -> bool:
        if schema not in KNOWN_SCHEMAS:
            return False
        if self.topics is not None:
            return topic in self.topics
        return schema != ROS_MARKERS or topic in asked


def split_keys(label_key: str) -> tuple[str, ...]:
    """``'category, label_class'`` → ``('category', 'label_class')``."""
    return tuple(k.strip() for k in label_key.split(",") if k.strip())


class StreamedChannel:
    """The rows of one channel, decoded as its messages are added (:meth:`add`).

    ``label_keys``: every entity-metadata key that may name a box's class (all presets' and
    the caller's); each box keeps its values for these until :meth:`rows` picks the key."""

    def __init__(self, path: str, ch: Any, schema: Any, schema_base: str,
                 label_keys: tuple[str, ...]) -> None:
        self.path, self.topic, self.schema = path, ch.topic, schema_base
        self.label_keys = label_keys
        self.out = Extracted()
        self.error: Exception | None = None
        self._decode = None
        try:
            self._decode = message_decoder(path, ch, schema)
        except InputError as exc:
            self.error = exc

    def add(self, log_time: int, data: bytes) -> None:
        if self.error is not None:
            return
        try:
            m = self._decode(log_time, data)
            msgs = ((log_time, m),)
            if self.schema == EGO_STATE_SCHEMA:
                self.out.states.add(_state_row(self.path, self.topic, log_time, m))
            elif self.schema in FOXGLOVE_SCHEMAS:
                foxglove.extract(self.schema, msgs, self.path, self.topic, self.label_keys,
                                 self.out)
            else:
                ros2.extract(self.schema, msgs, self.path, self.topic, self.out)
        except Exception as exc:  # noqa: BLE001 - kept, and raised by rows() (see the module)
            self.error = exc

    def rows(self, role: str = "", label_key: str = "label_class") -> Extracted:
        """All rows, handed over (static flags False). ``role`` ``ego``: FrameTransforms are
        ego poses; ``label_key``: the metadata keys tried, in order, for a box's class
        (``unknown`` when none is present). Raises the first bad message's error."""
        if self.error is not None:
            raise self.error
        out, self.out = self.out, Extracted()
        if role == "ego" and self.schema == TF_SCHEMA:
            tf = out.transforms.pop_columns()
            n = len(tf["t_ns"])
            out.ego.extend(t_ns=tf["t_ns"], parent=tf["parent"], child=tf["child"],
                           pos=tf["pos"], quat=tf["quat"], vel_body=np.full((n, 3), np.nan),
                           has_vel_body=np.zeros(n, dtype=bool))
        if self.schema == SCENE_SCHEMA and len(out.boxes):
            _resolve_labels(out, self.label_keys, split_keys(label_key))
        return out


def _resolve_labels(out: Extracted, have: tuple[str, ...], keys: tuple[str, ...]) -> None:
    """Each box's label tuple (values for ``have``) → the value of the first of ``keys``
    present, else ``unknown``."""
    if not set(keys) <= set(have):  # pragma: no cover - the scan is given every candidate
        raise ValueError(f"label keys {keys} were not all kept ({have})")
    pos = [have.index(k) for k in keys]
    col = out.boxes.columns()["label"]  # (a view: changed in place)
    names: dict[tuple, str] = {}
    res = []
    for v in col.tolist():
        name = names.get(v)
        if name is None:
            name = names[v] = next((v[p] for p in pos if v[p] is not None), "unknown")
        res.append(name)
    col[:] = res


def _state_row(path: str, topic: str, t: int, m: Any) -> StateRow:
    """An ego-state message reduced to the fields the ego track reads (states are held until
    the poses are known; a whole decoded message costs ~1.7 kB)."""
    ctx = Ctx(path, topic, t)
    if not isinstance(m, dict):
        raise InputError(f"message on '{topic}' at log time {t} ns is not a JSON object",
                         file=path, field=topic)
    tu = m.get("t_us")
    if tu is None:
        ref, from_stamp = time_ns(get(m, "timestamp", ctx), ctx, "timestamp"), True
    elif isinstance(tu, bool) or not isinstance(tu, int):
        raise ctx.error(f"field 't_us' must be an integer, got {tu!r:.40}", "t_us")
    elif not -(2**63) <= tu < 2**63:
        raise ctx.error(f"field 't_us' is out of the int64 range ({tu!r:.40})", "t_us")
    else:
        ref, from_stamp = tu, False
    vals = [math.nan if m.get(k) is None else num(m, k, ctx) for k in _STATE_NUMBERS]
    if m.get("yaw") is not None and not math.isfinite(vals[3]):  # (NaN stands for absent)
        raise ctx.error(f"field 'yaw' is not finite ({vals[3]})", "yaw")
    return StateRow(ref, from_stamp, *vals, m.get("pose_z_valid") is False)
