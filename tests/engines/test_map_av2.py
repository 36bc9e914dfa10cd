"""The map terms on the two real Argoverse 2 logs with their maps (``../shared/realdata/av2``,
skipped when absent): the recorded expert keeps DAC = DDC = 1 on every scored observation,
driving straight ahead at the t0 speed leaves the road on a curve, and the fast engine equals
the reference on every row."""

from __future__ import annotations

import numpy as np
import pytest

from metrics import DEFAULT
from navsim_lite.engines import get_engine
from navsim_lite.protocol.observations import observation_times
from navsim_lite.tools.baselines import predict_clip
from tests.fixtures.engine_compare import compare
from tests.fixtures.map_data import AV2_LOGS, REALDATA

pytestmark = pytest.mark.skipif(len(AV2_LOGS) < 2, reason=f"Argoverse 2 test logs not found "
                                                         f"under {REALDATA / 'av2'}")


@pytest.fixture(scope="module")
def clips():
    from data_adapters.av2 import AV2Dataset

    out = list(AV2Dataset(REALDATA / "av2").iter_clips())
    assert all(c.map is not None and c.map.areas and c.map.lanes for c in out)
    return out


def _predictions(clip, baseline: str, stride_us: int):
    t0s, _ = observation_times(clip, stride_us=stride_us,
                               horizon_us=DEFAULT.num_speed * DEFAULT.dt_us, labels="ignore")
    return predict_clip(clip, baseline, t0s)


def test_the_expert_stays_on_the_road_and_with_traffic(clips):
    fast = get_engine("fast", DEFAULT)
    for clip in clips:
        t0, path, speed = _predictions(clip, "expert", 100_000)
        tab, _ = fast.score_clip(clip, t0, path, speed, "expert")
        scored = [r for r in tab.to_pylist() if r["skip_reason"] is None]
        assert len(scored) > 100
        assert all(r["dac"] == 1.0 and r["ddc"] == 1.0 for r in scored), clip.clip_id
        assert all(r["map_id"] == clip.map.map_id for r in scored)
        assert all(r["pdms_map"] == r["pdms"] for r in scored)


def test_straight_ahead_leaves_the_road_on_a_curve(clips):
    fast = get_engine("fast", DEFAULT)
    dac = []
    for clip in clips:
        t0, path, speed = _predictions(clip, "constant_velocity", 100_000)
        tab, fails = fast.score_clip(clip, t0, path, speed, "cv")
        dac += [v for v in tab.column("dac").to_pylist() if v is not None]
        for r in fails:
            if r["dac"] == 0.0:
                assert r["map_areas_x"] and r["map_lanes_x"]
    assert 0.0 in dac and np.mean(dac) < 0.95


@pytest.mark.parametrize("baseline", ["expert", "constant_velocity"])
def test_fast_equals_reference_on_the_real_logs(clips, baseline):
    for clip in clips:
        t0, path, speed = _predictions(clip, baseline, 1_000_000)
        compare(clip, t0, path, speed)
