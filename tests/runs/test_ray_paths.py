"""Ray workers run in another working directory (on a cluster: another node): ``score
--backend ray`` with relative paths gives the same outputs as with absolute ones, and an error
raised in a worker reaches the user as that error, not as "a Ray worker died"."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from data_adapters.canonical import CanonicalDataset
from navsim_lite.cli import main
from navsim_lite.run import worker
from navsim_lite.tools.baselines import write_baseline
from navsim_lite.tools.synthetic import write_synthetic_dataset


@pytest.fixture(scope="module")
def ray_elsewhere(tmp_path_factory):
    """A local Ray whose workers start in an empty folder (``working_dir``), as on a cluster
    node; the test process works in another."""
    ray = pytest.importorskip("ray")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    elsewhere = tmp_path_factory.mktemp("ray_cwd")
    # the workers import this test module (its failing init) by name, as a cluster's workers
    # import an installed package: the checkout's root on their path, whatever the caller's
    repo = str(Path(__file__).resolve().parents[2])
    ray.init(address="local", num_cpus=2, include_dashboard=False,
             _node_ip_address="127.0.0.1", object_store_memory=100 * 1024 ** 2,
             log_to_driver=False, runtime_env={"working_dir": str(elsewhere),
                                               "env_vars": {"PYTHONPATH": repo}})
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("raypaths")
    write_synthetic_dataset(root / "data", scenarios=("straight", "stopped_lead"),
                            duration_s=8.0)
    write_baseline(CanonicalDataset(root / "data"), "expert", root / "expert.parquet")
    obs = root / "obs.parquet"
    assert main(["observations", str(root / "data"), "--out", str(obs)]) == 0
    assert main(["score", str(root / "expert.parquet"), "--data", str(root / "data"),
                 "--out", str(root / "serial"), "--observations", str(obs), "--quiet"]) == 0
    return root


@pytest.mark.integration
def test_relative_paths_reach_ray_workers_as_absolute(env, ray_elsewhere, monkeypatch):
    monkeypatch.chdir(env)
    assert main(["score", "expert.parquet", "--data", "data", "--out", "ray",
                 "--observations", "obs.parquet", "--backend", "ray", "--workers", "2",
                 "--part-size", "2", "--quiet"]) == 0
    assert (env / "ray" / "scores.parquet").read_bytes() == \
        (env / "serial" / "scores.parquet").read_bytes()
    s = json.loads((env / "ray" / "summary.json").read_text())
    assert Path(s["inputs"]["data"]["path"]) == env / "data"


def _failing_init(*args):
    from data_adapters.errors import InputError
    raise InputError("the worker's own message", file="/somewhere/clips.parquet")


@pytest.mark.integration
def test_a_worker_error_reaches_the_user(env, ray_elsewhere, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(worker, "init_worker", _failing_init)
    from navsim_lite.run import pipeline
    monkeypatch.setattr(pipeline, "init_worker", _failing_init)
    rc = main(["score", str(env / "expert.parquet"), "--data", str(env / "data"),
               "--out", str(tmp_path / "out"), "--backend", "ray", "--workers", "1",
               "--quiet"])
    err = capsys.readouterr().err
    assert rc != 0
    assert "/somewhere/clips.parquet: the worker's own message" in err, err
    assert "Traceback" not in err and "ActorDiedError" not in err


def test_reader_options_naming_files_become_absolute_for_ray(tmp_path, monkeypatch):
    from navsim_lite.run.backends import worker_options

    monkeypatch.chdir(tmp_path)
    opts = {"map": "maps/lanelet2_map.osm", "vehicle_info": "v.json", "vehicle": "4,2,3,1",
            "map_origin": "35.0,139.0"}
    got = worker_options("ray", opts)
    assert got == {**opts, "map": str(tmp_path / "maps/lanelet2_map.osm"),
                   "vehicle_info": str(tmp_path / "v.json")}
    assert worker_options("process", opts) == opts
