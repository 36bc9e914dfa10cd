"""Micro-scenes of the protocol variants' rules (docs/protocol.md, "Protocol variants"):
``stopped_ego_not_at_fault`` (NC) and ``ep_min_recorded_motion_m`` (EP). Ego geometry as in
tests/fixtures/microscenes.py: a standing ego's box spans x ∈ [−1, 3], y ∈ [−1, 1]."""

import numpy as np
import pytest

from metrics import DEFAULT, ego_progress, no_at_fault_collision
from tests.fixtures.microscenes import boxes_from, rollout_from, straight, track

STOPPED_EGO = DEFAULT.replace(stopped_ego_not_at_fault=True)


def _pedestrian(t):
    """A 0.5 × 0.5 m pedestrian walking at 1.5 m/s towards −x from x = 6: its near face
    5.75 − 1.5t reaches the standing ego's front (x = 3) at t = 1.83 s, so the first
    overlapping step is k = 19 (at k = 18 the face is at 3.05)."""
    return (6.0 - 1.5 * t, 0.0, np.pi, 0.5, 0.5, 1.5)


def _standing(speed: float = 0.0):
    return rollout_from(np.zeros(31), speed=speed)


def test_pedestrian_walking_into_a_standing_ego_is_at_fault_under_the_paper_rule():
    nc = no_at_fault_collision(_standing(), boxes_from([track(_pedestrian, cls="pedestrian")]))
    assert nc.value == 0.0
    assert nc.facts["fault_step"] == 19 and nc.facts["fault_kind"] == "ahead"


def test_pedestrian_walking_into_a_standing_ego_is_not_at_fault_under_the_variant():
    nc = no_at_fault_collision(_standing(), boxes_from([track(_pedestrian, cls="pedestrian")]),
                               STOPPED_EGO)
    assert nc.value == 1.0
    assert nc.facts["contact_step"] == 19 and not nc.facts["contact_at_fault"]
    assert "fault_step" not in nc.facts


def test_the_variant_needs_the_ego_slower_than_the_stopped_threshold():
    # 0.005 m/s is not "stopped" (strictly below the threshold), 0.004 is; the ego's motion
    # over 3 s (1.5 cm) does not change the contact step.
    peds = boxes_from([track(_pedestrian, cls="pedestrian")])
    at = DEFAULT.stopped_speed_mps
    moving = rollout_from(at * 0.1 * np.arange(31), speed=at)
    assert no_at_fault_collision(moving, peds, STOPPED_EGO).value == 0.0
    creeping = rollout_from(0.004 * 0.1 * np.arange(31), speed=0.004)
    assert no_at_fault_collision(creeping, peds, STOPPED_EGO).value == 1.0


def test_a_moving_ego_hitting_a_stopped_box_stays_at_fault_under_the_variant():
    # Box x ∈ [18, 22]: the 10 m/s ego front k + 3 touches it at k = 15 (tests/metrics/
    # test_metric_nc.py): the variant changes nothing while the ego moves.
    box = track(lambda t: (20.0, 0.0, 0.0, 4.0, 2.0, 0.0))
    nc = no_at_fault_collision(straight(10.0), boxes_from([box]), STOPPED_EGO)
    assert nc.value == 0.0 and nc.facts["fault_step"] == 15


REF_DRIFT = np.array([[0.0, 0.0], [0.2, 0.1], [-0.1, 0.25], [0.3, 0.0]])  # standing, drifting


def test_standing_ego_with_pose_drift_has_ep_under_the_paper_rule():
    # The drift polyline is 0.224 + 0.335 + 0.472 = 1.03 m long (≥ 0.1 m): EP is defined.
    ep = ego_progress(_standing(), REF_DRIFT)
    assert ep.value is not None
    assert ep.facts["reference_length_m"] == pytest.approx(
        np.hypot(0.2, 0.1) + np.hypot(0.3, 0.15) + np.hypot(0.4, 0.25))


def test_standing_ego_with_pose_drift_has_no_ep_under_ep_moving_only():
    # t0 → t0 + H displacement 0.3 m < 2 m: unavailable, with the variant's own reason.
    cfg = DEFAULT.replace(ep_min_recorded_motion_m=2.0)
    ep = ego_progress(_standing(), REF_DRIFT, cfg)
    assert ep.value is None
    assert ep.reason == "expert moved less than 2 m over the horizon (ep_min_recorded_motion_m)"
    assert ep.facts["reference_length_m"] > 1.0


def test_ep_moving_only_keeps_ep_of_a_drive():
    # 30 m straight: displacement 30 m ≥ 2 m; EP as under the paper (29/30).
    cfg = DEFAULT.replace(ep_min_recorded_motion_m=2.0)
    ref = np.array([[0.0, 0.0], [10.0, 0.0], [30.0, 0.0]])
    ep = ego_progress(rollout_from(np.arange(31.0)), ref, cfg)
    assert ep.value == pytest.approx(29 / 30, abs=1e-12)


def test_variant_settings_enter_the_hash_only_when_changed():
    assert "stopped_ego_not_at_fault" not in DEFAULT.as_dict()
    assert "ep_min_recorded_motion_m" not in DEFAULT.as_dict()
    assert STOPPED_EGO.as_dict()["stopped_ego_not_at_fault"] is True
    assert STOPPED_EGO.hash() != DEFAULT.hash()
    with pytest.raises(ValueError, match="ep_min_recorded_motion_m"):
        DEFAULT.replace(ep_min_recorded_motion_m=0.0)
    with pytest.raises(ValueError, match="stopped_ego_not_at_fault"):
        DEFAULT.replace(stopped_ego_not_at_fault="yes")
