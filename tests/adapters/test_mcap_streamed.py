"""Channels decoded during the container pass (data_adapters/mcap/streamed.py): the payloads
of the topics every read decodes are never held; what the pass cannot settle (a FrameTransform
topic's role, the class key of a box) is settled afterwards; a read from a file without a
summary (every known channel decoded during the pass) gives the same clip as one with a
summary; broken messages on channels the clip does not use are never reported."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import zstandard

from data_adapters import mcap as M
from data_adapters.canonical import Clip, EgoPoses, Obstacles, VehicleGeometry
from data_adapters.errors import InputError
from data_adapters.mcap.conventions import McapLayout
from data_adapters.mcap.select import read_plan
from data_adapters.mcap.streamed import StreamedChannel
from tests.fixtures.layouts import (
    _Out,
    _ts,
    _xyz,
    _xyzw,
    write_foxglove_sdk,
    write_nuscenes_layout,
)

VEH = dict(length=4.8, width=2.0, wheelbase=2.9, rear_axle_to_bbox_center=1.4)
PB = M.protobuf_available()[1]


def _clip() -> Clip:
    t = 1_000_000 + np.arange(30, dtype=np.int64) * 100_000
    ego = EgoPoses(t, 3.0 * np.arange(30), np.zeros(30), np.zeros(30))
    tb = t[::3]
    n = tb.size
    obs = Obstacles(np.concatenate([tb, tb]), np.array(["a"] * n + ["b"] * n, dtype=object),
                    np.array(["car"] * n + ["pedestrian"] * n, dtype=object),
                    np.concatenate([np.full(n, 40.0), np.full(n, 12.0)]),
                    np.concatenate([np.full(n, 3.5), np.full(n, -4.0)]), np.zeros(2 * n),
                    np.concatenate([np.full(n, 4.5), np.full(n, 0.6)]),
                    np.concatenate([np.full(n, 1.9), np.full(n, 0.6)]))
    return Clip("c1", "mcap", ego, obs, VehicleGeometry(**VEH), label_t_min_us=int(t[0]),
                label_t_max_us=int(t[-1]))


def _without_summary(path: Path) -> Path:
    """The same bytes compressed as a whole (a whole-file compressed MCAP is read without its
    summary: no plan is known during the pass)."""
    out = path.with_name(path.name + ".zstd")
    out.write_bytes(zstandard.ZstdCompressor().compress(path.read_bytes()))
    return out


def _plan(path: Path, **layout):
    given = McapLayout(**layout)
    return read_plan(str(path), [str(path)], given, set(layout), "auto", False)


def _same(a: Clip, b: Clip) -> None:
    for part in ("ego", "obstacles"):
        for f in dataclasses.fields(getattr(a, part)):
            va, vb = getattr(getattr(a, part), f.name), getattr(getattr(b, part), f.name)
            if va is None or vb is None:
                assert va is None and vb is None, (part, f.name)
            else:
                assert np.array_equal(va, vb, equal_nan=va.dtype.kind == "f"), (part, f.name)
    assert (a.label_t_min_us, a.label_t_max_us) == (b.label_t_min_us, b.label_t_max_us)


def test_the_decoded_topics_keep_no_payloads(tmp_path):
    """With a summary, the ego, box and state topics are decoded during the pass; /tf keeps
    its payloads (read only when a frame needs it). Without one, every channel of a known
    schema is decoded during the pass."""
    p = M.write_clip(_clip(), tmp_path / "c1.mcap")
    plan = _plan(p)
    sc = plan.scan
    by_topic = {ch.topic: ch.id for ch in sc.channels.values()}
    for topic in ("/ego/pose", "/obstacles", "/ego/state"):
        assert isinstance(sc.columns.get(by_topic[topic]), StreamedChannel), topic
        assert by_topic[topic] not in sc.messages
    assert by_topic["/tf"] in sc.messages and by_topic["/tf"] not in sc.columns
    sc2 = _plan(_without_summary(p)).scan
    assert not sc2.messages and len(sc2.columns) == len(sc2.channels) == 4


@pytest.mark.parametrize("layout", ["navsim", "nuscenes", "foxglove_json", "foxglove_protobuf"])
def test_with_and_without_a_summary_the_clip_is_the_same(tmp_path, layout):
    c = _clip()
    if layout == "navsim":
        p = M.write_clip(c, tmp_path / "c.mcap", box_frame="rig")
    elif layout == "nuscenes":
        p = write_nuscenes_layout(c, tmp_path / "c.mcap")
    else:
        if layout == "foxglove_protobuf" and not PB:
            pytest.skip("needs mcap-protobuf-support and foxglove-schemas-protobuf")
        p = write_foxglove_sdk(c, tmp_path / "c.mcap", encoding=layout.split("_")[1])
    a = M.read_clip(p, vehicle=VEH)
    b = M.read_clip(_without_summary(p), vehicle=VEH)
    _same(a, b)
    assert sorted(set(a.obstacles.label_class)) == ["car", "pedestrian"]
    assert a.obstacles.x.min() > 10.0 and len(a.obstacles) == len(c.obstacles)


def _two_keys(path: Path) -> Path:
    """/ego/pose and /obstacles (navsim topics) whose entities carry a class under
    ``label_class``, ``category`` and ``kind``, each different."""
    out = _Out(path, "json")
    c = _clip()
    for i, t in enumerate(c.ego.t_us.tolist()):
        ns = t * 1000
        out.write("/ego/pose", "foxglove.PoseInFrame", {
            "timestamp": _ts(ns), "frame_id": "world", "pose": {
                "position": _xyz((c.ego.x[i], 0, 0)), "orientation": _xyzw((0, 0, 0, 1))}}, ns)
        if i % 3 == 0:
            out.write("/obstacles", "foxglove.SceneUpdate", {"entities": [{
                "timestamp": _ts(ns), "id": "a", "frame_id": "world",
                "metadata": [{"key": "kind", "value": "van"},
                             {"key": "category", "value": "vehicle.car"},
                             {"key": "label_class", "value": "car"}],
                "cubes": [{"pose": {"position": _xyz((50.0, 3.5, 0)),
                                    "orientation": _xyzw((0, 0, 0, 1))},
                           "size": _xyz((4.5, 1.9, 1.5))}]}]}, ns)
    return out.close()


@pytest.mark.parametrize("summary", [True, False])
def test_the_class_key_is_chosen_after_the_pass(tmp_path, summary):
    p = _two_keys(tmp_path / "k.mcap")
    if not summary:
        p = _without_summary(p)
    read = lambda **kw: set(M.read_clip(p, vehicle=VEH, **kw).obstacles.label_class)  # noqa: E731
    assert read() == {"car"}  # navsim preset: label_class
    assert read(layout={"label_key": "kind"}) == {"van"}
    assert read(layout={"label_key": "missing_key,category"}) == {"vehicle.car"}
    assert read(layout={"label_key": "missing_key"}) == {"unknown"}


def _static_sensor_frame(path: Path) -> Path:
    """Ego poses world→rig on /tf, rig→lidar once on /tf_static (JSON FrameTransforms), boxes
    in ``lidar`` at every tenth ego time."""
    out = _Out(path, "json")
    c = _clip()
    ts = c.ego.t_us.tolist()
    out.write("/tf_static", "foxglove.FrameTransform", {
        "timestamp": _ts(ts[0] * 1000), "parent_frame_id": "rig", "child_frame_id": "lidar",
        "translation": _xyz((1.0, 0.0, 1.8)), "rotation": _xyzw((0, 0, 0, 1))}, ts[0] * 1000)
    for i, t in enumerate(ts):
        ns = t * 1000
        out.write("/tf", "foxglove.FrameTransform", {
            "timestamp": _ts(ns), "parent_frame_id": "world", "child_frame_id": "rig",
            "translation": _xyz((c.ego.x[i], 0, 0)), "rotation": _xyzw((0, 0, 0, 1))}, ns)
        if i % 10 == 0:
            out.write("/obstacles", "foxglove.SceneUpdate", {"entities": [{
                "timestamp": _ts(ns), "id": "a", "frame_id": "lidar",
                "metadata": [{"key": "label_class", "value": "car"}],
                "cubes": [{"pose": {"position": _xyz((20.0, 0.0, -1.0)),
                                    "orientation": _xyzw((0, 0, 0, 1))},
                           "size": _xyz((4.5, 1.9, 1.5))}]}]}, ns)
    return out.close()


def test_a_json_tf_static_transform_holds_at_every_time(tmp_path):
    """A FrameTransform on the tf_static topic is static, as a TFMessage there is: boxes in
    the sensor frame resolve at every time, not only at the transform's own stamp."""
    p = _static_sensor_frame(tmp_path / "s.mcap")
    clip = M.read_clip(p, vehicle=VEH, preset="navsim", layout={"pose_topic": ""})
    o = clip.obstacles
    assert len(o) == 3
    np.testing.assert_allclose(o.x, np.asarray(_clip().ego.x[::10]) + 21.0)


