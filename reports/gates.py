"""``--fail-under`` / ``--fail-over`` regression gates for CI.

``--fail-under METRIC=VALUE`` fails when a run's figure is *below* VALUE; it is accepted only
for higher-is-better metrics (nc, ep, ttc, comfort, pdms and, with a map, dac, ddc, pdms_map:
0–100 scale). ``--fail-over METRIC=VALUE`` fails when the figure is *above* VALUE; it is
accepted only for lower-is-better metrics (nc_v, ttc_v in percent; ade_speed, fde_speed,
ade_path, fde_path in metres). A gate in the wrong direction is a usage error rather than a
silently inverted check. Figures are the unrounded overall means on the report scale; a
threshold must be a finite number on that scale (0–100 for scores and percentages). An
unavailable figure (no valid observation) fails the gate: a gate that cannot be checked must not
pass. So does a run whose plausibility checks fired (its scores may be meaningless: world-frame
or mis-scaled predictions) unless ``allow_flagged``. A gate on a map figure (dac, ddc, pdms_map)
of a run without a map is an error saying so, never a pass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from data_adapters.errors import InputError
from reports.loading import MAP_METRICS, METRICS, Run, metric


@dataclass(frozen=True)
class Gate:
    key: str
    threshold: float
    over: bool  # True: fail when above (lower-is-better metrics)

    @property
    def flag(self) -> str:
        return f"--fail-{'over' if self.over else 'under'} {self.key}={self.threshold:g}"


def parse_gate(text: str, over: bool) -> Gate:
    opt = "--fail-over" if over else "--fail-under"
    key, sep, value = text.partition("=")
    key = key.strip().lower()
    if not sep or key not in METRICS:
        raise InputError(f"{opt} expects METRIC=VALUE with METRIC one of "
                         f"{', '.join(METRICS)}; got '{text}'")
    try:
        thr = float(value)
    except ValueError:
        raise InputError(f"{opt} {text}: '{value}' is not a number") from None
    m = metric(key)
    if not math.isfinite(thr):
        raise InputError(f"{opt} {text}: the threshold must be a finite number, got '{value}'")
    if m.unit in ("0-100", "%") and not 0.0 <= thr <= 100.0:
        raise InputError(f"{opt} {text}: {m.label} is reported on the 0-100 scale"
                         f"{' (percent)' if m.unit == '%' else ''}; a threshold outside "
                         f"[0, 100] could never fail")
    if m.unit == "m" and thr < 0.0:
        raise InputError(f"{opt} {text}: {m.label} is a distance in metres; a negative "
                         f"threshold fails every run")
    if over and m.higher_is_better:
        raise InputError(f"--fail-over {text}: {key} is higher-is-better; use "
                         f"--fail-under {key}={value} (fails when below)")
    if not over and not m.higher_is_better:
        raise InputError(f"--fail-under {text}: {key} is lower-is-better; use "
                         f"--fail-over {key}={value} (fails when above)")
    return Gate(key, thr, over)


def parse_gates(under: list[str] | None, over: list[str] | None) -> list[Gate]:
    return [parse_gate(t, False) for t in under or []] + [parse_gate(t, True) for t in over or []]


def scale_warnings(gates: list[Gate]) -> list[str]:
    """Thresholds that look like the 0–1 scale where figures are 0–100. A higher-is-better
    score (``pdms=0.9``) is then almost surely meant on the 0–100 scale; a percentage ceiling
    (``nc_v=1.0``) is a plausible 1 %, so only the scale is stated, no value suggested."""
    out = []
    for g in gates:
        m = metric(g.key)
        if m.unit not in ("0-100", "%") or not 0.0 < g.threshold <= 1.0:
            continue
        if g.over:
            out.append(f"{g.flag}: {m.label} is reported in percent (0-100): this gate fails "
                       f"a run with {m.label} above {g.threshold:g} %, not a share of "
                       f"{g.threshold:g}")
        else:
            out.append(f"{g.flag}: {m.label} is reported on the 0-100 scale; "
                       f"{g.threshold:g} looks like the 0-1 scale (did you mean "
                       f"{g.key}={100 * g.threshold:g}?)")
    return out


def check_gates(runs: list[Run], gates: list[Gate], min_coverage: float = 100.0,
                allow_flagged: bool = False) -> list[str]:
    """One message per failed (run, gate); empty when every run passes. With gates, a run
    whose coverage of its observation list is below ``min_coverage`` (%) fails as well
    (docs/protocol.md#9-coverage), and so does a run whose plausibility checks fired unless
    ``allow_flagged`` (docs/protocol.md#10-plausibility-checks)."""
    from reports.mixed import coverage_percent, plausibility_flags

    for g in gates:
        no_map = [r.name for r in runs if g.key in MAP_METRICS and not r.has_map]
        if no_map:
            raise InputError(f"{g.flag}: run '{no_map[0]}' has no map, so {metric(g.key).label} "
                             f"is unavailable on every observation (reason 'no map'); a map "
                             f"gate needs a dataset with a map (docs/protocol.md, map terms)")
    failures = []
    for r in runs:
        why = plausibility_flags(r) if gates and not allow_flagged else []
        if why:
            failures.append(f"run '{r.name}': its plausibility checks fired ({why[0]}"
                            f"{f'; +{len(why) - 1} more' if len(why) > 1 else ''}), so its "
                            f"figures may be meaningless; fix the predictions, or pass "
                            f"--allow-flagged to gate it anyway")
        cov = coverage_percent(r)
        if gates and cov is not None and cov < min_coverage:
            failures.append(f"run '{r.name}': coverage {cov:.2f} % of the listed observations "
                            f"is below {min_coverage:g} % (missing predictions; "
                            f"--min-coverage sets the floor)")
        for g in gates:
            m = metric(g.key)
            v, n = r.aggregate(g.key)
            if v is None:
                failures.append(f"run '{r.name}': {m.label} is n/a (no valid observation), "
                                f"cannot pass {g.flag}")
            elif (v > g.threshold) if g.over else (v < g.threshold):
                rel = "above" if g.over else "below"
                failures.append(f"run '{r.name}': {m.label} = {v:.{m.decimals + 2}f} is {rel} "
                                f"{g.threshold:g} (n = {n}; {g.flag})")
    return failures
