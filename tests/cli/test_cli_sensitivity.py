"""``navsim-lite sensitivity`` / ``variants`` / ``score --variant`` end to end on synthetic data
(three baselines and three degraded experts), and on the shared Argoverse 2 logs when present.
τ and the flipped pairs are recomputed here from the per-variant score files alone."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from data_adapters.canonical import CanonicalDataset
from navsim_lite.cli import main
from navsim_lite.tools.baselines import BASELINES, write_baseline
from navsim_lite.tools.synthetic import write_synthetic_dataset
from tests.fixtures.degraded import DEGRADED, write_degraded

kendalltau = pytest.importorskip("scipy.stats").kendalltau
VARIANTS = ("ep-moving-only", "ep-from-origin", "ttc-horizon-0.6", "stopped-ego-not-at-fault")
MODELS = (*BASELINES, *DEGRADED)


def _runs(root: Path, data: Path, dataset) -> list[str]:
    """Predictions of the three baselines and the degraded experts, scored under the paper's
    protocol: the run folders."""
    for b in BASELINES:
        assert write_baseline(dataset, b, root / f"{b}.parquet") > 0
    for d in DEGRADED:
        write_degraded(root / "expert.parquet", d, root / f"{d}.parquet")
    out = []
    for m in MODELS:
        run = root / "runs" / m
        assert main(["score", str(root / f"{m}.parquet"), "--data", str(data), "--out",
                     str(run), "--quiet", "--backend", "serial"]) == 0
        out.append(str(run))
    return out


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("sens")
    data = root / "data"
    write_synthetic_dataset(data)  # 11 scenarios, one clip each: block bootstrap
    runs = _runs(root, data, CanonicalDataset(data))
    out = root / "sens"
    rc = main(["sensitivity", *runs, "--variants", *VARIANTS, "--out", str(out), "--quiet",
               "--report", str(root / "report.md")])
    return {"root": root, "data": data, "runs": runs, "out": out, "rc": rc}


def _pdms(run_dir: Path) -> float:
    """100 × the mean PDMS over the valid rows of a scores file, compared at 1e-6 points."""
    v = np.array(pq.read_table(run_dir / "scores.parquet", columns=["pdms"]).column(0)
                 .to_pylist(), dtype=float)
    return round(100.0 * float(np.nanmean(v)), 6)


def _check_against_score_files(out: Path, runs: list[str], variants) -> int:
    """τ-b and the flipped pairs of sensitivity.json equal those recomputed from the score
    files; returns the number of flips."""
    res = json.loads((out / "sensitivity.json").read_text())
    scope = res["scopes"][0]
    names = res["runs"]
    base = [_pdms(Path(r)) for r in runs]
    n_flips = 0
    for view in scope["variants"]:
        assert view["variant"] in variants
        var = [_pdms(out / view["variant"] / Path(r).name) for r in runs]
        for n, b, v in zip(names, base, var):
            assert round(scope["base_scores"][n]["pdms"], 6) == b
            assert round(view["scores"][n]["pdms"], 6) == v
        tau = kendalltau(base, var).statistic
        assert view["tau_b"] == pytest.approx(tau, abs=1e-12) if np.isfinite(tau) else \
            view["tau_b"] is None
        want = {frozenset((names[i], names[j])) for i in range(len(runs))
                for j in range(i + 1, len(runs))
                if np.sign(base[i] - base[j]) * np.sign(var[i] - var[j]) < 0}
        assert {frozenset((f["a"], f["b"])) for f in view["flips"]} == want
        for f in view["flips"]:
            assert base[names.index(f["a"])] > base[names.index(f["b"])]
            assert f["verdict"]
        n_flips += len(want)
    return n_flips


def test_tau_and_flips_match_the_score_files(env):
    assert env["rc"] == 0
    assert _check_against_score_files(env["out"], env["runs"], VARIANTS) >= 1
    md = (env["root"] / "report.md").read_text()
    assert md.startswith("## Is this ranking robust?")
    assert "blocks of" in md and "flip" in md


def test_variant_runs_record_their_variant(env):
    s = json.loads((env["out"] / "ep-moving-only" / "expert" / "summary.json").read_text())
    assert s["protocol_variants"] == ["ep-moving-only"]
    assert s["protocol"]["ep_min_recorded_motion_m"] == 2.0


def test_rerun_reuses_the_finished_variant_runs(env, capsys):
    scores = env["out"] / "ttc-horizon-0.6" / "expert" / "scores.parquet"
    before = scores.stat().st_mtime_ns
    assert main(["sensitivity", *env["runs"], "--variants", "ttc-horizon-0.6", "--out",
                 str(env["out"]), "--format", "md"]) == 0
    cap = capsys.readouterr()
    assert cap.err.count(": reused") == len(env["runs"])
    assert scores.stat().st_mtime_ns == before
    assert "**ttc-horizon-0.6: Kendall τ-b" in cap.out


def test_by_slices_and_html_section(env, capsys):
    pytest.importorskip("matplotlib")
    html = env["root"] / "s.html"
    assert main(["sensitivity", *env["runs"][:3], "--variants", "ep-from-origin", "--out",
                 str(env["out"]), "--by", "scenario", "--data", str(env["data"]), "--report",
                 str(html), "--quiet"]) == 0
    doc = html.read_text()
    assert '<h2 id="robust">Is this ranking robust?</h2>' in doc and "scenario = curve" in doc
    res = json.loads((env["out"] / "sensitivity.json").read_text())
    assert [s["label"] for s in res["scopes"]][:2] == [None, "approach_from_behind"]


def _error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_unknown_variant_is_an_error(env, capsys):
    err = _error(capsys, ["sensitivity", env["runs"][0], "--variants", "nope", "--out",
                          str(env["root"] / "x")])
    assert "unknown protocol variant 'nope'" in err and "navsim-lite variants" in err


def test_changed_inputs_are_refused(env, tmp_path, capsys):
    data = env["data"]
    preds = tmp_path / "p.parquet"
    write_degraded(env["root"] / "expert.parquet", "noise-0.3", preds, seed=1)
    run = tmp_path / "run"
    assert main(["score", str(preds), "--data", str(data), "--out", str(run), "--quiet",
                 "--backend", "serial"]) == 0
    write_degraded(env["root"] / "expert.parquet", "noise-0.3", preds, seed=2)
    err = _error(capsys, ["sensitivity", str(run), "--variants", "substeps-10", "--out",
                          str(tmp_path / "s")])
    assert f"its predictions file {preds} changed since it was scored" in err
    assert not (tmp_path / "s").exists()


def test_zero_runs_and_mixed_protocols_are_errors(env, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["sensitivity", "--variants", "substeps-10", "--out", str(tmp_path / "s")])
    assert exc.value.code == 2
    capsys.readouterr()
    other = tmp_path / "origin"
    assert main(["score", str(env["root"] / "expert.parquet"), "--data", str(env["data"]),
                 "--out", str(other), "--quiet", "--backend", "serial",
                 "--ep-start", "origin"]) == 0
    err = _error(capsys, ["sensitivity", env["runs"][0], str(other), "--variants",
                          "substeps-10", "--out", str(tmp_path / "s")])
    assert "different protocols" in err


def _edited_run(env, tmp_path, edit) -> str:
    """A copy of the expert's run with its summary.json edited by ``edit(summary)``."""
    import shutil

    run = tmp_path / "edited"
    shutil.copytree(env["runs"][0], run)
    s = json.loads((run / "summary.json").read_text())
    edit(s)
    (run / "summary.json").write_text(json.dumps(s))
    return str(run)


