"""Fixture writer for the report tests: result directories that follow docs/outputs.md exactly.

The scorer is built elsewhere; these helpers write ``scores.parquet``, ``failures.parquet`` and
``summary.json`` with every documented column and type, so the reports code is tested against
the contract rather than against one implementation.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

F = pa.float64()
S = pa.string()
I = pa.int64()  # noqa: E741
LF = pa.list_(pa.float64())
LS = pa.list_(pa.string())

SCORES_SCHEMA = pa.schema([
    ("clip_id", S), ("t0_us", I), ("model", S), ("skip_reason", S),
    ("nc", F), ("ttc", F), ("ep", F), ("comfort", F), ("pdms", F),
    ("nc_reason", S), ("ttc_reason", S), ("ep_reason", S), ("comfort_reason", S),
    ("pdms_reason", S),
    ("ade_speed", F), ("fde_speed", F), ("ade_path", F), ("fde_path", F),
    ("speed_de_reason", S), ("path_de_reason", S),
    ("nc_contact_step", I), ("nc_contact_time_s", F), ("nc_contact_track", S),
    ("nc_contact_class", S), ("nc_contact_at_fault", pa.bool_()),
    ("nc_fault_step", I), ("nc_fault_time_s", F), ("nc_fault_track", S), ("nc_fault_class", S),
    ("nc_fault_kind", S), ("n_excluded_t0", I),
    ("ttc_step", I), ("ttc_time_s", F), ("ttc_dt_s", F), ("ttc_track", S), ("ttc_class", S),
    ("comfort_a_long_min", F), ("comfort_a_long_max", F), ("comfort_a_lat_max_abs", F),
    ("comfort_yaw_rate_max_abs", F), ("comfort_failed", S),
    ("ep_progress_m", F), ("ep_reference_length_m", F), ("speed_t0", F),
])

FAILURES_SCHEMA = pa.schema([
    ("clip_id", S), ("t0_us", I), ("model", S),
    ("nc", F), ("ttc", F), ("comfort", F), ("ep", F), ("pdms", F),
    ("ego_length", F), ("ego_width", F), ("ego_rear_axle_to_center", F),
    ("rollout_x", LF), ("rollout_y", LF), ("rollout_yaw", LF),
    ("rollout_cg_x", LF), ("rollout_cg_y", LF), ("rollout_speed", LF),
    ("pred_path_x", LF), ("pred_path_y", LF), ("pred_speed_x", LF), ("pred_speed_y", LF),
    ("expert_x", LF), ("expert_y", LF),
    ("snapshot_time_s", F), ("snapshot_ego_x", F), ("snapshot_ego_y", F),
    ("snapshot_ego_yaw", F),
    ("box_track", LS), ("box_class", LS), ("box_x", LF), ("box_y", LF), ("box_yaw", LF),
    ("box_length", LF), ("box_width", LF),
    ("highlight_track", S), ("explanation", S),
])

METRIC_COLS = ("nc", "ttc", "ep", "comfort", "pdms", "ade_speed", "fde_speed", "ade_path",
               "fde_path")
LLF = pa.list_(LF)
# the map terms' columns (docs/outputs.md): a run with a map carries them
MAP_SCORE_FIELDS = [("dac", F), ("ddc", F), ("pdms_map", F), ("dac_reason", S), ("ddc_reason", S),
                    ("pdms_map_reason", S), ("dac_outside_step", I), ("dac_outside_time_s", F),
                    ("dac_outside_corner", S), ("map_id", S), ("ddc_against_m", F),
                    ("ddc_first_against_step", I)]
MAP_FAILURE_FIELDS = [("map_areas_x", LLF), ("map_areas_y", LLF), ("map_lanes_x", LLF),
                      ("map_lanes_y", LLF)]
MAP_SCORES_SCHEMA = pa.schema(list(SCORES_SCHEMA) + MAP_SCORE_FIELDS)
MAP_FAILURES_SCHEMA = pa.schema(list(FAILURES_SCHEMA) + MAP_FAILURE_FIELDS)


def pdms_of(nc, ep, ttc, comfort):
    """docs/protocol.md#6-aggregation: NC gate times the renormalised weighted mean of the available components."""
    parts = [(w, v) for w, v in ((5, ep), (5, ttc), (2, comfort)) if v is not None]
    if not parts:
        return None
    m = sum(w * v for w, v in parts) / sum(w for w, _ in parts)
    return m if nc is None else nc * m


