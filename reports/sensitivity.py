"""Does a ranking survive the protocol? The analysis behind ``navsim-lite sensitivity``
(docs/protocol.md#the-sensitivity-report), from result files only.

Input: the base runs (scored under one protocol) and, per named variant, the same runs rescored
under that variant (``DIR/<variant>/<run>``). Per variant and per slice (``--by``):

1. each run's PDMS and sub-scores (NC, EP, TTC, C; report scale 0–100, means over the valid
   observations of the slice) and its rank by PDMS (1 + the runs with a strictly higher PDMS;
   orders compare PDMS rounded to 1e-6 points, so float noise is a tie);
2. Kendall's τ-b between the base and the variant PDMS over the runs (ties handled; undefined
   when one side is all ties or fewer than two runs have a PDMS);
3. the pairs that flip (strictly ordered both ways, in opposite orders) and, for each, a paired
   bootstrap of the PDMS difference under the base and under the variant
   (:func:`reports.bootstrap.paired_bootstrap`, same resamples and seed for every pair). The
   resampling unit is the clip, or, with fewer than :data:`MIN_CLIPS` clips in the slice, a
   block of ``ceil(n^(1/3))`` consecutive observations of one clip (n: the observations
   compared). An order is *significant* when its interval excludes 0 on its side;
4. a one-line verdict per flipped pair: both orders significant (the conclusion depends on the
   protocol), only one of them, or neither (the pair was never resolved).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from data_adapters.errors import InputError
from reports.bootstrap import paired_bootstrap, zero_tol
from reports.compare import match_observations
from reports.loading import Run
from reports.slicing import Slicer

SUBSCORES = ("pdms", "nc", "ep", "ttc", "comfort")
MIN_CLIPS = 20  # below this many clips, bootstrap blocks of consecutive observations
ORDER_DECIMALS = 6  # PDMS is ordered at 1e-6 points: float noise is no order


def order_value(scores: dict[str, float | None]) -> float | None:
    """The PDMS a ranking orders by (rounded to :data:`ORDER_DECIMALS`)."""
    p = scores["pdms"]
    return None if p is None else round(p, ORDER_DECIMALS)


def kendall_tau_b(x: list[float], y: list[float]) -> float | None:
    """Kendall's τ-b of two equally long score lists (None: undefined)."""
    n = len(x)
    conc = disc = tie_x = tie_y = 0
    for i in range(n):
        for j in range(i + 1, n):
            dx = np.sign(x[i] - x[j])
            dy = np.sign(y[i] - y[j])
            tie_x += dx == 0
            tie_y += dy == 0
            conc += dx * dy > 0
            disc += dx * dy < 0
    pairs = n * (n - 1) // 2
    denom = math.sqrt((pairs - tie_x) * (pairs - tie_y))
    return None if denom == 0 else float((conc - disc) / denom)


def ranks(pdms: list[float | None]) -> list[int | None]:
    """Rank by PDMS, higher first: 1 + the runs with a strictly higher PDMS (ties share)."""
    return [None if p is None else 1 + sum(q is not None and q > p for q in pdms)
            for p in pdms]


@dataclass
class Flip:
    """A pair of runs in opposite strict orders under the base and the variant. ``*_delta``:
    the paired PDMS difference ``b − a`` (points) with its interval; ``a`` leads under the base."""

    a: str
    b: str
    unit: str  # "clips" or "blocks of L observations"
    n: int
    base_delta: float | None
    base_ci: tuple[float | None, float | None]
    base_significant: bool
    variant_delta: float | None
    variant_ci: tuple[float | None, float | None]
    variant_significant: bool

    @property
    def verdict(self) -> str:
        if self.base_significant and self.variant_significant:
            return "both orders significant: the conclusion depends on the protocol"
        if self.base_significant:
            return "only the base order is significant: under the variant the pair is within noise"
        if self.variant_significant:
            return "only the variant's order is significant: under the base it was within noise"
        return "neither order is significant: the pair is not resolved by these data"