@pytest.mark.parametrize("edit,says", [
    (lambda s: s.update(protocol=[1]), "'protocol' is a list"),
    (lambda s: s["inputs"].update(preds="p.parquet"), "'preds' is a str"),
    (lambda s: s.update(command={"a": 1}), "'command' is a dict"),
    (lambda s: s.update(observations="obs.parquet"), "'observations' is a str"),
    (lambda s: s.update(coverage=[]), "'coverage' is a list"),
    (lambda s: s.update(engine="warp"), "engine 'warp' is not one of reference, fast"),
    # settings that no longer give the recorded hash: the run would be rescored under others
    (lambda s: s["protocol"].update(substeps=10), "its protocol settings give the protocol "
     "hash"),
])
def test_edited_summaries_are_one_line_errors(env, tmp_path, capsys, edit, says):
    run = _edited_run(env, tmp_path, edit)
    err = _error(capsys, ["sensitivity", run, env["runs"][1], "--variants", "substeps-10",
                          "--out", str(tmp_path / "s")])
    assert f"{run}/summary.json: " in err and says in err
    assert not (tmp_path / "s").exists()


def test_a_variant_the_runs_were_scored_under_is_refused_or_left_out(env, tmp_path, capsys):
    from navsim_lite.cli.commands.sensitivity import _new_to_the_runs
    from navsim_lite.cli.commands.sensitivity_inputs import recorded_run

    runs = []
    for m in ("expert", "never_brakes"):
        runs.append(str(tmp_path / m))
        assert main(["score", str(env["root"] / f"{m}.parquet"), "--data", str(env["data"]),
                     "--out", runs[-1], "--quiet", "--backend", "serial", "--variant",
                     "ttc-horizon-0.6"]) == 0
    err = _error(capsys, ["sensitivity", *runs, "--variants", "substeps-10,ttc-horizon-0.6",
                          "--out", str(tmp_path / "s")])
    assert "scored under variant 'ttc-horizon-0.6' already" in err
    assert not (tmp_path / "s").exists()
    import argparse

    default = argparse.Namespace(variants=None, quiet=False)
    names = _new_to_the_runs(["substeps-10", "ttc-horizon-0.6"], recorded_run(runs[0]), default)
    assert names == ["substeps-10"]
    assert "left out ttc-horizon-0.6" in capsys.readouterr().err


