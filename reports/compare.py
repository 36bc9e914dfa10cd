"""Paired comparison of runs on the same observations, with a clip-level bootstrap.

Method (docs/reports.md, "Paired comparison"):
1. Observations are matched by an inner join on ``(clip_id, t0_us)`` over *all* runs; rows that
   are not in every run are dropped (and counted per run).
2. For each candidate run B against the baseline A (the first run) and each metric, only the
   matched observations valid in both A and B are used (n). Values are on the report scale
   (NC-V = 100·(1 − NC) per observation, EP = 100·EP, metres for ADE/FDE), so the figure is a
   plain mean and Δ = mean(B) − mean(A) over the same n observations.
3. Consecutive frames of a clip are correlated, so the bootstrap (:mod:`reports.bootstrap`)
   resamples *clips*: each resample draws as many clips as there are, with replacement, keeps
   all their observations, and recomputes Δ as Σ(B − A)/n over the drawn observations (a ratio
   estimator, so clips with more valid frames weigh more, exactly like the point estimate). The
   same clip draws are used for every metric and candidate.
4. The interval is the percentile interval of the resampled Δ (default 2000 resamples, 95 %,
   seed 0: identical output for identical inputs). A difference is *significant* when the
   interval excludes 0; the two-sided bootstrap p-value is 2·min(P(Δ* ≤ 0), P(Δ* ≥ 0)).
   With fewer than two clips there is no interval and nothing is called significant.

Views of the result (text, Markdown, LaTeX, JSON, HTML): :mod:`reports.compare_render`.
"""



from dataclasses import asdict, dataclass, field

import numpy as np

from data_adapters.errors import InputError
from metrics.entries import FAILURE_METRICS
from reports.bootstrap import paired_bootstrap, zero_tol
from reports.loading import MAP_METRICS, SCORES_FILE, Run, metric
from reports.mixed import mixed_reasons, notes

FLIP_METRICS = FAILURE_METRICS
MAX_EXAMPLES = 10
COMPARE_METRICS = ("ade_speed", "fde_speed", "ade_path", "fde_path", "nc_v", "ttc_v", "ep",
                   "comfort", "pdms")


@dataclass
class MetricDelta:
    metric: str
    label: str
    unit: str
    higher_is_better: bool
    n: int
    n_clips: int
    baseline: float | None
    candidate: float | None
    delta: float | None
    ci_low: float | None
    ci_high: float | None
    p_value: float | None
    significant: bool

    @property
    def verdict(self) -> str:
        if self.delta is None:
            return "n/a"
        if not self.significant:
            return "n.s."
        better = (self.delta > 0) == self.higher_is_better
        return "better" if better else "worse"


@dataclass
class Comparison:
    baseline: str
    candidate: str
    deltas: list[MetricDelta]
    # binary metrics: observations (valid in both) that pass in the baseline and fail in the
    # candidate ("new") or the reverse ("fixed"), with up to MAX_EXAMPLES keys of each
    flips: dict[str, dict] = field(default_factory=dict)


@dataclass
class CompareResult:
    runs: list[str]
    n_matched: int
    n_clips: int
    rows: dict[str, int]
    dropped: dict[str, int]
    resamples: int
    seed: int
    confidence: float
    comparisons: list[Comparison] = field(default_factory=list)
    mixed: list[str] = field(default_factory=list)  # what makes the runs not comparable
    notes: list[str] = field(default_factory=list)  # per-run coverage and plausibility flags

    def to_dict(self) -> dict:
        d = asdict(self)
        for c, comp in zip(d["comparisons"], self.comparisons):
            for dd, md in zip(c["deltas"], comp.deltas):
                dd["verdict"] = md.verdict
        return d


FEW_CLIPS = 10  # below this many clips a clip bootstrap says little


