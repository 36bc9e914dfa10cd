"""The compiled fast engine's own machinery: windows of observations, the alive-track
selection, the exact path-length boundary, columnar skipped rows (the compile cache:
tests/engines/test_kernel_cache.py)."""


import numpy as np

from metrics import DEFAULT
from navsim_lite.engines import get_engine
from navsim_lite.engines.fast.engine import FastEngine
from navsim_lite.results import SCORES_SCHEMA
from tests.engines.test_engines_differential import _straight_preds, _touch_clip, compare
from tests.fixtures.randomscenes import random_clip, random_predictions


def test_windows_of_any_size_give_the_same_rows():
    """Scoring in windows of 7 observations (windows cut through clips, alive tracks chosen per
    window) gives exactly the rows and failure details of one window over everything."""
    rng = np.random.default_rng(5)
    jobs = []
    for c in range(3):
        clip = random_clip(rng, f"w{c}", n_tracks=25)
        jobs.append((clip, *random_predictions(rng, clip, 40)))
    one = FastEngine(DEFAULT, window_obs=10_000).score_clips(jobs, "m")
    small = FastEngine(DEFAULT, window_obs=7).score_clips(jobs, "m")
    n_fail = 0
    for (a, fa), (b, fb) in zip(one, small):
        assert a.equals(b)
        assert fa == fb
        n_fail += len(fa)
    assert n_fail > 0  # the comparison covers failure details too


def test_alive_tracks_are_those_overlapping_the_window():
    """A window sees only the tracks whose [first, last] observation overlaps
    [first t0, last t0 + H + max Δt]."""
    from data_adapters import Obstacles

    clip = _touch_clip(10.0)
    t = np.array([0, 100_000, 5_000_000, 5_100_000], dtype=np.int64)
    ids = np.array(["early", "early", "late", "late"], dtype=object)
    n = len(t)
    clip.obstacles = Obstacles(t, ids, np.array(["car"] * n, dtype=object), np.zeros(n),
                               np.full(n, 10.0), np.zeros(n), np.full(n, 4.0), np.full(n, 2.0))
    from navsim_lite.engines.fast.flat import FlatClips

    fc = FlatClips([clip], DEFAULT)
    horizon = 3_900_000  # H + 0.9 s
    alive, lo, hi = fc.alive_tracks(np.array([0]), np.array([200_000]), 0, horizon)
    assert list(fc.track_id[alive[lo[0]:hi[0]]]) == []  # "early" ends at 0.1 s, "late" at 5 s
    alive, lo, hi = fc.alive_tracks(np.array([0]), np.array([1_100_000]), 0, horizon)
    assert list(fc.track_id[alive[lo[0]:hi[0]]]) == ["late"]  # 1.1 + 3.9 = 5.0 s
    alive, lo, hi = fc.alive_tracks(np.array([0, 0]), np.array([100_000, 1_100_000]), 0, horizon)
    assert list(fc.track_id[alive]) == ["early", "late"]


def test_path_ground_truth_at_exactly_np_metres_left():
    """The ego drives 1 m per 0.1 s sample to x = 50 m: at t0 = 2.0 s exactly 30 m of recorded
    path remain (valid), at t0 = 2.05 s 29.5 m (not valid). The fast engine's arc-length search
    hands these to the exact walk and agrees with the reference."""
    clip = _touch_clip(10.0)
    _, path, speed = _straight_preds()
    t0 = np.array([1_950_000, 2_000_000, 2_050_000], dtype=np.int64)
    tab = compare(clip, t0, np.repeat(path, 3, 0), np.repeat(speed, 3, 0))
    ade = tab.column("ade_path").to_pylist()
    assert ade[0] is not None and ade[1] is not None and ade[2] is None
    assert tab.column("path_de_reason").to_pylist()[2].startswith("recorded path shorter")


def test_unsorted_ttc_offsets_match_the_reference():
    """The broad phase does not assume the TTC offsets are sorted."""
    cfg = DEFAULT.replace(ttc_offsets_s=(0.9, 0.0, 0.3, 0.6))
    rng = np.random.default_rng(9)
    n_ttc0 = 0
    for c in range(3):
        clip = random_clip(rng, f"u{c}", n_tracks=25)
        tab = compare(clip, *random_predictions(rng, clip, 30), cfg)
        n_ttc0 += sum(v == 0.0 for v in tab.column("ttc").to_pylist())
    assert n_ttc0 > 0


