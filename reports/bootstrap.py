"""The clip-level paired bootstrap of a comparison (docs/reports.md, "Paired comparison").

Consecutive frames of a clip are correlated, so the bootstrap resamples *clips*: each resample
draws as many clips as there are, with replacement, keeps all their observations, and recomputes
Δ as Σ(B − A)/n over the drawn observations (a ratio estimator, so clips with more valid frames
weigh more, exactly like the point estimate). The interval is the percentile interval of the
resampled Δ; the two-sided p-value is 2·min(P(Δ* ≤ 0), P(Δ* ≥ 0)). The resamples are streamed
in chunks from the seed: memory does not grow with their number.
"""

from __future__ import annotations

import numpy as np


def _weights(n_clips: int, resamples: int, seed: int):
    """Yield chunks of clip multiplicities (rows = resamples), deterministic for the seed."""
    rng = np.random.default_rng(seed)
    chunk = max(1, min(resamples, (1 << 18) // max(n_clips, 1)))  # ~2 MB of draws
    done = 0
    p = np.full(n_clips, 1.0 / n_clips)
    while done < resamples:
        k = min(chunk, resamples - done)
        yield rng.multinomial(n_clips, p, size=k).astype(np.float64)
        done += k


def zero_tol(delta: float) -> float:
    """Float noise (e.g. −1e−17 from identical rows) must not count as excluding 0."""
    return 1e-9 * max(1.0, abs(delta))


def paired_bootstrap(diffs: list[np.ndarray], clip_codes: np.ndarray, n_clips: int,
                     resamples: int = 2000, seed: int = 0, confidence: float = 0.95):
    """Clip-level paired bootstrap for several difference vectors at once.

    ``diffs[j]`` holds per-observation differences B − A (NaN where not valid in both);
    ``clip_codes`` maps observations to clips 0..n_clips−1. Returns per vector
    ``(delta, ci_low, ci_high, p_value, n, n_clips_valid)``; the interval is None with fewer than
    two clips. The resamples are streamed in chunks (:class:`_Resampled`): memory does not grow
    with ``resamples``, and the interval is ``np.quantile``'s of all of them, exactly."""
    m = len(diffs)
    S = np.zeros((n_clips, m))
    N = np.zeros((n_clips, m))
    for j, d in enumerate(diffs):
        ok = np.isfinite(d)
        S[:, j] = np.bincount(clip_codes[ok], weights=d[ok], minlength=n_clips)
        N[:, j] = np.bincount(clip_codes[ok], minlength=n_clips)
    n = N.sum(axis=0)
    delta = np.array([S[:, j].sum() / n[j] if n[j] else 0.0 for j in range(m)])
    boot = _Resampled(S, N, n_clips, resamples, seed, np.array([zero_tol(x) for x in delta]))
    alpha = (1.0 - confidence) / 2.0
    ci = boot.quantiles((alpha, 1.0 - alpha)) if n_clips else {}
    out = []
    for j in range(m):
        nc = int((N[:, j] > 0).sum())
        if n[j] == 0:
            out.append((None, None, None, None, 0, 0))
        elif nc < 2 or not n_clips or boot.n_finite[j] == 0:
            out.append((float(delta[j]), None, None, None, int(n[j]), nc))
        else:
            p = float(min(1.0, 2.0 * min(boot.n_le[j], boot.n_ge[j]) / boot.n_finite[j]))
            lo, hi = ci[j]
            out.append((float(delta[j]), lo, hi, p, int(n[j]), nc))
    return out


class _Resampled:
    """The resampled Δ (resamples × metrics), never held at once: each pass regenerates them
    chunk by chunk from the seed (:func:`_weights`). The first pass counts, per metric, the
    finite values, those ≤ tol and ≥ −tol (the p-value) and their range; the value of a rank
    is then found by narrowing a value interval around it, one histogram of ``BINS`` per pass,
    until the interval holds at most ``KEEP`` distinct values, kept with their counts (default
    2000 resamples: one more pass)."""

    BINS = 1 << 12
    KEEP = 1 << 13
    CACHE_BYTES = 64 << 20

    def __init__(self, S, N, n_clips, resamples, seed, tol) -> None:
        self.S, self.N, self.n_clips, self.resamples, self.seed = S, N, n_clips, resamples, seed
        self._cache: list[np.ndarray] | None = None
        m = S.shape[1]
        self.n_finite = np.zeros(m, np.int64)
        self.n_le = np.zeros(m, np.int64)
        self.n_ge = np.zeros(m, np.int64)
        self.lo = np.full(m, np.inf)
        self.hi = np.full(m, -np.inf)
        for b in self._chunks():
            ok = np.isfinite(b)
            self.n_finite += ok.sum(axis=0)
            self.n_le += (ok & (b <= tol)).sum(axis=0)
            self.n_ge += (ok & (b >= -tol)).sum(axis=0)
            self.lo = np.minimum(self.lo, np.where(ok, b, np.inf).min(axis=0, initial=np.inf))
            self.hi = np.maximum(self.hi, np.where(ok, b, -np.inf).max(axis=0,
                                                                     initial=-np.inf))

    def _chunks(self):
        """The resamples, chunk by chunk; kept after the first pass when they fit in
        ``CACHE_BYTES`` (the default count then draws once)."""
        if self._cache is not None:
            yield from self._cache
            return
        fits = self.resamples * self.S.shape[1] * 8 <= self.CACHE_BYTES
        kept = []
        for W in _weights(self.n_clips, self.resamples, self.seed):
            with np.errstate(invalid="ignore", divide="ignore"):
                b = (W @ self.S) / (W @ self.N)
            if fits:
                kept.append(b)
            yield b
        self._cache = kept if fits else None

    def quantiles(self, qs: tuple[float, ...]) -> dict[int, list[float]]:
        """Per metric with finite resamples: ``np.quantile`` (linear) of them at ``qs``."""
        ranks = {}
        for j in np.flatnonzero(self.n_finite):
            for q in qs:
                h = (self.n_finite[j] - 1) * q
                f = int(np.floor(h))
                ranks[(int(j), q)] = (h - f, f, min(f + 1, int(self.n_finite[j]) - 1))
        value = self._values({(j, r) for (j, _), (_, *rs) in ranks.items() for r in rs})
        out: dict[int, list[float]] = {}
        for (j, _q), (frac, f, g) in ranks.items():
            a, b = value[(j, f)], value[(j, g)]
            out.setdefault(j, []).append(float(a + frac * (b - a)))
        return out

    def _values(self, targets: set[tuple[int, int]]) -> dict[tuple[int, int], float]:
        """The value of rank r (0-based among the finite values) of metric j, per (j, r)."""
        # per target: its value interval [a, z] (z excluded unless closed) and the count below a
        state = {k: (self.lo[k[0]], self.hi[k[0]], True, 0) for k in targets}
        found: dict[tuple[int, int], float] = {}
        while len(found) < len(targets):
            todo = [k for k in targets if k not in found]
            hist = {k: np.zeros(self.BINS, np.int64) for k in todo}
            uniq: dict = {k: (np.zeros(0), np.zeros(0, np.int64)) for k in todo}
            for b in self._chunks():
                for k in todo:
                    a, z, closed, _ = state[k]
                    x = b[:, k[0]]
                    x = x[np.isfinite(x) & (x >= a) & ((x <= z) if closed else (x < z))]
                    if a < z:
                        hist[k] += np.histogram(x, self.BINS, (a, z))[0]
                    if uniq[k] is not None:
                        uniq[k] = _merge_counts(uniq[k], x, self.KEEP)
            for k in todo:
                a, z, closed, below = state[k]
                if uniq[k] is not None:  # few distinct values: the rank's value, exactly
                    vals, cnt = uniq[k]
                    found[k] = float(vals[np.searchsorted(np.cumsum(cnt), k[1] - below,
                                                          side="right")])
                    continue
                cum = np.cumsum(hist[k])
                i = int(np.searchsorted(cum, k[1] - below, side="right"))
                edges = np.linspace(a, z, self.BINS + 1)
                last = i == self.BINS - 1
                state[k] = (float(edges[i]), z if last else float(edges[i + 1]),
                            closed and last, below + (int(cum[i - 1]) if i else 0))
        return found


def _merge_counts(acc: tuple[np.ndarray, np.ndarray] | None, x: np.ndarray, keep: int):
    """Distinct values with counts of ``acc`` and ``x``; None once more than ``keep``."""
    u, c = np.unique(x, return_counts=True)
    vals, inv = np.unique(np.concatenate([acc[0], u]), return_inverse=True)
    if vals.size > keep:
        return None
    return vals, np.bincount(inv, weights=np.concatenate([acc[1], c])).astype(np.int64)

