"""The final outputs of a run: the summary of its rows, the assembled ``scores.parquet`` /
``failures.parquet`` and ``summary.json`` (docs/outputs.md). ``score``, ``merge`` and ``verify``
share these."""

from __future__ import annotations

import hashlib
import json
import time
import weakref
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from metrics.config import PROTOCOL_NAME, ProtocolConfig
from metrics.entries import FIGURES, METRIC_COLUMNS, REASON_COLUMNS, REASON_OF
from metrics.pdms import aggregate
from metrics.variants import matching as matching_variants
from navsim_lite import __version__
from navsim_lite.checks import coverage as cov
from navsim_lite.checks import plausibility
from navsim_lite.errors import RunError
from navsim_lite.protocol.selfdetect import count_removed, removed_by_clip
from navsim_lite.results import SELF_DETECTIONS_COLUMN
from navsim_lite.run.files.assembly import assemble
from navsim_lite.run.files.manifests import Collected
from navsim_lite.run.files.parts import (
    RUN_META,
    file_sha256,
    part_meta,
    read_done_marker,
    read_part_table,
    write_json_atomic,
)

MISSING_REASON = cov.SKIP_REASON  # skip_reason of a listed observation without a prediction
# why a summary figure with valid values is null (docs/outputs.md)
NON_FINITE_REASON = "an infinite value among the valid rows: the mean is not a finite number"


def config_from_dict(d: dict) -> ProtocolConfig:
    """The ProtocolConfig recorded in a summary's ``protocol``."""
    d = dict(d)
    if "ttc_offsets_s" in d:
        d["ttc_offsets_s"] = tuple(d["ttc_offsets_s"])
    try:
        return ProtocolConfig(**d)
    except TypeError as exc:
        raise RunError(f"protocol settings not understood by navsim-lite {__version__}: "
                       f"{exc}") from None


OUTPUT_FILES = ("summary.json", "scores.parquet", "failures.parquet")


def write_summary(out: Path, summary: dict) -> None:
    """Write ``summary.json`` last (its presence marks a finished run). When that fails (disk
    full), the assembled Parquet files go too: no scores.parquet without its summary."""
    try:
        write_json_atomic(out / "summary.json", summary)
    except OSError as exc:
        clear_outputs(out)
        raise RunError(f"could not write {out / 'summary.json'}: {exc.strerror or exc}; the "
                       f"outputs were removed, the parts are kept: free space and rerun") \
            from None


def clear_outputs(out: Path) -> None:
    """Remove a previous run's final outputs (summary first: its presence marks a finished run),
    so a failing rerun cannot leave them looking current. Parts are kept for resuming."""
    for f in OUTPUT_FILES:
        (out / f).unlink(missing_ok=True)


# summary.json ``data_content``: what the run scored, as cheap content digests that two copies
# of the same data share whatever their format (raw logs and their converted copy): per scored
# clip, "clip_id|ego rows|first t_us|last t_us" (clips), "clip_id|obstacle rows|label span"
# (labels), "clip_id|length|width|wheelbase|rear axle to centre" (vehicle) and
# "clip_id|map digest" (map: the map's elements, their ids, kinds and vertices in float64,
# each hashed and summed, so the element order does not matter), each hashed (sha256, first
# 16 bytes) and summed mod 2**128, so the parts' sums add up in any order.
_MOD = 1 << 128


def _h(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:16], "big")


def _vehicle_values(v) -> list[float] | None:
    return None if v is None else [float(v.length), float(v.width), float(v.wheelbase),
                                   float(v.rear_axle_to_bbox_center)]


_MAP_DIGESTS: dict[int, tuple[weakref.ref, str]] = {}  # id(ClipMap) → (the map, its digest)