def test_engine_interface():
    eng = get_engine("fast", DEFAULT)
    assert eng.name == "fast" and hasattr(eng, "score_clips") and hasattr(eng, "timer")
    rng = np.random.default_rng(1)
    clip = random_clip(rng, "i", n_tracks=5)
    t0, path, speed = random_predictions(rng, clip, 10)
    tab, fails = eng.score_clip(clip, t0, path, speed, None)
    assert tab.schema == SCORES_SCHEMA and tab.num_rows == len(t0)
    assert set(eng.timer.totals) >= {"rollout", "collision+TTC", "comfort/EP/ADE"}


def test_longest_horizon_matches_the_reference():
    """Ns = 600 at Δ = 0.1 s (the 60 s bound of docs/protocol.md): one straight 70 s clip with
    a stopped box 300 m ahead and a slower car in the lane; both engines agree, NC fires."""
    from data_adapters import Clip, EgoPoses, Obstacles, VehicleGeometry

    cfg = DEFAULT.replace(num_speed=600)
    t = np.arange(0, 70_000_001, 100_000, dtype=np.int64)
    n = len(t)
    ego = EgoPoses(t, 10.0 * t * 1e-6, np.zeros(n), np.zeros(n), speed=np.full(n, 10.0))
    ts = np.concatenate([t, t])
    order = np.argsort(ts, kind="stable")
    obs = Obstacles(ts[order], np.array(["stop"] * n + ["slow"] * n, dtype=object)[order],
                    np.array(["car"] * (2 * n), dtype=object),
                    np.concatenate([np.full(n, 300.0), 40.0 + 8.0 * t * 1e-6])[order],
                    np.zeros(2 * n), np.zeros(2 * n), np.full(2 * n, 4.0), np.full(2 * n, 2.0))
    clip = Clip("h", "test", ego, obs, VehicleGeometry(4.0, 2.0, 2.8, 1.5), 0, int(t[-1]))
    i = np.arange(1, 601, dtype=float)
    speed = np.stack([i, np.zeros(600)], -1)[None]
    path = np.stack([np.arange(1, 31, dtype=float), np.zeros(30)], -1)[None]
    t0 = np.array([0, 1_000_000], dtype=np.int64)
    tab = compare(clip, t0, np.repeat(path, 2, 0), np.repeat(speed, 2, 0), cfg)
    assert tab.column("nc").to_pylist() == [0.0, 0.0]
    assert tab.column("nc_fault_track").to_pylist() == ["slow", "slow"]


def test_candidates_beyond_the_scratch_rows_are_scored_in_a_second_call(monkeypatch):
    """The broad phase's per-candidate scratch is bounded (not tracks × horizon); observations
    with more candidates than it holds are scored by a second call with room for them, and the
    table is the same."""
    import navsim_lite.engines.fast.metric_steps as fast_mod

    rng = np.random.default_rng(12)
    n_hits = 0
    for c in range(3):
        clip = random_clip(rng, f"cap{c}", n_tracks=40)
        t0, path, speed = random_predictions(rng, clip, 40)
        monkeypatch.setattr(fast_mod, "SCRATCH_BYTES", 64 << 20)
        want, fw = FastEngine(DEFAULT).score_clip(clip, t0, path, speed, "m")
        monkeypatch.setattr(fast_mod, "SCRATCH_BYTES", 1)  # one candidate row
        got, fg = FastEngine(DEFAULT).score_clip(clip, t0, path, speed, "m")
        assert got.equals(want) and fg == fw
        n_hits += sum(v == 0.0 for v in want.column("ttc").to_pylist() +
                      want.column("nc").to_pylist())
    assert n_hits > 0  # contacts and TTC failures went through the second call


def test_failure_rows_built_in_chunks_are_the_same(monkeypatch):
    import navsim_lite.engines.fast.metric_steps as fast_mod

    rng = np.random.default_rng(13)
    for c in range(3):
        clip = random_clip(rng, f"chunk{c}", n_tracks=30)
        t0, path, speed = random_predictions(rng, clip, 40)
        monkeypatch.setattr(fast_mod, "FAILURE_CHUNK", 256)
        want, fw = FastEngine(DEFAULT).score_clip(clip, t0, path, speed, "m")
        monkeypatch.setattr(fast_mod, "FAILURE_CHUNK", 2)
        got, fg = FastEngine(DEFAULT).score_clip(clip, t0, path, speed, "m")
        assert got.equals(want) and fg.table.equals(fw.table)
        if len(fw) > 2:
            return
    raise AssertionError("no clip with more than two failure rows: the test checks nothing")
