"""Map terms on hand-built scenes (docs/protocol.md, "Map terms"): DAC's closed polygons (on
the boundary is inside, holes, touching polygons, a start outside), DDC's distance against
traffic in a 1 s window, and PDMS+map's renormalisation.

Ego of the micro-scene catalogue: 4 m × 2 m, CG 1 m ahead of the rear axle, so at rest at the
origin its box spans x ∈ [−1, 3], y ∈ [−1, 1]; the t0 pose is the world origin unless said."""

import math

import numpy as np
import pytest

from data_adapters.canonical import MapArea, MapLane
from metrics import DEFAULT, MetricResult, PDMSResult, combine_pdms_map_arrays, dac, ddc, pdms_map
from metrics.map_terms import (
    INSIDE,
    NO_AREAS,
    NO_LANES,
    NO_MAP,
    ON,
    OUTSIDE,
    STARTS_OUTSIDE,
    ring_location,
)
from metrics.types import ROLLOUT_NOT_FINITE
from tests.fixtures.microscenes import NS, rollout_from, straight

ORIGIN = (0.0, 0.0, 0.0)


def rect(x0, x1, y0, y1) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def against_lane(y_half=2.0, inter=False, eid="against") -> MapLane:
    """A lane along the x axis whose traffic drives towards −x (its left is −y)."""
    return MapLane(eid, np.array([[50.0, 0.0], [-50.0, 0.0]]),
                   np.array([[50.0, -y_half], [-50.0, -y_half]]),
                   np.array([[50.0, y_half], [-50.0, y_half]]), inter)


def with_lane(eid="with") -> MapLane:
    """A lane along the x axis driven towards +x."""
    return MapLane(eid, np.array([[-50.0, 0.0], [50.0, 0.0]]),
                   np.array([[-50.0, 2.0], [50.0, 2.0]]), np.array([[-50.0, -2.0], [50.0, -2.0]]))


# point in polygon ----------------------------------------------------------------------------
def test_ring_location_on_edges_vertices_and_a_diagonal():
    tri = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]])
    assert ring_location(2.0, 2.0, tri) == ON  # on the diagonal: (−4)·2 − (−2)·4 = 0 exactly
    assert ring_location(0.0, 4.0, tri) == ON  # a vertex
    assert ring_location(1.0, 1.0, tri) == INSIDE
    assert ring_location(2.0, 2.001, tri) == OUTSIDE
    assert ring_location(-2.0, 2.0, tri) == OUTSIDE  # left of the ring, inside its y-range
    clockwise = tri[::-1]
    assert ring_location(1.0, 1.0, clockwise) == INSIDE


# DAC -----------------------------------------------------------------------------------------
def test_corners_exactly_on_the_boundary_are_inside():
    # moving at 10 m/s along y = 0 in a road exactly as wide as the ego: every corner on an edge
    res = dac(straight(10.0), [MapArea("road", rect(-1.0, 40.0, -1.0, 1.0))], ORIGIN)
    assert res.value == 1.0 and res.reason is None and "outside_step" not in res.facts


def test_one_step_one_millimetre_outside():
    rear_y = np.zeros(NS + 1)
    rear_y[17] = 0.001  # left corners at y = 1.001 at step 17 only
    roll = rollout_from(np.arange(NS + 1) * 1.0, rear_y)
    res = dac(roll, [MapArea("road", rect(-1.0, 40.0, -1.0, 1.0))], ORIGIN)
    assert res.value == 0.0
    assert res.facts["outside_step"] == 17
    assert res.facts["outside_corner"] == "front_left"  # the first corner tested
    assert res.facts["outside_time_s"] == pytest.approx(1.7)


def test_a_corner_in_a_hole_is_outside():
    # 10 m/s: the front corners are at x = 3 + k; the hole spans x ∈ [20, 25], |y| ≤ 2
    area = MapArea("road", rect(-1.0, 40.0, -3.0, 3.0), (rect(20.0, 25.0, -2.0, 2.0),))
    res = dac(straight(10.0), [area], ORIGIN)
    assert res.value == 0.0
    assert res.facts["outside_step"] == 18  # step 17: x = 20, on the hole's ring: inside
    assert res.facts["outside_corner"] == "front_left"


