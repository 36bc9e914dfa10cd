"""NAVSIM's LQR tracker (navsim_lite/protocol/lqr.py): exact tracking of a straight line, the
speed step response from the closed-loop equations, batch = one at a time, Δ resampling."""

import numpy as np
import pytest

from data_adapters.canonical import VehicleGeometry
from metrics.config import ProtocolConfig
from navsim_lite.protocol import lqr

CFG = ProtocolConfig(tracker="navsim_lqr")
VEH = VehicleGeometry(length=4.8, width=1.9, wheelbase=2.9, rear_axle_to_bbox_center=1.4)


def _line(v: float, ns: int = 30, dt: float = 0.1) -> np.ndarray:
    return np.stack([v * dt * np.arange(1, ns + 1), np.zeros(ns)], -1)


def test_straight_constant_speed_line_is_tracked_exactly():
    r = lqr.simulate_lqr(None, _line(8.0), 8.0, VEH, CFG)
    assert np.all(r.rear_xy[:, 1] == 0.0) and np.all(r.yaw == 0.0)
    np.testing.assert_allclose(r.speed, 8.0, atol=1e-9)
    np.testing.assert_allclose(r.rear_xy[:, 0], 0.8 * np.arange(31), atol=1e-8)
    np.testing.assert_allclose(r.cg_xy[:, 0], r.rear_xy[:, 0] + 1.4)


def test_speed_step_follows_the_closed_loop_equations():
    """Reference 10 m/s from v0 = 5 m/s on a straight line. The fit returns the constant
    10 m/s profile, so with e = v − 10 the longitudinal LQR commands
    u = −(B·q / (B·q·B + r))·e, B = N·dt = 1 s, q = 10, r = 1: u = −(10/11)·e; the bicycle's
    lag a ← a + dt/(dt + 0.2)·(u − a) and v ← v + dt·a (dt = 0.1 s)."""
    r = lqr.simulate_lqr(None, _line(10.0), 5.0, VEH, CFG)
    v, a = 5.0, 0.0
    expect_v, expect_a = [v], [np.nan]
    for _ in range(30):
        u = -(10.0 / 11.0) * (v - 10.0)
        a = a + (1.0 / 3.0) * (u - a)
        v = v + 0.1 * a
        expect_v.append(v)
        expect_a.append(a)
    np.testing.assert_allclose(r.speed, expect_v, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.accel[1:], expect_a[1:], rtol=0, atol=1e-9)
    assert r.accel[1] == pytest.approx(50.0 / 33.0)  # (1/3)·(10/11)·5
    assert np.all(r.rear_xy[:, 1] == 0.0)


def test_lateral_offset_is_corrected_and_steering_stays_in_bounds():
    sp = _line(10.0)
    sp[:, 1] = 1.0  # the line 1 m to the left
    r = lqr.simulate_lqr(None, sp, 10.0, VEH, CFG)
    assert abs(r.rear_xy[-1, 1] - 1.0) < 0.3 < abs(r.rear_xy[3, 1] - 1.0)
    assert np.nanmax(np.abs(r.steer)) <= lqr.MAX_STEERING_ANGLE


def test_batch_equals_one_at_a_time_and_non_finite_gives_nan():
    rng = np.random.default_rng(4)
    sp = np.cumsum(rng.uniform(0.3, 1.2, (6, 30, 2)) * [1.0, 0.2], axis=1)
    sp[2, 5, 0] = np.nan
    v0 = rng.uniform(0, 12, 6)
    wb, lr = np.full(6, 2.9), np.full(6, 1.4)
    batch = lqr.simulate_lqr_batch(sp, v0, wb, lr, CFG)
    assert np.isnan(batch.yaw[2]).all()
    for i in (0, 1, 3, 5):
        one = lqr.simulate_lqr_batch(sp[i:i + 1], v0[i:i + 1], wb[:1], lr[:1], CFG)
        assert np.array_equal(one.rear_x[0], batch.rear_x[i])
        assert np.array_equal(one.yaw[0], batch.yaw[i])


def test_coarser_dt_is_simulated_at_0_1_s_and_sampled_back():
    fine = lqr.simulate_lqr(None, _line(10.0, 30), 5.0, VEH, CFG)
    coarse = lqr.simulate_lqr(None, _line(10.0, 15, 0.2), 5.0, VEH,
                              CFG.replace(speed_dt_s=0.2, num_speed=15))
    np.testing.assert_allclose(coarse.speed, fine.speed[::2], atol=1e-9)


def test_tracker_settings_are_validated():
    with pytest.raises(ValueError, match="tracker"):
        ProtocolConfig(tracker="mpc")
    with pytest.raises(ValueError, match="multiple"):
        ProtocolConfig(tracker="navsim_lqr", speed_dt_s=0.25, num_speed=12)
    assert lqr.tracker(CFG) is lqr.simulate_lqr
    assert "tracker" not in ProtocolConfig().as_dict() and "tracker" in CFG.as_dict()
    assert CFG.hash() != ProtocolConfig().hash()