def score_row(clip_id: str, t0_us: int, model: str = "m", **kw) -> dict:
    """One scores.parquet row; unset columns are null. ``pdms`` is derived unless given."""
    row = {f.name: None for f in SCORES_SCHEMA}
    row.update(clip_id=clip_id, t0_us=int(t0_us), model=model)
    row.update(kw)
    if "pdms" not in kw and row["skip_reason"] is None:
        row["pdms"] = pdms_of(row["nc"], row["ep"], row["ttc"], row["comfort"])
    for c in ("nc", "ttc", "ep", "comfort", "pdms"):
        if row[c] is None and row[f"{c}_reason"] is None:
            row[f"{c}_reason"] = row["skip_reason"] or "unavailable"
    if row["nc"] is not None and row["comfort_failed"] is None and row["comfort"] == 1.0:
        row["comfort_failed"] = ""
    return row


def with_map(row: dict, dac=None, ddc=None, map_id: str | None = "city", **facts) -> dict:
    """``row`` with the map-term columns: ``pdms_map`` = PDMS·DAC·DDC (an unavailable multiplier
    dropped; null without a map, i.e. ``map_id`` None)."""
    out = {**row, **{name: None for name, _ in MAP_SCORE_FIELDS}, **facts}
    out.update(dac=dac, ddc=ddc, map_id=map_id)
    if map_id is None:
        out.update(dac_reason="no map", ddc_reason="no map", pdms_map_reason="no map")
    elif row["pdms"] is not None:
        out["pdms_map"] = row["pdms"] * (1.0 if dac is None else dac) * (1.0 if ddc is None
                                                                          else ddc)
    return out


def failure_row(score: dict, *, speed: float = 8.0, obstacle=None, explanation: str | None = None,
                snapshot_time_s: float = 1.5) -> dict:
    """A failures.parquet row consistent with ``score``: a straight rollout at ``speed`` with an
    obstacle box ``(track, class, x, y, yaw, length, width)`` in the ego frame."""
    ns, dt, ra = 30, 0.1, 1.4
    t = np.arange(1, ns + 1) * dt
    x = speed * t
    zeros = np.zeros(ns)
    track, cls, bx, by, byaw, bl, bw = obstacle or ("trk7", "car", 14.0, 0.3, 0.1, 4.6, 1.9)
    k = int(round(snapshot_time_s / dt)) - 1
    row = {
        "clip_id": score["clip_id"], "t0_us": score["t0_us"], "model": score["model"],
        "nc": score["nc"], "ttc": score["ttc"], "comfort": score["comfort"], "ep": score["ep"],
        "pdms": score["pdms"],
        "ego_length": 4.8, "ego_width": 1.9, "ego_rear_axle_to_center": ra,
        "rollout_x": x.tolist(), "rollout_y": zeros.tolist(), "rollout_yaw": zeros.tolist(),
        "rollout_cg_x": (x + ra).tolist(), "rollout_cg_y": zeros.tolist(),
        "rollout_speed": [speed] * ns,
        "pred_path_x": [float(i) for i in range(1, 31)], "pred_path_y": [0.01 * i for i in
                                                                        range(1, 31)],
        "pred_speed_x": x.tolist(), "pred_speed_y": zeros.tolist(),
        "expert_x": np.linspace(0.0, speed * 3.0 * 0.8, 31).tolist(),
        "expert_y": np.linspace(0.0, 0.5, 31).tolist(),
        "snapshot_time_s": snapshot_time_s,
        "snapshot_ego_x": float(x[max(k, 0)] + ra), "snapshot_ego_y": 0.0,
        "snapshot_ego_yaw": 0.0,
        "box_track": [track, "trk9"], "box_class": [cls, "pedestrian"],
        "box_x": [bx, 6.0], "box_y": [by, 6.0], "box_yaw": [byaw, 0.0],
        "box_length": [bl, 0.8], "box_width": [bw, 0.8],
        "highlight_track": track,
        "explanation": explanation or (
            f"NC = 0: at-fault contact with {cls} {track} ahead at +{snapshot_time_s:.1f} s"),
    }
    return row


