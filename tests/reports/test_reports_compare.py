"""Paired clip bootstrap (reports/compare.py): coverage, determinism, matching, CLI."""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_reports_helpers import score_row, write_run  # noqa: E402

from navsim_lite.cli import main  # noqa: E402
from reports.bootstrap import paired_bootstrap  # noqa: E402
from reports.compare import compare_runs  # noqa: E402
from reports.loading import load_runs  # noqa: E402


def clustered_diffs(rng, delta, n_clips=30, clip_sd=0.5, frame_sd=0.1):
    """Per-observation differences with a strong per-clip component (correlated frames)."""
    sizes = rng.integers(5, 16, n_clips)
    codes = np.repeat(np.arange(n_clips), sizes)
    d = delta + rng.normal(0, clip_sd, n_clips)[codes] + rng.normal(0, frame_sd, codes.size)
    return d, codes


def test_ci_covers_true_difference_at_nominal_rate():
    rng = np.random.default_rng(123)
    delta, reps = 0.2, 150
    hits_clip = hits_frame = 0
    for r in range(reps):
        d, codes = clustered_diffs(rng, delta)
        _, lo, hi, _, _, _ = paired_bootstrap([d], codes, 30, resamples=400, seed=r)[0]
        hits_clip += lo <= delta <= hi
        # the same bootstrap treating every frame as independent (what we must not do)
        frames = np.arange(d.size)
        _, lo2, hi2, _, _, _ = paired_bootstrap([d], frames, d.size, resamples=400, seed=r)[0]
        hits_frame += lo2 <= delta <= hi2
    assert hits_clip / reps >= 0.88  # nominal 95 %
    assert hits_frame / reps < hits_clip / reps - 0.2  # ignoring clips under-covers badly


def test_deterministic_for_a_seed():
    rng = np.random.default_rng(5)
    d, codes = clustered_diffs(rng, 0.1)
    a = paired_bootstrap([d, -d], codes, 30, seed=7)
    b = paired_bootstrap([d, -d], codes, 30, seed=7)
    c = paired_bootstrap([d, -d], codes, 30, seed=8)
    assert a == b and a != c
    # the same clip draws serve every metric: the interval of −d mirrors that of d
    assert a[1][1] == pytest.approx(-a[0][2]) and a[1][2] == pytest.approx(-a[0][1])


def test_single_clip_has_no_interval():
    d = np.array([0.1, 0.2, 0.3])
    delta, lo, hi, p, n, nc = paired_bootstrap([d], np.zeros(3, dtype=np.int64), 1)[0]
    assert delta == pytest.approx(0.2) and lo is None and hi is None and n == 3 and nc == 1


def two_runs(tmp_path, effect=-0.1, seed=0):
    rng = np.random.default_rng(seed)
    a_rows, b_rows = [], []
    for c in range(25):
        base = rng.uniform(0.3, 1.5)
        shift = rng.normal(0, 0.05)
        for k in range(8):
            t0 = k * 100_000
            ade = base + rng.normal(0, 0.05)
            path = None if k == 0 else 0.2
            a_rows.append(score_row(f"c{c:02d}", t0, "A", nc=1.0, ttc=1.0, ep=0.9, comfort=1.0,
                                    ade_speed=ade, fde_speed=2 * ade, ade_path=path,
                                    fde_path=path))
            nc_b = 0.0 if (c, k) == (5, 2) else 1.0  # one new collision, in one clip
            b_rows.append(score_row(f"c{c:02d}", t0, "B", nc=nc_b, ttc=1.0, ep=0.9, comfort=1.0,
                                    ade_speed=ade + effect + shift, fde_speed=2 * ade,
                                    ade_path=0.2, fde_path=0.2))
    b_rows = b_rows[3:] + [score_row("zz", 0, "B", nc=1.0), score_row("zz", 1, "B", nc=1.0)]
    return write_run(tmp_path / "A", a_rows), write_run(tmp_path / "B", b_rows)


def test_compare_runs_known_effect(tmp_path):
    runs = load_runs(list(two_runs(tmp_path)))
    res = compare_runs(runs)
    assert res.n_matched == 25 * 8 - 3 and res.n_clips == 25
    assert res.dropped == {"A": 3, "B": 2}
    d = {m.metric: m for m in res.comparisons[0].deltas}
    ade = d["ade_speed"]
    assert ade.n == 197 and ade.ci_low < -0.1 < ade.ci_high
    assert ade.significant and ade.verdict == "better"
    # means are over observations valid in both runs: A's k = 0 rows have no path error (24 matched)
    assert d["ade_path"].n == 197 - 24 and d["ade_path"].delta == pytest.approx(0.0)
    assert not d["fde_speed"].significant and d["fde_speed"].verdict == "n.s."
    # one collision in one of 25 clips: +0.51 points, and rightly not significant
    assert d["nc_v"].delta == pytest.approx(100 / 197) and not d["nc_v"].significant
    flips = res.comparisons[0].flips
    assert flips["nc"] == {"n": 197, "new": 1, "fixed": 0, "new_examples": [["c05", 200_000]],
                           "fixed_examples": []}
    assert flips["ttc"]["new"] == flips["ttc"]["fixed"] == 0
    again = compare_runs(load_runs(list(two_runs(tmp_path))))
    assert again.to_dict() == res.to_dict()


def test_compare_cli(tmp_path, capsys):
    a, b = two_runs(tmp_path)
    assert main(["compare", str(a), str(b), "--resamples", "300"]) == 0
    out = capsys.readouterr().out
    assert "matched 197 observations in 25 clips" in out
    assert "A: 200 rows, 3 not in every run (dropped)" in out
    assert "Speed ADE (m) ↓" in out and "better" in out
    assert "NC: 1 new failure (pass in A, fail in B), 0 fixed (the reverse)" in out
    assert main(["compare", str(a), str(b), "--format", "json", "--resamples", "300"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert js["resamples"] == 300 and js["comparisons"][0]["candidate"] == "B"
    assert main(["compare", str(a)]) == 2
    assert "at least two" in capsys.readouterr().err
    assert main(["compare", str(a), str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing" in err