def _map_digest(m) -> str:
    """An order-free digest of a clip map's elements (``"none"`` without a map), computed once
    per map object while it lives (a city map shared by every part costs ~70 ms)."""
    if m is None:
        return "none"
    hit = _MAP_DIGESTS.get(id(m))
    if hit is not None and hit[0]() is m:
        return hit[1]
    digest, key = _element_digest(m), id(m)
    _MAP_DIGESTS[key] = (weakref.ref(m, lambda _: _MAP_DIGESTS.pop(key, None)), digest)
    return digest


def _element_digest(m) -> str:
    acc = 0
    for a in m.areas:
        acc += _h_bytes(b"area|" + a.element_id.encode() + b"|" + _vertices(a.outer, *a.holes))
    for ln in m.lanes:
        acc += _h_bytes(b"lane|" + ln.element_id.encode() + b"|" + bytes([ln.is_intersection])
                        + _vertices(ln.centerline, ln.left, ln.right))
    return f"{acc % _MOD:032x}"


def _vertices(*rings) -> bytes:
    return b"|".join(np.ascontiguousarray(r, dtype="<f8").tobytes() for r in rings)


def _h_bytes(data: bytes) -> int:
    return int.from_bytes(hashlib.sha256(data).digest()[:16], "big")


def clip_content(clips) -> dict:
    """One part's content sums over the clips it read (as read, before self-detections leave
    them), and its distinct vehicles (at most 5)."""
    acc = {"clips": 0, "labels": 0, "vehicle": 0, "map": 0}
    vehicles = set()
    for c in clips:
        t = c.ego.t_us
        acc["clips"] += _h(f"{c.clip_id}|{len(t)}|{int(t[0]) if len(t) else ''}|"
                           f"{int(t[-1]) if len(t) else ''}")
        acc["labels"] += _h(f"{c.clip_id}|{len(c.obstacles.t_us)}|{c.label_t_min_us}|"
                            f"{c.label_t_max_us}")
        vv = _vehicle_values(c.vehicle)
        acc["vehicle"] += _h(f"{c.clip_id}|{vv}")
        vehicles.add(None if vv is None else tuple(vv))
        acc["map"] += _h(f"{c.clip_id}|{_map_digest(c.map)}")
    return {"n_clips": len(clips), **{k: f"{v % _MOD:032x}" for k, v in acc.items()},
            "vehicles": [list(v) if v else None for v in sorted(vehicles, key=repr)[:5]]}


def merge_content(parts: list[dict | None]) -> dict | None:
    """summary.json ``data_content``: the parts' :func:`clip_content` added up (None when a
    part lacks it)."""
    if not parts or any(p is None for p in parts):
        return None
    out: dict = {"n_clips": sum(p["n_clips"] for p in parts)}
    for k in ("clips", "labels", "vehicle", "map"):
        if all(k in p for p in parts):  # parts of an older version have no "map"
            out[k] = f"{sum(int(p[k], 16) for p in parts) % _MOD:032x}"
    vehicles = {repr(v): v for p in parts for v in p["vehicles"]}
    out["vehicles"] = [vehicles[k] for k in sorted(vehicles)][:5]
    return out


# The summary fields no row recomputes are pinned by a digest in scores.parquet's metadata, and
# the two Parquet files by their sha256 in summary.json (``verify``, docs/outputs.md). Left out:
# what changes with the invocation (command, timings, input paths as typed) and the file hashes.
SUMMARY_META = b"navsim_lite.summary_sha256"
UNPINNED = ("command", "timings_s", "inputs", "outputs_sha256")
OUTPUT_HASHED = ("scores.parquet", "failures.parquet")


def summary_digest(summary: dict) -> str:
    """sha256 of the summary's pinned fields (all but ``UNPINNED``) as canonical JSON."""
    pinned = {k: v for k, v in summary.items() if k not in UNPINNED}
    return hashlib.sha256(json.dumps(pinned, sort_keys=True, allow_nan=False,
                                     separators=(",", ":")).encode()).hexdigest()


