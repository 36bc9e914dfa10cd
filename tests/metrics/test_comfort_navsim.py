"""NAVSIM's comfort rules (metrics/comfort_navsim.py): the filters against scipy, an oracle
written after NAVSIM's pdm_comfort_metrics.py with scipy, traces that break exactly one check,
v2's recorded history and its unavailability."""

import numpy as np
import pytest
from scipy.signal import savgol_filter

from metrics import comfort_navsim as cn
from metrics.config import ProtocolConfig
from metrics.types import Rollout

T = np.arange(31) * 0.1  # t0 … t0 + 3 s
D = 1.4  # rear axle to box centre, m


def _oracle(heading, ax, ay, omega, alpha, rule):
    """NAVSIM's six checks literally, with scipy (v1.1: rear axle, whole-series windows for the
    accelerations; v2: centre-shifted longitudinal acceleration, windows 8 and 15)."""
    n = heading.shape[-1]

    def sg(x, w, p, d=0):
        return np.round(savgol_filter(x, min(w, n), p, deriv=d, delta=0.1, axis=-1), 8)

    lon = ax + D * omega**2 + D * alpha if rule == "navsim_v2" else ax
    wa, wj = (8, 15) if rule == "navsim_v2" else (n, n)
    psi = heading - 2 * np.pi * np.concatenate(
        [np.zeros(heading.shape[:-1] + (1,)),
         np.cumsum(np.round(np.diff(heading, axis=-1) / (2 * np.pi)), axis=-1)], axis=-1)
    a_lon, a_lat = sg(lon, wa, 2), sg(ay, wa, 2)
    ok = [(a_lon > -4.05).all(-1), (a_lon < 2.40).all(-1),
          (np.abs(a_lat) < 4.89).all(-1),
          (np.abs(sg(sg(np.hypot(ax, ay), 8, 2), wj, 2, 1)) < 8.37).all(-1),
          (np.abs(sg(sg(lon, 8, 2), wj, 2, 1)) < 4.13).all(-1),
          (np.abs(sg(psi, 5, 3, 2)) < 1.93).all(-1), (np.abs(sg(psi, 5, 2, 1)) < 0.95).all(-1)]
    return ~np.stack(ok, -1)


@pytest.mark.parametrize("window,order,deriv", [(8, 2, 0), (15, 2, 1), (5, 2, 1), (5, 3, 2),
                                                (31, 2, 0), (31, 2, 1)])
def test_filter_is_scipys_interp_mode(window, order, deriv):
    x = np.random.default_rng(window + deriv).normal(size=(4, 31))
    ref = np.round(savgol_filter(x, window, order, deriv=deriv, delta=0.1, axis=-1), 8)
    assert np.array_equal(cn.savgol_interp(x, window, order, deriv, 0.1), ref)


@pytest.mark.parametrize("rule,n", [("navsim_v1", 31), ("navsim_v2", 45)])
def test_checks_match_the_scipy_oracle(rule, n):
    rng = np.random.default_rng(5)
    m = 400
    t = np.arange(n) * 0.1
    heading = np.cumsum(rng.normal(0, 0.05, (m, n)), -1) * rng.uniform(0, 1.5, (m, 1))
    ax = (rng.normal(0, 1, (m, 1)) + rng.normal(0, 3, (m, 1)) * (t - t.mean())
          + rng.normal(0, 1.5, (m, n)) * rng.uniform(0, 1, (m, 1)))
    ay = rng.normal(0, 2, (m, 1)) * np.sin(t * rng.uniform(0, 3, (m, 1)))
    omega, alpha = rng.normal(0, 0.3, (m, n)), rng.normal(0, 0.5, (m, n))
    out = cn.navsim_comfort_batch(heading, ax, ay, omega, alpha, np.full(m, D), rule)
    expect = _oracle(heading, ax, ay, omega, alpha, rule)
    assert np.array_equal(out["failed"], expect)
    assert expect.any(axis=0).sum() >= 5 and (~expect.any(axis=1)).sum() >= 10  # both outcomes


def _one(rule, heading=None, ax=None, ay=None, omega=None, alpha=None, n=31):
    z = np.zeros((1, n))
    args = [z if a is None else np.asarray(a, float)[None] for a in
            (heading, ax, ay, omega, alpha)]
    out = cn.navsim_comfort_batch(*args, np.array([D]), rule)
    return tuple(c for c, f in zip(cn.CHECKS, out["failed"][0]) if f), out


@pytest.mark.parametrize("rule", ["navsim_v1", "navsim_v2"])
def test_traces_that_break_exactly_one_check(rule):
    n = 31
    t = np.arange(n) * 0.1
    one = np.ones(n)
    assert _one(rule)[0] == ()
    # constant accelerations: no jerk, no yaw; only the bound they cross
    assert _one(rule, ax=2.5 * one)[0] == ("a_long_upper",)
    assert _one(rule, ax=-4.1 * one)[0] == ("a_long_lower",)
    assert _one(rule, ay=4.9 * one)[0] == ("a_lat",)
    # a steady turn at 1 rad/s: yaw rate 1 > 0.95, yaw acceleration exactly 0
    assert _one(rule, heading=1.0 * t)[0] == ("yaw_rate",)
    # a heading swing 0.25·sin(3t): yaw rate ≤ 0.75, yaw acceleration up to 2.25 > 1.93
    fails, out = _one(rule, heading=0.25 * np.sin(3.0 * t))
    assert fails == ("yaw_accel",) and out["yaw_rate_max_abs"][0] < 0.95


