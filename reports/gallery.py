"""The failure gallery: pick the worst observations of a run and explain each in words.

Order (worst first): PDMS ascending (PDMS+map where the observation has it), then NC ascending,
then TTC ascending (nulls after every number), then clip_id and t0_us, so the choice is
deterministic. Each item joins its failures.parquet row (the picture) with its scores.parquet
row (the diagnostics) and turns them into sentences: which metric failed, against which track,
when, and by how much.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from reports.bev import snapshot_geometry
from reports.loading import Run

# docs/protocol.md#5-metrics-per-observation comfort bounds (defaults), used to say by how much a channel was exceeded.
A_LONG_MIN, A_LONG_MAX, A_LAT_MAX, YAW_RATE_MAX = -4.05, 2.40, 4.89, 0.95

SCORE_DETAIL = ("nc_contact_step", "nc_contact_time_s", "nc_contact_track", "nc_contact_class",
                "nc_contact_at_fault", "nc_fault_step", "nc_fault_time_s", "nc_fault_track",
                "nc_fault_class", "nc_fault_kind", "ttc_step", "ttc_time_s", "ttc_dt_s",
                "ttc_track", "ttc_class", "comfort_a_long_min", "comfort_a_long_max",
                "comfort_a_lat_max_abs", "comfort_yaw_rate_max_abs", "comfort_failed",
                "ep_progress_m", "ep_reference_length_m", "speed_t0", "n_excluded_t0")
# the map terms' values and facts (docs/protocol.md, map terms), joined into the failure row
MAP_DETAIL = ("dac", "ddc", "pdms_map", "dac_outside_step", "dac_outside_time_s",
              "dac_outside_corner", "ddc_against_m", "ddc_first_against_step")


@dataclass
class GalleryItem:
    run: str
    rank: int
    failure: dict[str, Any]
    score: dict[str, Any]
    headline: str  # the scorer's one-sentence explanation (failures.parquet)
    lines: list[str]  # one sentence per failed metric, with track, time and amount


def _key(v) -> float:
    return math.inf if v is None or not math.isfinite(float(v)) else float(v)


def worst_order(failures: list[dict[str, Any]]) -> list[int]:
    """Indices of failure rows, worst first (pdms_map where not null, else pdms; then nc, ttc;
    ascending, nulls last)."""
    def score(f):
        return f.get("pdms") if f.get("pdms_map") is None else f["pdms_map"]

    return sorted(range(len(failures)), key=lambda i: (
        _key(score(failures[i])), _key(failures[i].get("nc")), _key(failures[i].get("ttc")),
        str(failures[i].get("clip_id")), int(failures[i].get("t0_us") or 0)))


def _score_rows(run: Run, keys: list[tuple[str, int]]) -> list[dict[str, Any]]:
    want = {k: None for k in keys}
    cid, t0 = run.column("clip_id"), run.column("t0_us")
    for i, k in enumerate(zip(cid.tolist(), t0.tolist())):
        if k in want and want[k] is None:
            want[k] = i
    cols = [c for c in ("nc", "ttc", "ep", "comfort", "pdms", *SCORE_DETAIL, *MAP_DETAIL)
            if run.has_column(c)]
    out = []
    for k in keys:
        i = want[k]
        if i is None:
            out.append({})
            continue
        row = {}
        for c in cols:
            v = run.column(c)[i]
            if isinstance(v, float | np.floating) and not math.isfinite(float(v)):
                v = None
            v = v.item() if isinstance(v, np.generic) else v
            if v is not None and (c.endswith("_step") or c == "n_excluded_t0"):
                v = int(v)
            row[c] = v
        out.append(row)
    return out


def worst_failures(run: Run, k: int = 12) -> list[GalleryItem]:
    """The ``k`` worst observations of ``run`` that have a failures.parquet row."""
    tbl = run.failures
    if tbl.num_rows == 0 or k <= 0:
        return []
    light = tbl.select([c for c in ("clip_id", "t0_us", "pdms", "nc", "ttc")]).to_pylist()
    if run.has_map:
        pm = dict(zip(zip(run.column("clip_id").tolist(), run.column("t0_us").tolist()),
                      run.column("pdms_map")))
        for r in light:
            v = pm.get((r["clip_id"], int(r["t0_us"])))
            r["pdms_map"] = None if v is None or not math.isfinite(v) else float(v)
    order = worst_order(light)[:k]
    rows = tbl.take(order).to_pylist()
    scores = _score_rows(run, [(r["clip_id"], int(r["t0_us"])) for r in rows])
    for r, s in zip(rows, scores):  # the map facts beside the picture's geometry
        for c in MAP_DETAIL:
            if r.get(c) is None and s.get(c) is not None:
                r[c] = s[c]
    bounds = comfort_bounds(run.summary.get("protocol") or {})
    return [GalleryItem(run.name, i + 1, r, s, str(r.get("explanation") or "").strip(),
                        explain(r, s, bounds))
            for i, (r, s) in enumerate(zip(rows, scores))]


def comfort_bounds(protocol: dict[str, Any]) -> tuple[float, float, float, float]:
    """(a_long_min, a_long_max, a_lat_max, yaw_rate_max) from summary.json, the protocol defaults else."""
    def g(k, d):
        v = protocol.get(k)
        return d if v is None else float(v)
    return (g("comfort_a_long_min", A_LONG_MIN), g("comfort_a_long_max", A_LONG_MAX),
            g("comfort_a_lat_max", A_LAT_MAX), g("comfort_yaw_rate_max", YAW_RATE_MAX))


def _num(v, fmt: str = ".2f") -> str:
    return "n/a" if v is None else format(float(v), fmt)


def explain(f: dict[str, Any], s: dict[str, Any],
            bounds: tuple[float, float, float, float] = (A_LONG_MIN, A_LONG_MAX, A_LAT_MAX,
                                                         YAW_RATE_MAX)) -> list[str]:
    """One sentence per failed metric (which metric, which track, when, by how much), then EP
    and the initial speed; scores on the report's 0–100 scale. The scorer's own sentence is
    kept separately (the headline)."""
    a_long_min, a_long_max, a_lat_max, yaw_max = bounds
    lines: list[str] = []
    nc, ttc, comfort = f.get("nc"), f.get("ttc"), f.get("comfort")
    geo = snapshot_geometry(f)
    if nc == 0.0:
        track = s.get("nc_fault_track") or f.get("highlight_track")
        cls = s.get("nc_fault_class") or geo.get("class") or "object"
        when = s.get("nc_fault_time_s")
        step = s.get("nc_fault_step")
        kind = s.get("nc_fault_kind")
        why = {"ahead": "it is ahead of the ego", "stopped": "it is stopped",
               "ahead+stopped": "it is ahead of the ego and stopped"}.get(kind, "at fault")
        txt = (f"NC = 0: at-fault contact with {cls} {track} at +{_num(when, '.1f')} s"
               + (f" (step {step})" if step is not None else "") + f", at fault because {why}")
        if geo.get("area") and track == f.get("highlight_track"):
            txt += f"; the boxes overlap by {geo['area']:.2f} m² at the snapshot"
        lines.append(txt + ". PDMS is gated to 0.")
    elif nc == 1.0 and s.get("nc_contact_track") is not None:
        lines.append(f"NC = 100 although the ego touched {s.get('nc_contact_class') or 'object'} "
                     f"{s['nc_contact_track']} at +{_num(s.get('nc_contact_time_s'), '.1f')} s: "
                     "that contact was not at fault (moving, lateral or rear).")
    if ttc == 0.0:
        lines.append(
            f"TTC = 0: at +{_num(s.get('ttc_time_s'), '.1f')} s (step {s.get('ttc_step')}) the ego "
            f"box projected {_num(s.get('ttc_dt_s'), '.1f')} s ahead at constant velocity overlaps "
            f"{s.get('ttc_class') or 'object'} {s.get('ttc_track')}, which is ahead of the ego.")
    if comfort == 0.0:
        parts = []
        failed = [c for c in (s.get("comfort_failed") or "").split(",") if c]
        if "a_long_lower" in failed and s.get("comfort_a_long_min") is not None:
            v = s["comfort_a_long_min"]
            parts.append(f"braking {v:.2f} m/s² below {a_long_min} (by {a_long_min - v:.2f})")
        if "a_long_upper" in failed and s.get("comfort_a_long_max") is not None:
            v = s["comfort_a_long_max"]
            parts.append(f"acceleration {v:.2f} m/s² above {a_long_max} (by {v - a_long_max:.2f})")
        if "a_lat" in failed and s.get("comfort_a_lat_max_abs") is not None:
            v = s["comfort_a_lat_max_abs"]
            parts.append(f"|lateral acceleration| {v:.2f} m/s² above {a_lat_max} "
                         f"(by {v - a_lat_max:.2f})")
        if "yaw_rate" in failed and s.get("comfort_yaw_rate_max_abs") is not None:
            v = s["comfort_yaw_rate_max_abs"]
            parts.append(f"|yaw rate| {v:.2f} rad/s above {yaw_max} "
                         f"(by {v - yaw_max:.2f})")
        if not parts and failed:
            parts = [", ".join(failed)]
        lines.append("Comfort = 0: " + ("; ".join(parts) if parts else "a comfort bound was "
                                        "exceeded on more than one sample") + ".")
    lines += map_lines(f)
    ep = f.get("ep")
    if ep is not None:
        prog, ref = s.get("ep_progress_m"), s.get("ep_reference_length_m")
        extra = f" ({prog:.1f} m of the expert's {ref:.1f} m)" if prog is not None and \
            ref is not None else ""
        lines.append(f"EP = {100.0 * ep:.2f}{extra}.")
    if s.get("speed_t0") is not None:
        lines.append(f"Recorded speed at t0: {s['speed_t0']:.1f} m/s.")
    return lines


def _corner(c) -> str:
    return str(c).replace("_", " ") if c else "a"


def map_failure(f: dict[str, Any]) -> str | None:
    """What failed of the map terms, in a few words for a card title (None: neither DAC nor
    DDC failed): the first step outside the drivable area and its corner; the metres driven
    against the traffic direction."""
    parts = []
    if f.get("dac") == 0.0:
        parts.append(f"off the drivable area at step {f.get('dac_outside_step')} "
                     f"({_corner(f.get('dac_outside_corner'))} corner)")
    if f.get("ddc") is not None and f["ddc"] < 1.0:
        parts.append(f"{_num(f.get('ddc_against_m'), '.1f')} m against traffic")
    return "; ".join(parts) or None


def map_lines(f: dict[str, Any]) -> list[str]:
    """One sentence per failed map term (DAC = 0; DDC = 0 or 50 on the 0–100 scale), from its
    facts."""
    out = []
    if f.get("dac") == 0.0:
        out.append(f"DAC = 0: the ego box leaves the drivable area at "
                   f"+{_num(f.get('dac_outside_time_s'), '.1f')} s (step "
                   f"{f.get('dac_outside_step')}), its {_corner(f.get('dac_outside_corner'))} "
                   "corner first. PDMS+map is gated to 0; the paper's PDMS is not.")
    ddc = f.get("ddc")
    if ddc is not None and ddc < 1.0:
        out.append(f"DDC = {100.0 * ddc:g}: {_num(f.get('ddc_against_m'), '.1f')} m driven "
                   "against the traffic direction within 1 s (first at step "
                   f"{f.get('ddc_first_against_step')}); DDC is 100 up to 2 m, 50 up to 6 m.")
    return out