def test_an_ego_inside_a_hole_at_t0_is_unavailable():
    area = MapArea("road", rect(-10.0, 40.0, -5.0, 5.0), (rect(-2.0, 4.0, -2.0, 2.0),))
    res = dac(straight(10.0), [area], ORIGIN)
    assert res.value is None and res.reason == STARTS_OUTSIDE


def test_touching_polygons_hold_a_box_spanning_both():
    # A and B share the edge x = 3; at 1 m/s the box (x ∈ [cg − 2, cg + 2]) spans both, its
    # front corners on the shared edge at t0
    areas = [MapArea("A", rect(-1.0, 3.0, -1.0, 1.0)), MapArea("B", rect(3.0, 10.0, -1.0, 1.0))]
    assert dac(straight(1.0), areas, ORIGIN).value == 1.0
    # either alone does not hold it
    assert dac(straight(1.0), areas[:1], ORIGIN).value == 0.0
    assert dac(straight(1.0), areas[1:], ORIGIN).reason == STARTS_OUTSIDE


def test_an_ego_that_starts_outside_is_unavailable():
    res = dac(straight(5.0), [MapArea("road", rect(0.0, 40.0, -1.0, 1.0))], ORIGIN)
    assert res.value is None and res.reason == STARTS_OUTSIDE  # rear corners at x = −1


def test_the_corners_go_to_the_world_frame_of_the_t0_pose():
    # t0 pose (100, 50) heading +y (world): the ego box spans x ∈ 100 ± 1, y ∈ 50 + [−1, 3] + s
    pose = (100.0, 50.0, math.pi / 2)
    roll = straight(5.0)
    wide = [MapArea("road", rect(98.9, 101.1, 48.0, 70.0))]
    assert dac(roll, wide, pose).value == 1.0
    assert dac(roll, [MapArea("road", rect(99.05, 101.1, 48.0, 70.0))], pose).reason == \
        STARTS_OUTSIDE
    short = [MapArea("road", rect(98.9, 101.1, 48.0, 60.0))]  # the front leaves at y > 60
    res = dac(roll, short, pose)
    assert res.value == 0.0 and res.facts["outside_step"] == 15  # 50 + 3 + 0.5·15 = 60.5


def test_dac_without_a_map_areas_or_a_finite_rollout():
    assert dac(straight(5.0), None, ORIGIN).reason == NO_MAP
    assert dac(straight(5.0), [], ORIGIN).reason == NO_AREAS
    rear = np.arange(NS + 1, dtype=float)
    rear[3] = np.nan
    assert dac(rollout_from(rear), [MapArea("r", rect(-5, 50, -5, 5))], ORIGIN).reason == \
        ROLLOUT_NOT_FINITE


# DDC -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("v, want", [(1.9, 1.0), (2.1, 0.5), (6.1, 0.0)])
def test_metres_against_traffic_in_one_second(v, want):
    # the whole rollout in a lane against the heading: each 1 s window drives v metres
    res = ddc(straight(v), [against_lane()], ORIGIN)
    assert res.value == want
    assert res.facts["against_m"] == pytest.approx(v, abs=1e-9)
    assert res.facts["first_against_step"] == 1


def test_the_worst_window_counts_not_the_whole_rollout():
    # 1.5 m/s for 3 s: 4.5 m against traffic in all, 1.5 m in any 1 s window
    res = ddc(straight(1.5), [against_lane()], ORIGIN)
    assert res.value == 1.0 and res.facts["against_m"] == pytest.approx(1.5, abs=1e-9)


def test_a_short_stretch_against_traffic():
    # 10 m/s, CG at x = 1 + k; the against lane covers x ∈ [10.5, 13.5]: steps 10, 11, 12
    lane = MapLane("short", np.array([[13.5, 0.0], [10.5, 0.0]]),
                   np.array([[13.5, -2.0], [10.5, -2.0]]), np.array([[13.5, 2.0], [10.5, 2.0]]))
    res = ddc(straight(10.0), [lane], ORIGIN)
    assert res.facts["first_against_step"] == 10
    assert res.facts["against_m"] == pytest.approx(3.0, abs=1e-9)
    assert res.value == 0.5


def test_an_intersection_lane_against_traffic_is_not_flagged():
    res = ddc(straight(6.1), [against_lane(inter=True)], ORIGIN)
    assert res.value == 1.0 and res.facts["against_m"] == 0.0
    assert "first_against_step" not in res.facts


