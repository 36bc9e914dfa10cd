"""The fast engine against the reference under the protocol variants' settings
(``stopped_ego_not_at_fault``, ``ep_min_recorded_motion_m``; docs/protocol.md, "Protocol
variants") on randomised dense scenes: identical decisions and facts, EP within 1e-9."""

import numpy as np

from metrics import DEFAULT
from metrics.progress import ep_stayed_reason
from navsim_lite.engines import get_engine
from tests.fixtures.engine_compare import compare
from tests.fixtures.randomscenes import random_clip, random_predictions


def _scenes(seed: int, n_clips: int = 4, n_obs: int = 30, p_stop: float = 0.0):
    """Random clips and plans; a share ``p_stop`` of the plans hold every speed waypoint at the
    origin (the rollout brakes to a standstill within the horizon)."""
    rng = np.random.default_rng(seed)
    for c in range(n_clips):
        clip = random_clip(rng, f"v{c:02d}", n_tracks=40)
        t0, path, speed = random_predictions(rng, clip, n_obs)
        speed[rng.random(len(t0)) < p_stop] = 0.0
        yield clip, t0, path, speed


def test_stopped_ego_not_at_fault_fast_matches_reference():
    cfg = DEFAULT.replace(stopped_ego_not_at_fault=True)
    paper = get_engine("reference", DEFAULT)
    changed = 0
    for clip, t0, path, speed in _scenes(29, p_stop=0.9):
        tab = compare(clip, t0, path, speed, cfg)
        base = paper.score_clip(clip, t0, path, speed, "m")[0]
        changed += sum(a == 0.0 and b == 1.0 for a, b in zip(base.column("nc").to_pylist(),
                                                            tab.column("nc").to_pylist()))
        # the variant only ever clears at-fault contacts
        assert not any(a == 1.0 and b == 0.0 for a, b in
                       zip(base.column("nc").to_pylist(), tab.column("nc").to_pylist()))
    assert changed >= 10  # the scenes exercise the rule


def test_ep_moving_only_fast_matches_reference():
    # 15 m: the random drives (0–14 m/s) fall on both sides of it over the 3 s horizon
    cfg = DEFAULT.replace(ep_min_recorded_motion_m=15.0)
    stayed = valid = 0
    for clip, t0, path, speed in _scenes(22):
        tab = compare(clip, t0, path, speed, cfg)
        reasons = tab.column("ep_reason").to_pylist()
        stayed += reasons.count(ep_stayed_reason(cfg))
        valid += sum(v is not None for v in tab.column("ep").to_pylist())
    assert stayed >= 5 and valid >= 5, (stayed, valid)
