"""The sensitivity analysis' pieces (reports/sensitivity.py): Kendall's τ-b with ties, ranks,
the bootstrap's resampling blocks, the verdicts."""

import itertools

import numpy as np
import pytest

from reports.sensitivity import Flip, kendall_tau_b, ranks, resampling_codes

kendalltau = pytest.importorskip("scipy.stats").kendalltau


@pytest.mark.parametrize("x, y", [
    ([1, 2, 3, 4], [1, 2, 3, 4]),
    ([1, 2, 3, 4], [4, 3, 2, 1]),
    ([1, 1, 2, 3, 5], [2, 1, 2, 3, 3]),  # ties on both sides
    ([3.0, 1.0, 2.0, 2.0, 7.0, 0.5], [1.0, 1.0, 2.0, 9.0, 3.0, 0.0]),
])
def test_tau_b_matches_scipy(x, y):
    assert kendall_tau_b(x, y) == pytest.approx(kendalltau(x, y).statistic, abs=1e-12)


def test_tau_b_by_hand_with_a_tie():
    # pairs of (1, 2, 2) vs (1, 3, 2): (0,1) +, (0,2) +, (1,2) tied in x: n_c = 2, n_d = 0,
    # τ-b = 2 / sqrt((3 − 1)(3 − 0)) = 2 / sqrt(6)
    assert kendall_tau_b([1, 2, 2], [1, 3, 2]) == pytest.approx(2 / np.sqrt(6))
    assert kendall_tau_b([1, 1], [1, 2]) is None  # one side all ties: undefined


def test_ranks_share_ties_and_skip_missing():
    assert ranks([90.0, 95.0, 90.0, None, 80.0]) == [2, 1, 2, None, 4]


def test_clips_are_the_unit_from_twenty_clips():
    clips = np.repeat([f"c{i:02d}" for i in range(20)], 3).astype(object)
    codes, k, unit = resampling_codes(clips, np.tile([0, 1, 2], 20))
    assert (k, unit) == (20, "clips")
    assert list(codes[:6]) == [0, 0, 0, 1, 1, 1]


def test_fewer_clips_resample_blocks_of_consecutive_observations():
    # 2 clips × 14 observations: n = 28, block = ceil(28^(1/3)) = 4; given out of time order
    t0 = np.r_[np.arange(14)[::-1], np.arange(14)] * 500_000
    clips = np.array(["a"] * 14 + ["b"] * 14, dtype=object)
    codes, k, unit = resampling_codes(clips, t0)
    assert unit == "blocks of 4 observations" and k == 8  # 4 blocks per clip (4, 4, 4, 2)
    for c in ("a", "b"):
        sel = clips == c
        by_time = codes[sel][np.argsort(t0[sel])]
        assert list(by_time) == sorted(by_time)  # blocks follow time
        assert [len(list(g)) for _, g in itertools.groupby(by_time)] == [4, 4, 4, 2]
    assert not set(codes[clips == "a"]) & set(codes[clips == "b"])  # never across clips


def _flip(base_sig, var_sig):
    return Flip("a", "b", "clips", 10, -1.0, (-2.0, -0.5), base_sig, 1.0, (0.5, 2.0), var_sig)


def test_verdicts():
    assert "depends on the protocol" in _flip(True, True).verdict
    assert "only the base order" in _flip(True, False).verdict
    assert "only the variant's order" in _flip(False, True).verdict
    assert "neither" in _flip(False, False).verdict