def test_a_cg_in_a_lane_with_and_a_lane_against_traffic_is_not_flagged():
    res = ddc(straight(6.1), [against_lane(), with_lane()], ORIGIN)
    assert res.value == 1.0 and res.facts["against_m"] == 0.0


def test_a_lane_at_exactly_a_right_angle_is_not_against():
    # traffic towards +y, the ego heads +x: the directions differ by exactly π/2
    lane = MapLane("cross", np.array([[0.0, -50.0], [0.0, 50.0]]),
                   np.array([[-40.0, -50.0], [-40.0, 50.0]]),
                   np.array([[40.0, -50.0], [40.0, 50.0]]))
    assert ddc(straight(6.1), [lane], ORIGIN).value == 1.0
    tilted = DEFAULT.replace(ddc_direction_tolerance_rad=math.pi / 2 - 1e-6)
    assert ddc(straight(6.1), [lane], ORIGIN, tilted).value == 0.0


def test_the_lane_direction_is_its_nearest_centreline_segment():
    # a lane bent back on itself: near x = 1..31 its nearest segment runs towards −x
    lane = MapLane("bend", np.array([[-50.0, 1.0], [60.0, 1.0], [60.0, -1.0], [-50.0, -1.0]]),
                   np.array([[-50.0, 3.0], [60.0, 3.0]]), np.array([[-50.0, -3.0], [60.0, -3.0]]))
    # the CG (y = 0) is 1 m from both long segments: the first of equals (towards +x) wins
    assert ddc(straight(6.1), [lane], ORIGIN).value == 1.0
    shifted = rollout_from(np.arange(NS + 1) * 0.61, np.full(NS + 1, -0.5))
    assert ddc(shifted, [lane], ORIGIN).value == 0.0  # nearer the segment towards −x


def test_ddc_without_a_map_or_lanes():
    assert ddc(straight(5.0), None, ORIGIN).reason == NO_MAP
    assert ddc(straight(5.0), [], ORIGIN).reason == NO_LANES


# PDMS+map ------------------------------------------------------------------------------------
def test_pdms_map_drops_unavailable_multipliers():
    # NC 1, DAC unavailable, DDC 0.5, EP 0.8, TTC 1, C 1: 0.5 · (5·0.8 + 5 + 2) / 12
    got = combine_pdms_map_arrays(1.0, np.nan, 0.5, 0.8, 1.0, 1.0)
    assert float(got) == pytest.approx(0.5 * 11.0 / 12.0, abs=1e-12)
    # without NC and TTC: DAC · DDC · (5·EP + 2·C) / 7
    got = combine_pdms_map_arrays(np.nan, 1.0, 0.5, 0.6, np.nan, 1.0)
    assert float(got) == pytest.approx(0.5 * (5 * 0.6 + 2) / 7, abs=1e-12)
    assert float(combine_pdms_map_arrays(1.0, 0.0, 1.0, 1.0, 1.0, 1.0)) == 0.0
    assert np.isnan(combine_pdms_map_arrays(1.0, 1.0, 1.0, np.nan, np.nan, np.nan))


def _pdms_result(nc=1.0, ep=0.8, ttc=1.0, c=1.0, reason=None) -> PDMSResult:
    m = [MetricResult(v) for v in (nc, ttc, ep, c)]
    return PDMSResult(*m, MetricResult(None if reason else 0.9, reason))


def test_pdms_map_of_one_observation():
    res = pdms_map(_pdms_result(), MetricResult(1.0), MetricResult(0.5))
    assert res.value == pytest.approx(0.5 * 11.0 / 12.0, abs=1e-12)
    no_map = MetricResult.unavailable(NO_MAP)
    assert pdms_map(_pdms_result(), no_map, no_map).reason == NO_MAP
    started = pdms_map(_pdms_result(), MetricResult.unavailable(STARTS_OUTSIDE),
                       MetricResult(1.0))
    assert started.value == pytest.approx(11.0 / 12.0, abs=1e-12)  # DAC dropped, like NC
    bad = MetricResult.unavailable(ROLLOUT_NOT_FINITE)
    assert pdms_map(_pdms_result(reason=ROLLOUT_NOT_FINITE), bad, bad).reason == \
        ROLLOUT_NOT_FINITE
