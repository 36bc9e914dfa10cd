"""End to end through ``navsim_lite.cli.main``: convert (PAI → canonical, canonical ↔ MCAP),
observations, and scoring straight from MCAP and from a Physical AI AV tree."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from data_adapters.canonical import CanonicalDataset
from data_adapters.sources import open_dataset
from navsim_lite.cli import main
from tests.adapters.test_adapter_pai import CLIPS, EGO_T, build_pai_tree

NO_OBS = "0a1b2c3d-0000-4000-8000-000000000003"


@pytest.fixture(scope="module")
def pai_root(tmp_path_factory):
    return build_pai_tree(tmp_path_factory.mktemp("pai"))


@pytest.fixture(scope="module")
def converted(pai_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("canon") / "data"
    assert main(["convert", "--from", "physical-ai-av", str(pai_root), "--out", str(out)]) == 0
    return out


def test_convert_pai(converted, capsys):
    ds = CanonicalDataset(converted)
    assert ds.clip_ids == sorted(CLIPS)
    clip = ds.read_clip(NO_OBS)
    assert not clip.has_labels and clip.vehicle.wheelbase == CLIPS[NO_OBS][1]
    with pytest.raises(SystemExit):
        main(["convert", "--from", "nonsense", "x", "--out", "y"])
    assert main(["convert", str(converted), "--out", "x", "-o", "pose_topic=/p"]) == 2
    assert "bad reader option" in capsys.readouterr().err
    # refuses to overwrite a dataset silently
    assert main(["convert", str(converted), "--out", str(converted)]) == 2
    assert "--overwrite" in capsys.readouterr().err


def test_observations(converted, tmp_path, capsys):
    out = tmp_path / "obs.parquet"
    assert main(["observations", str(converted), "--out", str(out), "--labels", "require"]) == 0
    assert "1 no obstacle labels" in capsys.readouterr().out
    tbl = pq.read_table(out)
    meta = json.loads(tbl.schema.metadata[b"navsim_lite.observations"])
    assert meta["labels"] == "require" and meta["horizon_us"] == 3_000_000
    rows = tbl.to_pylist()
    assert NO_OBS not in {r["clip_id"] for r in rows}
    # label coverage [0, 5.07 s] must hold [t0, t0 + 3 s + 0.9 s]
    for cid in sorted(CLIPS)[:2]:
        assert [r["t0_us"] for r in rows if r["clip_id"] == cid] == [0, 500_000, 1_000_000]
    out2 = tmp_path / "obs_ego.parquet"
    assert main(["observations", str(converted), "--out", str(out2), "--labels", "ignore",
                 "--stride-s", "1.0", "--history-s", "0.5"]) == 0
    t0 = [r["t0_us"] for r in pq.read_table(out2).to_pylist() if r["clip_id"] == NO_OBS]
    assert t0 == list(range(-1_000_000, 5_000_001, 1_000_000))
    assert set(t0) <= set(EGO_T.tolist())


def test_observation_times_pick_recorded_samples():
    from data_adapters.canonical import Clip, EgoPoses, Obstacles
    from navsim_lite.cli.commands.observations import observation_times

    t = np.cumsum(np.full(200, 99_000)) - 5_000_000  # 99 ms sampling: off the 0.5 s grid
    z = np.zeros(t.size)
    clip = Clip("c", "x", EgoPoses(t, z, z, z), Obstacles.empty(), None)
    t0, why = observation_times(clip, labels="ignore")
    assert why is None and set(t0) <= set(t) and np.all(np.diff(t0) >= 400_000)
    assert t0[-1] + 3_000_000 <= t[-1] and np.all(np.abs(t0 - np.round(t0 / 5e5) * 5e5) < 5e4)
    gap = np.concatenate([t[:50], t[60:]])  # ~1 s hole in the egomotion
    clip.ego = EgoPoses(gap, gap * 0.0, gap * 0.0, gap * 0.0)
    t0g, _ = observation_times(clip, labels="ignore")
    assert not np.any((t0g < gap[50]) & (t0g + 3_000_000 > gap[49]))


def test_mcap_round_trip_through_the_cli(converted, tmp_path):
    mdir = tmp_path / "mcap"
    assert main(["convert", "--to", "mcap", str(converted), "--out", str(mdir)]) == 0
    assert len(list(mdir.glob("*.mcap"))) == 3
    back = tmp_path / "back"
    assert main(["convert", "--from", "mcap", str(mdir), "--out", str(back)]) == 0
    assert CanonicalDataset(back).fingerprint() == CanonicalDataset(converted).fingerprint()


def test_bad_mcap_is_one_clear_line(tmp_path, converted, capsys):
    mdir = tmp_path / "mcap"
    assert main(["convert", "--to", "mcap", str(converted), "--out", str(mdir),
                 "--clips", NO_OBS]) == 0
    f = next(mdir.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[:300])
    capsys.readouterr()
    assert main(["convert", "--from", "mcap", str(mdir), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(f) in err and "truncated" in err


# ---------------------------------------------------------------------------------------------
# Scoring straight from the adapters' sources


def _scores(run_dir):
    tbl = pq.read_table(run_dir / "scores.parquet")
    return tbl.sort_by([("clip_id", "ascending"), ("t0_us", "ascending")])


def test_mcap_scores_equal_parquet_scores(tmp_path):
    from navsim_lite.tools.baselines import write_baseline
    from navsim_lite.tools.synthetic import write_synthetic_dataset

    data = tmp_path / "data"
    write_synthetic_dataset(data, scenarios=("stopped_lead", "cut_in", "curve", "no_labels"),
                            seed=3)
    mdir = tmp_path / "mcap"
    assert main(["convert", "--to", "mcap", str(data), "--out", str(mdir)]) == 0
    preds = tmp_path / "preds.parquet"
    write_baseline(open_dataset(data), "constant_velocity", preds)
    assert main(["score", str(preds), "--data", str(data), "--out", str(tmp_path / "p"),
                 "--quiet"]) == 0
    assert main(["score", str(preds), "--data", str(mdir), "--data-format", "mcap",
                 "--out", str(tmp_path / "m"), "--quiet"]) == 0
    a, b = _scores(tmp_path / "p"), _scores(tmp_path / "m")
    assert a.num_rows > 0 and a.equals(b)
    nc = [v for v in a.column("nc").to_pylist() if v is not None]
    assert 0.0 in nc and 1.0 in nc  # the comparison covers collisions and clean runs
    sa = json.loads((tmp_path / "p" / "summary.json").read_text())
    sb = json.loads((tmp_path / "m" / "summary.json").read_text())
    for key in ("nc", "ep", "ttc", "comfort", "pdms", "n_valid"):
        assert sa.get(key) == sb.get(key), key


def test_pai_scores_end_to_end(pai_root, converted, tmp_path):
    from navsim_lite.tools.baselines import write_baseline

    preds = tmp_path / "preds.parquet"
    write_baseline(open_dataset(pai_root), "expert", preds)
    assert main(["score", str(preds), "--data", str(pai_root), "--out", str(tmp_path / "pai"),
                 "--quiet"]) == 0
    assert main(["score", str(preds), "--data", str(converted), "--out", str(tmp_path / "c"),
                 "--quiet"]) == 0
    a, b = _scores(tmp_path / "pai"), _scores(tmp_path / "c")
    assert a.num_rows > 0 and a.equals(b)
    rows = a.to_pylist()
    no_labels = [r for r in rows if r["clip_id"] == NO_OBS]
    labelled = [r for r in rows if r["clip_id"] != NO_OBS and r["t0_us"] == 0]
    # no obstacle file → NC unavailable, never "empty road"
    assert no_labels and all(r["nc"] is None and r["nc_reason"] for r in no_labels)
    assert labelled and all(r["nc"] is not None for r in labelled)


def test_convert_mixed_mcap_attrs(tmp_path, capsys):
    from data_adapters import mcap
    from tests.adapters.test_adapter_mcap import make_clip

    a, b, c = make_clip("a"), make_clip("b"), make_clip("c")
    b.attrs = {}
    c.attrs = {**c.attrs, "extra": "x"}
    for clip in (a, b, c):
        mcap.write_clip(clip, tmp_path / "logs" / f"{clip.clip_id}.mcap")
    assert main(["convert", str(tmp_path / "logs"), "--out", str(tmp_path / "d")]) == 0
    assert "['extra']" in capsys.readouterr().err
    got = CanonicalDataset(tmp_path / "d").read_clip("b")
    assert got.attrs == {"scenario": None, "n": None}
