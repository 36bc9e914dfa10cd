"""``verify`` covers the diagnostic columns it can recompute from the rows, pins the rest by
digests (the summary's other fields in scores.parquet's metadata, the Parquet files in
summary.json), and a summary.json nested too deeply is one line, not a RecursionError."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest

from tests.runs.test_runs_verify import _copy, _set_cell, _verify, env  # noqa: F401


def _row(d, pred) -> tuple[int, dict]:
    rows = pq.read_table(d / "scores.parquet").to_pylist()
    i = next(k for k, r in enumerate(rows) if pred(r))
    return i, rows[i]


def _edit_summary(d, **fields) -> None:
    s = json.loads((d / "summary.json").read_text())
    s.update(fields)
    (d / "summary.json").write_text(json.dumps(s))


def test_comfort_failed_contradicting_comfort_1_is_caught(env, tmp_path, capsys):  # noqa: F811
    d = _copy(env, tmp_path)
    i, r = _row(d, lambda r: r["comfort"] == 1.0)
    _set_cell(d / "scores.parquet", i, "comfort_failed", "a_lat")
    rc, text = _verify(d, capsys)
    assert rc == 1
    assert f"row {i} (clip_id='{r['clip_id']}'" in text and "field comfort_failed is 'a_lat'" \
        in text and "comfort = 1.0" in text


def test_a_fault_step_on_a_collision_free_row_is_caught(env, tmp_path, capsys):  # noqa: F811
    d = _copy(env, tmp_path)
    i, _ = _row(d, lambda r: r["nc"] == 1.0 and r["nc_fault_step"] is None)
    _set_cell(d / "scores.parquet", i, "nc_fault_step", 12)
    rc, text = _verify(d, capsys)
    assert rc == 1 and f"row {i} " in text and "field nc_fault_step is 12 but nc = 1.0" in text


def test_a_step_time_that_is_not_step_times_delta_is_caught(env, tmp_path, capsys):  # noqa: F811
    d = _copy(env, tmp_path)
    i, r = _row(d, lambda r: r["ttc_step"] is not None)
    _set_cell(d / "scores.parquet", i, "ttc_time_s", r["ttc_time_s"] + 0.5)
    rc, text = _verify(d, capsys)
    assert rc == 1 and f"row {i} " in text and "field ttc_time_s" in text and "(step·Δ)" in text


@pytest.mark.parametrize("col,value", [("speed_t0", 99.0), ("nc_contact_class", "bus")])
def test_an_edit_of_a_column_no_rule_recomputes_is_caught_by_the_file_hash(
        env, tmp_path, capsys, col, value):  # noqa: F811
    d = _copy(env, tmp_path)
    _set_cell(d / "scores.parquet", 0, col, value)
    rc, text = _verify(d, capsys)
    assert rc == 1 and "scores.parquet: its bytes differ from those the run wrote" in text


def test_an_edited_failure_rollout_is_caught(env, tmp_path, capsys):  # noqa: F811
    d = _copy(env, tmp_path)
    t = pq.read_table(d / "failures.parquet")
    col = next(c for c in t.schema.names if c not in ("clip_id", "t0_us") and
               str(t.schema.field(c).type) == "double")
    _set_cell(d / "failures.parquet", 0, col, 12345.0)
    rc, text = _verify(d, capsys)
    assert rc == 1 and "failures.parquet: its bytes differ" in text


@pytest.mark.parametrize("field,value", [("model", "someone_else"),
                                         ("figure_reasons", {"pdms": "made up"}),
                                         ("plausibility", {"n_checked": 0})])
def test_edited_summary_fields_are_caught(env, tmp_path, capsys, field, value):  # noqa: F811
    d = _copy(env, tmp_path)
    _edit_summary(d, **{field: value})
    rc, text = _verify(d, capsys)
    assert rc == 1 and "summary.json" in text, text


def test_edited_coverage_of_a_listed_run_names_the_field(env, tmp_path, capsys):  # noqa: F811
    from navsim_lite.cli import main

    obs = tmp_path / "obs.parquet"
    assert main(["observations", str(env["data"]), "--out", str(obs)]) == 0
    d = tmp_path / "listed"
    assert main(["score", str(env["preds"]), "--data", str(env["data"]), "--out", str(d),
                 "--quiet", "--backend", "serial", "--observations", str(obs)]) == 0
    s = json.loads((d / "summary.json").read_text())
    _edit_summary(d, coverage={**s["coverage"], "percent": 50.0})
    rc, text = _verify(d, capsys)
    assert rc == 1 and "summary.json: field coverage is" in text


def test_a_deeply_nested_summary_is_one_line(env, tmp_path, capsys):  # noqa: F811
    d = _copy(env, tmp_path)
    (d / "summary.json").write_text("[" * 200_000 + "]" * 200_000)
    rc, text = _verify(d, capsys)
    assert rc == 1 and "nested too deeply" in text and "Traceback" not in text
    assert len([ln for ln in text.splitlines() if ln.strip()]) == 2  # the header and the line
