"""Issue 13, case 2 — missing predictions raise the score: with an observation list and some
listed observations missing from the predictions, PDMS rose and `report --fail-under` passed
(docs/protocol.md#9-coverage)."""

from __future__ import annotations

import json
import math

import pyarrow.parquet as pq
import pytest

from navsim_lite.cli import main
from tests.fixtures.trustdata import make_inputs


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("coverage")
    p = make_inputs(root)
    p["root"] = root
    p["obs"] = root / "obs.parquet"
    assert main(["observations", str(p["data"]), "--out", str(p["obs"])]) == 0
    listed = pq.read_table(p["obs"])
    t = pq.read_table(p["constant_velocity"])
    keys = set(zip(listed.column("clip_id").to_pylist(), listed.column("t0_us").to_pylist()))
    rows = [i for i, k in enumerate(zip(t.column("clip_id").to_pylist(),
                                        t.column("t0_us").to_pylist())) if k in keys]
    p["n_listed"] = listed.num_rows
    p["dropped"] = 10  # the last 10 listed observations have no prediction
    part = t.take(rows[:-p["dropped"]]).replace_schema_metadata(t.schema.metadata)
    p["partial"] = root / "partial.parquet"
    pq.write_table(part, p["partial"])
    return p


def _score(env, out, *extra):
    return main(["score", str(env["partial"]), "--data", str(env["data"]), "--out",
                 str(env["root"] / out), "--quiet", "--backend", "serial", "--observations",
                 str(env["obs"]), *extra])


def _summary(env, out):
    return json.loads((env["root"] / out / "summary.json").read_text())


def test_missing_predictions_are_an_error_by_default(env, capsys):
    assert _score(env, "default") == 2
    err = capsys.readouterr().err
    assert f"{env['dropped']} of {env['n_listed']} observation(s)" in err
    assert "--missing fail" in err and "--missing skip" in err and "Traceback" not in err


def test_missing_fail_scores_them_as_failed(env):
    assert _score(env, "skip", "--missing", "skip") == 0
    assert _score(env, "fail", "--missing", "fail") == 0
    skip, fail = _summary(env, "skip"), _summary(env, "fail")
    n, d = env["n_listed"], env["dropped"]
    # hand-derived: the failed rows add d zeros to the PDMS mean, nothing else changes
    assert skip["n_valid"]["pdms"] == n - d and fail["n_valid"]["pdms"] == n
    assert math.isclose(fail["pdms"], skip["pdms"] * (n - d) / n, rel_tol=1e-12)
    assert fail["pdms"] < skip["pdms"]
    assert math.isclose(fail["nc"], skip["nc"] * (n - d) / n, rel_tol=1e-12)
    for s, how in ((skip, "skip"), (fail, "fail")):
        assert s["coverage"] == {"n_listed": n, "n_predicted": n - d, "n_missing": d,
                                 "missing": how, "percent": 100.0 * (n - d) / n}
    rows = pq.read_table(env["root"] / "fail" / "scores.parquet").to_pylist()
    failed = [r for r in rows if r["nc_fault_kind"] == "missing prediction"]
    assert len(failed) == d
    assert all(r["nc"] == 0 and r["pdms"] == 0 and r["ade_speed"] is None
               and r["speed_de_reason"] == "missing prediction" for r in failed)
    assert main(["verify", str(env["root"] / "fail")]) == 0


def test_gate_fails_below_full_coverage(env, capsys):
    if not (env["root"] / "skip" / "summary.json").exists():
        _score(env, "skip", "--missing", "skip")
    run = str(env["root"] / "skip")
    low = _summary(env, "skip")["pdms"] - 5
    capsys.readouterr()
    assert main(["report", run, "--fail-under", f"pdms={low}"]) == 1
    err = capsys.readouterr().err
    assert "coverage" in err and "below 100 %" in err
    assert main(["report", run, "--fail-under", f"pdms={low}", "--min-coverage", "50"]) == 0


