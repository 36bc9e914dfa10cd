"""benchmarks/ram_ablation.py: the paired clip bootstrap on hand-made sums, and a smoke run of
the whole script (--quick) whose reported figures must be the scorer's own summaries."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("ram_ablation",
                                                  ROOT / "benchmarks" / "ram_ablation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _sums(per_clip_values):
    ids = np.array([f"c{i}" for i in range(len(per_clip_values))], dtype=object)
    s = np.array([sum(v) for v in per_clip_values], dtype=np.float64)
    n = np.array([len(v) for v in per_clip_values], dtype=np.float64)
    return {m: (ids, s, n) for m in ("ade_speed", "ade_path", "nc_v", "ttc_v", "pdms")}


def test_paired_bootstrap_on_hand_made_clips():
    mod = _module()
    a = _sums([[1.0, 2.0], [3.0], [0.0, 0.0, 0.0]])
    same = mod.paired_bootstrap(a, a, 500, seed=0)
    assert all(v["diff"] == 0.0 and v["ci95"] == [0.0, 0.0] for v in same.values())
    # every observation of arm b is 0.5 lower: the pooled difference is exactly 0.5 in every
    # resample, whatever clips it draws
    b = _sums([[0.5, 1.5], [2.5], [-0.5, -0.5, -0.5]])
    shift = mod.paired_bootstrap(a, b, 500, seed=0)["ade_speed"]
    assert shift["diff"] == pytest.approx(0.5)
    assert shift["ci95"] == pytest.approx([0.5, 0.5])
    # one clip differs (by 6 over its one observation): pooled point estimate 6 / 6 = 1, and
    # the interval spans resamples without (0) and with that clip drawn several times
    c = _sums([[1.0, 2.0], [-3.0], [0.0, 0.0, 0.0]])
    one = mod.paired_bootstrap(a, c, 2000, seed=1)["ade_speed"]
    assert one["diff"] == pytest.approx(1.0)
    assert one["ci95"][0] == pytest.approx(0.0) and one["ci95"][1] > 1.0
    with pytest.raises(ValueError):
        mod.paired_bootstrap(a, _sums([[1.0], [2.0]]), 10, seed=0)


def test_quick_run_reports_the_scorers_figures(tmp_path):
    mod = _module()
    out = tmp_path / "abl"
    assert mod.main(["--out", str(out), "--quick"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert list(res["seeds"]) == ["0", "1"]
    for seed, r in res["seeds"].items():
        assert r["facts"]["stage2_trainable"] > 0
        for cond in ("stage1", "control", "ram", "ram_bypass", "ram_noise1", "ram_wrong0.5",
                     "ram_dropped0.5"):
            summary = json.loads((out / "runs" / f"seed{seed}" / cond / "summary.json")
                                 .read_text())
            for m in mod.METRICS:
                assert r["conditions"][cond][m] == summary[m]
            # the bootstrap's point estimate is the difference of the summary figures
        b = r["bootstrap"]["ram-control"]
        for m in mod.METRICS:
            want = r["conditions"]["ram"][m] - r["conditions"]["control"][m]
            assert b[m]["diff"] == pytest.approx(want, abs=1e-9)
            assert b[m]["ci95"][0] <= b[m]["ci95"][1]
    text = (out / "results.md").read_text()
    assert "| ram | " in text and "Paired clip bootstrap, ram-control" in text
