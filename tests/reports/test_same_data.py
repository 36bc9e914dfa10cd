"""One "same data" rule for ``report`` and ``compare`` (docs/reports.md#mixed-runs): runs are
comparable when they scored the same clips, labels and ego vehicle (summary.json
``data_content``), whatever the format the data was read from or whether a list was used."""

from __future__ import annotations

import json

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from data_adapters import mcap as M
from data_adapters.canonical import CanonicalDataset
from navsim_lite.cli import main
from navsim_lite.tools.baselines import write_baseline
from navsim_lite.tools.synthetic import write_synthetic_dataset

WIDE = 2.25  # m: the other ego width


def _score(preds, data, out, *extra) -> None:
    assert main(["score", str(preds), "--data", str(data), "--out", str(out), "--quiet",
                 "--backend", "serial", *extra]) == 0


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("samedata")
    data = root / "data"
    write_synthetic_dataset(data, scenarios=("straight", "stopped_lead"), duration_s=8.0)
    preds = root / "expert.parquet"
    write_baseline(CanonicalDataset(data), "expert", preds)
    _score(preds, data, root / "a")
    raw = root / "raw"  # the same clips as MCAP files: other bytes, the same content
    raw.mkdir()
    for clip in CanonicalDataset(data).iter_clips():
        M.write_clip(clip, raw / f"{clip.clip_id}.mcap")
    _score(preds, raw, root / "a_raw")
    obs = root / "obs.parquet"
    assert main(["observations", str(data), "--out", str(obs)]) == 0
    _score(preds, data, root / "a_listed", "--observations", str(obs))
    other = root / "other"
    write_synthetic_dataset(other, scenarios=("curve", "crossing_pedestrian"), duration_s=8.0)
    write_baseline(CanonicalDataset(other), "expert", root / "other.parquet")
    _score(root / "other.parquet", other, root / "b")
    wide = root / "wide"
    wide.mkdir()
    for f in data.glob("*.parquet"):
        t = pq.read_table(f)
        if f.name == "vehicle.parquet":
            i = t.schema.get_field_index("width")
            t = t.set_column(i, "width", pa.array([WIDE] * t.num_rows, pa.float64()))
        pq.write_table(t, wide / f.name)
    _score(preds, wide, root / "a_wide")
    mapped = root / "mapped"  # the same clips, labels and vehicle, with the road's map
    write_synthetic_dataset(mapped, scenarios=("straight", "stopped_lead"), duration_s=8.0,
                            with_map=True)
    _score(preds, mapped, root / "a_map")
    return root


def test_summary_carries_the_content_of_what_was_scored(env):
    a = json.loads((env / "a" / "summary.json").read_text())["data_content"]
    raw = json.loads((env / "a_raw" / "summary.json").read_text())["data_content"]
    wide = json.loads((env / "a_wide" / "summary.json").read_text())["data_content"]
    assert a == raw and a["n_clips"] == 2
    assert wide["clips"] == a["clips"] and wide["labels"] == a["labels"]
    assert wide["vehicle"] != a["vehicle"] and wide["vehicles"][0][1] == WIDE


def test_raw_logs_and_their_converted_copy_compare(env, capsys):
    assert main(["compare", str(env / "a"), str(env / "a_raw"), "--resamples", "50"]) == 0
    out = capsys.readouterr().out
    assert "MIXED" not in out


def test_runs_with_and_without_a_list_over_the_same_observations_compare(env, capsys):
    assert main(["compare", str(env / "a"), str(env / "a_listed"), "--resamples", "50"]) == 0
    assert "MIXED" not in capsys.readouterr().out


@pytest.mark.parametrize("cmd", [["report"], ["compare", "--resamples", "50"]])
def test_other_clips_are_refused_by_both_commands_saying_why(env, capsys, cmd):
    capsys.readouterr()
    assert main([cmd[0], str(env / "a"), str(env / "b"), *cmd[1:]]) == 2
    err = capsys.readouterr().err
    assert "scored different clips" in err and "same protocol" not in err
    assert "the clips, the labels, the ego vehicle and the map" in err and "--allow-mixed" in err


@pytest.mark.parametrize("cmd", [["report"], ["compare", "--resamples", "50"]])
def test_two_vehicle_widths_are_refused_by_both_commands(env, capsys, cmd):
    capsys.readouterr()
    assert main([cmd[0], str(env / "a"), str(env / "a_wide"), *cmd[1:]]) == 2
    err = capsys.readouterr().err
    assert "the ego vehicles differ" in err and f"× {WIDE:g} m" in err


def test_allow_mixed_marks_the_report(env, capsys):
    assert main(["report", str(env / "a"), str(env / "b"), "--allow-mixed"]) == 0
    assert "MIXED RUNS, not comparable: they scored different clips" in capsys.readouterr().out


@pytest.mark.parametrize("cmd", [["report"], ["compare", "--resamples", "50"]])
def test_the_same_clips_with_and_without_a_map_are_refused(env, capsys, cmd):
    a = json.loads((env / "a" / "summary.json").read_text())["data_content"]
    m = json.loads((env / "a_map" / "summary.json").read_text())["data_content"]
    assert {k: v for k, v in m.items() if k != "map"} == {k: v for k, v in a.items() if k != "map"}
    assert m["map"] != a["map"]
    capsys.readouterr()
    assert main([cmd[0], str(env / "a"), str(env / "a_map"), *cmd[1:]]) == 2
    err = capsys.readouterr().err
    assert "the maps differ on the same clips" in err and "/a): no map" in err, err
