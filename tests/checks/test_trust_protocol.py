"""Issue 13, case 1 — another protocol, silently: predictions with 8 speed waypoints (NAVSIM's
count) and no metadata were scored over a 0.8 s horizon, and report/compare put runs with
different protocol hashes side by side (docs/protocol.md#8-protocol-lock)."""

from __future__ import annotations

import json

import pytest

from navsim_lite.cli import main
from tests.fixtures.trustdata import make_inputs, truncated


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("protocol")
    p = make_inputs(root)
    p["root"] = root
    p["cv8"] = truncated(p["constant_velocity"], root / "cv8.parquet", 8, keep_metadata=False)
    p["cv6"] = truncated(p["constant_velocity"], root / "cv6.parquet", 6, keep_metadata=True,
                         speed_dt_s=0.5)
    assert main(["score", str(p["constant_velocity"]), "--data", str(p["data"]), "--out",
                 str(root / "cv"), "--quiet", "--backend", "serial"]) == 0
    return p


def _score(env, preds, out, *extra):
    return main(["score", str(preds), "--data", str(env["data"]), "--out",
                 str(env["root"] / out), "--quiet", "--backend", "serial", *extra])


def test_eight_waypoints_without_metadata_is_an_input_error(env, capsys):
    assert _score(env, env["cv8"], "cv8_refused") == 2
    err = capsys.readouterr().err
    assert "Ns = 8" in err and "0.8 s speed horizon" in err
    assert "import-preds --from navsim" in err and "--num-speed 8" in err
    assert "Traceback" not in err
    assert not (env["root"] / "cv8_refused" / "summary.json").exists()


def test_six_waypoints_at_half_a_second_names_the_interval(env, capsys):
    assert _score(env, env["cv6"], "cv6_refused") == 2
    err = capsys.readouterr().err
    assert "Ns = 6" in err and "Δ = 0.5" in err and "3 s speed horizon" in err
    assert "--speed-dt-s 0.5" in err


def test_eight_waypoints_without_metadata_suggest_the_navsim_import(env, capsys):
    """NAVSIM's 8 poses at 0.5 s, Δ unstated: --protocol-from-preds would take Δ = 0.1 s (a
    guess), so it refuses and names import-preds --from navsim and the explicit settings."""
    assert _score(env, env["cv8"], "cv8_refused2") == 2
    assert "import-preds --from navsim" in capsys.readouterr().err
    assert _score(env, env["cv8"], "cv8_flag_refused", "--protocol-from-preds") == 2
    err = capsys.readouterr().err
    assert "does not state their interval" in err and "import-preds --from navsim" in err
    assert "--num-speed 8 --speed-dt-s" in err
    assert not (env["root"] / "cv8_flag_refused" / "summary.json").exists()


def test_accepting_another_protocol_explicitly(env):
    assert _score(env, env["cv6"], "cv6_flag", "--protocol-from-preds") == 0
    s = json.loads((env["root"] / "cv6_flag" / "summary.json").read_text())
    assert s["protocol"]["num_speed"] == 6 and s["protocol"]["speed_dt_s"] == 0.5
    assert _score(env, env["cv8"], "cv8_flag", "--num-speed", "8", "--speed-dt-s", "0.1") == 0
    s = json.loads((env["root"] / "cv8_flag" / "summary.json").read_text())
    assert s["protocol"]["num_speed"] == 8 and s["protocol"]["speed_dt_s"] == 0.1
    assert _score(env, env["cv8"], "cv8_explicit", "--num-speed", "8") == 0
    s2 = json.loads((env["root"] / "cv8_explicit" / "summary.json").read_text())
    assert s2["protocol_hash"] == s["protocol_hash"]
    # an explicit setting the file contradicts is refused as well
    assert _score(env, env["cv8"], "cv8_wrong", "--num-speed", "10") == 2


def test_report_and_compare_refuse_mixed_protocols(env, capsys):
    if not (env["root"] / "cv8_flag" / "summary.json").exists():
        _score(env, env["cv8"], "cv8_flag", "--num-speed", "8")
    a, b = str(env["root"] / "cv"), str(env["root"] / "cv8_flag")
    capsys.readouterr()
    assert main(["report", a, b]) == 2
    err = capsys.readouterr().err
    assert "protocol hashes differ" in err and "num_speed 30 vs 8" in err
    assert "--allow-mixed" in err
    assert main(["compare", a, b, "--resamples", "50"]) == 2
    assert "protocol hashes differ" in capsys.readouterr().err


def test_allow_mixed_marks_every_table(env, capsys):
    if not (env["root"] / "cv8_flag" / "summary.json").exists():
        _score(env, env["cv8"], "cv8_flag", "--num-speed", "8")
    a, b = str(env["root"] / "cv"), str(env["root"] / "cv8_flag")
    capsys.readouterr()
    assert main(["report", a, b, "--allow-mixed"]) == 0
    out = capsys.readouterr().out
    titles = [ln for ln in out.splitlines() if ln.endswith("safety violations (%)")
              or ln.endswith("the five-score suite (0-100)")]
    assert len(titles) == 2 and all(t.startswith("[MIXED]") for t in titles)
    assert out.count("MIXED RUNS, not comparable") == 2
    assert main(["compare", a, b, "--allow-mixed", "--resamples", "50"]) == 0
    assert capsys.readouterr().out.startswith("MIXED RUNS, not comparable: protocol hashes")


def test_same_protocol_is_not_marked(env, capsys):
    a = str(env["root"] / "cv")
    assert main(["report", a, a]) == 0
    assert "MIXED" not in capsys.readouterr().out


def test_compare_accepts_a_listed_run_of_the_same_data(env, tmp_path, capsys):
    """With and without an observation list over the same data: the same clips, labels and
    vehicle, so comparable (compare pairs the common observations)."""
    obs = tmp_path / "obs.parquet"
    assert main(["observations", str(env["data"]), "--out", str(obs)]) == 0
    assert main(["score", str(env["constant_velocity"]), "--data", str(env["data"]), "--out",
                 str(tmp_path / "listed"), "--quiet", "--backend", "serial",
                 "--observations", str(obs), "--missing", "skip"]) == 0
    capsys.readouterr()
    assert main(["compare", str(env["root"] / "cv"), str(tmp_path / "listed"),
                 "--resamples", "50"]) == 0
    assert "MIXED" not in capsys.readouterr().out