def test_v2_jerk_checks_apart():
    """v2 shifts the longitudinal acceleration to the box centre (d·ω² + d·α) but takes the
    jerk of the magnitude at the rear axle: a yaw-acceleration state swinging the centre's
    acceleration −0.8 ± 3 m/s² (period 2.5 s) breaks only the longitudinal jerk; a lateral
    acceleration 4.5·sin(2πt/2.5) only the magnitude's jerk."""
    n = 45
    t = np.arange(n) * 0.1
    swing = np.sin(2 * np.pi * t / 2.5)
    fails, out = _one("navsim_v2", alpha=(-0.8 + 3.0 * swing) / D, n=n)
    assert fails == ("jerk_long",), out
    fails, out = _one("navsim_v2", ay=4.5 * swing, n=n)
    assert fails == ("jerk",), out


def _rollout(n=31):
    z = np.zeros(n)
    return Rollout(0.1, np.stack([np.arange(n) * 1.0, z], -1), z.copy(),
                   np.stack([np.arange(n) + 1.4, z], -1), np.full(n, 10.0),
                   np.r_[np.nan, np.zeros(n - 1)], np.r_[np.nan, np.zeros(n - 1)], 4.8, 1.9)


def test_v2_is_unavailable_without_history_and_v1_needs_none():
    r = _rollout()
    v2 = cn.comfort_navsim(r, 2.9, D, ProtocolConfig(comfort_rule="navsim_v2"), None)
    assert v2.value is None and v2.reason == cn.NO_HISTORY
    v1 = cn.comfort_navsim(r, 2.9, D, ProtocolConfig(comfort_rule="navsim_v1"))
    assert v1.value == 1.0 and v1.facts["failed"] == ()


def test_recorded_history_reads_only_the_past_and_needs_1_5_s():
    t = np.arange(0, 4_000_001, 100_000)
    yaw = 0.2 + 0.05 * t * 1e-6  # 0.05 rad/s
    speed = 5.0 + 1.0 * t * 1e-6  # 1 m/s² forward
    t0 = 2_000_000
    h = cn.recorded_history(t, yaw, speed, t0)
    psi, ax, ay, w, a = h
    rel = np.r_[np.arange(14) * 0.1 - 1.5, 0.0]  # t0 − 1.5 … t0 − 0.2 s, then t0
    np.testing.assert_allclose(psi, 0.05 * rel, atol=1e-12)
    assert psi[-1] == 0.0
    np.testing.assert_allclose(ax, 1.0, atol=1e-9)
    np.testing.assert_allclose(ay, 0.05 * (7.0 + rel), atol=1e-9)  # v·ψ'
    assert not w.any() and not a.any()
    later = speed.copy()
    later[t > t0] = 99.0
    assert all(np.array_equal(x, y) for x, y in zip(cn.recorded_history(t, yaw, later, t0), h))
    assert cn.recorded_history(t, yaw, speed, 1_500_000) is None  # starts at t0 − 1.5 s


def test_v2_series_is_history_then_the_rollout_after_t0():
    """A steady 10 m/s straight history before a steady straight rollout passes; the same
    history braking at 5 m/s² breaks the longitudinal bounds only through the history."""
    t = np.arange(0, 3_000_001, 50_000)
    cfg = ProtocolConfig(comfort_rule="navsim_v2")
    steady = cn.recorded_history(t, np.zeros(t.size), np.full(t.size, 10.0), 2_000_000)
    assert cn.comfort_navsim(_rollout(), 2.9, D, cfg, steady).value == 1.0
    braking = cn.recorded_history(t, np.zeros(t.size), 20.0 - 5.0 * t * 1e-6, 2_000_000)
    res = cn.comfort_navsim(_rollout(), 2.9, D, cfg, braking)
    assert res.value == 0.0 and "a_long_lower" in res.facts["failed"]
    assert cn.comfort_navsim(_rollout(), 2.9, D, cfg.replace(comfort_rule="navsim_v1")).value == 1.0


def test_comfort_rule_is_validated_and_hashed():
    with pytest.raises(ValueError, match="comfort_rule"):
        ProtocolConfig(comfort_rule="nuplan")
    with pytest.raises(ValueError, match="0.1 s"):
        ProtocolConfig(comfort_rule="navsim_v1", speed_dt_s=0.2, num_speed=15)
    assert "comfort_rule" not in ProtocolConfig().as_dict()
    assert ProtocolConfig(comfort_rule="navsim_v1").hash() != ProtocolConfig().hash()
