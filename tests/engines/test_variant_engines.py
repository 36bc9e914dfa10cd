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
