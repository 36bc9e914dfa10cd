"""The two rules for real labels (docs/protocol.md, "Recorded traffic"), end to end through both
engines on hand-built clips:

- the adaptive track gap limit keeps 2 Hz keyframes with jitter present between keyframes
  (and a fixed ``max_track_gap_s = 0.5`` drops them);
- the "stopped" rule uses the recorded obstacle velocity where there is one, so a parked car
  whose label jitter moves its centre by ~0.04 m/s is still stopped.

The ego is at the world origin heading +x at t0 = 0, so the ego frame equals the world frame
exactly; it drives straight at 10 m/s (ego 4 × 2 m, box centre 1.5 m ahead of the rear axle:
at step k the ego box spans x ∈ [1.5 + k − 2, 1.5 + k + 2], y ∈ [−1, 1])."""

from __future__ import annotations

import numpy as np
import pytest

from data_adapters import Clip, EgoPoses, Obstacles, VehicleGeometry
from metrics import DEFAULT
from navsim_lite.protocol.scene import clip_tracks, track_gap_limit_us
from tests.fixtures.engine_compare import compare

EGO = VehicleGeometry(4.0, 2.0, 2.8, 1.5)
END_US = 6_000_000


def _clip(t_us, x, y, yaw, length, width, vx=None, vy=None) -> Clip:
    t = np.arange(0, END_US + 1, 100_000, dtype=np.int64)
    n = len(t)
    ego = EgoPoses(t, 10.0 * t * 1e-6, np.zeros(n), np.zeros(n), speed=np.full(n, 10.0))
    k = len(t_us)
    obs = Obstacles(np.asarray(t_us, dtype=np.int64), np.array(["parked"] * k, dtype=object),
                    np.array(["car"] * k, dtype=object), np.asarray(x, float),
                    np.full(k, y), np.full(k, yaw), np.full(k, length), np.full(k, width),
                    vx=None if vx is None else np.asarray(vx, float),
                    vy=None if vy is None else np.asarray(vy, float))
    return Clip("rules", "test", ego, obs, EGO, 0, END_US)


def _straight(n: int = 1):
    i = np.arange(1, 31, dtype=float)
    wp = np.stack([i, np.zeros(30)], -1)  # 1 m per 0.1 s: 10 m/s, straight
    return np.zeros(n, dtype=np.int64), np.repeat(wp[None], n, 0), np.repeat(wp[None], n, 0)


# 2 Hz keyframes with jitter: intervals 0.51–0.56 s (all above 0.5 s), median 0.53 s → the
# adaptive limit is 1.5 × 0.53 = 0.795 s. No stamp falls on the 0.1 s grid of the metrics, so
# with a fixed 0.5 s limit the box is present at none of the times NC and TTC look at.
KEY_INTERVALS_US = [510_000, 530_000, 560_000, 520_000, 540_000, 550_000, 530_000, 520_000,
                    560_000]
KEY_US = 50_000 + np.concatenate([[0], np.cumsum(KEY_INTERVALS_US)])


def _keyframe_clip() -> Clip:
    # A stopped car (4.5 × 1.9 m) centred 20 m ahead on the ego path: its rear face is at
    # x = 17.75, the ego front at 3.5 + k → first contact at step 15 (t0 + 1.5 s).
    n = len(KEY_US)
    return _clip(KEY_US, np.full(n, 20.0), 0.0, 0.0, 4.5, 1.9)


def test_keyframe_stamps_avoid_the_metric_grid():
    assert np.all(KEY_US % 100_000 != 0) and min(KEY_INTERVALS_US) > 500_000
    assert KEY_US[-1] > 3_900_000  # the box exists through t0 + H + 0.9 s
    tracks = clip_tracks(_keyframe_clip())
    assert track_gap_limit_us(tracks, DEFAULT) == pytest.approx(1.5 * 530_000, abs=1e-6)
    assert track_gap_limit_us(tracks, DEFAULT.replace(max_track_gap_s=0.5)) == 500_000.0


def test_2hz_keyframes_are_present_between_keyframes_under_the_adaptive_limit():
    row = compare(_keyframe_clip(), *_straight()).to_pylist()[0]
    assert row["nc"] == 0.0 and row["nc_fault_step"] == 15
    assert row["nc_fault_kind"] == "ahead+stopped" and row["nc_fault_track"] == "parked"
    # TTC: projected 0.9 s (9 m) the ego front 3.5 + k + 9 reaches 17.75 first at k = 6.
    assert row["ttc"] == 0.0 and row["ttc_step"] == 6 and row["ttc_dt_s"] == 0.9


def test_2hz_keyframes_vanish_with_a_fixed_half_second_limit():
    cfg = DEFAULT.replace(max_track_gap_s=0.5)
    row = compare(_keyframe_clip(), *_straight(), config=cfg).to_pylist()[0]
    assert row["nc"] == 1.0 and row["nc_contact_step"] is None
    assert row["ttc"] == 1.0 and row["ttc_step"] is None


