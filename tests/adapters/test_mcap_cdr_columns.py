"""The column decoder of the fixed ROS 2 layouts (data_adapters/mcap/cdr.py, ros2_columns.py)
against the plain reference (mcap-ros2-support's decoder → ros2.extract) on randomized messages:
variable-length strings and sequences (odd alignments), empty arrays, ties and NaNs in the
class probabilities, every shape type, big-endian encapsulation, a schema whose fields are in
another order; and truncated or malformed messages: an InputError naming the file, the channel,
the message and the field."""

from __future__ import annotations

import struct
import zlib
from io import BytesIO

import numpy as np
import pytest

pytest.importorskip("mcap_ros2")
pytest.importorskip("rosbags")

from data_adapters.errors import InputError  # noqa: E402
from data_adapters.mcap import ros2  # noqa: E402
from data_adapters.mcap.ros2_columns import ChannelColumns  # noqa: E402
from data_adapters.mcap.rows import Extracted  # noqa: E402
from data_adapters.mcap.schemas import base_name  # noqa: E402
from tests.fixtures import ros2bags as R  # noqa: E402

TF, ODOM = "tf2_msgs/msg/TFMessage", "nav_msgs/msg/Odometry"
KINDS = ("tracked", "predicted", "detected")
_FRAMES = ["", "m", "map", "base_link", "lidar_top_front", "ü", "cam€ra7"]


def _encode(typ: str, text: str, msg: dict, little: bool = True) -> bytes:
    from mcap_ros2._cdr import CdrWriter, EncapsulationKind
    from mcap_ros2._dynamic import _for_each_msgdef, _write_complex_type, serialize_dynamic

    if little:
        return bytes(serialize_dynamic(typ, text)[typ](msg))
    defs: dict = {}
    _for_each_msgdef(typ, text, lambda full, short, spec: defs.update({full: spec,
                                                                       short: spec}))
    out = BytesIO()
    w = CdrWriter(out, kind=EncapsulationKind.CDR_BE)
    _write_complex_type(defs[typ].msg_name, defs[typ].fields, defs, msg, w)
    return out.getvalue()


def _f(rng, n=None):
    v = rng.normal(0, 50, n)
    return v.tolist() if n is not None else float(v)


def _stamp(rng) -> dict:
    return {"sec": int(rng.integers(-2**31, 2**31)), "nanosec": int(rng.integers(0, 2**32))}


def _header(rng) -> dict:
    return {"stamp": _stamp(rng), "frame_id": str(rng.choice(_FRAMES))}


def _v(rng, keys="xyz") -> dict:
    return dict(zip(keys, _f(rng, len(keys))))


def _pose(rng) -> dict:
    return {"position": _v(rng), "orientation": _v(rng, "xyzw")}


def _tf(rng) -> dict:
    return {"transforms": [{"header": _header(rng), "child_frame_id": str(rng.choice(_FRAMES)),
                            "transform": {"translation": _v(rng), "rotation": _v(rng, "xyzw")}}
                           for _ in range(rng.integers(0, 4))]}


def _odom(rng) -> dict:
    return {"header": _header(rng), "child_frame_id": str(rng.choice(_FRAMES)),
            "pose": {"pose": _pose(rng), "covariance": _f(rng, 36)},
            "twist": {"twist": {"linear": _v(rng), "angular": _v(rng)},
                      "covariance": _f(rng, 36)}}


