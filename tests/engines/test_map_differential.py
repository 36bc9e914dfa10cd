"""The fast engine's map terms against the reference (docs/protocol.md, "Map terms"): DAC and
DDC decisions and facts bit-identical, PDMS+map within 1e-9, the same failure rows with the
same local map, on random clips with random maps and on the micro-scenes' exact boundaries."""

import dataclasses
import math

import numpy as np
import pytest

from data_adapters.canonical import ClipMap, MapArea
from metrics import DEFAULT, dac, ddc
from metrics.map_terms import CORNERS, NO_MAP
from navsim_lite.engines import get_engine
from navsim_lite.engines.fast.kernels import map_terms as km
from navsim_lite.engines.fast.map_index import map_index
from tests.fixtures.engine_compare import compare
from tests.fixtures.randommaps import random_map
from tests.fixtures.randomscenes import random_clip, random_predictions
from tests.metrics import test_map_terms as micro


def run_random(seed: int, n_clips: int, n_obs: int, config=DEFAULT) -> dict:
    rng = np.random.default_rng(seed)
    seen: dict = {}
    for c in range(n_clips):
        clip = random_clip(rng, f"clip{c:03d}", n_tracks=6)
        clip = dataclasses.replace(clip, map=random_map(rng, clip, f"map{c}"))
        t0, path, speed = random_predictions(rng, clip, n_obs, np_=config.num_path,
                                             ns=config.num_speed)
        tab = compare(clip, t0, path, speed, config)
        for name in ("dac", "ddc", "dac_reason", "ddc_reason"):
            for v in tab.column(name).to_pylist():
                seen[(name, v)] = seen.get((name, v), 0) + 1
    return seen


def test_fast_matches_reference_on_random_maps():
    seen = run_random(seed=5, n_clips=10, n_obs=60)
    # the scenes exercise every outcome they compare
    for key in (("dac", 0.0), ("dac", 1.0), ("dac_reason", "ego starts outside the mapped "
                "drivable area"), ("ddc", 0.0), ("ddc", 0.5), ("ddc", 1.0),
                ("ddc_reason", "map has no lane segments")):
        assert seen.get(key, 0) >= 5, (key, seen)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(4))
def test_fast_matches_reference_on_random_maps_large(seed):
    run_random(seed=200 + seed, n_clips=25, n_obs=80)


def test_fast_matches_reference_with_other_map_settings():
    cfg = DEFAULT.replace(speed_dt_s=0.25, num_speed=12, num_path=25, ddc_window_s=0.6,
                          ddc_full_m=1.0, ddc_half_m=3.0, ddc_direction_tolerance_rad=1.2)
    run_random(seed=9, n_clips=4, n_obs=40, config=cfg)


def test_clips_sharing_a_map_share_its_index_and_score_as_alone():
    rng = np.random.default_rng(21)
    base = random_clip(rng, "base", n_tracks=4)
    shared = random_map(rng, base, "city")
    jobs = []
    for c in range(3):
        clip = dataclasses.replace(random_clip(rng, f"c{c}", n_tracks=4), map=shared)
        jobs.append((clip, *random_predictions(rng, clip, 20)))
    fast = get_engine("fast", DEFAULT)
    together = fast.score_clips(jobs, "m")
    for job, (tab, fails) in zip(jobs, together):
        alone, alone_fails = fast.score_clip(*job, "m")
        assert tab.equals(alone) and fails == alone_fails
        assert set(tab.column("map_id").to_pylist()) <= {"city", None}
    assert map_index(shared) is map_index(shared)


def test_a_clip_without_a_map_scores_no_map_terms():
    rng = np.random.default_rng(4)
    clip = random_clip(rng, "plain", n_tracks=4)
    t0, path, speed = random_predictions(rng, clip, 30)
    tab = compare(clip, t0, path, speed)
    scored = [r for r in tab.to_pylist() if r["skip_reason"] is None]
    assert scored and all(r["dac"] is None and r["ddc"] is None and r["pdms_map"] is None
                          for r in scored)
    assert {r["dac_reason"] for r in scored} <= {NO_MAP, "rollout not finite"}
    assert all(r["map_id"] is None for r in scored)
    # an empty map is no map
    empty = dataclasses.replace(clip, map=ClipMap("empty"))
    assert compare(empty, t0, path, speed).equals(tab)


def test_failure_rows_carry_the_local_map_in_the_ego_frame():
    # random predictions leave the random corridor: DAC failures with the map drawn
    rng = np.random.default_rng(8)
    clip = random_clip(rng, "road", n_tracks=0)
    m = random_map(rng, clip, "m")
    clip = dataclasses.replace(clip, map=m)
    t0, path, speed = random_predictions(rng, clip, 40)
    _, fails = get_engine("fast", DEFAULT).score_clip(clip, t0, path, speed, "m")
    rows = [r for r in fails if r["dac"] == 0.0]
    assert rows
    for r in rows:
        assert r["map_areas_x"] and len(r["map_areas_x"]) == len(r["map_areas_y"])
        assert "DAC = 0" in r["explanation"] or r["nc"] == 0.0 or r["ttc"] == 0.0


