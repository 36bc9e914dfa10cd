"""The metric entries (metrics/entries.py) are the one home of each metric's columns and
figures: SCORES_SCHEMA, the summary, the reports and both engines agree with them."""

import inspect
import subprocess
import sys

import numpy as np
import pyarrow as pa

from metrics.config import DEFAULT
from metrics.entries import (
    BY_NAME,
    ENTRIES,
    FIGURES,
    METRIC_COLUMNS,
    REASON_COLUMNS,
    REPORT_FIGURES,
    ROLLOUT_FACTS,
    SCORE_COLUMNS,
)
from navsim_lite.engines.fast.engine import FastEngine
from navsim_lite.engines.reference import ReferenceEngine
from navsim_lite.results import ARROW_TYPES, SCORES_SCHEMA, skipped_row
from navsim_lite.run.files.outputs import summarize

# scores.parquet's column order (docs/outputs.md); outputs stay byte-identical only if it holds
ORDER = (
    "clip_id t0_us model skip_reason nc ttc ep comfort pdms nc_reason ttc_reason ep_reason "
    "comfort_reason pdms_reason ade_speed fde_speed ade_path fde_path speed_de_reason "
    "path_de_reason dac ddc pdms_map dac_reason ddc_reason pdms_map_reason nc_contact_step nc_contact_time_s nc_contact_track nc_contact_class "
    "nc_contact_at_fault nc_fault_step nc_fault_time_s nc_fault_track nc_fault_class "
    "nc_fault_kind n_excluded_t0 self_detections_removed ttc_step ttc_time_s ttc_dt_s ttc_track "
    "ttc_class comfort_a_long_min comfort_a_long_max comfort_a_lat_max_abs "
    "comfort_yaw_rate_max_abs comfort_failed ep_progress_m ep_reference_length_m dac_outside_step "
    "dac_outside_time_s dac_outside_corner map_id ddc_against_m ddc_first_against_step "
    "speed_t0").split()


def test_schema_is_the_entries_columns_in_the_files_order():
    assert SCORES_SCHEMA.names == ORDER
    assert [(c.name, ARROW_TYPES[c.type]) for c in SCORE_COLUMNS] == \
        [(f.name, f.type) for f in SCORES_SCHEMA]
    for e in ENTRIES:
        assert SCORES_SCHEMA.field(e.name).type == pa.float64()
        assert SCORES_SCHEMA.field(e.reason).type == pa.string()
        for c in e.facts:
            assert SCORES_SCHEMA.field(c.name).type == ARROW_TYPES[c.type]
    assert len(set(ORDER)) == len(ORDER)
    assert set(ROLLOUT_FACTS) <= set(ORDER) and "self_detections_removed" not in ROLLOUT_FACTS
    row = skipped_row("c", 0, "m", "why")
    assert [k for k, v in row.items() if v == "why"] == ["skip_reason", *REASON_COLUMNS]


def test_summary_keys_are_the_entries_figures():
    """Each entry's column gets its own values and each reason column its own text, so a
    figure read from another entry's column (or a reason from another column) fails."""
    n = 4
    cols = {f.name: pa.nulls(n, f.type) for f in SCORES_SCHEMA}
    cols["clip_id"] = pa.array(["a", "a", "b", "b"])
    cols["t0_us"] = pa.array(np.arange(n), pa.int64())
    valid = {}
    for j, e in enumerate(ENTRIES):
        valid[e.name] = [(j + 1) / 16, (j + 3) / 32, 1.0]  # distinct per entry, in [0, 1]
        a, b, c = valid[e.name]
        cols[e.name] = pa.array([a, b, None, c])
        cols[e.reason] = pa.array([None, None, f"why {e.reason}", None])  # may be shared
    s = summarize(pa.Table.from_pydict(cols, schema=SCORES_SCHEMA), DEFAULT)
    keys = [f.key for f in FIGURES]
    assert keys == ["nc", "ep", "ttc", "comfort", "pdms", "nc_v", "ttc_v", "ade_speed",
                    "fde_speed", "ade_path", "fde_path", "dac", "ddc",
                    "pdms_map"]  # summary.json's order
    assert list(s["n_valid"]) == keys
    assert all(k in s for k in keys)
    assert list(s["unavailable"]) == list(METRIC_COLUMNS)
    for f in FIGURES:
        mean = sum(valid[f.column]) / 3
        want = {"score": 100 * mean, "violation": 100 * (1 - mean), "metres": mean}[f.kind]
        assert abs(s[f.key] - want) < 1e-9 and s["n_valid"][f.key] == 3
        assert s["unavailable"][f.column] == {f"why {BY_NAME[f.column].reason}": 1}


def test_reports_list_the_entries_figures_without_importing_navsim_lite():
    code = ("import sys, reports.loading as L, metrics.entries as E; "
            "assert list(L.METRICS) == [f.key for f in E.REPORT_FIGURES]; "
            "assert not any(m.startswith('navsim_lite') for m in sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True)
    code = "import sys, metrics.entries; assert 'pyarrow' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)
    assert [f.key for f in REPORT_FIGURES] == ["ade_speed", "fde_speed", "ade_path", "fde_path",
                                               "nc_v", "ttc_v", "nc", "ep", "ttc", "comfort",
                                               "pdms", "dac", "ddc", "pdms_map"]


def test_both_engines_implement_the_engine_interface():
    for name in ("score_clip", "score_clips"):
        ref, fast = (inspect.signature(getattr(cls, name)) for cls in
                     (ReferenceEngine, FastEngine))
        assert list(ref.parameters) == list(fast.parameters)