# A parked car beside the path, turned 0.15 rad towards it: centre (3, 2.6), 12 × 2 m. Its
# right side crosses y = 1 (the ego's left side) at x ≈ 6.89, so the ego box (front at 3.5 + k)
# first touches it at step 4, when the ego box centre (5.5, 0) is already past the car's centre
# (x = 3): a contact from the side, not ahead. At t0 the two boxes are apart.
PARK_T = np.arange(0, END_US + 1, 100_000, dtype=np.int64)
PARK_X = 3.0 + 0.002 * (-1.0) ** np.arange(len(PARK_T))  # ±2 mm jitter: 0.04 m/s by positions


def _parked(velocity: bool) -> Clip:
    n = len(PARK_T)
    zeros = np.zeros(n) if velocity else None
    return _clip(PARK_T, PARK_X, 2.6, -0.15, 12.0, 2.0, vx=zeros, vy=zeros)


def test_parked_car_with_a_recorded_zero_velocity_is_stopped_so_a_side_contact_is_at_fault():
    b = clip_tracks(_parked(True))[0]
    assert np.hypot(np.diff(b.x), np.diff(b.y)).max() / 0.1 == pytest.approx(0.04)
    row = compare(_parked(True), *_straight()).to_pylist()[0]
    assert row["n_excluded_t0"] == 0
    assert row["nc_contact_step"] == 4 and row["nc_contact_at_fault"] is True
    assert row["nc"] == 0.0 and row["nc_fault_step"] == 4 and row["nc_fault_kind"] == "stopped"


def test_same_parked_car_without_a_velocity_moves_by_its_jitter_so_the_contact_is_not_at_fault():
    row = compare(_parked(False), *_straight()).to_pylist()[0]
    assert row["nc_contact_step"] == 4 and row["nc_contact_at_fault"] is False
    assert row["nc"] == 1.0 and row["nc_fault_step"] is None


def test_recorded_velocity_with_nulls_falls_back_to_positions_per_pair():
    """Velocity recorded except at the observations around the contact: the pair at step 4
    (t = 0.4 s, observations 4 and 5) has a null, so the jitter speed (0.04 m/s) decides."""
    n = len(PARK_T)
    vx = np.zeros(n)
    vx[5] = np.nan
    clip = _clip(PARK_T, PARK_X, 2.6, -0.15, 12.0, 2.0, vx=vx, vy=np.zeros(n))
    row = compare(clip, *_straight()).to_pylist()[0]
    assert row["nc_contact_step"] == 4 and row["nc_contact_at_fault"] is False
    assert row["nc"] == 1.0


def test_protocol_hash_covers_the_new_settings():
    h = DEFAULT.hash()
    for change in (dict(max_track_gap_s=0.5), dict(track_gap_min_s=0.4),
                   dict(track_gap_factor=2.0), dict(stopped_speed_mps=0.01),
                   dict(self_detection_radius_m=1.5), dict(self_detection_min_obs=4),
                   dict(self_detection_share=0.6)):
        assert DEFAULT.replace(**change).hash() != h, change
    assert DEFAULT.as_dict()["max_track_gap_s"] is None  # adaptive by default, recorded so


def test_protocol_hash_is_pinned_and_the_settings_dict_is_asdicts():
    """The hash of the default protocol does not move unless a setting does (outputs and
    resumable parts carry it); ``as_dict`` is ``dataclasses.asdict`` with the offsets as a
    list (and without the extension settings left at their defaults), a new dict each time."""
    import dataclasses

    from metrics.config import EXTENSION_SETTINGS

    assert DEFAULT.hash() == "c29208203a49a8fe64e5687f3633cce71c4e9b7b61d4e8f6091e7fe52c9a526b"
    for cfg in (DEFAULT, DEFAULT.replace(ttc_offsets_s=(0.0, 0.5), max_accel_mps2=2.0)):
        want = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in EXTENSION_SETTINGS}
        want["ttc_offsets_s"] = list(cfg.ttc_offsets_s)
        got = cfg.as_dict()
        assert got == want and list(got) == list(want)
        got["kp"] = -1.0
        assert cfg.as_dict()["kp"] == cfg.kp and cfg.hash() == cfg.replace().hash()


def test_protocol_hash_does_not_depend_on_what_was_hashed_first():
    """Configurations that compare equal can differ in their canonical JSON (an int where the
    default is a float, -0.0): each keeps its own hash whatever was hashed before it."""
    import hashlib
    import json

    from metrics.config import PROTOCOL_NAME

    def uncached(cfg):
        blob = json.dumps({"protocol": PROTOCOL_NAME, **cfg.as_dict()}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()

    for a, b in ((DEFAULT, DEFAULT.replace(kp=5)), (DEFAULT.replace(kd=0.0),
                                                     DEFAULT.replace(kd=-0.0))):
        assert a == b
        for cfg in (a, b, a, b):
            assert cfg.hash() == uncached(cfg)