@dataclass
class VariantView:
    """One variant in one slice: its scores per run (key → value or None), ranks, τ-b, flips."""

    variant: str
    scores: dict[str, dict[str, float | None]]
    ranks: dict[str, int | None]
    tau_b: float | None
    n_pairs: int
    flips: list[Flip] = field(default_factory=list)


@dataclass
class Scope:
    """The analysis of one slice (``label`` None: every observation)."""

    label: str | None
    base_scores: dict[str, dict[str, float | None]]
    base_ranks: dict[str, int | None]
    variants: list[VariantView] = field(default_factory=list)


@dataclass
class Sensitivity:
    runs: list[str]
    variants: list[str]
    base_protocol_hash: str | None
    by: str | None
    resamples: int
    seed: int
    confidence: float
    scopes: list[Scope] = field(default_factory=list)

    def to_dict(self) -> dict:
        d = asdict(self)
        for sd, scope in zip(d["scopes"], self.scopes):
            for vd, view in zip(sd["variants"], scope.variants):
                for fd, f in zip(vd["flips"], view.flips):
                    fd["verdict"] = f.verdict
        return d


def _labels(runs: list[Run], slicer: Slicer | None) -> list[np.ndarray] | None:
    return None if slicer is None else [slicer.labels(r) for r in runs]


def _scope_labels(labels: list[np.ndarray] | None, slicer: Slicer | None) -> list[str | None]:
    """None (every observation), then each slice label in the slicer's order."""
    if labels is None or slicer is None:
        return [None]
    return [None, *slicer.order(set().union(*(set(lab.tolist()) for lab in labels)))]


def _masks(labels: list[np.ndarray] | None, label: str | None, n: int) -> list:
    """Per run, the rows of the slice ``label`` (None: all rows)."""
    if label is None or labels is None:
        return [None] * n
    return [lab == label for lab in labels]


def _scores(runs: list[Run], masks: list) -> dict[str, dict[str, float | None]]:
    return {r.name: {k: r.aggregate(k, m)[0] for k in SUBSCORES} for r, m in zip(runs, masks)}