def match_observations(runs: list[Run]) -> tuple[list[np.ndarray], np.ndarray]:
    """Row indices of the common observations in every run (sorted by key) and their clip ids."""
    maps = []
    for r in runs:
        keys = list(zip(r.column("clip_id").tolist(), r.column("t0_us").tolist()))
        m = {}
        for i, k in enumerate(keys):
            if k in m:
                raise InputError(f"duplicate observation {k[0]} @ t0 = {int(k[1]) / 1e6:.2f} s "
                                 f"(t0_us={k[1]})",
                                 file=str(r.path / SCORES_FILE), row=i)
            m[k] = i
        maps.append(m)
    common = set(maps[0])
    for m in maps[1:]:
        common &= set(m)
    keys = sorted(common)
    idx = [np.array([m[k] for k in keys], dtype=np.int64) for m in maps]
    clips = np.array([k[0] for k in keys], dtype=object)
    return idx, clips



def compare_runs(runs: list[Run], metrics=None, resamples: int = 2000,
                 seed: int = 0, confidence: float = 0.95) -> CompareResult:
    """Per-metric deltas of every run against the first, on the common observations.
    ``metrics`` None: :data:`COMPARE_METRICS`, then DAC, DDC and PDMS+map where every run had a
    map."""
    if len(runs) < 2:
        raise InputError("compare needs at least two result directories")
    if resamples < 1:
        raise InputError("--resamples must be at least 1")
    if not 0.0 < confidence < 1.0:
        raise InputError("--confidence must be in (0, 1)")
    if metrics is None:
        with_map = all(r.has_map for r in runs)
        metrics = (*COMPARE_METRICS, *(MAP_METRICS if with_map else ()))
    ms = [metric(k) for k in metrics]
    idx, clips = match_observations(runs)
    uniq, codes = np.unique(clips.astype(str), return_inverse=True) if len(clips) else \
        (np.zeros(0), np.zeros(0, dtype=np.int64))
    res = CompareResult(
        runs=[r.name for r in runs], n_matched=int(len(clips)), n_clips=int(len(uniq)),
        rows={r.name: len(r) for r in runs},
        dropped={r.name: len(r) - len(clips) for r in runs},
        resamples=resamples, seed=seed, confidence=confidence,
        mixed=mixed_reasons(runs), notes=notes(runs))
    base = runs[0]
    base_vals = [base.values(m.key)[idx[0]] for m in ms]
    for r, ri in zip(runs[1:], idx[1:]):
        cand_vals = [r.values(m.key)[ri] for m in ms]
        diffs, means = [], []
        for a, b in zip(base_vals, cand_vals):
            both = np.isfinite(a) & np.isfinite(b)
            d = np.where(both, b - a, np.nan)
            diffs.append(d)
            means.append((float(a[both].mean()) if both.any() else None,
                          float(b[both].mean()) if both.any() else None))
        boot = paired_bootstrap(diffs, codes, len(uniq), resamples, seed, confidence)
        deltas = []
        for m, (ma, mb), (delta, lo, hi, p, n, nc) in zip(ms, means, boot):
            sig = lo is not None and (lo > zero_tol(delta) or hi < -zero_tol(delta))
            deltas.append(MetricDelta(m.key, m.label, m.unit, m.higher_is_better, n, nc, ma, mb,
                                      delta, lo, hi, p, bool(sig)))
        res.comparisons.append(Comparison(base.name, r.name, deltas,
                                          _flips(base, r, idx[0], ri, clips)))
    return res


def _flips(a: Run, b: Run, ia: np.ndarray, ib: np.ndarray, clips: np.ndarray) -> dict:
    out = {}
    t0 = a.column("t0_us")[ia]
    for key in FLIP_METRICS:
        if not (a.has_column(key) and b.has_column(key)) or (
                key in MAP_METRICS and not (a.has_map and b.has_map)):
            continue
        va, vb = a.column(key)[ia], b.column(key)[ib]
        ok = np.isfinite(va) & np.isfinite(vb)
        new = np.flatnonzero(ok & (va == 1.0) & (vb == 0.0))
        fixed = np.flatnonzero(ok & (va == 0.0) & (vb == 1.0))
        out[key] = {
            "n": int(ok.sum()), "new": int(new.size), "fixed": int(fixed.size),
            "new_examples": [[str(clips[i]), int(t0[i])] for i in new[:MAX_EXAMPLES]],
            "fixed_examples": [[str(clips[i]), int(t0[i])] for i in fixed[:MAX_EXAMPLES]],
        }
    return out

