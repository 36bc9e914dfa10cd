"""The bootstrap (reports/bootstrap.py) streams its resamples: the interval and p-value are
those of all the resamples held at once (``np.quantile``), and memory does not grow with the count."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from reports import bootstrap as C


def _held(diffs, codes, n_clips, resamples, seed, confidence=0.95):
    """The bootstrap with every resample in memory: the definition the streamed one keeps."""
    m = len(diffs)
    S, N = np.zeros((n_clips, m)), np.zeros((n_clips, m))
    for j, d in enumerate(diffs):
        ok = np.isfinite(d)
        S[:, j] = np.bincount(codes[ok], weights=d[ok], minlength=n_clips)
        N[:, j] = np.bincount(codes[ok], minlength=n_clips)
    boot = np.concatenate([(W @ S) / (W @ N) for W in C._weights(n_clips, resamples, seed)])
    alpha = (1 - confidence) / 2
    out = []
    for j in range(m):
        delta = S[:, j].sum() / N[:, j].sum()
        b = boot[:, j][np.isfinite(boot[:, j])]
        lo, hi = np.quantile(b, [alpha, 1 - alpha])
        tol = C.zero_tol(delta)
        out.append((float(lo), float(hi),
                    float(min(1.0, 2.0 * min(np.mean(b <= tol), np.mean(b >= -tol))))))
    return out


@pytest.mark.parametrize("n_clips,resamples,cache", [(3, 2000, True), (40, 5000, True),
                                                     (7, 50_000, False), (25, 30_000, False)])
def test_streamed_interval_equals_the_held_one(n_clips, resamples, cache, monkeypatch):
    """Few clips give many equal resampled means (the distinct-value path), many clips need
    the interval narrowed first; without the cache every pass draws again from the seed."""
    if not cache:
        monkeypatch.setattr(C._Resampled, "CACHE_BYTES", 0)
        monkeypatch.setattr(C._Resampled, "KEEP", 64)  # forces the narrowing passes
    rng = np.random.default_rng(n_clips)
    n_obs = 20 * n_clips
    codes = rng.integers(0, n_clips, n_obs)
    codes[:n_clips] = np.arange(n_clips)
    diffs = [rng.normal(size=n_obs), np.round(rng.normal(size=n_obs)),
             np.where(rng.random(n_obs) < 0.3, np.nan, rng.normal(size=n_obs))]
    got = C.paired_bootstrap(diffs, codes, n_clips, resamples, seed=3)
    want = _held(diffs, codes, n_clips, resamples, seed=3)
    assert [(g[1], g[2], g[3]) for g in got] == want


def test_memory_does_not_grow_with_the_resamples(monkeypatch):
    """Beyond the cache (at most ``CACHE_BYTES``, here 0) the peak is a few chunks of draws:
    8× the resamples, not 8× the memory (held at once they would be 8× as large)."""
    monkeypatch.setattr(C._Resampled, "CACHE_BYTES", 0)
    n_clips, m = 20, 6
    rng = np.random.default_rng(0)
    codes = np.repeat(np.arange(n_clips), 5)
    diffs = [rng.normal(size=codes.size) for _ in range(m)]
    peaks = []
    for resamples in (25_000, 200_000):
        tracemalloc.start()
        C.paired_bootstrap(diffs, codes, n_clips, resamples, seed=0)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert peaks[1] < 1.5 * peaks[0], peaks
    assert peaks[1] < 200_000 * m * 8, peaks  # less than the resampled means alone
