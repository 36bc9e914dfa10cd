"""Shared helpers for the reliability regression suite (tests/test_reliability_*.py): a small
synthetic dataset with a constant-velocity baseline (it collides, so NC is sensitive to lost
boxes), table rewriting helpers and a CLI runner that captures the one-line error."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from data_adapters.canonical import CanonicalDataset
from navsim_lite.baselines import write_baseline
from navsim_lite.cli import main
from navsim_lite.synthetic import write_synthetic_dataset

SCENARIOS = ("straight", "stopped_lead", "braking_lead", "cut_in", "crossing_pedestrian",
             "parked_cars", "no_labels", "no_vehicle")


def make_env(root: Path, repeats: int = 2, scenarios=SCENARIOS) -> dict:
    data = root / "data"
    write_synthetic_dataset(data, scenarios=scenarios, repeats=repeats, duration_s=6.0)
    preds = root / "cv.parquet"
    write_baseline(CanonicalDataset(data), "constant_velocity", preds)
    return {"root": root, "data": data, "preds": preds}


def run_cli(capsys, *argv: str) -> tuple[int, str]:
    """(exit code, stderr) of ``navsim-lite ARGV``."""
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def score(capsys, preds, data, out, *extra: str) -> tuple[int, str]:
    return run_cli(capsys, "score", preds, "--data", data, "--out", out, "--quiet",
                   "--backend", "serial", *extra)


def split_table(data: Path, name: str, groups: list[list[str]], names: list[str]) -> list[Path]:
    """Replace ``data/<name>.parquet`` by a folder ``data/<name>/`` whose files ``names`` hold
    the rows of the clip groups ``groups`` (in the given order of rows)."""
    src = data / f"{name}.parquet"
    t = pq.read_table(src)
    src.unlink()
    folder = data / name
    folder.mkdir()
    out = []
    ids = t.column("clip_id")
    for g, fname in zip(groups, names):
        part = t.filter(pa.compute.is_in(ids, value_set=pa.array(g)))
        pq.write_table(part, folder / fname)
        out.append(folder / fname)
    return out


def clip_ids(data: Path) -> list[str]:
    return list(CanonicalDataset(data).clip_ids)


def rows(out: Path) -> list[dict]:
    """scores.parquet rows without the file's metadata (run keys differ between datasets)."""
    return pq.read_table(out / "scores.parquet").to_pylist()


def summary(out: Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    for k in ("timings_s", "command", "inputs"):
        s.pop(k, None)
    return s