def summarise(rows: list[dict], model: str) -> dict:
    """summary.json figures computed from the rows with the docs/protocol.md#6-aggregation rules."""
    out: dict = {
        "toolkit": {"name": "navsim-lite", "version": "0.1.0"},
        "protocol": {"horizon_s": 3.0, "n_path": 30, "path_spacing_m": 1.0},
        "protocol_hash": "0" * 64,
        "inputs": {"preds": {"path": "preds.parquet", "sha256": "0" * 64},
                   "data": {"path": "data", "fingerprint": "0" * 64}},
        "command": ["navsim-lite", "score"], "model": model,
        "n_observations": len(rows),
        "n_scored": sum(r["skip_reason"] is None for r in rows),
        "n_skipped": sum(r["skip_reason"] is not None for r in rows),
        "skipped": {}, "n_valid": {}, "unavailable": {}, "timings_s": {},
    }
    for r in rows:
        if r["skip_reason"] is not None:
            out["skipped"][r["skip_reason"]] = out["skipped"].get(r["skip_reason"], 0) + 1
    for c in METRIC_COLS:
        vals = [r[c] for r in rows if r[c] is not None]
        mean = sum(vals) / len(vals) if vals else None
        out["n_valid"][c] = len(vals)
        if c in ("nc", "ttc", "ep", "comfort", "pdms"):
            out[c] = None if mean is None else 100.0 * mean
        else:
            out[c] = mean
    for c in ("nc", "ttc"):
        out[f"{c}_v"] = None if out[c] is None else 100.0 - out[c]
        out["n_valid"][f"{c}_v"] = out["n_valid"][c]
    if rows and "dac" in rows[0]:
        for c in ("dac", "ddc", "pdms_map"):
            vals = [r[c] for r in rows if r[c] is not None]
            out[c] = 100.0 * sum(vals) / len(vals) if vals else None
            out["n_valid"][c] = len(vals)
        ids = sorted({r["map_id"] for r in rows if r["map_id"] is not None})
        out["map"] = {"n_clips": len({r["clip_id"] for r in rows if r["map_id"] is not None}),
                      "map_ids": ids}
    return out


def write_run(d: str | Path, rows: list[dict], failures: list[dict] | None = None,
              model: str | None = None, summary: dict | None = None) -> Path:
    """Write a result directory (scores.parquet, failures.parquet, summary.json)."""
    d = Path(d)
    d.mkdir(parents=True, exist_ok=True)
    model = model or (rows[0]["model"] if rows else "m")
    mapped = bool(rows) and "dac" in rows[0]
    pq.write_table(pa.Table.from_pylist(rows, schema=MAP_SCORES_SCHEMA if mapped
                                        else SCORES_SCHEMA), d / "scores.parquet")
    pq.write_table(pa.Table.from_pylist(failures or [], schema=MAP_FAILURES_SCHEMA if mapped
                                        else FAILURES_SCHEMA), d / "failures.parquet")
    (d / "summary.json").write_text(json.dumps(summary or summarise(rows, model), indent=1))
    return d


def synthetic_rows(model: str, n_clips: int = 6, per_clip: int = 5, seed: int = 0,
                   nc_fail: float = 0.1, ade_shift: float = 0.0,
                   scenarios=("cut_in", "stopped_lead", "free")) -> list[dict]:
    """Plausible rows for rendering tests (random but seeded)."""
    rng = np.random.default_rng(seed)
    rows = []
    for c in range(n_clips):
        for k in range(per_clip):
            nc = 0.0 if rng.random() < nc_fail else 1.0
            ttc = 0.0 if nc == 0.0 or rng.random() < 0.1 else 1.0
            comfort = 0.0 if rng.random() < 0.05 else 1.0
            ep = float(np.clip(rng.normal(0.9, 0.08), 0, 1))
            extra = {}
            if nc == 0.0:
                extra = dict(nc_fault_step=12, nc_fault_time_s=1.2, nc_fault_track="trk7",
                             nc_fault_class="car", nc_fault_kind="ahead", nc_contact_step=12,
                             nc_contact_time_s=1.2, nc_contact_track="trk7",
                             nc_contact_class="car", nc_contact_at_fault=True)
            rows.append(score_row(
                f"clip{c:02d}", 1_000_000 + 500_000 * k, model, nc=nc, ttc=ttc,
                comfort=comfort, ep=ep, n_excluded_t0=0,
                ade_speed=float(abs(rng.normal(0.5, 0.2)) + ade_shift),
                fde_speed=float(abs(rng.normal(1.4, 0.4)) + ade_shift),
                ade_path=float(abs(rng.normal(0.2, 0.05))),
                fde_path=float(abs(rng.normal(0.4, 0.1))),
                speed_t0=float(rng.uniform(0, 20)), ep_progress_m=20 * ep,
                ep_reference_length_m=20.0,
                comfort_a_long_min=-1.0, comfort_a_long_max=1.0, comfort_a_lat_max_abs=0.5,
                comfort_yaw_rate_max_abs=0.1, comfort_failed="" if comfort else "a_lat",
                **extra))
    return rows


def test_fixture_follows_contract(tmp_path):
    rows = synthetic_rows("a")
    d = write_run(tmp_path / "a", rows, [failure_row(rows[0])])
    tbl = pq.read_table(d / "scores.parquet")
    assert tbl.schema.equals(SCORES_SCHEMA)
    assert pq.read_table(d / "failures.parquet").num_rows == 1
    s = json.loads((d / "summary.json").read_text())
    assert s["n_observations"] == len(rows) and s["n_valid"]["nc"] == len(rows)
