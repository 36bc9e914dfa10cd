"""Adapted PDMS (SPEC A.6): per-observation combination and the dataset aggregation."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .collision import no_at_fault_collision
from .comfort import comfort
from .config import DEFAULT, ProtocolConfig
from .progress import ego_progress
from .ttc import time_to_collision
from .types import ROLLOUT_NOT_FINITE, Boxes, MetricResult, Rollout

NO_ADDITIVE = "no additive component (EP, TTC, C) available"


def combine_pdms_arrays(nc, ep, ttc, c, config: ProtocolConfig = DEFAULT) -> np.ndarray:
    """PDMS = NC · (w_EP·EP + w_TTC·TTC + w_C·C) / Σw over the *available* additive components;
    the NC gate is dropped when NC is unavailable. Arrays of any common shape, NaN =
    unavailable; the result is NaN where no additive component is available (NC alone is a
    gate, not a score). The one place this formula lives."""
    nc, ep, ttc, c = (np.asarray(a, dtype=np.float64) for a in (nc, ep, ttc, c))
    num = np.zeros(np.broadcast(nc, ep, ttc, c).shape)
    den = np.zeros_like(num)
    for w, v in ((config.weight_ep, ep), (config.weight_ttc, ttc), (config.weight_comfort, c)):
        ok = ~np.isnan(v)
        num = num + np.where(ok, w * np.where(ok, v, 0.0), 0.0)
        den = den + np.where(ok, w, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        score = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
    return np.where(np.isnan(nc), score, nc * score)


def combine_pdms(nc: float | None, ep: float | None, ttc: float | None, c: float | None,
                 config: ProtocolConfig = DEFAULT) -> tuple[float | None, str | None]:
    """Scalar form of :func:`combine_pdms_arrays` with None = unavailable; returns
    (value, reason)."""
    def f(v):
        return np.nan if v is None else v
    value = float(combine_pdms_arrays(f(nc), f(ep), f(ttc), f(c), config))
    return (None, NO_ADDITIVE) if np.isnan(value) else (value, None)


@dataclass(frozen=True)
class PDMSResult:
    """Per-observation result: the four components and the combined score."""

    nc: MetricResult
    ttc: MetricResult
    ep: MetricResult
    comfort: MetricResult
    pdms: MetricResult


def pdms(rollout: Rollout, boxes: Boxes, reference_xy: np.ndarray | None = None,
         config: ProtocolConfig = DEFAULT, *, reference_reason: str | None = None) -> PDMSResult:
    """Score one rollout against boxes already aligned to it (the one-call entry point).

    ``reference_xy`` is the recorded expert rear-axle path over [t0, t0+H] in the ego frame for
    EP (None makes EP unavailable with ``reference_reason``). A rollout with any non-finite
    state makes all five unavailable with the reason ``rollout not finite``."""
    if not rollout.finite:
        u = MetricResult.unavailable(ROLLOUT_NOT_FINITE)
        return PDMSResult(u, u, u, u, u)
    nc = no_at_fault_collision(rollout, boxes, config)
    ttc = time_to_collision(rollout, boxes, config)
    ep = ego_progress(rollout, reference_xy, config, reason=reference_reason)
    c = comfort(rollout, config)
    value, reason = combine_pdms(nc.value, ep.value, ttc.value, c.value, config)
    return PDMSResult(nc, ttc, ep, c, MetricResult(value, reason))


# Dataset level ------------------------------------------------------------------------------
SCALED = ("nc", "ep", "ttc", "comfort", "pdms")  # reported as 100 × mean
METRES = ("ade_speed", "fde_speed", "ade_path", "fde_path")


def aggregate(columns: Mapping[str, np.ndarray]) -> tuple[dict[str, float | None], dict[str, int]]:
    """Dataset means over each metric's own valid observations (NaN = unavailable).

    Returns (figures, n_valid): ``nc, ep, ttc, comfort, pdms`` as 100 × mean, ``nc_v`` and
    ``ttc_v`` as the percentage of valid observations with a violation, ADE/FDE in metres. An
    empty valid set gives None, never 0 or 1."""
    figures: dict[str, float | None] = {}
    counts: dict[str, int] = {}
    for name in SCALED + METRES:
        if name not in columns:
            continue
        v = np.asarray(columns[name], dtype=np.float64)
        ok = ~np.isnan(v)
        counts[name] = int(ok.sum())
        # math.fsum: order-independent, exactly rounded sum (same bytes for any shard split)
        mean = None if not ok.any() else _exact_mean(v[ok])
        figures[name] = None if mean is None else (100.0 * mean if name in SCALED else mean)
    for name, src in (("nc_v", "nc"), ("ttc_v", "ttc")):
        if src in counts:
            counts[name] = counts[src]
            m = figures[src]
            v = np.asarray(columns[src], dtype=np.float64)
            v = v[~np.isnan(v)]
            figures[name] = None if m is None else 100.0 * _exact_mean(1.0 - v)
    return figures, counts


def _exact_mean(v: np.ndarray) -> float:
    return math.fsum(v.tolist()) / v.shape[0]