_SUMMARY_COLUMNS = ("clip_id", SELF_DETECTIONS_COLUMN, "skip_reason", *METRIC_COLUMNS,
                    *REASON_COLUMNS, "nc_fault_kind", "map_id")


def finalize(run: Collected, out: Path, *, command: list[str] | None,
             timings: dict[str, float]) -> dict:
    """Summary from the parts' rows (checked before anything is written), then the assembled
    ``scores.parquet``/``failures.parquet``; returns the summary (caller writes it last)."""
    first = run.manifests[0]
    config = config_from_dict(first["protocol"])
    if config.hash() != run.run_key["protocol_hash"]:
        raise RunError("protocol settings in the manifest do not match its protocol hash")
    cols = [read_part_table(p.scores_path, columns=list(_SUMMARY_COLUMNS)) for p in run.parts]
    if not cols or sum(c.num_rows for c in cols) == 0:
        raise RunError("zero observations were scored")
    table = pa.concat_tables(cols)
    skip_col = table.column("skip_reason")
    skips = Counter({v["values"]: int(v["counts"]) for v in pc.value_counts(
        skip_col.filter(pc.is_valid(skip_col))).to_pylist()})
    if sum(v for k, v in skips.items() if k != MISSING_REASON) == table.num_rows - \
            skips.get(MISSING_REASON, 0):
        why = ", ".join(f"{r}: {c}" for r, c in sorted(skips.items()))
        raise RunError(f"zero observations could be scored: all {table.num_rows} were "
                       f"skipped ({why})")
    summary = summarize(table, config)
    n_failed_missing = int(pc.sum(pc.equal(table.column("nc_fault_kind"),
                                           cov.FAILED_REASON).cast(pa.int64())).as_py() or 0)
    del table, cols
    n_missing = skips.get(MISSING_REASON, 0)
    obs = first.get("observations")
    expected = expected_rows(first)
    if expected is not None and summary["n_observations"] != expected:
        raise RunError(f"the parts hold {summary['n_observations']} rows but the run has "
                       f"{expected} observations: a part is missing or was edited")
    summary.update({
        "engine": first["engine"],
        "inputs": first["inputs"],
        "observations": None if obs is None else {
            **obs, "n_missing": n_missing,
            "n_not_listed": sum(m.get("n_not_listed", 0) for m in run.manifests)},
        "n_missing": n_missing,
        "command": command,
        "model": first["model"],
        "self_detection_tracks": removed_by_clip(part_meta(p.scores_path) for p in run.parts),
        "coverage": cov.coverage_block(obs.get("n_listed"), n_missing + n_failed_missing,
                                       run.run_key.get("missing")) if obs is not None else
        cov.implied_block([(read_done_marker(p) or {}).get("implied") for p in run.parts],
                          first.get("n_clips"), len({c for p in run.parts for c in p.clip_ids})),
        "data_content": merge_content([(read_done_marker(p) or {}).get("content")
                                       for p in run.parts]),
        # the counts are in each part's done marker (older parts: also in their metadata)
        "plausibility": plausibility.merge_counts(
            [(read_done_marker(p) or {}).get("plausibility")
             or (part_meta(p.scores_path) or {}).get("plausibility") for p in run.parts]),
    })
    out.mkdir(parents=True, exist_ok=True)
    meta = {b"navsim_lite.version": __version__.encode(),
            b"navsim_lite.protocol_hash": summary["protocol_hash"].encode(),
            RUN_META: json.dumps(run.run_key, sort_keys=True).encode(),
            EXPECTED_ROWS_META: str(summary["n_observations"]).encode()}
    t = time.perf_counter()
    meta[SUMMARY_META] = summary_digest(summary).encode()
    assemble(run.parts, out, meta)
    summary["outputs_sha256"] = {f: file_sha256(out / f) for f in OUTPUT_HASHED}
    timings = dict(timings)
    timings["write_s"] = time.perf_counter() - t
    n = summary["n_observations"]
    wall = timings.get("score_s")
    if wall:
        timings["observations_per_s"] = n / wall
    summary["timings_s"] = {k: (round(v, 6) if isinstance(v, float) else v)
                            for k, v in timings.items()}
    return summary