def test_slices_of_another_dataset_and_an_unwritable_report(env, tmp_path, capsys):
    import dataclasses

    from data_adapters.canonical import write_dataset
    from tests.fixtures.canonical_data import make_clips

    other = tmp_path / "other"  # clips a_full, b_novehicle, c_empty: none of the runs'
    write_dataset(other, [dataclasses.replace(c, attrs={"scenario": "x"}) for c in make_clips()])
    err = _error(capsys, ["sensitivity", *env["runs"][:2], "--variants", "substeps-10", "--out",
                          str(tmp_path / "s"), "--by", "scenario", "--data", str(other)])
    assert "none of the" in err and "wrong dataset?" in err
    assert not (tmp_path / "s").exists()  # refused before any rescoring
    err = _error(capsys, ["sensitivity", *env["runs"][:2], "--variants", "ttc-horizon-0.6",
                          "--out", str(env["out"]), "--quiet", "--report", str(tmp_path)])
    assert f"--report {tmp_path}: cannot write it" in err


def test_score_variant_flags(env, tmp_path, capsys):
    preds, data = str(env["root"] / "expert.parquet"), str(env["data"])
    err = _error(capsys, ["score", preds, "--data", data, "--out", str(tmp_path / "a"),
                          "--quiet", "--variant", "ep-from-origin", "--ep-start", "first_pose"])
    assert "sets ep_start = 'origin', but the command line sets it to 'first_pose'" in err
    assert main(["variants"]) == 0
    listing = capsys.readouterr().out
    for name in VARIANTS:
        assert name in listing
    assert "docs/protocol.md#stopped-ego-not-at-fault" in listing


REALDATA = Path(os.environ.get("NAVSIM_LITE_REALDATA")
                or Path(__file__).resolve().parents[2].parent / "shared" / "realdata")
AV2 = REALDATA / "av2"


@pytest.mark.skipif(not (AV2 / "val").is_dir(), reason=f"Argoverse 2 logs not found under {AV2}")
def test_sensitivity_on_the_argoverse2_logs(tmp_path):
    from data_adapters.av2 import AV2Dataset

    runs = _runs(tmp_path, AV2, AV2Dataset(AV2))
    out = tmp_path / "sens"
    assert main(["sensitivity", *runs, "--variants", *VARIANTS, "--out", str(out),
                 "--quiet"]) == 0
    _check_against_score_files(out, runs, VARIANTS)
