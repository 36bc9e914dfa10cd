"""The fast engine's shortcuts inside its kernels give exactly what the plain loops give: the
blocked EP projection (world-frame bounding boxes of sample blocks) against the full scan and
``metrics.geometry.project_to_polyline``, the hinted row searches against
``np.searchsorted``, and the one-kernel rollout against the reference rollout with every
optional limit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from data_adapters.canonical import VehicleGeometry
from metrics.config import DEFAULT
from metrics.geometry import project_to_polyline
from navsim_lite.engines.fast.kernels import boxes as kb
from navsim_lite.engines.fast.kernels import ego as ke
from navsim_lite.engines.fast.kernels import progress as kp
from navsim_lite.engines.fast.kernels import tracks as kt
from navsim_lite.engines.fast.kernels.rollout import simulate_batch
from navsim_lite.protocol.rollout import simulate

CAR = VehicleGeometry(4.9, 1.9, 2.9, 1.45)


def _world(xy: np.ndarray, x0: float, y0: float, yaw0: float):
    """The ego-frame polyline ``xy`` as world-frame samples of a pose at (x0, y0, yaw0)."""
    c, s = np.cos(yaw0), np.sin(yaw0)
    return x0 + c * xy[:, 0] - s * xy[:, 1], y0 + s * xy[:, 0] + c * xy[:, 1]


def _both(xy: np.ndarray, p, x0=0.0, y0=0.0, yaw0=0.0) -> tuple[float, float]:
    """(blocked projection, full scan) of p onto the polyline of the world samples of ``xy``:
    its first and last samples stand in for the interpolated ends, the others for the recorded
    samples between them; the arc length is the engine's (ends exact, the rest from the clip's
    cumulative world arc length)."""
    wx, wy = _world(xy, x0, y0, yaw0)
    n = len(xy)
    c0, s0 = np.cos(yaw0), np.sin(yaw0)
    pts = np.array([kb._to_ego(a, b, x0, y0, c0, s0) for a, b in zip(wx, wy)])
    ends = np.array([*pts[0], *pts[-1]])
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(wx), np.diff(wy)))])
    cum1 = float(np.hypot(*(pts[1] - pts[0])))
    cum = np.array([0.0, cum1] + [cum1 + (arc[k] - arc[1]) for k in range(2, n)])
    box = np.empty((4, (n + 15) // 16))
    kt.row_blocks(wx, wy, 0, n, 16, 0, *box)
    got = kp._project_blocks(wx, wy, arc, 1, n, x0, y0, c0, s0, ends, cum1, box, 16,
                             float(p[0]), float(p[1]))
    full = kp._project(np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), cum,
                       n, float(p[0]), float(p[1]))
    return got, full


@pytest.mark.parametrize("seed", range(6))
def test_blocked_projection_is_the_full_scan_on_random_paths(seed):
    rng = np.random.default_rng(seed)
    for _ in range(150):
        n = int(rng.integers(2, 700))
        heading = np.cumsum(rng.normal(0.0, rng.choice([0.001, 0.05, 0.5]), n))
        step = rng.uniform(0.0, 0.3, n) * (rng.random(n) > 0.05)  # some repeated points
        xy = np.stack([np.cumsum(step * np.cos(heading)), np.cumsum(step * np.sin(heading))], -1)
        xy -= xy[0]
        p = xy[rng.integers(0, n)] + rng.normal(0.0, rng.choice([0.01, 1.0, 30.0]), 2)
        x0, y0 = rng.choice([0.0, 3.1e3, -4.2e6]), rng.choice([0.0, 5.5e6])  # city, UTM
        got, full = _both(xy, p, x0, y0, rng.uniform(-np.pi, np.pi))
        assert got == full
        assert got == pytest.approx(project_to_polyline(xy, p), abs=1e-6)


def test_blocked_projection_keeps_the_first_of_equally_near_segments():
    # a U-turn: the point (5, 1) lies exactly 1 m from the outbound leg (y = 0) and from the
    # return leg (y = 2); the first minimum is on the outbound leg, 40 blocks earlier
    out = np.stack([np.linspace(0, 10, 401), np.zeros(401)], -1)
    back = np.stack([np.linspace(10, 0, 401), np.full(401, 2.0)], -1)
    xy = np.concatenate([out, [[10.0, 1.0]], back])
    for p in ((5.0, 1.0), (2.5, 1.0), (10.0, 1.0)):
        got, full = _both(xy, p)
        assert got == full == pytest.approx(project_to_polyline(xy, p))
    assert _both(xy, (5.0, 1.0))[0] == pytest.approx(5.0)


def test_blocked_projection_of_a_non_finite_point_is_nan():
    xy = np.stack([np.linspace(0, 10, 50), np.zeros(50)], -1)
    for p in ((np.nan, 0.0), (np.inf, 1.0)):
        assert np.isnan(_both(xy, p)[0])


def test_hinted_searches_are_searchsorted():
    rng = np.random.default_rng(3)
    t = np.sort(rng.integers(-50, 400, 120)).astype(np.int64)
    for _ in range(3000):
        lo = int(rng.integers(0, 120))
        hi = int(rng.integers(lo, 121))
        q = int(rng.integers(-80, 450))
        hint = int(rng.integers(-2, 125))
        sl = slice(lo, hi)
        assert kb.seek_right(t, lo, hi, q, hint) == lo + np.searchsorted(t[sl], q, "right")
        assert kb.seek_left(t, lo, hi, q, hint) == lo + np.searchsorted(t[sl], q, "left")


@pytest.mark.parametrize("limits", [{}, {"max_steer_rad": 0.05},
                                    {"max_accel_mps2": 1.0, "max_decel_mps2": 2.0},
                                    {"substeps": 1, "integral_window": 1}])
def test_one_kernel_rollout_is_the_reference_rollout(limits):
    cfg = DEFAULT.replace(**limits)
    rng = np.random.default_rng(len(limits))
    m = 40
    i = np.arange(1, 31)
    curv = rng.normal(0.0, 0.02, m)[:, None]
    path = np.stack([i + 0 * curv, curv * i ** 2], -1)
    v = rng.uniform(0.0, 25.0, m)[:, None] * cfg.speed_dt_s
    speed = np.stack([np.cumsum(np.broadcast_to(v, (m, 30)) * rng.uniform(0.3, 1.5, (m, 30)),
                                axis=1), curv * (v * i) ** 2], -1)
    path[3, :5] = np.nan  # unusable waypoints: the target comes from later ones
    path[4, :, 0] = -1.0  # no usable path waypoint: the speed waypoints steer
    v0 = rng.uniform(0.0, 20.0, m)
    fast = simulate_batch(path, speed, v0, np.full(m, CAR.wheelbase),
                          np.full(m, CAR.rear_axle_to_bbox_center), cfg)
    for o in range(m):
        r = simulate(path[o], speed[o], v0[o], CAR, cfg)
        for got, want in zip(fast, (r.rear_xy[:, 0], r.rear_xy[:, 1], r.yaw, r.cg_xy[:, 0],
                                    r.cg_xy[:, 1], r.speed, r.accel, r.steer)):
            np.testing.assert_array_equal(got[o], want)
        # the headings' cos and sin, as NC/TTC's math.cos/math.sin give them
        np.testing.assert_array_equal(fast[8][o], [math.cos(y) for y in r.yaw])
        np.testing.assert_array_equal(fast[9][o], [math.sin(y) for y in r.yaw])


def test_galloping_search_is_searchsorted_from_any_start_below_the_answer():
    from navsim_lite.engines.fast.kernels.boxes import gallop_right

    rng = np.random.default_rng(4)
    t = np.sort(rng.integers(0, 300, 200)).astype(np.int64)
    for _ in range(3000):
        q = int(rng.integers(-10, 320))
        hi = int(rng.integers(0, 201))
        want = np.searchsorted(t[:hi], q, "right")
        lo = int(rng.integers(0, want + 1))  # every row before lo is <= q
        assert gallop_right(t, lo, hi, q) == want


def test_time_buckets_hold_every_interpolated_centre():
    """A track's bucket bounding box holds its position at every time of the bucket (linear
    between the bracketing rows), for irregular rows, gaps, single rows and negative clocks."""
    rng = np.random.default_rng(7)
    width = 1_000_000
    for _ in range(300):
        n = int(rng.integers(1, 40))
        t0 = int(rng.integers(-5_000_000, 5_000_000))
        t = t0 + np.cumsum(rng.choice([1, 100_000, 500_000, 3_000_000], n)).astype(np.int64)
        x, y = np.cumsum(rng.normal(0, 3, n)), np.cumsum(rng.normal(0, 3, n))
        start, cnt = np.array([0]), np.array([n])
        b_first, n_b = np.empty(1, np.int64), np.empty(1, np.int64)
        kt.bucket_counts(t, start, cnt, width, b_first, n_b)
        box = [np.empty(int(n_b[0])) for _ in range(4)]
        kt.bucket_boxes(t, x, y, start, cnt, width, b_first, np.array([0]), *box)
        for q in rng.integers(t[0], t[-1] + 1, 50):
            px, py = np.interp(q, t, x), np.interp(q, t, y)
            k = q // width - b_first[0]
            e = 1e-9 * (1.0 + abs(px) + abs(py))  # interpolation rounding
            assert box[0][k] - e <= px <= box[1][k] + e and box[2][k] - e <= py <= box[3][k] + e


def test_track_layout_is_the_lexsort_order_with_the_majority_class():
    rng = np.random.default_rng(11)
    for _ in range(200):
        n = int(rng.integers(1, 300))
        n_names, n_cls = int(rng.integers(1, 40)), int(rng.integers(1, 5))
        t = np.sort(rng.integers(0, 50, n)).astype(np.int64)  # time-sorted, with ties
        codes = rng.integers(0, n_names, n).astype(np.int64)
        cls = rng.integers(0, n_cls, n).astype(np.int64)
        order, starts, cnt, label = (np.empty(n, np.int64) for _ in range(4))
        iv = np.empty(n, np.int64)
        n_tr, n_iv = kt.track_layout(codes, t, cls, n_names, n_cls, order, starts, cnt, label,
                                     iv)
        want = np.lexsort((t, codes))
        np.testing.assert_array_equal(order, want)
        present = np.unique(codes)
        assert n_tr == len(present) and n_iv == n - n_tr
        for k, code in enumerate(present):
            rows = want[starts[k]:starts[k] + cnt[k]]
            assert (codes[rows] == code).all() and cnt[k] == (codes == code).sum()
            counts = np.bincount(cls[rows], minlength=n_cls)
            assert label[k] == int(np.argmax(counts))  # most frequent, ties to the first
        d = np.diff(t[want])
        np.testing.assert_array_equal(np.sort(iv[:n_iv]), np.sort(d[codes[want][1:] ==
                                                                    codes[want][:-1]]))


def test_states_finite_is_rollout_states_finite():
    from metrics.types import rollout_states_finite
    from navsim_lite.engines.fast.kernels.rollout import states_finite

    rng = np.random.default_rng(5)
    z = [rng.normal(size=(50, 31)) for _ in range(6)]
    for state in range(6):
        for k, bad in ((0, np.nan), (17, np.inf), (30, -np.inf)):
            z[state][rng.integers(0, 50), k] = bad
    out = np.empty(50, dtype=np.bool_)
    states_finite(*z, out)
    np.testing.assert_array_equal(out, rollout_states_finite(*z))
    assert 0 < out.sum() < 50


@pytest.mark.parametrize("columns", [(), ("speed",), ("vx",), ("speed", "vx")])
def test_ego_profile_is_sample_speeds_and_the_arc_length(columns):
    from data_adapters.canonical import EgoPoses
    from navsim_lite.protocol.scene import sample_speeds

    rng = np.random.default_rng(len(columns))
    for n in (0, 1, 2, 7, 300):
        t = np.cumsum(rng.integers(1, 60_000, n)).astype(np.int64)
        t[1:3] = t[1] if n > 3 else t[1:3]  # a repeated stamp: a zero interval
        x, y = np.cumsum(rng.normal(0, 1, n)), np.cumsum(rng.normal(0, 1, n))
        col = {k: np.where(rng.random(n) < 0.3, np.nan, rng.uniform(0, 30, n)) for k in columns}
        if "vx" in col:
            col["vy"] = rng.uniform(-3, 3, n)
        ego = EgoPoses(t, x, y, np.zeros(n), **col)
        v, arc = np.empty(n + 3), np.empty(n + 3)
        f64 = [col.get(k, np.zeros(0)) for k in ("speed", "vx", "vy")]
        with np.errstate(divide="ignore", invalid="ignore"):
            ke.ego_profile(t, x, y, *f64, "speed" in col, "vx" in col, 3, v, arc)
            want = sample_speeds(ego)
        np.testing.assert_array_equal(v[3:], want)
        np.testing.assert_array_equal(arc[3:], np.concatenate([[0.0], np.cumsum(
            np.hypot(np.diff(x), np.diff(y)))])[:n])


def test_unwrap_row_is_np_unwrap():
    from navsim_lite.engines.fast.kernels.comfort import unwrap_row

    rng = np.random.default_rng(8)
    p = np.cumsum(rng.normal(0, 2.0, (20, 31)), axis=1)
    p[3, 5] = p[3, 4] + np.pi  # a jump of exactly π
    p = (p + np.pi) % (2 * np.pi) - np.pi
    up = np.empty(30)
    for o in range(20):
        unwrap_row(p, o, 1, up)
        np.testing.assert_array_equal(up, np.unwrap(p[o, 1:]))


def test_flat_gap_limit_is_the_scene_rule():
    """FlatClips' per-clip track gap limit (the median of the pooled same-track intervals,
    np.median on the int64 intervals) is ``scene.track_gap_limit_us`` of the clip's tracks:
    odd and even counts, ties, one interval, none."""
    from data_adapters import Clip, EgoPoses, Obstacles
    from navsim_lite.engines.fast.flat import FlatClips
    from navsim_lite.protocol.scene import clip_tracks, track_gap_limit_us

    rng = np.random.default_rng(5)
    clips = []
    for k in range(60):
        n_tr = int(rng.integers(1, 5))
        ts, ids = [], []
        for tr in range(n_tr):
            m = int(rng.integers(1, 12))
            iv = rng.integers(1, 4, m) * 250_000 + (k % 3 == 1) * rng.integers(-9, 9, m)
            ts.append(np.cumsum(iv).astype(np.int64))
            ids += [f"t{tr}"] * m
        t = np.concatenate(ts)
        n = t.size
        obs = Obstacles(t_us=t, track_id=np.array(ids, dtype=object),
                        label_class=np.array(["car"] * n, dtype=object), x=np.zeros(n),
                        y=np.zeros(n), yaw=np.zeros(n), length=np.full(n, 4.0),
                        width=np.full(n, 2.0))
        ego = EgoPoses(t_us=np.array([0, 10**7], dtype=np.int64), x=np.zeros(2), y=np.zeros(2),
                       yaw=np.zeros(2))
        clips.append(Clip(f"c{k}", "test", ego, obs, CAR, 0, 10**7))
    fc = FlatClips(clips, DEFAULT)
    want = [track_gap_limit_us(clip_tracks(c), DEFAULT) for c in clips]
    assert fc.gap_us.tolist() == want
    assert len(set(want)) > 5