def _object(rng, kind: str) -> dict:
    probs = rng.choice([0.0, 0.3, 0.5, 0.5, 1.0, np.nan, -np.inf], rng.integers(0, 4))
    cls = [{"label": int(rng.integers(0, 10)), "probability": float(p)} for p in probs]
    pw = {"pose": _pose(rng), "covariance": _f(rng, 36)}
    tw = {"twist": {"linear": _v(rng), "angular": _v(rng)}, "covariance": _f(rng, 36)}
    dims = {k: float(rng.choice([0.0, -1.0, 2.5, 4.25])) for k in "xyz"}
    pts = [dict(zip("xyz", rng.normal(0, 3, 3).astype(np.float32).tolist()))
           for _ in range(rng.integers(0, 5))]
    shape = {"type": int(rng.integers(0, 3)), "footprint": {"points": pts}, "dimensions": dims}
    out = {"existence_probability": float(rng.uniform()), "classification": cls,
           "shape": shape}
    if kind == "predicted":
        paths = [{"path": [_pose(rng) for _ in range(rng.integers(0, 4))],
                  "time_step": {"sec": 0, "nanosec": 100}, "confidence": 0.5}
                 for _ in range(rng.integers(0, 3))]
        out["kinematics"] = {"initial_pose_with_covariance": pw,
                             "initial_twist_with_covariance": tw, "predicted_paths": paths}
    elif kind == "tracked":
        out["kinematics"] = {"pose_with_covariance": pw, "twist_with_covariance": tw,
                             "orientation_availability": int(rng.integers(0, 3))}
    else:
        out["kinematics"] = {"pose_with_covariance": pw, "twist_with_covariance": tw,
                             "has_twist": bool(rng.integers(0, 2))}
    if kind != "detected":
        out["object_id"] = {"uuid": rng.integers(0, 256, 16).tolist()}
    return out


def _objects(rng, kind: str) -> dict:
    return {"header": _header(rng),
            "objects": [_object(rng, kind) for _ in range(rng.integers(0, 5))]}


def _reference(typ: str, text: str, payloads: list[bytes]) -> Extracted:
    from mcap_ros2._dynamic import generate_dynamic

    dec = generate_dynamic(typ, text)[typ]
    out = Extracted()
    msgs = [(1000 + k, dec(d)) for k, d in enumerate(payloads)]
    ros2.extract(base_name(typ), msgs, "x.mcap", "/t", out)
    return out


def _fast(typ: str, text: str, payloads: list[bytes], batch: int | None = None) -> Extracted:
    cols = ChannelColumns("x.mcap", 7, "/t", base_name(typ), typ, text.encode())
    for k, d in enumerate(payloads):
        cols.add(1000 + k, d)
        if batch and (k + 1) % batch == 0:
            cols._flush()  # several batches, as a long channel has
    return cols.rows()


def _assert_same(a: Extracted, b: Extracted) -> None:
    for name in ("transforms", "ego", "boxes"):
        ca, cb = getattr(a, name).columns(), getattr(b, name).columns()
        for k in ca:
            assert ca[k].shape == cb[k].shape, (name, k)
            same = np.array_equal(ca[k], cb[k], equal_nan=ca[k].dtype.kind == "f")
            assert same, (name, k, ca[k][:5], cb[k][:5])
    assert a.box_msg_times == b.box_msg_times


def _cases():
    for kind in KINDS:
        yield R.AW_TYPES[kind], lambda rng, k=kind: _objects(rng, k)
        old = R.AW_TYPES[kind].replace("autoware_perception_msgs", "autoware_auto_perception_msgs")
        yield old, lambda rng, k=kind: _objects(rng, k)
    yield TF, _tf
    yield ODOM, _odom


@pytest.mark.parametrize("typ,make", list(_cases()), ids=lambda v: v if isinstance(v, str)
                         else "")
@pytest.mark.parametrize("little", [True, False], ids=["le", "be"])
def test_columns_match_the_reference(typ, make, little):
    rng = np.random.default_rng(zlib.crc32(f"{typ} {little}".encode()))
    text = R.msgdef(typ)
    payloads = [_encode(typ, text, make(rng), little) for _ in range(120)]
    ref = _reference(typ, text, payloads)
    got = _fast(typ, text, payloads, batch=50)
    assert len(ref.boxes) + len(ref.transforms) + len(ref.ego) > 0
    _assert_same(ref, got)


def test_mixed_endianness_in_one_batch():
    rng = np.random.default_rng(3)
    typ = R.AW_TYPES["predicted"]
    text = R.msgdef(typ)
    payloads = [_encode(typ, text, _objects(rng, "predicted"), k % 3 != 0) for k in range(60)]
    _assert_same(_reference(typ, text, payloads), _fast(typ, text, payloads))


