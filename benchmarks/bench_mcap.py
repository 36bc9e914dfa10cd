"""Reading MCAP clips: wall time and peak RSS against the message count, and the CDR decoding
of Autoware objects per box, the fast column decoder against the plain reference
(``mcap-ros2-support`` objects → rows), measured in the same run.

The clips are Autoware-style recordings: ``/tf`` map→base_link and
``/localization/kinematic_state`` (nav_msgs/Odometry) at 100 Hz, a static base_link→lidar,
and ``/perception/object_recognition/objects`` (PredictedObjects, ``--objects`` per message,
in the lidar frame, so the tf tree is read too) at 10 Hz; 21 messages per 0.1 s. Each message
type is encoded once by ``mcap-ros2-support``'s serializer (the definitions of
``tests/fixtures/ros2bags.py``) and its numbers patched per message, so that writing a
1M-message clip takes seconds, not the serializer's ~20 minutes.

``--layout navsim`` reads JSON clips of the navsim layout (``convert --to mcap``) instead:
``/ego/pose``, ``/ego/state``, ``/tf`` and one ``/obstacles`` SceneUpdate of three boxes per
0.1 s, 4 messages per step (written by ``data_adapters.mcap.write_clip``, ~1 minute per 1M).

    nice python benchmarks/bench_mcap.py [--messages 200000 1000000] [--objects 20]
    nice python benchmarks/bench_mcap.py --layout navsim [--messages 1000000]
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from memory import peak_rss_mb  # noqa: E402

from data_adapters.mcap.schemas import VEHICLE_RECORD  # noqa: E402
from tests.fixtures import ros2bags as R  # noqa: E402

TF, ODOM = "tf2_msgs/msg/TFMessage", "nav_msgs/msg/Odometry"
OBJ = R.AW_TYPES["predicted"]
OBJ_TOPIC = R.AW_TOPICS["predicted"]
T0 = 1_700_000_000 * 10**9
_SEC, _NSEC = 1_234_567_891, 987_654_321  # sentinels located in the encoded templates


def _encoder(typ: str):
    from mcap_ros2._dynamic import serialize_dynamic

    return serialize_dynamic(typ, R.msgdef(typ))[typ]


def _find(buf: bytes, fmt: str, value) -> int:
    raw = struct.pack(fmt, value)
    at = buf.find(raw)
    assert at >= 0 and buf.find(raw, at + 1) < 0, (fmt, value)
    return at


class _Template:
    """One encoded message and the byte offsets of its sentinel numbers."""

    def __init__(self, typ: str, msg: dict, floats: list[float]) -> None:
        self.data = bytes(_encoder(typ)(msg))
        self.sec, self.nsec = _find(self.data, "<i", _SEC), _find(self.data, "<I", _NSEC)
        self.floats = [_find(self.data, "<d", v) for v in floats]

    def make(self, ns: int, values) -> bytes:
        out = bytearray(self.data)
        struct.pack_into("<iI", out, self.sec, ns // 10**9, ns % 10**9)
        for at, v in zip(self.floats, values):
            struct.pack_into("<d", out, at, v)
        return bytes(out)


def _sentinel(k: int, j: int) -> float:
    return 1.0e6 + 1000.0 * k + j + 0.125


def write_clip(path: Path, n_messages: int, n_objects: int) -> Path:
    """An Autoware-style CDR clip of about ``n_messages`` messages (see the module doc)."""
    from mcap.writer import CompressionType, Writer

    stamp0 = {"sec": _SEC, "nanosec": _NSEC}
    s = [_sentinel(0, j) for j in range(7)]
    tf = _Template(TF, {"transforms": [{
        "header": {"stamp": stamp0, "frame_id": "map"}, "child_frame_id": "base_link",
        "transform": {"translation": dict(zip("xyz", s[:3])),
                      "rotation": dict(zip("xyzw", s[3:7]))}}]}, s)
    odom = _Template(ODOM, {"header": {"stamp": stamp0, "frame_id": "map"},
                            "child_frame_id": "base_link",
                            "pose": {"pose": R.pose(s[:3], s[3:7])},
                            "twist": {"twist": {"linear": {"x": _sentinel(0, 7)}}}},
                     s + [_sentinel(0, 7)])
    objs, fl = [], []
    for k in range(1, n_objects + 1):
        v = [_sentinel(k, j) for j in range(5)]  # x, y, qz, qw, vx
        objs.append(R.autoware_object("predicted", f"{k:032x}", "car", (v[0], v[1], 0.0),
                                      (0.0, 0.0, v[2], v[3]), (4.5, 1.9, 1.6), (v[4], 0, 0)))
        fl += v
    obj = _Template(OBJ, {"header": {"stamp": stamp0, "frame_id": "lidar"}, "objects": objs},
                    fl)
    static = bytes(_encoder(TF)(R.tf_msg(T0, "base_link", "lidar", (1.2, 0, 1.9),
                                         (0, 0, 0, 1))))
    rng = np.random.default_rng(0)
    lane = rng.uniform(-8, 8, n_objects)
    speed = rng.uniform(5, 15, n_objects)
    n_steps = max(n_messages // 21, 1)
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="navsim-lite bench_mcap")
        w.add_metadata(VEHICLE_RECORD, {"length": "4.8", "width": "1.9", "wheelbase": "2.8",
                                        "rear_axle_to_bbox_center": "1.4"})
        ch = {}
        for topic, typ in (("/tf", TF), ("/tf_static", TF),
                           ("/localization/kinematic_state", ODOM), (OBJ_TOPIC, OBJ)):
            sid = w.register_schema(typ, "ros2msg", R.msgdef(typ).encode())
            ch[topic] = w.register_channel(topic, "cdr", sid)
        w.add_message(ch["/tf_static"], log_time=T0, publish_time=T0, data=static)
        for step in range(n_steps):
            for j in range(10):
                i = step * 10 + j
                ns = T0 + i * 10_000_000
                t = i * 0.01
                yaw = 0.02 * t
                p = (10.0 * t, 0.0, 0.0, 0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2))
                w.add_message(ch["/tf"], log_time=ns, publish_time=ns, data=tf.make(ns, p))
                w.add_message(ch["/localization/kinematic_state"], log_time=ns,
                              publish_time=ns, data=odom.make(ns, p + (10.0,)))
            ns = T0 + step * 100_000_000
            t = step * 0.1
            vals = []
            for k in range(n_objects):  # boxes in lidar (≈ rig) axes, ahead of the ego
                vals += [10.0 * t + 20.0 + speed[k] * 0.01 * (step % 500), lane[k], 0.0, 1.0,
                         speed[k]]
            w.add_message(ch[OBJ_TOPIC], log_time=ns, publish_time=ns, data=obj.make(ns, vals))
        w.finish()
    return path


def write_navsim_clip(path: Path, n_messages: int) -> Path:
    """A navsim-layout JSON clip of ``n_messages`` (4 per 0.1 s step, 3 boxes per step)."""
    from data_adapters.canonical import Clip, EgoPoses, Obstacles, VehicleGeometry
    from data_adapters.mcap import write_clip as write_mcap

    n = n_messages // 4
    t = np.arange(n, dtype=np.int64) * 100_000
    ego = EgoPoses(t_us=t, x=t / 1e6 * 10.0, y=np.zeros(n), yaw=np.zeros(n))
    tt = np.repeat(t, 3)
    obs = Obstacles(t_us=tt, track_id=np.array(["a", "b", "c"] * n, dtype=object),
                    label_class=np.array(["car"] * (3 * n), dtype=object),
                    x=tt / 1e6 * 10.0 + 20.0, y=np.tile([0.0, 3.5, -3.5], n),
                    yaw=np.zeros(3 * n), length=np.full(3 * n, 4.5),
                    width=np.full(3 * n, 1.9))
    clip = Clip(clip_id="long", source="synthetic", ego=ego, obstacles=obs,
                vehicle=VehicleGeometry(4.8, 2.0, 2.9, 1.4), label_t_min_us=0,
                label_t_max_us=int(t[-1]))
    return write_mcap(clip, path)


def _read_child(path: str) -> None:
    """In a fresh process: read the clip, print wall s, peak RSS MiB and the box count."""
    from data_adapters.mcap import read_clip

    t0 = time.perf_counter()
    clip = read_clip(path)
    wall = time.perf_counter() - t0
    rss = peak_rss_mb()
    print(json.dumps({"wall_s": wall, "rss_mib": rss, "boxes": len(clip.obstacles),
                      "ego": len(clip.ego)}))


def read_in_fresh_process(path: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    out = subprocess.run([sys.executable, __file__, "--read", str(path)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def per_box(n_msgs: int, n_objects: int, tmp: Path) -> tuple[float, float]:
    """Seconds per box of the reference and of the fast decoder on the same object messages,
    payloads in memory → rows (no container reading, no assembly)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from data_adapters.mcap import ros2
    from data_adapters.mcap.ros2_columns import open_channel
    from data_adapters.mcap.rows import Extracted

    path = write_clip(tmp / "perbox.mcap", n_msgs * 21, n_objects)
    with open(path, "rb") as fh:
        got = [(sc, ch, m) for sc, ch, m in make_reader(fh).iter_messages(topics=[OBJ_TOPIC])]
    schema, channel = got[0][0], got[0][1]
    raw = [(m.log_time, m.data) for _s, _c, m in got]
    n_box = len(raw) * n_objects
    dec = DecoderFactory().decoder_for("cdr", schema)
    ref = fast = np.inf
    for _ in range(3):  # best of 3, alternating (a shared machine's speed varies)
        t0 = time.perf_counter()
        ref_rows = Extracted()
        ros2.extract(OBJ, [(t, dec(d)) for t, d in raw], str(path), OBJ_TOPIC, ref_rows)
        ref = min(ref, (time.perf_counter() - t0) / n_box)
        t0 = time.perf_counter()
        cols = open_channel(str(path), channel, schema, OBJ)
        for t, d in raw:
            cols.add(t, d)
        fast_rows = cols.rows()
        fast = min(fast, (time.perf_counter() - t0) / n_box)
    a, b = ref_rows.boxes.columns(), fast_rows.boxes.columns()
    assert all(np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f") for k in a)
    return ref, fast


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--messages", type=int, nargs="+", default=[200_000, 1_000_000])
    ap.add_argument("--objects", type=int, default=20)
    ap.add_argument("--perbox-messages", type=int, default=200)
    ap.add_argument("--layout", choices=("autoware", "navsim"), default="autoware")
    ap.add_argument("--read", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.read:
        _read_child(args.read)
        return
    with tempfile.TemporaryDirectory(prefix="bench_mcap_") as d:
        tmp = Path(d)
        if args.layout == "autoware":
            ref, fast = per_box(args.perbox_messages, args.objects, tmp)
            print(f"Autoware PredictedObjects decode (best of 3), {args.perbox_messages} "
                  f"messages × {args.objects} objects: reference {ref * 1e6:.1f} µs/box, fast "
                  f"{fast * 1e6:.2f} µs/box, fast/reference {fast / ref:.4f} "
                  f"({ref / fast:.0f}× faster)")
        for n in args.messages:
            t0 = time.perf_counter()
            path = (write_clip(tmp / f"clip_{n}.mcap", n, args.objects)
                    if args.layout == "autoware" else
                    write_navsim_clip(tmp / f"clip_{n}.mcap", n))
            gen = time.perf_counter() - t0
            r = read_in_fresh_process(path)
            print(f"{n:>9,} messages ({path.stat().st_size / 2**20:.0f} MiB zstd, written in "
                  f"{gen:.0f} s): read_clip {r['wall_s']:.1f} s, peak RSS {r['rss_mib']:.0f} "
                  f"MiB, {r['boxes']:,} boxes, {r['ego']:,} ego poses", flush=True)
            path.unlink()


if __name__ == "__main__":
    main()
