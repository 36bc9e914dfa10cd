"""Box handling and ego state at t0 (docs/protocol.md sections 1, 4)."""

import numpy as np
import pytest

from data_adapters import Clip, EgoPoses, Obstacles, VehicleGeometry
from metrics import DEFAULT
from navsim_lite.protocol.scene import (
    SKIP_NO_EGO_T0,
    SKIP_NO_VEHICLE,
    ObservationSkipped,
    Track,
    build_scene,
    clip_tracks,
    interp_pose,
    sample_speeds,
    track_gap_limit_us,
    track_state,
)

CAR = VehicleGeometry(4.8, 1.9, 2.9, 1.4)


def tr(t_s, x, y=None, yaw=None, length=None, vx=None, vy=None):
    t = np.asarray(np.round(np.asarray(t_s) * 1e6), dtype=np.int64)
    n = len(t)
    return Track("a", "car", t, np.asarray(x, float), np.zeros(n) if y is None else np.asarray(y),
                 np.zeros(n) if yaw is None else np.asarray(yaw, float),
                 np.full(n, 4.0) if length is None else np.asarray(length, float), np.full(n, 2.0),
                 np.full(n, np.nan) if vx is None else np.asarray(vx, float),
                 np.full(n, np.nan) if vy is None else np.asarray(vy, float))


GAP = 500_000


def test_linear_centre_and_pair_speed():
    st = track_state(tr([0.0, 0.4], [0.0, 2.0]), 100_000, GAP)
    assert st[0] == pytest.approx(0.5) and st[5] == pytest.approx(5.0)


def test_absent_outside_the_track_span():
    t = tr([0.0, 0.4], [0.0, 2.0])
    assert track_state(t, -1, GAP) is None and track_state(t, 400_001, GAP) is None
    assert track_state(t, 400_000, GAP)[0] == 2.0  # present at its last observation
    assert track_state(t, 400_000, GAP)[5] == pytest.approx(5.0)  # last pair's speed


def test_gap_longer_than_limit_is_absent_strictly_between():
    t = tr([0.0, 0.6], [0.0, 6.0])
    assert track_state(t, 300_000, GAP) is None
    assert track_state(t, 0, GAP) is not None and track_state(t, 600_000, GAP) is not None
    exact = tr([0.0, 0.5], [0.0, 5.0])  # exactly the limit: interpolated
    assert track_state(exact, 250_000, GAP)[0] == pytest.approx(2.5)


def test_yaw_takes_the_shortest_arc():
    t = tr([0.0, 0.2], [0.0, 0.0], yaw=[3.0, -3.0])
    yaw = track_state(t, 100_000, GAP)[2]
    assert np.cos(yaw) == pytest.approx(-1.0, abs=1e-6)  # through π, not through 0


def test_size_from_the_nearest_observation():
    t = tr([0.0, 0.4], [0.0, 0.0], length=[4.0, 6.0])
    assert track_state(t, 100_000, GAP)[3] == 4.0
    assert track_state(t, 300_000, GAP)[3] == 6.0
    assert track_state(t, 200_000, GAP)[3] == 4.0  # tie: the earlier observation


def test_single_observation_track_has_zero_speed():
    st = track_state(tr([1.0], [5.0]), 1_000_000, GAP)
    assert st[5] == 0.0 and track_state(tr([1.0], [5.0]), 1_100_000, GAP) is None


def test_recorded_velocity_is_interpolated_for_the_speed():
    # Centres 2 m apart in 0.4 s (5 m/s by positions) but the recorded velocity says 1 → 3 m/s
    # along x and 0 → 4 along y: at 0.1 s (w = 1/4) v = (1.5, 1.0), speed = hypot(1.5, 1).
    t = tr([0.0, 0.4], [0.0, 2.0], vx=[1.0, 3.0], vy=[0.0, 4.0])
    assert track_state(t, 100_000, GAP)[5] == pytest.approx(np.hypot(1.5, 1.0), abs=1e-15)
    assert track_state(t, 400_000, GAP)[5] == pytest.approx(5.0)  # last pair at its end: v_b
    # A null at either end of the pair falls back to the positions (5 m/s).
    half = tr([0.0, 0.4], [0.0, 2.0], vx=[1.0, np.nan], vy=[0.0, 4.0])
    assert track_state(half, 100_000, GAP)[5] == pytest.approx(5.0)


