"""Every metric of a ``scores.parquet`` row declared once (docs/outputs.md): its value column, the
column that says why it is null, its diagnostic ("fact") columns with their types, the summary
figures it aggregates into and their labels in tables.

Plain dataclasses, column types as strings (``float64``, ``int64``, ``string``, ``bool``), so
every layer reads them: ``navsim_lite.results`` builds ``SCORES_SCHEMA`` from them, both engines
fill their columns and reasons from them, the summary aggregates :data:`FIGURES`, and the reports
(which never import navsim_lite) take their metric list from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Column:
    """One column of ``scores.parquet``. ``fact``: the key of the metric's ``MetricResult.facts``
    the reference engine reads it from (None: filled by the pipeline); ``convert``: how that
    value becomes the cell (``track_id``/``track_class``: a box column index → the track's id or
    class; ``join``: a tuple of names → one comma-separated string; None: as it is)."""

    name: str
    type: str
    fact: str | None = None
    convert: str | None = None


@dataclass(frozen=True)
class Figure:
    """One summary figure and its row in report tables. ``kind``: ``score`` = 100·mean(x),
    ``violation`` = 100·(1 − mean(x)), ``metres`` = mean(x), x the column's valid values; the
    per-observation values are transformed alike, so every figure is a plain mean (what the
    reports' bootstrap resamples)."""

    key: str
    label: str
    column: str
    kind: str
    higher_is_better: bool
    decimals: int
    unit: str

    @property
    def arrow(self) -> str:
        return "↑" if self.higher_is_better else "↓"

    def transform(self, x: np.ndarray) -> np.ndarray:
        if self.kind == "score":
            return 100.0 * x
        if self.kind == "violation":
            return 100.0 * (1.0 - x)
        return x


@dataclass(frozen=True)
class MetricEntry:
    """One metric: ``name`` is its value column (float64, null when unavailable), ``reason``
    the string column saying why (shared by metrics of one computation, e.g. ADE and FDE);
    ``family``: the block of value and reason columns it sits in (``pdms``: the PDMS terms and
    PDMS; ``displacement``: ADE/FDE); ``from_rollout``: its value and facts are void (null,
    reason ``rollout not finite``) when the rollout is not finite; ``failure``: a 0 is a failure
    with a detail row in ``failures.parquet``."""

    name: str
    label: str
    reason: str
    family: str
    facts: tuple[Column, ...] = ()
    figures: tuple[Figure, ...] = ()
    from_rollout: bool = False
    failure: bool = False


def _score(key: str, label: str) -> Figure:
    return Figure(key, label, key, "score", True, 2, "0-100")


def _violation(key: str, label: str, column: str) -> Figure:
    return Figure(key, label, column, "violation", False, 2, "%")


def _metres(key: str, label: str) -> Figure:
    return Figure(key, label, key, "metres", False, 3, "m")


def _f(name: str, fact: str | None = None, convert: str | None = None) -> Column:
    return Column(name, "float64", fact, convert)


def _i(name: str, fact: str | None = None) -> Column:
    return Column(name, "int64", fact)


def _s(name: str, fact: str | None = None, convert: str | None = None) -> Column:
    return Column(name, "string", fact, convert)


NC = MetricEntry(
    "nc", "NC", "nc_reason", "pdms", from_rollout=True, failure=True,
    facts=(_i("nc_contact_step", "contact_step"), _f("nc_contact_time_s", "contact_time_s"),
           _s("nc_contact_track", "contact_track_index", "track_id"),
           _s("nc_contact_class", "contact_track_index", "track_class"),
           Column("nc_contact_at_fault", "bool", "contact_at_fault"),
           _i("nc_fault_step", "fault_step"), _f("nc_fault_time_s", "fault_time_s"),
           _s("nc_fault_track", "fault_track_index", "track_id"),
           _s("nc_fault_class", "fault_track_index", "track_class"),
           _s("nc_fault_kind", "fault_kind"), _i("n_excluded_t0", "n_excluded_t0"),
           # ego self-detection tracks removed before scoring (docs/protocol.md), per clip
           _i("self_detections_removed")),
    figures=(_score("nc", "NC"), _violation("nc_v", "NC-V", "nc")))
TTC = MetricEntry(
    "ttc", "TTC", "ttc_reason", "pdms", from_rollout=True, failure=True,
    facts=(_i("ttc_step", "step"), _f("ttc_time_s", "time_s"), _f("ttc_dt_s", "dt_s"),
           _s("ttc_track", "track", "track_id"), _s("ttc_class", "track", "track_class")),
    figures=(_score("ttc", "TTC"), _violation("ttc_v", "TTC-V", "ttc")))
EP = MetricEntry(
    "ep", "EP", "ep_reason", "pdms", from_rollout=True,
    facts=(_f("ep_progress_m", "progress_m"), _f("ep_reference_length_m", "reference_length_m")),
    figures=(_score("ep", "EP"),))
COMFORT = MetricEntry(
    "comfort", "Comfort", "comfort_reason", "pdms", from_rollout=True, failure=True,
    facts=(_f("comfort_a_long_min", "a_long_min"), _f("comfort_a_long_max", "a_long_max"),
           _f("comfort_a_lat_max_abs", "a_lat_max_abs"),
           _f("comfort_yaw_rate_max_abs", "yaw_rate_max_abs"),
           _s("comfort_failed", "failed", "join")),
    figures=(_score("comfort", "Comfort"),))
PDMS = MetricEntry("pdms", "PDMS", "pdms_reason", "pdms", figures=(_score("pdms", "PDMS"),))
ADE_SPEED = MetricEntry("ade_speed", "Speed ADE", "speed_de_reason", "displacement",
                        figures=(_metres("ade_speed", "Speed ADE"),))
FDE_SPEED = MetricEntry("fde_speed", "Speed FDE", "speed_de_reason", "displacement",
                        figures=(_metres("fde_speed", "Speed FDE"),))
ADE_PATH = MetricEntry("ade_path", "Path ADE", "path_de_reason", "displacement",
                       figures=(_metres("ade_path", "Path ADE"),))
FDE_PATH = MetricEntry("fde_path", "Path FDE", "path_de_reason", "displacement",
                       figures=(_metres("fde_path", "Path FDE"),))
# map terms (docs/protocol.md, "Map terms"): null with reason "no map" where a clip has none
DAC = MetricEntry(
    "dac", "DAC", "dac_reason", "map", from_rollout=True, failure=True,
    facts=(_i("dac_outside_step", "outside_step"), _f("dac_outside_time_s", "outside_time_s"),
           _s("dac_outside_corner", "outside_corner"),
           # the clip's map (null: none), filled by the engines; summary.json's "map" block
           _s("map_id")),
    figures=(_score("dac", "DAC"),))
DDC = MetricEntry(
    "ddc", "DDC", "ddc_reason", "map", from_rollout=True, failure=True,
    facts=(_f("ddc_against_m", "against_m"), _i("ddc_first_against_step", "first_against_step")),
    figures=(_score("ddc", "DDC"),))
PDMS_MAP = MetricEntry("pdms_map", "PDMS+map", "pdms_map_reason", "map",
                       figures=(_score("pdms_map", "PDMS+map"),))

ENTRIES: tuple[MetricEntry, ...] = (NC, TTC, EP, COMFORT, PDMS, ADE_SPEED, FDE_SPEED, ADE_PATH,
                                    FDE_PATH, DAC, DDC, PDMS_MAP)
BY_NAME: dict[str, MetricEntry] = {e.name: e for e in ENTRIES}
FAMILIES: tuple[str, ...] = tuple(dict.fromkeys(e.family for e in ENTRIES))

# The orders the files have always had (kept so outputs stay byte-identical): the fact blocks of
# scores.parquet and the figures of summary.json. An entry not named here follows in entry order.
_FACT_ORDER = ("nc", "ttc", "comfort", "ep")
_FIGURE_ORDER = ("nc", "ep", "ttc", "comfort", "pdms", "nc_v", "ttc_v")


def _ordered(items: list, key, first: tuple[str, ...]) -> list:
    rank = {k: i for i, k in enumerate(first)}
    return sorted(items, key=lambda x: rank.get(key(x), len(first)))  # stable: entry order


# Observation columns around the metrics: the key and skip reason first, the ego speed last.
HEAD_COLUMNS = (_s("clip_id"), _i("t0_us"), _s("model"), _s("skip_reason"))
TAIL_COLUMNS = (_f("speed_t0"),)

METRIC_COLUMNS: tuple[str, ...] = tuple(e.name for e in ENTRIES)
REASON_OF: dict[str, str] = {e.name: e.reason for e in ENTRIES}
FAILURE_METRICS: tuple[str, ...] = tuple(e.name for e in ENTRIES if e.failure)
REASON_COLUMNS: tuple[str, ...] = tuple(dict.fromkeys(e.reason for e in ENTRIES))
FIGURES: tuple[Figure, ...] = tuple(_ordered([f for e in ENTRIES for f in e.figures],
                                             lambda f: f.key, _FIGURE_ORDER))
# the figures as report tables list them: distances, violations, then scores
REPORT_FIGURES: tuple[Figure, ...] = tuple(sorted(
    FIGURES, key=lambda f: ("metres", "violation", "score").index(f.kind)))


def score_columns() -> tuple[Column, ...]:
    """Every column of ``scores.parquet`` in file order: the head, per family its values then its
    reasons, the facts of each entry, the tail."""
    cols = list(HEAD_COLUMNS)
    for fam in FAMILIES:
        members = [e for e in ENTRIES if e.family == fam]
        cols += [_f(e.name) for e in members]
        cols += [_s(r) for r in dict.fromkeys(e.reason for e in members)]
    for e in _ordered(list(ENTRIES), lambda e: e.name, _FACT_ORDER):
        cols += e.facts
    return (*cols, *TAIL_COLUMNS)


SCORE_COLUMNS: tuple[Column, ...] = score_columns()
ROLLOUT_FACTS: tuple[str, ...] = tuple(
    c.name for e in ENTRIES if e.from_rollout for c in e.facts if c.fact is not None)
