"""Which topics a clip is read from: the preset (given or detected), the layout, and the ego,
box, ego-state and tf topics, chosen from the channels and schemas alone.

For a plain file with a summary the choice is made from the summary first, so the one pass over
the records keeps only the payloads of the chosen topics (a bag full of camera or debug-marker
topics costs no memory for them); without a summary, payloads of every topic with a schema the
adapter reads are kept until the choice is made.
"""

from __future__ import annotations

from dataclasses import dataclass

from data_adapters.errors import InputError
from data_adapters.mcap.container import Channel, Scan, scan, summary_scan
from data_adapters.mcap.conventions import (
    PRESET_DEFS,
    McapLayout,
    Preset,
    detect_preset,
    hints,
    label_candidates,
    resolve_layout,
)
from data_adapters.mcap.schemas import (
    BOX_SCHEMAS,
    EGO_STATE_SCHEMA,
    FOX_ODOM_SCHEMA,
    POSE_SCHEMAS,
    ROS_MARKERS,
    ROS_ODOM,
    ROS_TF,
    TF_SCHEMA,
    TF_SCHEMAS,
    TFS_SCHEMA,
    base_name,
)
from data_adapters.mcap.streamed import Streaming


@dataclass
class Plan:
    scan: Scan
    layout: McapLayout
    preset: Preset
    tf_topics: list[str]
    ego_topic: str | None
    box_topic: str | None
    state_topic: str | None

    label_keys: tuple[str, ...] = ()  # what the scan kept of each box's metadata

    def topics(self) -> set[str]:
        return {t for t in (*self.tf_topics, self.ego_topic, self.box_topic, self.state_topic)
                if t}

    def decoded(self) -> frozenset[str]:
        """The topics every read decodes: ego, boxes, states, and tf without an ego topic (with
        one, tf is read only when the poses or boxes name another frame)."""
        tf = () if self.ego_topic else tuple(self.tf_topics)
        return frozenset(t for t in (*tf, self.ego_topic, self.box_topic, self.state_topic)
                         if t)


def merge_scans(scans: list[Scan], path: str) -> Scan:
    """Split files of one rosbag2 recording → one scan (channel ids renumbered per file)."""
    if len(scans) == 1:
        return scans[0]
    out = Scan(path)
    for k, s in enumerate(scans):
        for cid, ch in s.channels.items():
            new = k * 1_000_000 + cid
            sid = k * 1_000_000 + ch.schema_id
            if ch.schema_id in s.schemas:
                out.schemas[sid] = s.schemas[ch.schema_id]
            out.channels[new] = Channel(new, ch.topic, ch.message_encoding, sid)
            if cid in s.columns:
                out.columns[new] = s.columns[cid]
            else:
                out.messages[new] = s.messages.get(cid, [])
            out.counts[new] = s.counts.get(cid, 0)
        out.metadata.update(s.metadata)
        out.truncated = out.truncated or s.truncated
    return out


def read_plan(path: str, files: list[str], given: McapLayout, given_names: set[str],
              preset: str, allow_truncated: bool) -> Plan:
    """Scan the file(s) once, keeping the messages of the topics in use (the ones every read
    decodes are decoded during the pass), and return the plan."""
    named = {getattr(given, k) for k in given_names if k.endswith("_topic")}
    labels = label_candidates(given)
    keep, known, streaming = named, True, Streaming(labels)
    heads = [summary_scan(f) for f in files]
    if all(h is not None for h in heads):
        first = select(merge_scans(heads, path), given, given_names, preset)
        keep, known = named | first.topics(), False
        streaming = Streaming(labels, first.decoded())
    sc = merge_scans([scan(f, keep, allow_truncated, known, streaming) for f in files], path)
    plan = select(sc, given, given_names, preset)
    if not plan.topics() <= keep and not known:  # the summary missed a channel or a record
        sc = merge_scans([scan(f, keep | plan.topics(), allow_truncated, True,
                               Streaming(labels)) for f in files], path)
        plan = select(sc, given, given_names, preset)
    plan.label_keys = labels
    return plan