def test_single_observation_speed_from_its_recorded_velocity():
    assert track_state(tr([1.0], [5.0], vx=[0.003], vy=[0.004]), 1_000_000, GAP)[5] == \
        pytest.approx(0.005)
    assert track_state(tr([1.0], [5.0], vx=[np.nan], vy=[0.004]), 1_000_000, GAP)[5] == 0.0


def test_adaptive_gap_limit():
    cfg = DEFAULT
    ten_hz = [tr(np.arange(0, 3.01, 0.1), np.zeros(31))]
    assert track_gap_limit_us(ten_hz, cfg) == 500_000.0  # 1.5 × 0.1 s < 0.5 s floor
    # 2 Hz keyframes with jitter: intervals 0.45, 0.50, 0.55, 0.50 s → median 0.5 → g = 0.75 s.
    key = [tr([0.0, 0.45, 0.95, 1.50, 2.00], np.zeros(5)), tr([7.0], [1.0])]
    assert track_gap_limit_us(key, cfg) == 750_000.0
    assert track_state(key[0], 1_200_000, track_gap_limit_us(key, cfg)) is not None
    assert track_state(key[0], 1_200_000, GAP) is None  # the fixed 0.5 s limit drops it
    # Pooled over tracks: intervals 0.1 ×3 and 1.0 ×2 → median 0.1 → floor 0.5 s.
    pooled = [tr([0.0, 0.1, 0.2, 0.3], np.zeros(4)), tr([0.0, 1.0, 2.0], np.zeros(3))]
    assert track_gap_limit_us(pooled, cfg) == 500_000.0
    assert track_gap_limit_us([tr([1.0], [0.0])], cfg) == 500_000.0  # no pair: the floor
    assert track_gap_limit_us(key, cfg.replace(max_track_gap_s=0.3)) == 300_000.0  # explicit


def ego(t_s, x, yaw=None, **kw):
    t = np.asarray(np.round(np.asarray(t_s) * 1e6), dtype=np.int64)
    n = len(t)
    return EgoPoses(t, np.asarray(x, float), np.zeros(n),
                    np.zeros(n) if yaw is None else np.asarray(yaw, float), **kw)


def test_sample_speed_precedence():
    e = ego([0, 1, 2], [0, 10, 30], speed=np.array([1.0, np.nan, np.nan]),
            vx=np.array([9.0, 7.0, np.nan]), vy=np.array([0.0, 0.0, np.nan]))
    # speed column, then |v|, then finite differences (one-sided at the end: 20 m/s)
    np.testing.assert_allclose(sample_speeds(e), [1.0, 7.0, 20.0])
    e2 = ego([0, 1, 2], [0, 10, 30])
    np.testing.assert_allclose(sample_speeds(e2), [10.0, 15.0, 20.0])


def test_pose_interpolation_and_no_extrapolation():
    e = ego([0.0, 1.0], [0.0, 10.0], yaw=[3.1, -3.1])
    p = interp_pose(e, 500_000)
    assert p.x == pytest.approx(5.0) and np.cos(p.yaw) == pytest.approx(-1.0, abs=1e-3)
    clip = Clip("c", "t", e, Obstacles.empty(), CAR)
    with pytest.raises(ObservationSkipped) as exc:
        build_scene(clip, [], 1_000_001, sample_speeds(e))
    assert exc.value.reason == SKIP_NO_EGO_T0
    with pytest.raises(ObservationSkipped) as exc:
        build_scene(Clip("c", "t", e, Obstacles.empty(), None), [], 0, sample_speeds(e))
    assert exc.value.reason == SKIP_NO_VEHICLE