def resampling_codes(clips: np.ndarray, t0: np.ndarray) -> tuple[np.ndarray, int, str]:
    """Resampling unit of each compared observation: its clip, or with fewer than
    :data:`MIN_CLIPS` clips a block of ``ceil(n^(1/3))`` consecutive observations (by t0) of
    one clip. Returns (codes 0..k−1, k, a description)."""
    uniq, clip_codes = np.unique(clips.astype(str), return_inverse=True)
    if len(uniq) >= MIN_CLIPS or len(clips) == 0:
        return clip_codes, len(uniq), "clips"
    size = max(1, math.ceil(len(clips) ** (1 / 3)))
    order = np.lexsort((t0, clip_codes))
    pos = np.empty(len(clips), dtype=np.int64)
    starts = np.r_[0, np.flatnonzero(np.diff(clip_codes[order])) + 1]
    counts = np.diff(np.r_[starts, len(clips)])
    pos[order] = np.arange(len(clips)) - np.repeat(starts, counts)
    pairs = np.stack([clip_codes, pos // size], axis=1)
    _, codes = np.unique(pairs, axis=0, return_inverse=True)
    codes = codes.ravel()
    return codes, int(codes.max()) + 1, f"blocks of {size} observations"


def _paired(a: Run, b: Run, mask_a, resamples: int, seed: int, confidence: float):
    """Paired bootstrap of PDMS(b) − PDMS(a) over the observations both score (in the slice
    of ``mask_a``): (delta, lo, hi, n, unit)."""
    (ia, ib), clips = match_observations([a, b])
    if mask_a is not None:
        keep = np.asarray(mask_a, dtype=bool)[ia]
        ia, ib, clips = ia[keep], ib[keep], clips[keep]
    d = b.values("pdms")[ib] - a.values("pdms")[ia]
    ok = np.isfinite(d)
    ia, d, clips = ia[ok], d[ok], clips[ok]
    codes, k, unit = resampling_codes(clips, a.column("t0_us")[ia])
    delta, lo, hi, _p, n, _nc = paired_bootstrap([d], codes, k, resamples, seed, confidence)[0]
    return delta, lo, hi, n, unit


def _significant(delta, lo, hi, leader_is_b: bool) -> bool:
    """The order (b ahead when ``leader_is_b``) is significant: the interval of b − a
    excludes 0 on that side."""
    if lo is None:
        return False
    return lo > zero_tol(delta) if leader_is_b else hi < -zero_tol(delta)


def _flips(base: list[Run], var: list[Run], bs: dict, vs: dict, masks: list, vmasks: list,
           boot: tuple[int, int, float]) -> list[Flip]:
    """The flipped pairs with their paired bootstraps (``boot``: resamples, seed,
    confidence)."""
    out = []
    for i in range(len(base)):
        for j in range(i + 1, len(base)):
            ni, nj = base[i].name, base[j].name
            x = (order_value(bs[ni]), order_value(bs[nj]))
            y = (order_value(vs[ni]), order_value(vs[nj]))
            if None in x or None in y or np.sign(x[0] - x[1]) * np.sign(y[0] - y[1]) >= 0:
                continue
            a, b = (i, j) if x[0] > x[1] else (j, i)  # a leads under the base
            bd, blo, bhi, n, unit = _paired(base[a], base[b], masks[a], *boot)
            vd, vlo, vhi, _, _ = _paired(var[a], var[b], vmasks[a], *boot)
            out.append(Flip(base[a].name, base[b].name, unit, n, bd, (blo, bhi),
                            _significant(bd, blo, bhi, False), vd, (vlo, vhi),
                            _significant(vd, vlo, vhi, True)))
    return out


def analyse(base: list[Run], variants: dict[str, list[Run]], slicer: Slicer | None = None,
            resamples: int = 2000, seed: int = 0, confidence: float = 0.95) -> Sensitivity:
    """The sensitivity of the base runs' ranking to each variant (``variants[name][i]`` is
    ``base[i]`` rescored under it). Raises InputError when a variant lacks a run."""
    if not base:
        raise InputError("sensitivity needs at least one result directory")
    for name, runs in variants.items():
        if len(runs) != len(base):
            raise InputError(f"variant '{name}' has {len(runs)} run(s) for {len(base)} base "
                             f"run(s)")
        for b, v in zip(base, runs):
            v.name = b.name
    hashes = {r.summary.get("protocol_hash") for r in base}
    res = Sensitivity([r.name for r in base], list(variants), next(iter(hashes)) if
                      len(hashes) == 1 else None, None if slicer is None else slicer.by,
                      resamples, seed, confidence)
    boot = (resamples, seed, confidence)
    base_labels = _labels(base, slicer)
    var_labels = {name: _labels(runs, slicer) for name, runs in variants.items()}
    for label in _scope_labels(base_labels, slicer):
        masks = _masks(base_labels, label, len(base))
        bs = _scores(base, masks)
        scope = Scope(label, bs, dict(zip(bs, ranks([order_value(bs[n]) for n in bs]))))
        for name, runs in variants.items():
            vmasks = _masks(var_labels[name], label, len(runs))
            vs = _scores(runs, vmasks)
            both = [n for n in bs if bs[n]["pdms"] is not None and vs[n]["pdms"] is not None]
            tau = kendall_tau_b([order_value(bs[n]) for n in both],
                                [order_value(vs[n]) for n in both])
            scope.variants.append(VariantView(
                name, vs, dict(zip(vs, ranks([order_value(vs[n]) for n in vs]))), tau,
                len(both) * (len(both) - 1) // 2,
                _flips(base, runs, bs, vs, masks, vmasks, boot)))
        res.scopes.append(scope)
    return res