def test_fields_in_another_order_follow_the_schema():
    """The older autoware_auto kinematics put orientation_availability between the pose and
    the twist: the offsets come from the schema text, not from a fixed table."""
    typ = R.AW_TYPES["tracked"]
    text = R.msgdef(typ)
    lines = ("geometry_msgs/PoseWithCovariance pose_with_covariance\n"
             "geometry_msgs/TwistWithCovariance twist_with_covariance\n"
             "geometry_msgs/AccelWithCovariance acceleration_with_covariance\n"
             "uint8 orientation_availability\n")
    assert lines in text
    moved = text.replace(lines, "geometry_msgs/PoseWithCovariance pose_with_covariance\n"
                                "uint8 orientation_availability\n"
                                "geometry_msgs/TwistWithCovariance twist_with_covariance\n"
                                "geometry_msgs/AccelWithCovariance acceleration_with_covariance\n")
    rng = np.random.default_rng(5)
    payloads = [_encode(typ, moved, _objects(rng, "tracked")) for _ in range(40)]
    ref, got = _reference(typ, moved, payloads), _fast(typ, moved, payloads)
    _assert_same(ref, got)
    try:  # the same bytes read with the standard layout: another twist, or no message
        other = _fast(typ, text, payloads).boxes.columns()["vel"]
    except InputError:
        return
    assert not np.array_equal(got.boxes.columns()["vel"], other, equal_nan=True)


def test_known_values_hand_built():
    """One message with known numbers: the row the adapter documents."""
    typ = R.AW_TYPES["detected"]
    obj = R.autoware_object("detected", "", "pedestrian", (1.0, 2.0, 3.0), (0, 0, 0.6, 0.8),
                            (0.5, 0.0, 1.7), (1.5, 0, 0))
    obj["shape"] = {"type": 1, "dimensions": {"x": 0.5, "y": 0.0, "z": 1.7}}
    msg = {"header": R.header(5 * 10**9 + 7, "base_link"), "objects": [obj, obj]}
    got = _fast(typ, R.msgdef(typ), [_encode(typ, R.msgdef(typ), msg)]).boxes.columns()
    assert list(got["track_id"]) == [f"det-{5 * 10**9 + 7}-0", f"det-{5 * 10**9 + 7}-1"]
    assert list(got["label"]) == ["pedestrian"] * 2 and list(got["frame"]) == ["base_link"] * 2
    assert got["size"][0].tolist() == [0.5, 0.5, 1.7]  # a cylinder: x is the diameter
    assert got["center"][0].tolist() == [1.0, 2.0, 3.0]
    assert got["vel"][0].tolist() == [1.5, 0.0, 0.0] and got["vel_in_box_axes"].all()


@pytest.mark.parametrize("typ", [R.AW_TYPES["predicted"], TF, ODOM])
def test_every_truncation_is_an_input_error_naming_the_field(typ):
    from data_adapters.mcap.cdr import CdrError, Layout
    from data_adapters.mcap.ros2_columns import _wanted

    rng = np.random.default_rng(11)
    text = R.msgdef(typ)
    make = dict(_cases())[typ]
    while True:  # two objects or transforms at least (Odometry: any)
        msg = make(rng)
        if len(msg.get("objects", msg.get("transforms", (0, 0)))) >= 2:
            break
    data = _encode(typ, text, msg)
    good = _encode(typ, text, make(rng))
    lay = Layout(typ, text, _wanted(base_name(typ)), optional=("objects[].kinematics.has_twist",))
    for cut in range(0, len(data) - 1):
        short = data[:cut]
        try:
            lay.decode([good, short, good])
        except CdrError as exc:
            assert exc.index == 1 and (exc.field != "" or cut < 4), (cut, exc.field)
        else:
            # only a cut inside unread trailing bytes may pass; then the values are whole
            _assert_same(_reference(typ, text, [short]), _fast(typ, text, [short]))
            continue
        if cut % 61 == 0:  # the error as the reader reports it
            with pytest.raises(InputError) as got:
                _fast(typ, text, [good, short, good])
            s = str(got.value)
            assert "x.mcap" in s and "channel 7 '/t'" in s and "log time 1001 ns" in s, s
            assert got.value.field and f"field '{got.value.field}'" in s, s