EXPECTED_ROWS_META = b"navsim_lite.n_observations"


def expected_rows(info: dict) -> int | None:
    """Rows a run must have: the listed observations with ``--observations``, else the rows of
    the predictions file (None for outputs written before the count was recorded)."""
    obs = info.get("observations")
    if isinstance(obs, dict) and isinstance(obs.get("n_listed"), int):
        return obs["n_listed"]
    p = (info.get("inputs") or {}).get("preds") if isinstance(info.get("inputs"), dict) else None
    n = p.get("n_rows") if isinstance(p, dict) else None
    return n if isinstance(n, int) else None


def summarize(scores: pa.Table, config: ProtocolConfig) -> dict:
    """Dataset-level figures, valid counts and the unavailable/skip reasons of a scores table.
    Pure function of the rows (in any order): ``verify`` and ``merge`` call it too."""
    cols = {m: _float_col(scores, m) for m in METRIC_COLUMNS}
    figures, counts = aggregate(cols)
    skip_col = scores.column("skip_reason")
    skipped = _value_counts(skip_col.filter(pc.is_valid(skip_col)))
    scored = pc.is_null(skip_col)
    unavailable: dict[str, dict[str, int]] = {}
    for m, rc in REASON_OF.items():
        missing = pc.and_(scored, pa.array(np.isnan(cols[m])))
        unavailable[m] = _value_counts(scores.column(rc).filter(missing))
    summary = {
        "toolkit": {"name": "navsim-lite", "version": __version__},
        "protocol_name": PROTOCOL_NAME,
        "protocol": config.as_dict(),
        "protocol_hash": config.hash(),
        # the named variants the settings hold, only when there are any
        # (docs/protocol.md#13-protocol-variants)
        **({"protocol_variants": names} if (names := matching_variants(config)) else {}),
        "n_observations": scores.num_rows,
        "n_scored": int(pc.sum(scored.cast(pa.int64())).as_py() or 0),
        "n_skipped": int(sum(skipped.values())),
        "skipped": dict(sorted(skipped.items())),
    }
    notes = {}
    keys = [f.key for f in FIGURES]
    for k in keys:
        summary[k] = figures[k]
        if figures[k] is None and counts[k]:  # valid values, but no finite mean
            notes[k] = NON_FINITE_REASON
    if notes:
        summary["figure_reasons"] = notes
    summary["n_valid"] = {k: counts[k] for k in keys}
    summary["unavailable"] = unavailable
    summary["self_detections"] = count_removed(scores)
    summary["map"] = map_block(scores)
    return summary


def map_block(scores: pa.Table) -> dict:
    """``summary.json``'s ``map``: the clips scored with a map and the map ids (sorted)."""
    col = scores.column("map_id")
    with_map = pc.is_valid(col)
    clips = pc.unique(scores.column("clip_id").filter(with_map))
    return {"n_clips": len(clips),
            "map_ids": sorted(pc.unique(col.filter(with_map)).to_pylist())}


def _value_counts(values: pa.ChunkedArray) -> dict[str, int]:
    """{value: count}, sorted by value (nulls counted under "null")."""
    out: dict[str, int] = {}
    for item in pc.value_counts(values).to_pylist():
        key = "null" if item["values"] is None else item["values"]
        out[key] = out.get(key, 0) + int(item["counts"])
    return dict(sorted(out.items()))


def _float_col(t: pa.Table, name: str) -> np.ndarray:
    """A column as float64, null as NaN (``to_numpy`` writes NaN for a float column's nulls:
    no fill_null pass)."""
    col = t.column(name)
    if col.type != pa.float64():
        col = col.cast(pa.float64())
    return np.asarray(col.to_numpy(), dtype=np.float64)