def _with_broken_extra_topic(path: Path) -> Path:
    """The navsim clip plus a SceneUpdate topic the navsim preset does not read, whose second
    message is not JSON."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    src = M.write_clip(_clip(), path.with_name("src.mcap"), compression="none")
    with open(src, "rb") as fh, open(path, "wb") as out:
        reader = make_reader(fh)
        w = Writer(out)
        w.start()
        sids, cids = {}, {}
        for name, rec in ((m.name, m.metadata) for m in reader.iter_metadata()):
            w.add_metadata(name, rec)
        for schema, ch, msg in reader.iter_messages():
            if schema.id not in sids:
                sids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if ch.id not in cids:
                cids[ch.id] = w.register_channel(ch.topic, ch.message_encoding,
                                                 sids[schema.id])
            w.add_message(cids[ch.id], msg.log_time, msg.data, msg.publish_time)
        extra = w.register_channel("/debug/boxes", "json", sids[next(
            s.id for s in reader.get_summary().schemas.values()
            if s.name == "foxglove.SceneUpdate")])
        w.add_message(extra, 1_000_000_000, json.dumps({"entities": []}).encode(), 0)
        w.add_message(extra, 1_100_000_000, b"{not json", 0)
        w.finish()
    return path


@pytest.mark.parametrize("summary", [True, False])
def test_a_broken_channel_the_clip_does_not_use_is_not_reported(tmp_path, summary):
    p = _with_broken_extra_topic(tmp_path / "x.mcap")
    if not summary:
        p = _without_summary(p)
    _same(M.read_clip(p), M.read_clip(M.write_clip(_clip(), tmp_path / "ref.mcap")))
    with pytest.raises(InputError, match=r"'/debug/boxes'.*log time 1100000000 ns.*not JSON"):
        M.read_clip(p, layout={"obstacles_topic": "/debug/boxes"})


def test_an_ego_state_of_the_wrong_type_is_an_error_even_without_a_pose(tmp_path):
    """States are reduced as they are decoded, so a mistyped field is reported whether or not
    a pose shares its time (a schema-less state channel: nothing checked it before)."""
    out = _Out(tmp_path / "st.mcap", "json")
    out.write("/ego/pose", "foxglove.PoseInFrame", {
        "timestamp": _ts(10**9), "frame_id": "world", "pose": {
            "position": _xyz((0, 0, 0)), "orientation": _xyzw((0, 0, 0, 1))}}, 10**9)
    out.ch["/ego/state"] = out.w.register_channel("/ego/state", "json", out.w.register_schema(
        "navsim.EgoState", "jsonschema", b""))
    out.w.add_message(out.ch["/ego/state"], 2 * 10**9,
                      json.dumps({"t_us": 2_000_000, "vx": "fast"}).encode(), 0)
    p = out.close()
    with pytest.raises(InputError, match=r"'/ego/state' at log time 2000000000 ns.*'vx' must "
                                         r"be a number") as exc:
        M.read_clip(p, vehicle=VEH)
    assert exc.value.field == "vx"


def test_a_non_finite_ego_state_yaw_is_an_error(tmp_path):
    """``NaN`` (which Python's JSON reader accepts) is not a yaw; it must not read as absent."""
    out = _Out(tmp_path / "yaw.mcap", "json")
    out.write("/ego/pose", "foxglove.PoseInFrame", {
        "timestamp": _ts(10**9), "frame_id": "world", "pose": {
            "position": _xyz((0, 0, 0)), "orientation": _xyzw((0, 0, 0, 1))}}, 10**9)
    out.ch["/ego/state"] = out.w.register_channel("/ego/state", "json", out.w.register_schema(
        "navsim.EgoState", "jsonschema", b""))
    out.w.add_message(out.ch["/ego/state"], 10**9, b'{"t_us": 1000000, "yaw": NaN}', 0)
    p = out.close()
    with pytest.raises(InputError, match=r"log time 1000000000 ns: field 'yaw' is not finite"):
        M.read_clip(p, vehicle=VEH)
