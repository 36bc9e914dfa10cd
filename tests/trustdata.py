"""Shared inputs of the trust tests (issue 13's four cases): a small synthetic dataset, the
expert and constant-velocity baselines, and predictions derived from them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from data_adapters.canonical import CanonicalDataset
from data_adapters.predictions import read_predictions, write_predictions
from navsim_lite.baselines import write_baseline
from navsim_lite.synthetic import write_synthetic_dataset

SCENARIOS = ("straight", "curve", "stopped_lead", "cut_in")


def make_inputs(root: Path) -> dict[str, Path]:
    data = root / "data"
    write_synthetic_dataset(data, scenarios=SCENARIOS, duration_s=8.0)
    ds = CanonicalDataset(data)
    paths = {"data": data}
    for name in ("expert", "constant_velocity"):
        paths[name] = root / f"{name}.parquet"
        write_baseline(ds, name, paths[name])
    return paths


def truncated(src: Path, dst: Path, k: int, *, keep_metadata: bool,
              speed_dt_s: float | None = None) -> Path:
    """``src`` with only the first ``k`` speed waypoints (NAVSIM-like short horizon)."""
    t = pq.read_table(src)
    for col in ("speed_x", "speed_y"):
        vals = pa.array([r[:k] for r in t.column(col).to_pylist()], pa.list_(pa.float64()))
        t = t.set_column(t.schema.get_field_index(col), col, vals)
    meta = dict(t.schema.metadata or {}) if keep_metadata else {}
    if speed_dt_s is not None:
        meta[b"navsim_lite.speed_dt_s"] = repr(float(speed_dt_s)).encode()
    pq.write_table(t.replace_schema_metadata(meta), dst)
    return dst


def transformed(src: Path, dst: Path, fn) -> Path:
    """``src`` with ``fn(xy)`` applied to every path and speed waypoint array (…, 2)."""
    p = read_predictions(src)
    write_predictions(dst, p.clip_id, p.t0_us, fn(p.path), fn(p.speed), model=p.model)
    return dst


def swap_xy(a: np.ndarray) -> np.ndarray:
    return a[..., ::-1].copy()


def mirror_y(a: np.ndarray) -> np.ndarray:
    return a * np.array([1.0, -1.0])


def world_offset(a: np.ndarray) -> np.ndarray:
    return a + np.array([400.0, 250.0])
