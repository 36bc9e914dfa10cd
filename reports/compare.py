"""Paired comparison of runs on the same observations, with a clip-level bootstrap.

Method (docs/reports.md, "Paired comparison"):
1. Observations are matched by an inner join on ``(clip_id, t0_us)`` over *all* runs; rows that
   are not in every run are dropped (and counted per run).
2. For each candidate run B against the baseline A (the first run) and each metric, only the
   matched observations valid in both A and B are used (n). Values are on the report scale
   (NC-V = 100·(1 − NC) per observation, EP = 100·EP, metres for ADE/FDE), so the figure is a
   plain mean and Δ = mean(B) − mean(A) over the same n observations.
3. Consecutive frames of a clip are correlated, so the bootstrap resamples *clips*: each resample
   draws as many clips as there are, with replacement, keeps all their observations, and
   recomputes Δ as Σ(B − A)/n over the drawn observations (a ratio estimator, so clips with more
   valid frames weigh more, exactly like the point estimate). The same clip draws are used for
   every metric and candidate.
4. The interval is the percentile interval of the resampled Δ (default 2000 resamples, 95 %,
   seed 0: identical output for identical inputs). A difference is *significant* when the
   interval excludes 0; the two-sided bootstrap p-value is 2·min(P(Δ* ≤ 0), P(Δ* ≥ 0)).
   With fewer than two clips there is no interval and nothing is called significant.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np

from data_adapters.errors import InputError
from metrics.entries import BY_NAME, FAILURE_METRICS
from reports.loading import MAP_METRICS, SCORES_FILE, Run, metric
from reports.mixed import mixed_reasons, notes
from reports.tables import NA, latex_escape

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


def _tol(delta: float) -> float:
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
    boot = _Resampled(S, N, n_clips, resamples, seed, np.array([_tol(x) for x in delta]))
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
            sig = lo is not None and (lo > _tol(delta) or hi < -_tol(delta))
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


def flip_lines(comp: Comparison) -> list[str]:
    """Plain sentences: how many observations each binary metric broke or fixed."""
    lines = []
    for key, f in comp.flips.items():
        line = (f"{BY_NAME[key].label}: {f['new']} new failure{'' if f['new'] == 1 else 's'} (pass in "
                f"{comp.baseline}, fail in {comp.candidate}), {f['fixed']} fixed (the reverse), "
                f"of {f['n']} observations valid in both")
        if f["new_examples"]:
            line += "; first new failures: " + ", ".join(
                f"{c} @ {int(t) / 1e6:.2f} s" for c, t in f["new_examples"][:3])
        lines.append(line)
    return lines


# ---------------------------------------------------------------------------------------------
# Rendering

def _f(v: float | None, dec: int, signed: bool = False) -> str:
    if v is None:
        return NA
    v = round(v, dec) + 0.0  # no "−0.000"
    s = f"{v:+.{dec}f}" if signed else f"{v:.{dec}f}"
    return s.replace("-", "−") if signed else s


def _dec(key: str) -> int:
    return metric(key).decimals + (1 if metric(key).unit != "m" else 0)


def _header_lines(res: CompareResult) -> list[str]:
    pct = f"{100 * res.confidence:g} %"
    lines = [f"Paired comparison vs '{res.runs[0]}' on the same observations",
             f"matched {res.n_matched} observations in {res.n_clips} clips "
             "(inner join on clip_id, t0_us over all runs)"]
    for name in res.runs:
        lines.append(f"  {name}: {res.rows[name]} rows, {res.dropped[name]} not in every run "
                     "(dropped)")
    lines.append(f"Paired bootstrap resampling clips: {res.resamples} resamples, seed {res.seed},"
                 f" {pct} percentile interval; significant when it excludes 0. Means use the "
                 "observations valid in both runs (n).")
    if res.n_clips < FEW_CLIPS:
        lines.append(f"  NOTE: only {res.n_clips} clip(s): the bootstrap resamples clips, so "
                     f"with fewer than {FEW_CLIPS} its intervals and p-values are not "
                     f"meaningful; compare on more clips")
    lines += [f"  WARNING {n}" for n in res.notes]
    return lines


def render_compare_text(res: CompareResult) -> str:
    lines = _header_lines(res)
    pct = f"{100 * res.confidence:g}% CI"
    for comp in res.comparisons:
        lines += ["", f"{comp.candidate} vs {comp.baseline}"]
        head = ["Metric", "n", "clips", comp.baseline, comp.candidate, "Δ", pct, "p", "verdict"]
        rows = [head]
        for d in comp.deltas:
            k = _dec(d.metric)
            unit = "(m)" if d.unit == "m" else ("(%)" if d.unit == "%" else "")
            ci = NA if d.ci_low is None else f"[{_f(d.ci_low, k, True)}, {_f(d.ci_high, k, True)}]"
            rows.append([f"{d.label} {unit}".strip() + f" {'↑' if d.higher_is_better else '↓'}",
                         str(d.n), str(d.n_clips), _f(d.baseline, k), _f(d.candidate, k),
                         _f(d.delta, k, True), ci, NA if d.p_value is None else
                         f"{d.p_value:.3f}", d.verdict])
        widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
        for i, r in enumerate(rows):
            lines.append("  ".join(c.ljust(w) if j in (0, 8) else c.rjust(w)
                                   for j, (c, w) in enumerate(zip(r, widths))).rstrip())
            if i == 0:
                lines.append("-" * (sum(widths) + 2 * (len(widths) - 1)))
        lines += ["  " + ln for ln in flip_lines(comp)]
    return "\n".join(lines) + "\n"


def render_compare_markdown(res: CompareResult) -> str:
    lines = [f"**{_header_lines(res)[0]}**", ""] + [
        ("  - " if ln.startswith("  ") else "- ") + ln.strip() for ln in _header_lines(res)[1:]]
    pct = f"{100 * res.confidence:g}% CI"
    for comp in res.comparisons:
        lines += ["", f"**{comp.candidate} vs {comp.baseline}**", "",
                  f"| Metric | n | clips | {comp.baseline} | {comp.candidate} | Δ | {pct} | p | "
                  "verdict |", "|:--|--:|--:|--:|--:|--:|--:|--:|:--|"]
        for d in comp.deltas:
            k = _dec(d.metric)
            ci = NA if d.ci_low is None else f"[{_f(d.ci_low, k, True)}, {_f(d.ci_high, k, True)}]"
            delta = _f(d.delta, k, True)
            if d.significant:
                delta = f"**{delta}**"
            lines.append(f"| {d.label} ({d.unit}) {'↑' if d.higher_is_better else '↓'} | {d.n} "
                         f"| {d.n_clips} | {_f(d.baseline, k)} | {_f(d.candidate, k)} | {delta} "
                         f"| {ci} | {NA if d.p_value is None else f'{d.p_value:.3f}'} | "
                         f"{d.verdict} |")
        fl = flip_lines(comp)
        if fl:
            lines += [""] + [f"- {ln}" for ln in fl]
    return "\n".join(lines) + "\n"


def render_compare_latex(res: CompareResult) -> str:
    lines = [r"\begin{table}[t]", r"\centering",
             r"\caption{\textbf{Paired comparison.} " + latex_escape(
                 f"Δ vs {res.runs[0]} on {res.n_matched} matched observations in "
                 f"{res.n_clips} clips; {100 * res.confidence:g} % intervals from a paired "
                 f"bootstrap over clips ({res.resamples} resamples, seed {res.seed}). Bold: "
                 "interval excludes 0.").replace("Δ", r"$\Delta$") + "}",
             r"\begin{tabular}{@{}llrrrrl@{}}", r"\toprule",
             r"\textbf{Run} & \textbf{Metric} & \textbf{n} & \textbf{Base} & \textbf{Run} & "
             r"\textbf{$\Delta$} & \textbf{CI} \\", r"\midrule"]
    for ci_, comp in enumerate(res.comparisons):
        if ci_:
            lines.append(r"\midrule")
        for i, d in enumerate(comp.deltas):
            k = _dec(d.metric)
            delta = _f(d.delta, k, True).replace("−", "-")
            if d.significant:
                delta = r"\textbf{" + delta + "}"
            ci = NA if d.ci_low is None else (
                f"[{_f(d.ci_low, k, True)}, {_f(d.ci_high, k, True)}]".replace("−", "-"))
            lines.append(" & ".join([latex_escape(comp.candidate) if i == 0 else "",
                                     latex_escape(d.label), str(d.n), _f(d.baseline, k),
                                     _f(d.candidate, k), delta, ci]) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def _mixed_prefix(res: CompareResult, fmt: str) -> str:
    if not res.mixed:
        return ""
    text = "MIXED RUNS, not comparable: " + "; ".join(res.mixed)
    return {"md": f"> **{text}**\n\n", "latex": f"% {text}\n"}.get(fmt, f"{text}\n\n")


def render_compare(res: CompareResult, fmt: str) -> str:
    if fmt == "text":
        return _mixed_prefix(res, fmt) + render_compare_text(res)
    if fmt == "md":
        return _mixed_prefix(res, fmt) + render_compare_markdown(res)
    if fmt == "latex":
        return _mixed_prefix(res, fmt) + render_compare_latex(res)
    if fmt == "json":
        return json.dumps(res.to_dict(), indent=1) + "\n"
    raise ValueError(f"unknown format '{fmt}'")
