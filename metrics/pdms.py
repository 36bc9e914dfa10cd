"""Adapted PDMS (docs/protocol.md#pdms-adapted): per-observation combination and the dataset
aggregation.

Scoring one observation by hand (the same functions power ``navsim-lite score``)::

    import numpy as np
    import metrics
    from navsim_lite.protocol.rollout import simulate
    from navsim_lite.protocol.scene import build_scene, clip_tracks, sample_speeds
    from navsim_lite.tools.synthetic import make_clip

    clip = make_clip("stopped_lead", "demo_000")          # any data_adapters Clip
    cfg = metrics.DEFAULT                                 # the paper's protocol
    scene = build_scene(clip, clip_tracks(clip), 2_000_000, sample_speeds(clip.ego), cfg)
    speed_xy = scene.expert_speed_xy                      # (Ns, 2), ego frame: the recorded
                                                          # driver's speed (brakes in time)
    path_xy = np.stack([np.arange(1.0, 31.0), np.zeros(30)], -1)   # (Np, 2), 1 m apart
    rollout = simulate(path_xy, speed_xy, scene.speed0, scene.vehicle, cfg)   # a Rollout
    # scene.boxes is a Boxes at metrics.box_times_us(cfg), the offsets the metrics read
    res = metrics.pdms(rollout, scene.boxes, scene.ep_reference_xy, cfg)
    res.pdms.value, res.nc.value, res.nc.facts.get("contact_track")  # ≈0.98, 1.0, None
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from metrics.collision import no_at_fault_collision
from metrics.comfort import comfort
from metrics.config import DEFAULT, ProtocolConfig
from metrics.entries import FIGURES
from metrics.map_terms import NO_MAP
from metrics.progress import ego_progress
from metrics.ttc import time_to_collision
from metrics.types import ROLLOUT_NOT_FINITE, Boxes, MetricResult, Rollout

NO_ADDITIVE = "no additive component (EP, TTC, C) available"


def combine_pdms_arrays(nc, ep, ttc, c, config: ProtocolConfig = DEFAULT) -> np.ndarray:
    """PDMS = NC · (w_EP·EP + w_TTC·TTC + w_C·C) / Σw over the *available* additive components;
    the NC gate is dropped when NC is unavailable. Arrays of any common shape, NaN =
    unavailable; the result is NaN where no additive component is available (NC alone is a
    gate, not a score). The one place this formula lives."""
    return _gated(_additive(ep, ttc, c, config), nc)


def combine_pdms_map_arrays(nc, dac, ddc, ep, ttc, c,
                            config: ProtocolConfig = DEFAULT) -> np.ndarray:
    """PDMS+map = NC · DAC · DDC · (w_EP·EP + w_TTC·TTC + w_C·C) / Σw (docs/protocol.md, "Map
    terms"): :func:`combine_pdms_arrays` with the two map multipliers, each dropped when
    unavailable (NaN) like NC; computed as ((additive · NC) · DAC) · DDC."""
    return _gated(_gated(_gated(_additive(ep, ttc, c, config), nc), dac), ddc)


def _additive(ep, ttc, c, config: ProtocolConfig) -> np.ndarray:
    """The weighted mean of the available additive components (NaN where none is)."""
    ep, ttc, c = (np.asarray(a, dtype=np.float64) for a in (ep, ttc, c))
    num = np.zeros(np.broadcast(ep, ttc, c).shape)
    den = np.zeros_like(num)
    for w, v in ((config.weight_ep, ep), (config.weight_ttc, ttc), (config.weight_comfort, c)):
        ok = ~np.isnan(v)
        num = num + np.where(ok, w * np.where(ok, v, 0.0), 0.0)
        den = den + np.where(ok, w, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)


def _gated(score: np.ndarray, gate) -> np.ndarray:
    """``gate · score`` where the gate is available, ``score`` where it is NaN."""
    gate = np.asarray(gate, dtype=np.float64)
    return np.where(np.isnan(gate), score, gate * score)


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


def pdms_map(result: PDMSResult, dac: MetricResult, ddc: MetricResult,
             config: ProtocolConfig | None = None) -> MetricResult:
    """PDMS+map of one observation from its :func:`pdms` result and its DAC and DDC
    (``metrics.dac``/``metrics.ddc``): unavailable when the rollout is not finite, when the
    clip has no map (DAC's reason ``no map``) or when no additive component is available;
    an unavailable DAC or DDC is dropped (:func:`combine_pdms_map_arrays`)."""
    config = DEFAULT if config is None else config
    if result.pdms.reason == ROLLOUT_NOT_FINITE:
        return MetricResult.unavailable(ROLLOUT_NOT_FINITE)
    if dac.reason == NO_MAP:
        return MetricResult.unavailable(NO_MAP)

    def f(m: MetricResult) -> float:
        return np.nan if m.value is None else m.value
    value = float(combine_pdms_map_arrays(f(result.nc), f(dac), f(ddc), f(result.ep),
                                          f(result.ttc), f(result.comfort), config))
    return MetricResult.unavailable(NO_ADDITIVE) if np.isnan(value) else MetricResult(value)


def box_times_us(config: ProtocolConfig | None = None) -> np.ndarray:
    """The time offsets from t0 (µs, sorted) at which :func:`pdms` reads ``Boxes``: t0, every
    rollout step k·Δ (k = 1..Ns) and every step plus each TTC projection offset. Build
    ``Boxes.t_us`` from these (``navsim_lite.protocol.scene.boxes_for_observation`` does)."""
    config = DEFAULT if config is None else config
    steps = np.arange(config.num_speed + 1, dtype=np.int64) * config.dt_us
    offs = np.asarray(config.ttc_offsets_us, dtype=np.int64)
    return np.unique(np.concatenate([[0], (steps[:, None] + offs[None, :]).ravel()]))


def pdms(rollout: Rollout, boxes: Boxes, reference_xy: np.ndarray | None = None,
         config: ProtocolConfig | None = None, *,
         reference_reason: str | None = None,
         comfort_result: MetricResult | None = None) -> PDMSResult:
    """Score one rollout against boxes already aligned to it (the one-call entry point).

    ``rollout``: the simulated ego (``navsim_lite.protocol.rollout.simulate``); ``boxes``: obstacle
    boxes in the ego frame at :func:`box_times_us` (``navsim_lite.protocol.scene.build_scene`` gives
    both inputs from a clip; see the module docstring for a runnable example).
    ``reference_xy`` is the recorded expert rear-axle path over [t0, t0+H] in the ego frame for
    EP (None makes EP unavailable with ``reference_reason``). A rollout with any non-finite
    state makes all five unavailable with the reason ``rollout not finite``. ``config``: None =
    the paper's protocol. ``comfort_result``: C computed by the caller, required under a
    NAVSIM comfort rule (``metrics.comfort_navsim``: it needs the vehicle and the recorded
    history). Returns NC, TTC, EP, C and PDMS as :class:`MetricResult` (value None =
    unavailable, with ``reason``; diagnostics in ``facts``, e.g. ``nc.facts['contact_track']``,
    the id of the first track touched)."""
    config = DEFAULT if config is None else config
    if not rollout.finite:
        u = MetricResult.unavailable(ROLLOUT_NOT_FINITE)
        return PDMSResult(u, u, u, u, u)
    nc = no_at_fault_collision(rollout, boxes, config)
    ttc = time_to_collision(rollout, boxes, config)
    ep = ego_progress(rollout, reference_xy, config, reason=reference_reason)
    if comfort_result is None and config.comfort_rule != "paper":
        raise ValueError(f"comfort_rule {config.comfort_rule!r}: pass comfort_result "
                         "(metrics.comfort_navsim.comfort_navsim)")
    c = comfort(rollout, config) if comfort_result is None else comfort_result
    value, reason = combine_pdms(nc.value, ep.value, ttc.value, c.value, config)
    return PDMSResult(nc, ttc, ep, c, MetricResult(value, reason))


# Dataset level ------------------------------------------------------------------------------
def aggregate(columns: Mapping[str, np.ndarray]) -> tuple[dict[str, float | None], dict[str, int]]:
    """Dataset means over each metric's own valid observations (NaN = unavailable), one per
    summary figure (``entries.FIGURES``) whose column is in ``columns``.

    Returns (figures, n_valid): ``score`` figures (NC, EP, TTC, C, PDMS) as 100 × mean,
    ``violation`` figures (NC-V, TTC-V) as the percentage of valid observations with a
    violation, ``metres`` (ADE/FDE) as the mean. An empty valid set gives None, never 0 or 1."""
    figures: dict[str, float | None] = {}
    counts: dict[str, int] = {}
    for fig in FIGURES:
        if fig.column not in columns:
            continue
        v = np.asarray(columns[fig.column], dtype=np.float64)
        ok = ~np.isnan(v)
        counts[fig.key] = int(ok.sum())
        # math.fsum: order-independent, exactly rounded sum (same bytes for any shard split)
        vals = 1.0 - v[ok] if fig.kind == "violation" else v[ok]  # share with a violation
        mean = None if not ok.any() else _exact_mean(vals)
        if mean is not None and not math.isfinite(mean):
            mean = None  # an infinite value among the valid ones: no honest mean
        if mean is None:
            figures[fig.key] = None
        else:
            figures[fig.key] = mean if fig.kind == "metres" else 100.0 * mean
    return figures, counts


def _exact_mean(v: np.ndarray) -> float:
    """Mean of finite float64 values: ``fsum(v) / n`` (exactly rounded sum, order-independent).
    When that sum overflows (finite values near the float64 limit), ``fsum(v / n)`` instead,
    which cannot overflow for finite inputs; also order-independent. NaN when a value is
    infinite (the caller reports it as unavailable)."""
    n = v.shape[0]
    try:
        s = math.fsum(v.tolist())
    except (OverflowError, ValueError):  # intermediate overflow, or inf + -inf
        s = math.inf
    if math.isfinite(s):
        return s / n
    if not np.isfinite(v).all():
        return math.nan
    return math.fsum((v / n).tolist())