def test_huge_counts_and_bad_utf8_are_named():
    typ = TF
    text = R.msgdef(typ)
    data = bytearray(_encode(typ, text, {"transforms": [
        {"header": R.header(10**9, "map"), "child_frame_id": "base_link"}]}))
    bad = bytearray(data)
    struct.pack_into("<I", bad, 4, 2**32 - 1)  # the transforms count
    with pytest.raises(InputError, match=r"field 'transforms\[1\]") as exc:
        _fast(typ, text, [bytes(bad)])
    assert exc.value.field.startswith("transforms[1]")
    bad = bytearray(data)
    at = bad.find(b"base_link")
    bad[at] = 0xFF
    with pytest.raises(InputError, match="not UTF-8") as exc:
        _fast(typ, text, [bytes(bad)])
    assert exc.value.field == "transforms[0].child_frame_id"
    with pytest.raises(InputError, match="shorter than the 4-byte CDR header"):
        _fast(typ, text, [b"\0\1"])


def _bag(path, messages) -> str:
    """An MCAP file of CDR ``messages`` [(topic, type, payload bytes, log time ns)]."""
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        chans = {}
        for topic, typ, data, t in messages:
            if topic not in chans:
                sid = w.register_schema(typ, "ros2msg", R.msgdef(typ).encode())
                chans[topic] = w.register_channel(topic, "cdr", sid)
            w.add_message(chans[topic], log_time=t, publish_time=t, data=data)
        w.finish()
    return str(path)


def _clip_messages(broken: str) -> list:
    """Odometry ego and PredictedObjects in map at 10 Hz, a /tf beside them; the message
    named ``broken`` (``objects`` or ``tf``) at 0.3 s cut short."""
    typ = R.AW_TYPES["predicted"]
    out = []
    for k in range(6):
        ns = 10**9 + k * 10**8
        odom = {"header": R.header(ns, "map"), "child_frame_id": "base_link",
                "pose": {"pose": R.pose((k, 0, 0), (0, 0, 0, 1))},
                "twist": {"twist": {"linear": {"x": 10.0}}}}
        objs = {"header": R.header(ns, "map"), "objects": [R.autoware_object(
            "predicted", "ab" * 16, "car", (k + 20.0, 2.0, 0.0), (0, 0, 0, 1), (4, 2, 1.5))]}
        tf = R.tf_msg(ns, "map", "base_link", (k, 0, 0), (0, 0, 0, 1))
        o, f = _encode(typ, R.msgdef(typ), objs), _encode(TF, R.msgdef(TF), tf)
        if k == 3:
            o = o[:-30] if broken == "objects" else o
            f = f[:40] if broken == "tf" else f
        out += [("/localization/kinematic_state", ODOM, _encode(ODOM, R.msgdef(ODOM), odom), ns),
                (R.AW_TOPICS["predicted"], typ, o, ns), ("/tf", TF, f, ns)]
    return out


VEH = {"length": 4.8, "width": 1.9, "wheelbase": 2.8, "rear_axle_to_bbox_center": 1.4}


def test_a_cut_message_in_a_file_names_file_channel_time_and_field(tmp_path):
    from data_adapters.mcap import read_clip

    p = _bag(tmp_path / "cut.mcap", _clip_messages("objects"))
    with pytest.raises(InputError) as exc:
        read_clip(p, vehicle=VEH)
    s = str(exc.value)
    assert s.startswith(p) and f"'{R.AW_TOPICS['predicted']}'" in s, s
    assert f"log time {10**9 + 3 * 10**8} ns" in s and exc.value.field.startswith("objects[0]")


def test_an_unused_broken_channel_does_not_stop_the_file(tmp_path):
    """The /tf is not needed (ego from Odometry, boxes in map): its cut message, decoded
    during the scan, is never reported; the fixed layouts keep no payloads."""
    from data_adapters.mcap import read_clip
    from data_adapters.mcap.container import scan

    p = _bag(tmp_path / "tf_cut.mcap", _clip_messages("tf"))
    clip = read_clip(p, vehicle=VEH)
    assert len(clip.ego) == 6 and len(clip.obstacles) == 6
    assert clip.obstacles.x.tolist() == [20.0, 21.0, 22.0, 23.0, 24.0, 25.0]
    sc = scan(p, set(), False)
    assert not sc.messages and len(sc.columns) == 3
    with pytest.raises(InputError, match="log time 1300000000 ns"):
        sc.columns[next(c.id for c in sc.channels.values() if c.topic == "/tf")].rows()
