"""``verify`` recomputes every per-row PDMS and every aggregate and names what differs;
``doctor`` passes on a clean install; loud failures for inputs that would score nothing."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from data_adapters.canonical import CanonicalDataset
from navsim_lite.cli import main
from navsim_lite.tools.baselines import write_baseline
from navsim_lite.tools.synthetic import write_synthetic_dataset
from tests.fixtures.map_data import OSM_NODES, write_small_osm

SCENARIOS = ("straight", "stopped_lead", "no_labels", "no_vehicle")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("verify")
    data = root / "data"
    write_synthetic_dataset(data, scenarios=SCENARIOS, duration_s=8.0)
    preds = root / "cv.parquet"
    write_baseline(CanonicalDataset(data), "constant_velocity", preds)
    out = root / "out"
    assert main(["score", str(preds), "--data", str(data), "--out", str(out), "--quiet",
                 "--backend", "serial"]) == 0
    return {"root": root, "data": data, "preds": preds, "out": out}


def _copy(env, tmp_path) -> Path:
    d = tmp_path / "run"
    shutil.copytree(env["out"], d)
    return d


def _set_cell(path: Path, row: int, col: str, value) -> None:
    t = pq.read_table(path)
    vals = t.column(col).to_pylist()
    vals[row] = value
    i = t.schema.get_field_index(col)
    t = t.set_column(i, t.schema.field(i), pa.array(vals, t.schema.field(i).type))
    pq.write_table(t, path)


def _verify(d, capsys, *extra) -> tuple[int, str]:
    rc = main(["verify", str(d), *extra])
    cap = capsys.readouterr()
    return rc, cap.out + cap.err


def test_verify_passes_on_a_clean_run(env, capsys):
    rc, text = _verify(env["out"], capsys, "--inputs")
    assert rc == 0, text
    assert "all match" in text


def test_verify_catches_a_tampered_pdms(env, tmp_path, capsys):
    d = _copy(env, tmp_path)
    rows = pq.read_table(d / "scores.parquet").to_pylist()
    i = next(k for k, r in enumerate(rows) if r["pdms"] is not None and r["pdms"] < 0.9)
    _set_cell(d / "scores.parquet", i, "pdms", 1.0)  # a stale derived score
    rc, text = _verify(d, capsys)
    assert rc == 1
    assert f"row {i} (clip_id='{rows[i]['clip_id']}', t0_us={rows[i]['t0_us']})" in text
    assert "field pdms is 1.0" in text
    assert "summary.json: field pdms" in text  # and the mean no longer matches the rows


def test_verify_catches_a_tampered_component(env, tmp_path, capsys):
    d = _copy(env, tmp_path)
    rows = pq.read_table(d / "scores.parquet").to_pylist()
    i = next(k for k, r in enumerate(rows) if r["nc"] == 0.0)
    _set_cell(d / "scores.parquet", i, "nc", 1.0)
    rc, text = _verify(d, capsys)
    assert rc == 1
    assert f"row {i} " in text and "field pdms is 0.0" in text
    assert "failures.parquet" in text  # the failure row no longer matches


def test_verify_catches_a_tampered_summary(env, tmp_path, capsys):
    d = _copy(env, tmp_path)
    s = json.loads((d / "summary.json").read_text())
    s["ep"] += 1e-9
    s["n_valid"]["nc"] += 1
    (d / "summary.json").write_text(json.dumps(s))
    rc, text = _verify(d, capsys)
    assert rc == 1
    assert "summary.json: field ep is" in text and "summary.json: field n_valid" in text


def test_verify_catches_changed_inputs(env, tmp_path, capsys):
    d = _copy(env, tmp_path)
    s = json.loads((d / "summary.json").read_text())
    s["inputs"]["preds"]["sha256"] = "0" * 64
    (d / "summary.json").write_text(json.dumps(s))
    # the rows were scored with another predictions hash (the run key in their metadata)
    rc, text = _verify(d, capsys)
    assert rc == 1 and "field inputs.preds.sha256" in text
    rc, text = _verify(d, capsys, "--inputs")
    assert rc == 1 and "changed since the run" in text


# --------------------------------------------------------------------------------------------
# loud failures


def test_preds_covering_none_of_the_data(env, tmp_path, capsys):
    t = pq.read_table(env["preds"])
    cids = [f"other_{c}" for c in t.column("clip_id").to_pylist()]
    t = t.set_column(t.schema.get_field_index("clip_id"), "clip_id", pa.array(cids))
    p = tmp_path / "elsewhere.parquet"
    pq.write_table(t, p)
    rc = main(["score", str(p), "--data", str(env["data"]), "--out", str(tmp_path / "o"),
               "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert str(p) in err and "covers none" in err


def _obs_list(env, tmp_path, drop_every: int) -> tuple[Path, Path, int]:
    """An observation list = the prediction keys; a preds file missing every k-th one."""
    t = pq.read_table(env["preds"])
    keys = pa.table({"clip_id": t.column("clip_id"), "t0_us": t.column("t0_us")})
    obs = tmp_path / "obs.parquet"
    pq.write_table(keys, obs)
    keep = [i for i in range(t.num_rows) if i % drop_every]
    p = tmp_path / "partial.parquet"
    pq.write_table(t.take(keep), p)
    return obs, p, t.num_rows - len(keep)


def test_missing_predictions_are_counted_never_dropped(env, tmp_path, capsys):
    obs, p, n_missing = _obs_list(env, tmp_path, drop_every=5)
    out = tmp_path / "o"
    # an error by default (docs/protocol.md#9-coverage); --missing skip keeps them as rows
    rc = main(["score", str(p), "--data", str(env["data"]), "--out", str(out),
               "--observations", str(obs), "--backend", "serial"])
    assert rc == 2 and "--missing fail" in capsys.readouterr().err
    rc = main(["score", str(p), "--data", str(env["data"]), "--out", str(out),
               "--observations", str(obs), "--backend", "serial", "--missing", "skip"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert f"{n_missing} of" in cap.err and "no prediction" in cap.err
    s = json.loads((out / "summary.json").read_text())
    assert s["n_missing"] == n_missing == s["observations"]["n_missing"]
    assert s["n_observations"] == pq.read_metadata(obs).num_rows
    assert s["skipped"]["no prediction"] == n_missing
    assert s["observations"]["path"] == str(obs)
    assert "no prediction" in cap.out  # in the run header on the terminal
    rows = pq.read_table(out / "scores.parquet").to_pylist()
    assert sum(r["skip_reason"] == "no prediction" for r in rows) == n_missing
    assert main(["verify", str(out)]) == 0


def test_observation_list_no_overlap(env, tmp_path, capsys):
    t = pq.read_table(env["preds"])
    obs = tmp_path / "obs.parquet"
    pq.write_table(pa.table({"clip_id": t.column("clip_id"),
                             "t0_us": pa.array([v + 1 for v in t.column("t0_us").to_pylist()])}),
                   obs)
    rc = main(["score", str(env["preds"]), "--data", str(env["data"]), "--out",
               str(tmp_path / "o"), "--observations", str(obs), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and str(env["preds"]) in err and str(obs) in err and "none" in err


# --------------------------------------------------------------------------------------------
# doctor


def test_doctor_passes_on_a_clean_install(capsys):
    rc = main(["doctor"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "FAIL" not in out and "doctor passed" in out
    assert out.count("[ok  ]") >= 8


def test_doctor_on_user_data_and_preds(env, capsys):
    rc = main(["doctor", "--skip-self-test", "--data", str(env["data"]), "--preds",
               str(env["preds"]), "--workers", "1"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "expert PDMS near the ceiling" in out
    assert "no vehicle metadata (" in out  # skip reasons listed by count
    assert "no obstacle labels" in out  # label coverage
    assert "predictions cover 4 of 4 clip(s)" in out


def test_doctor_flags_predictions_covering_nothing(env, tmp_path, capsys):
    t = pq.read_table(env["preds"])
    t = t.set_column(t.schema.get_field_index("clip_id"), "clip_id",
                     pa.array(["x" + c for c in t.column("clip_id").to_pylist()]))
    p = tmp_path / "elsewhere.parquet"
    pq.write_table(t, p)
    rc = main(["doctor", "--skip-self-test", "--data", str(env["data"]), "--preds", str(p),
               "--workers", "1"])
    out = capsys.readouterr().out
    assert rc == 1 and "cover none" in out


def test_observation_list_from_another_dataset(env, tmp_path, capsys):
    obs = tmp_path / "obs.parquet"
    pq.write_table(pa.table({"clip_id": ["ghost_000"], "t0_us": pa.array([0], pa.int64())}), obs)
    rc = main(["score", str(env["preds"]), "--data", str(env["data"]), "--out",
               str(tmp_path / "o"), "--observations", str(obs), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and str(obs) in err and "ghost_000" in err


def test_verify_reopens_the_data_with_the_runs_reader_options(tmp_path, capsys):
    # the run records -o map=...; verify --inputs must reopen the data with it, else the
    # fingerprint (which covers the map) would read as "changed" on an untouched dataset
    write_synthetic_dataset(tmp_path / "data", scenarios=("straight",), duration_s=8.0)
    ds = CanonicalDataset(tmp_path / "data")
    ego = next(ds.iter_clips()).ego  # the small map, moved under the first pose
    x0, y0 = float(ego.x[0]), float(ego.y[0])
    nodes = {k: (x + x0, y + y0) for k, (x, y) in OSM_NODES.items()}
    osm = write_small_osm(tmp_path / "lanelet2_map.osm", nodes=nodes)
    preds = tmp_path / "cv.parquet"
    write_baseline(ds, "constant_velocity", preds)
    out = tmp_path / "run"
    assert main(["score", str(preds), "--data", str(tmp_path / "data"), "--out", str(out),
                 "--quiet", "--backend", "serial", "-o", f"map={osm}"]) == 0
    data = json.loads((out / "summary.json").read_text())["inputs"]["data"]
    assert data["format"] == "auto" and data["options"] == {"map": str(osm)}
    capsys.readouterr()
    assert main(["verify", str(out), "--inputs"]) == 0, capsys.readouterr().err
    write_small_osm(osm, nodes={**nodes, 1: (x0 + 0.5, y0 + 1.75)})  # the map itself changed
    rc, text = _verify(out, capsys, "--inputs")
    assert rc == 1 and "changed since the run" in text