def test_coverage_is_printed_in_the_table(env, capsys):
    if not (env["root"] / "skip" / "summary.json").exists():
        _score(env, "skip", "--missing", "skip")
    capsys.readouterr()
    assert main(["report", str(env["root"] / "skip")]) == 0
    out = capsys.readouterr().out
    n, d = env["n_listed"], env["dropped"]
    pct = f"{100.0 * (n - d) / n:.1f} %"
    assert f"(coverage {pct})" in out  # the row label
    assert f"WARNING constant_velocity: coverage {pct}" in out.splitlines()[0]


def test_zero_to_one_threshold_warns(env, capsys):
    if not (env["root"] / "fail" / "summary.json").exists():
        _score(env, "fail", "--missing", "fail")
    capsys.readouterr()
    main(["report", str(env["root"] / "fail"), "--fail-under", "pdms=0.9"])
    assert "looks like the 0-1 scale (did you mean pdms=90?)" in capsys.readouterr().err


def test_implied_observation_list(env, tmp_path, capsys):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(env["data"], data)
    shutil.copy(env["obs"], data / "observations.parquet")
    rc = main(["score", str(env["partial"]), "--data", str(data), "--out",
               str(tmp_path / "out"), "--quiet", "--backend", "serial"])
    assert rc == 2 and "observations.parquet have no prediction" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# No observation list: coverage against the observations the data implies


@pytest.fixture(scope="module")
def gaps(env):
    """constant_velocity without the last 10 rows of its first clip and without its last clip
    entirely (its predictions were written on the observations' defaults: 100 % before)."""
    t = pq.read_table(env["constant_velocity"])
    cids = t.column("clip_id").to_pylist()
    first, last = cids[0], cids[-1]
    rows = [i for i, c in enumerate(cids) if c != last]
    first_rows = [i for i in rows if cids[i] == first]
    drop = set(first_rows[-10:])
    keep = [i for i in rows if i not in drop]
    p = env["root"] / "gaps.parquet"
    pq.write_table(t.take(keep).replace_schema_metadata(t.schema.metadata), p)
    return {"preds": p, "n_rows": len(keep), "n_clips": len(set(cids)), "first": first}


def test_full_predictions_without_a_list_have_full_implied_coverage(env, capsys):
    out = env["root"] / "full_nolist"
    assert main(["score", str(env["constant_velocity"]), "--data", str(env["data"]), "--out",
                 str(out), "--quiet", "--backend", "serial"]) == 0
    assert "observations the data implies" not in capsys.readouterr().err
    c = json.loads((out / "summary.json").read_text())["coverage"]
    assert c["list"] == "implied" and c["percent"] == 100.0
    assert c["n_implied"] == c["n_predicted"] == pq.read_metadata(
        env["constant_velocity"]).num_rows
    assert c["n_clips_without_predictions"] == 0


def test_missing_predictions_without_a_list_are_reported(env, gaps, capsys):
    out = env["root"] / "gaps_nolist"
    assert main(["score", str(gaps["preds"]), "--data", str(env["data"]), "--out",
                 str(out), "--quiet", "--backend", "process", "--workers", "2",
                 "--part-size", "5"]) == 0
    err = capsys.readouterr().err
    c = json.loads((out / "summary.json").read_text())["coverage"]
    # hand-derived: the scored clips imply the rows kept plus the 10 dropped
    assert c["n_implied"] == gaps["n_rows"] + 10 and c["n_missing"] == 10
    assert c["n_clips"] == gaps["n_clips"] and c["n_clips_without_predictions"] == 1
    assert math.isclose(c["percent"], 100.0 * gaps["n_rows"] / (gaps["n_rows"] + 10))
    assert (f"cover {gaps['n_rows']} of the {gaps['n_rows'] + 10} observations the data "
            f"implies") in err and "1 of" in err and "--observations" in err
    assert main(["report", str(out)]) == 0
    assert "no observation list: the predictions cover" in capsys.readouterr().out


def test_doctor_does_not_say_ok_when_predictions_miss_implied_observations(env, gaps, capsys):
    main(["doctor", "--skip-self-test", "--data", str(env["data"]), "--preds",
          str(gaps["preds"]), "--workers", "1"])
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if "observations the data implies" in ln)
    assert "[ok" not in line and "[warn]" in line, out