def test_boxes_in_the_ego_frame_and_t0_speed():
    # Ego at (100, 50) heading +y; a box 10 m ahead of it in world (100, 60) heading +y.
    t = np.arange(0, 5_000_001, 100_000)
    n = len(t)
    e = EgoPoses(t, np.full(n, 100.0), 50.0 + 2.0 * t * 1e-6, np.full(n, np.pi / 2),
                 speed=np.full(n, 2.0))
    o = Obstacles(t.copy(), np.array(["b"] * n, dtype=object), np.array(["car"] * n, dtype=object),
                  np.full(n, 100.0), np.full(n, 60.0), np.full(n, np.pi / 2), np.full(n, 4.0),
                  np.full(n, 2.0))
    clip = Clip("c", "t", e, o, CAR, 0, int(t[-1]))
    sc = build_scene(clip, clip_tracks(clip), 0, sample_speeds(e))
    i = sc.boxes.row(0)
    assert sc.boxes.x[i, 0] == pytest.approx(10.0) and sc.boxes.y[i, 0] == pytest.approx(0.0)
    assert np.cos(sc.boxes.yaw[i, 0]) == pytest.approx(1.0)
    assert sc.speed0 == 2.0 and sc.boxes.speed[i, 0] == 0.0
    assert sc.boxes.coverage_us == (0, 5_000_000)
    # expert speed targets: 0.2 m per step straight ahead in the ego frame
    np.testing.assert_allclose(sc.expert_speed_xy[:, 0], 0.2 * np.arange(1, 31), atol=1e-9)
    np.testing.assert_allclose(sc.expert_speed_xy[:, 1], 0.0, atol=1e-9)


def test_ep_polyline_kernel_is_the_scene_reference():
    """``kernels.progress.ep_polylines`` (the failure details' recorded future) is
    ``scene.ego_future``'s EP reference polyline: t0, the samples strictly inside, t0 + H."""
    from navsim_lite.engines.fast.kernels import ego as ke
    from navsim_lite.engines.fast.kernels import progress as kp
    from navsim_lite.protocol.scene import ego_future, sample_speeds

    rng = np.random.default_rng(4)
    t = np.cumsum(rng.integers(1, 60_000, 400)).astype(np.int64)
    t[50:53] = t[50] + np.arange(3)  # stamps 1 µs apart
    yaw = (np.cumsum(rng.normal(0, 0.1, t.size)) + np.pi) % (2 * np.pi) - np.pi
    ego = EgoPoses(t, np.cumsum(rng.uniform(0, 1, t.size)), np.cumsum(rng.normal(0, 1, t.size)),
                   yaw)
    t0 = np.sort(rng.integers(t[0], t[-1], 50)).astype(np.int64)
    t0[:5] = t[100:105]  # exactly at samples
    lo, hi = np.zeros(t0.size, np.int64), np.full(t0.size, t.size, np.int64)
    pose, code = np.zeros((t0.size, 4)), np.zeros(t0.size, np.int64)
    spd = sample_speeds(ego)
    ke.ego_at_t0(t, ego.x, ego.y, ego.yaw, spd, lo, hi, t0, pose, code)
    H = DEFAULT.num_speed * DEFAULT.dt_us
    n = np.zeros(t0.size, np.int64)
    kp.ep_sizes(t, lo, hi, t0, H, n)
    off = np.concatenate([[0], np.cumsum(n)]).astype(np.int64)
    xs, ys = np.full(off[-1], np.nan), np.full(off[-1], np.nan)
    kp.ep_polylines(t, ego.x, ego.y, ego.yaw, lo, hi, t0, pose, H, off, xs, ys)
    short = 0
    for i, q in enumerate(t0):
        ref = ego_future(ego, int(q), spd, DEFAULT).ep_reference_xy
        if ref is None:
            assert n[i] == 0
            short += 1
            continue
        got = np.stack([xs[off[i]:off[i + 1]], ys[off[i]:off[i + 1]]], -1)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    assert 0 < short < t0.size