def select(sc: Scan, given: McapLayout, given_names: set[str], preset: str) -> Plan:
    name = preset if preset != "auto" else detect_preset(sc)
    if name is None:
        raise InputError(f"no driving topics found (no ego pose, tf or box schema the adapter "
                         f"reads); the file holds: {sc.describe()}{hints(sc)}", file=sc.path)
    pre = PRESET_DEFS[name]
    lay = resolve_layout(given, given_names, name)

    # topics in use
    tf_topics = [t for t in (lay.tf_topic, lay.tf_static_topic) if t in sc.topics()]
    for t in tf_topics:
        _channels_for(sc, t, TF_SCHEMAS + (TF_SCHEMA,))
    # discovery by schema: with a tf tree only velocity-bearing Odometry is taken for the ego
    # (a lone PoseStamped may be a goal), and MarkerArray topics (often debug drawings) only
    # when named
    pose_auto = (FOX_ODOM_SCHEMA, ROS_ODOM) if tf_topics else POSE_SCHEMAS
    ego_topic = _pick_topic(sc, lay.pose_topic, pre.pose_topics if "pose_topic" not in
                            given_names else (), POSE_SCHEMAS, pre.any_topic,
                            set(tf_topics), "ego pose", "pose_topic" in given_names, pose_auto)
    if ego_topic is not None:
        _channels_for(sc, ego_topic, POSE_SCHEMAS)
    if ego_topic is None and pre.any_topic:  # a tf-like topic under another name
        extra = [t for t, ch in sc.topics().items() if t not in tf_topics and
                 base_name(sc.schema_name(ch[0])) in (TFS_SCHEMA, ROS_TF)]
        tf_topics += sorted(extra)
    box_topic = _pick_topic(sc, lay.obstacles_topic, pre.box_topics if "obstacles_topic" not in
                            given_names else (), BOX_SCHEMAS, pre.any_topic, set(), "obstacle",
                            "obstacles_topic" in given_names,
                            tuple(b for b in BOX_SCHEMAS if b != ROS_MARKERS))
    if box_topic is not None:
        _channels_for(sc, box_topic, BOX_SCHEMAS)
    state_topic = lay.state_topic if lay.state_topic in sc.topics() else None
    if state_topic is not None:
        _channels_for(sc, state_topic, (EGO_STATE_SCHEMA,))
    if ego_topic is None and not tf_topics:
        raise InputError(f"no ego pose: neither a pose topic ('{lay.pose_topic or '(none)'}' "
                         f"or one with a pose schema) nor a tf topic ('{lay.tf_topic}') is in "
                         f"the file; it holds: {sc.describe()}{hints(sc)}", file=sc.path)

    return Plan(sc, lay, pre, tf_topics, ego_topic, box_topic, state_topic)


def _channels_for(sc: Scan, topic: str, allowed: tuple[str, ...]) -> list:
    """The channels of ``topic``; InputError when a schema is not one of ``allowed`` or does not
    fit the encoding (ROS 2 ``pkg/msg/Type`` schemas are cdr, foxglove/navsim ones json or
    protobuf)."""
    chans = sc.topics().get(topic, [])
    for ch in chans:
        raw = sc.schema_name(ch)
        name = base_name(raw)
        ros_schema = "/" in name
        fits = not (ros_schema and ch.message_encoding in ("json", "protobuf"))
        if name not in allowed or not fits:
            what = f"schema '{raw or '(none)'}'"
            if name in allowed:
                what += f" with message encoding '{ch.message_encoding}'"
            raise InputError(f"topic '{topic}' has {what}, expected "
                             f"{' or '.join(repr(a) for a in allowed)}"
                             f"{' (cdr)' if ros_schema else ''}", file=sc.path)
    return chans


def _pick_topic(sc: Scan, explicit: str, candidates: tuple[str, ...], allowed: tuple[str, ...],
                any_topic: bool, exclude: set[str], role: str,
                given: bool = False, auto: tuple[str, ...] = ()) -> str | None:
    """The topic to read for ``role``: the explicit one when present, else the first present
    candidate, else (heterogeneous presets) the single topic of the highest-priority schema."""
    topics = sc.topics()
    for t in (explicit, *candidates):
        if t and t in topics:
            return t
    if explicit and given:
        raise InputError(f"{role} topic '{explicit}' is not in the file; it holds: "
                         f"{sc.describe()}", file=sc.path)
    if not any_topic:
        return None
    by_schema: dict[str, list[str]] = {}
    for t, chans in topics.items():
        if t in exclude:
            continue
        name = base_name(sc.schema_name(chans[0]))
        if name in auto:
            by_schema.setdefault(name, []).append(t)
    for name in auto:
        found = sorted(by_schema.get(name, []))
        if len(found) == 1:
            return found[0]
        if len(found) > 1:
            raise InputError(f"several {role} topics with schema '{name}': "
                             f"{', '.join(found)}; choose one with -o "
                             f"{'pose_topic' if role == 'ego pose' else 'obstacles_topic'}=…",
                             file=sc.path)
    return None
