"""The fast engine against the reference under the NAVSIM variants' settings (the tracker and
the comfort rules) on randomised scenes: the same table and failure rows (as in
test_engines_differential), and the setting must change what is scored."""

import numpy as np
import pytest

from metrics import DEFAULT
from tests.fixtures.engine_compare import compare
from tests.fixtures.randomscenes import random_clip, random_predictions

VARIANTS = {
    "navsim-lqr": DEFAULT.replace(tracker="navsim_lqr"),
    "navsim-comfort-v1": DEFAULT.replace(comfort_rule="navsim_v1"),
    "navsim-comfort-v2": DEFAULT.replace(comfort_rule="navsim_v2"),
}


@pytest.mark.parametrize("name", VARIANTS)
def test_fast_matches_reference_under_variant(name):
    cfg = VARIANTS[name]
    rng = np.random.default_rng(21)
    seen = {"c0": 0, "c1": 0, "c_none": 0, "differs": 0}
    for c in range(5):
        clip = random_clip(rng, f"v{c}", n_tracks=20)
        t0, path, speed = random_predictions(rng, clip, 40)
        tab = compare(clip, t0, path, speed, cfg)
        base = compare(clip, t0, path, speed, DEFAULT)
        col = tab.column("comfort").to_pylist()
        seen["c0"] += col.count(0.0)
        seen["c1"] += col.count(1.0)
        seen["c_none"] += col.count(None)
        key = "ep" if name == "navsim-lqr" else "comfort"
        seen["differs"] += sum(a != b for a, b in zip(tab.column(key).to_pylist(),
                                                       base.column(key).to_pylist()))
    assert seen["c0"] >= 5 and seen["differs"] >= 5, seen
    if name == "navsim-comfort-v2":  # observations early in a clip have no 1.5 s history;
        # the random egomotion's speed noise (±0.3 m/s at 10 Hz) fails every history
        assert seen["c_none"] >= 5, seen
    else:
        assert seen["c1"] >= 5, seen


def _expert_predictions(clip, cfg):
    """The recorded expert replayed (speed waypoints) on a straight 30 m path, every 0.5 s."""
    from navsim_lite.protocol.scene import (
        ObservationSkipped,
        build_scene,
        clip_tracks,
        sample_speeds,
    )

    tracks, speeds = clip_tracks(clip), sample_speeds(clip.ego)
    t0, spd = [], []
    for t in range(0, 8_000_001, 500_000):
        try:
            scene = build_scene(clip, tracks, t, speeds, cfg)
        except ObservationSkipped:
            continue
        if scene.expert_speed_xy is not None:
            t0.append(t)
            spd.append(scene.expert_speed_xy)
    path = np.repeat(np.stack([np.arange(1.0, 31.0), np.zeros(30)], -1)[None], len(t0), 0)
    return np.array(t0, dtype=np.int64), path, np.array(spd)


def test_v2_on_smooth_recorded_ego_passes_and_matches():
    """The synthetic scenarios' egomotion is smooth: the expert replay passes NAVSIM's v2
    comfort where it has 1.5 s of history (the egomotion starts at −1 s: t0 ≥ 0.55 s), is
    unavailable before, and the two engines agree."""
    from navsim_lite.tools.synthetic import make_clip

    cfg = VARIANTS["navsim-comfort-v2"]
    values = []
    for name in ("straight", "curve"):
        clip = make_clip(name, name)
        t0, path, speed = _expert_predictions(clip, cfg)
        tab = compare(clip, t0, path, speed, cfg)
        c = tab.column("comfort").to_pylist()
        first = int(clip.ego.t_us[0]) + 1_550_000
        assert [v is None for v in c] == [t < first for t in t0]
        values += [v for v, t in zip(c, t0) if t >= first]
    assert None not in values and values.count(1.0) >= 10