# the kernels on the micro-scenes' exact boundaries ------------------------------------------
def _kernel(roll, areas, lanes, pose, config=DEFAULT):
    ix = map_index(ClipMap("micro", tuple(areas), tuple(lanes))).arrays
    cg_x, cg_y = roll.cg_xy[None, :, 0].copy(), roll.cg_xy[None, :, 1].copy()
    cos_yaw = np.array([[math.cos(y) for y in roll.yaw]])
    sin_yaw = np.array([[math.sin(y) for y in roll.yaw]])
    p = np.array([pose])
    res = km.map_results(1)
    obs = np.zeros(1, dtype=np.int64)
    if areas:
        km.dac(ix, obs, p, cg_x, cg_y, cos_yaw, sin_yaw, np.array([roll.length]),
               np.array([roll.width]), res)
    if lanes:
        km.ddc(ix, obs, p, cg_x, cg_y, cos_yaw, sin_yaw, config.ddc_direction_tolerance_rad,
               10, config.ddc_full_m, config.ddc_half_m, np.empty(roll.num_steps), res)
    return res


MICRO = [
    (micro.straight(10.0), [MapArea("r", micro.rect(-1.0, 40.0, -1.0, 1.0))]),
    (micro.straight(10.0), [MapArea("r", micro.rect(-1.0, 40.0, -3.0, 3.0),
                                    (micro.rect(20.0, 25.0, -2.0, 2.0),))]),
    (micro.straight(1.0), [MapArea("A", micro.rect(-1.0, 3.0, -1.0, 1.0)),
                           MapArea("B", micro.rect(3.0, 10.0, -1.0, 1.0))]),
    (micro.straight(1.0), [MapArea("A", micro.rect(-1.0, 3.0, -1.0, 1.0))]),
    (micro.straight(5.0), [MapArea("r", micro.rect(0.0, 40.0, -1.0, 1.0))]),
]


@pytest.mark.parametrize("case", range(len(MICRO)))
def test_dac_kernel_equals_the_reference_on_boundaries(case):
    roll, areas = MICRO[case]
    want = dac(roll, areas, micro.ORIGIN)
    got = _kernel(roll, areas, [], micro.ORIGIN)
    code = {1.0: km.DAC_OK, 0.0: km.DAC_OUTSIDE, None: km.DAC_STARTS_OUTSIDE}[want.value]
    assert got.dac_code[0] == code
    if want.value == 0.0:
        assert got.dac_step[0] == want.facts["outside_step"]
        assert CORNERS[got.dac_corner[0]][0] == want.facts["outside_corner"]


@pytest.mark.parametrize("v", [1.5, 1.9, 2.1, 6.1])
@pytest.mark.parametrize("lanes", ["against", "intersection", "both", "both-reversed"])
def test_ddc_kernel_equals_the_reference(v, lanes):
    ln = {"against": [micro.against_lane()],
          "intersection": [micro.against_lane(inter=True)],
          "both": [micro.with_lane(), micro.against_lane()],
          "both-reversed": [micro.against_lane(), micro.with_lane()]}[lanes]
    roll = micro.straight(v)
    want = ddc(roll, ln, micro.ORIGIN)
    got = _kernel(roll, [], ln, micro.ORIGIN)
    assert got.ddc[0] == want.value
    assert got.ddc_against_m[0] == want.facts["against_m"]
    assert got.ddc_first[0] == want.facts.get("first_against_step", -1)


def test_kernels_equal_the_reference_at_random_points_of_random_maps():
    """Boxes and CG paths at random places and headings over random maps (not physical), so
    that the grids' kept cell answers meet every kind of point: DAC of 1-state rollouts (each
    box alone: inside, or the start outside) and DDC of 30-step ones."""
    from metrics.types import Rollout

    rng = np.random.default_rng(31)
    seen = set()
    for trial in range(4):
        clip = random_clip(rng, f"m{trial}", n_tracks=0)
        m = random_map(rng, clip, f"m{trial}")
        pts = np.concatenate([a.outer for a in m.areas])
        lo, hi = pts.min(axis=0) - 3.0, pts.max(axis=0) + 3.0
        for n_obs, ns in ((1500, 0), (60, 30)):
            cg = rng.uniform(lo, hi, size=(n_obs, ns + 1, 2))
            yaw = rng.uniform(-np.pi, np.pi, size=(n_obs, ns + 1))
            cos_yaw, sin_yaw = np.vectorize(math.cos)(yaw), np.vectorize(math.sin)(yaw)
            fast = km.map_results(n_obs)
            ix = map_index(m).arrays
            args = (ix, np.arange(n_obs), np.zeros((n_obs, 4)), cg[..., 0].copy(),
                    cg[..., 1].copy(), cos_yaw, sin_yaw)
            km.dac(*args, np.full(n_obs, 4.5), np.full(n_obs, 1.9), fast)
            if m.lanes:
                km.ddc(*args, math.pi / 2, 10, 2.0, 6.0, np.empty(max(ns, 1)), fast)
            for f in range(n_obs):
                roll = Rollout(0.1, cg[f], yaw[f], cg[f], np.zeros(ns + 1), np.zeros(ns + 1),
                               np.zeros(ns + 1), 4.5, 1.9)
                want = dac(roll, m.areas, (0.0, 0.0, 0.0))
                code = {1.0: km.DAC_OK, 0.0: km.DAC_OUTSIDE, None: km.DAC_STARTS_OUTSIDE}
                assert fast.dac_code[f] == code[want.value], (trial, f)
                seen.add(("dac", want.value))
                if want.value == 0.0:
                    assert fast.dac_step[f] == want.facts["outside_step"]
                if m.lanes and ns:
                    w = ddc(roll, m.lanes, (0.0, 0.0, 0.0))
                    assert fast.ddc[f] == w.value
                    assert fast.ddc_against_m[f] == w.facts["against_m"]
                    assert fast.ddc_first[f] == w.facts.get("first_against_step", -1)
                    seen.add(("ddc", w.value))
    assert {("dac", 1.0), ("dac", None), ("ddc", 0.0), ("ddc", 1.0)} <= seen, seen
