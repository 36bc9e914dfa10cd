"""``navsim-lite verify DIR``: recompute every per-observation PDMS from its stored components
and every aggregate from the rows; exit 1 naming the row/field when anything differs."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from metrics.config import ProtocolConfig
from metrics.entries import ENTRIES, FAILURE_METRICS, REASON_OF
from metrics.map_terms import NO_MAP
from metrics.pdms import combine_pdms_arrays, combine_pdms_map_arrays
from navsim_lite.checks.coverage import FAILED_REASON
from navsim_lite.cli.commands.verify_facts import check_facts, check_pinned
from navsim_lite.errors import RunError
from navsim_lite.results import FAILURES_SCHEMA, SCORES_SCHEMA
from navsim_lite.run.files.outputs import (
    EXPECTED_ROWS_META,
    MISSING_REASON,
    _float_col,
    config_from_dict,
    expected_rows,
    summarize,
)
from navsim_lite.run.files.parts import RUN_META, file_sha256

# Stored PDMS and the recomputed value may differ by float rounding only if an engine used an
# algebraically equal but differently ordered formula; anything above this is a real change.
PDMS_TOL = 1e-12
# in [0, 1]; PDMS and PDMS+map recomputed from their terms
SCORES = tuple(e.name for e in ENTRIES if e.family in ("pdms", "map"))
TIMING_KEYS = ("timings_s", "command")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("verify", help="recompute every score and aggregate of a run from its "
                                      "rows",
                       description="Check a run's outputs for self-consistency: per-row PDMS "
                                   "from NC/EP/TTC/C, reasons vs nulls, row order, failures "
                                   "rows, protocol hash, and every summary.json figure and "
                                   "count from the rows. Exit 1 on any difference.")
    p.add_argument("dir", metavar="DIR", help="output directory of score or merge")
    p.add_argument("--inputs", action="store_true",
                   help="also re-hash the predictions file and dataset named in summary.json")
    p.add_argument("--max-problems", type=int, default=20, help="problems listed (default 20)")
    p.set_defaults(func=run)


def verify_dir(d: Path, check_inputs: bool = False) -> tuple[list[str], dict]:
    """Problems found (empty when the run is consistent) and a few counts."""
    for f in ("scores.parquet", "failures.parquet", "summary.json"):
        if not (d / f).is_file():
            raise RunError(f"{d / f} does not exist (not the output folder of a finished run)")
    summary, config, problems = _read_summary(d / "summary.json")
    if config is None:
        return problems, {}
    scores, bad = _read(d / "scores.parquet", SCORES_SCHEMA)
    if bad:
        return problems + [bad], {}
    fails_tbl, bad = _read(d / "failures.parquet", FAILURES_SCHEMA)
    if bad:
        return problems + [bad], {}
    meta = scores.schema.metadata or {}
    h = meta.get(b"navsim_lite.protocol_hash", b"").decode()
    if h != summary.get("protocol_hash"):
        problems.append(f"scores.parquet: metadata protocol_hash {h or 'missing'} differs from "
                        f"summary.json's {summary.get('protocol_hash')}")
    problems += _check_run_key(meta, summary, scores.num_rows)
    cid = scores.column("clip_id").to_pylist()
    t0 = scores.column("t0_us").to_pylist()

    def where(i: int) -> str:
        return f"scores.parquet row {i} (clip_id='{cid[i]}', t0_us={t0[i]})"

    problems += _check_order(cid, t0, where)
    v = {m: _float_col(scores, m) for m in SCORES}
    problems += _check_rows(scores, v, config, where)
    problems += check_facts(scores, v, config, where)
    fails = fails_tbl.select(["clip_id", "t0_us", *SCORES]).to_pylist()
    problems += _check_failures(scores, fails, v, cid, t0, where)
    recomputed = json.loads(json.dumps(summarize(scores, config)))
    problems += _check_aggregates(summary, recomputed, scores)
    problems += check_pinned(d, summary, meta, scores)
    if check_inputs:
        problems += _check_inputs(summary)
    if scores.num_rows == 0:
        problems.append("scores.parquet: no rows (a run over zero observations is not a "
                        "result)")
    return problems, {"rows": scores.num_rows, "fields": len(recomputed),
                      "failures": len(fails)}


def _read_summary(path: Path) -> tuple[dict | None, ProtocolConfig | None, list[str]]:
    """summary.json, its protocol settings and the problems found in them; no settings (None)
    when the file or its protocol is unreadable, the rows then cannot be checked."""
    try:
        summary = json.loads(path.read_text(), parse_constant=_no_constant)
    except ValueError as exc:
        return None, None, [f"summary.json: not valid (strict) JSON ({exc})"]
    except RecursionError:
        return None, None, ["summary.json: nested too deeply to be a run's summary"]
    if not isinstance(summary, dict):
        return None, None, [f"summary.json: a JSON {type(summary).__name__}, expected an "
                            f"object"]
    if not isinstance(summary.get("protocol"), dict):
        return None, None, [f"summary.json: field protocol is "
                            f"{json.dumps(summary.get('protocol'))}, expected an object of "
                            f"protocol settings"]
    problems: list[str] = []
    try:
        config = config_from_dict(summary["protocol"])
        config_hash = config.hash()
    except (RunError, TypeError, ValueError) as exc:
        return None, None, [f"summary.json: field protocol is not valid protocol settings "
                            f"({exc})"]
    if config_hash != summary.get("protocol_hash"):
        problems.append(f"summary.json: protocol_hash {summary.get('protocol_hash')} is not the "
                        f"hash of its protocol settings ({config_hash})")
    return summary, config, problems


def _check_order(cid: list, t0: list, where) -> list[str]:
    """The first row out of strict (clip_id, t0_us) order, if any."""
    for i in range(1, len(cid)):
        if (cid[i], t0[i]) <= (cid[i - 1], t0[i - 1]):
            return [f"{where(i)}: rows are not strictly sorted by (clip_id, t0_us)"]
    return []


def _check_rows(scores: pa.Table, v: dict[str, np.ndarray], config: ProtocolConfig,
                where) -> list[str]:
    """Per row: a skipped row has no scores; PDMS is recomputed from its stored components;
    every score is in [0, 1] and has a reason exactly when it is null."""
    problems: list[str] = []
    want = combine_pdms_arrays(v["nc"], v["ep"], v["ttc"], v["comfort"], config)
    skip = scores.column("skip_reason").to_pylist()
    reasons = {m: scores.column(REASON_OF[m]).to_pylist() for m in SCORES}
    # null without a map, and on a missing prediction's failed row (docs/protocol.md)
    want_map = np.where(np.array([r in (NO_MAP, FAILED_REASON) for r in reasons["dac"]]), np.nan,
                        combine_pdms_map_arrays(v["nc"], v["dac"], v["ddc"], v["ep"], v["ttc"],
                                                v["comfort"], config))
    for i in range(scores.num_rows):
        got, w = v["pdms"][i], want[i]
        if skip[i] is not None:
            bad = [m for m in SCORES if not np.isnan(v[m][i])]
            if bad:
                problems.append(f"{where(i)}: skipped ({skip[i]}) but has {bad[0]} = "
                                f"{v[bad[0]][i]!r}")
            continue
        if np.isnan(got) != np.isnan(w) or (not np.isnan(w) and abs(got - w) > PDMS_TOL):
            problems.append(
                f"{where(i)}: field pdms is {_fmt(got)} but NC·(5·EP+5·TTC+2·C)/12 of its stored "
                f"components (nc={_fmt(v['nc'][i])}, ep={_fmt(v['ep'][i])}, "
                f"ttc={_fmt(v['ttc'][i])}, comfort={_fmt(v['comfort'][i])}) is {_fmt(w)}")
        got, w = v["pdms_map"][i], want_map[i]
        if np.isnan(got) != np.isnan(w) or (not np.isnan(w) and abs(got - w) > PDMS_TOL):
            problems.append(
                f"{where(i)}: field pdms_map is {_fmt(got)} but NC·DAC·DDC·(5·EP+5·TTC+2·C)/12 "
                f"of its stored components (dac={_fmt(v['dac'][i])}, "
                f"ddc={_fmt(v['ddc'][i])}) is {_fmt(w)}")
        for m in SCORES:
            x = v[m][i]
            if not np.isnan(x) and not 0.0 <= x <= 1.0:
                problems.append(f"{where(i)}: field {m} = {x!r} is outside [0, 1]")
            if np.isnan(x) == (reasons[m][i] is None):
                problems.append(f"{where(i)}: field {m} is {_fmt(x)} but {REASON_OF[m]} is "
                                f"{reasons[m][i]!r} (a reason exactly when the value is null)")
    return problems


def _check_failures(scores: pa.Table, fails: list[dict], v: dict[str, np.ndarray], cid: list,
                    t0: list, where) -> list[str]:
    """failures.parquet (``fails``, one dict a row): exactly the failing rows, with the same
    scores."""
    problems: list[str] = []
    # rows of listed observations without a prediction scored as failed (--missing fail)
    # have no rollout to draw, hence no failures.parquet row
    kind = scores.column("nc_fault_kind").to_pylist()
    failing = {(cid[i], t0[i]): i for i in range(scores.num_rows)
               if 0.0 in (v[m][i] for m in FAILURE_METRICS)
               and kind[i] != FAILED_REASON}
    seen: dict = {}
    for j, f in enumerate(fails):
        k = (f["clip_id"], f["t0_us"])
        if k in seen:
            problems.append(f"failures.parquet row {j} (clip_id='{k[0]}', t0_us={k[1]}): "
                            f"duplicate of row {seen[k]}")
            continue
        seen[k] = j
        if k not in failing:
            problems.append(f"failures.parquet row {j} (clip_id='{k[0]}', t0_us={k[1]}): not a "
                            f"failing observation in scores.parquet")
            continue
        i = failing[k]
        for m in SCORES:
            a = np.nan if f[m] is None else f[m]
            if not (a == v[m][i] or (np.isnan(a) and np.isnan(v[m][i]))):
                problems.append(f"failures.parquet row {j}: field {m} = {_fmt(a)} differs from "
                                f"{where(i)} ({_fmt(v[m][i])})")
    for k, i in failing.items():
        if k not in seen:
            problems.append(f"{where(i)}: failing observation has no failures.parquet row")
    return problems


def _check_aggregates(summary: dict, recomputed: dict, scores: pa.Table) -> list[str]:
    """Every summary.json figure against ``recomputed`` from the rows, and the missing count."""
    problems: list[str] = []
    for key, val in recomputed.items():
        if key not in summary:
            problems.append(f"summary.json: field {key} is missing")
        elif not _same(summary[key], val):
            problems.append(f"summary.json: field {key} is {json.dumps(summary[key])} but the "
                            f"rows give {json.dumps(val)}")
    skip = scores.column("skip_reason").to_pylist()
    n_missing = sum(1 for r in skip if r == MISSING_REASON)
    if summary.get("n_missing", 0) != n_missing:
        problems.append(f"summary.json: field n_missing is {summary.get('n_missing')} but "
                        f"{n_missing} rows have skip_reason '{MISSING_REASON}'")
    return problems


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON (a non-finite number)")


def _read(path: Path, schema: pa.Schema) -> tuple[pa.Table | None, str | None]:
    """The table, or a problem line: not Parquet, or a column of ``schema`` missing."""
    try:
        t = pq.read_table(str(path))
    except (OSError, pa.ArrowException) as exc:
        return None, f"{path.name}: not a readable Parquet file ({exc})"
    names = t.schema.names
    missing = [c for c in schema.names if c not in names]
    if missing:
        return None, f"{path.name}: column(s) {', '.join(missing)} missing"
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        return None, f"{path.name}: column(s) {', '.join(dup)} appear twice"
    return t, None


def _check_run_key(meta: dict, summary: dict, n_rows: int) -> list[str]:
    """The run key in the scores metadata (what the rows were scored with) against the
    provenance fields of summary.json, and the row count against the run's observations."""
    out = []
    try:
        run = json.loads(meta[RUN_META])
        assert isinstance(run, dict)
    except (KeyError, ValueError, AssertionError):
        return ["scores.parquet: metadata navsim_lite.run (the run key) missing or unreadable"]
    inp = summary.get("inputs") if isinstance(summary.get("inputs"), dict) else {}
    preds = inp.get("preds") if isinstance(inp.get("preds"), dict) else {}
    data = inp.get("data") if isinstance(inp.get("data"), dict) else {}
    obs = summary.get("observations") if isinstance(summary.get("observations"), dict) else {}
    toolkit = summary.get("toolkit") if isinstance(summary.get("toolkit"), dict) else {}
    for key, field, got in (
            ("engine", "engine", summary.get("engine")),
            ("protocol_hash", "protocol_hash", summary.get("protocol_hash")),
            ("toolkit_version", "toolkit.version", toolkit.get("version")),
            ("preds_sha256", "inputs.preds.sha256", preds.get("sha256")),
            ("data_fingerprint", "inputs.data.fingerprint", data.get("fingerprint")),
            ("observations_sha256", "observations.sha256", obs.get("sha256"))):
        if run.get(key) != got:
            out.append(f"summary.json: field {field} is {json.dumps(got)} but scores.parquet "
                       f"was scored with {key} {json.dumps(run.get(key))} (its run key): "
                       f"outputs and summary of different runs, or an edited summary")
    want = expected_rows(summary)
    if want is None:
        out.append("summary.json: the run's observation count (inputs.preds.n_rows or "
                   "observations.n_listed) is missing")
    elif want != n_rows:
        out.append(f"scores.parquet: {n_rows} rows, but the run has {want} observations "
                   f"(inputs.preds.n_rows / observations.n_listed): rows were dropped or "
                   f"added")
    stored = meta.get(EXPECTED_ROWS_META)
    if stored is None or stored.decode() != str(n_rows):
        out.append(f"scores.parquet: {n_rows} rows, but its metadata records "
                   f"{None if stored is None else stored.decode()} observations")
    return out


def _check_inputs(summary: dict) -> list[str]:
    from navsim_lite.run.pipeline import open_dataset

    out = []
    inp = summary.get("inputs") or {}
    p = inp.get("preds") or {}
    if p.get("path") and Path(p["path"]).is_file():
        if file_sha256(p["path"]) != p.get("sha256"):
            out.append(f"inputs: predictions file {p['path']} changed since the run (sha256 "
                       f"differs)")
        elif not summary.get("observations"):
            try:
                n = pq.ParquetFile(p["path"]).metadata.num_rows
            except (OSError, pa.ArrowException) as exc:
                n = f"unreadable ({exc})"
            if n != p.get("n_rows"):
                out.append(f"inputs: predictions file {p['path']} has {n} rows, summary.json "
                           f"records {p.get('n_rows')}")
    else:
        out.append(f"inputs: predictions file {p.get('path')} not found")
    dd = inp.get("data") or {}
    try:
        fp = open_dataset(dd.get("path"), dd.get("format") or "auto",
                          dd.get("options") or None).fingerprint()
        if fp != dd.get("fingerprint"):
            out.append(f"inputs: dataset {dd.get('path')} changed since the run (fingerprint "
                       f"differs)")
    except Exception as exc:  # unreadable or moved data
        out.append(f"inputs: dataset {dd.get('path')} could not be opened ({exc})")
    return out


def _fmt(x: float) -> str:
    return "null" if x is None or (isinstance(x, float) and math.isnan(x)) else repr(float(x))


def _same(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    return a == b


def run(args: argparse.Namespace) -> int:
    d = Path(args.dir)
    problems, counts = verify_dir(d, check_inputs=args.inputs)
    if problems:
        print(f"navsim-lite verify: {d}: {len(problems)} problem(s):", file=sys.stderr)
        for p in problems[:args.max_problems]:
            print(f"  {p}", file=sys.stderr)
        if len(problems) > args.max_problems:
            print(f"  … and {len(problems) - args.max_problems} more", file=sys.stderr)
        return 1
    print(f"verified {d}: PDMS of all {counts['rows']} row(s) recomputed from NC/EP/TTC/C, "
          f"{counts['failures']} failure row(s) and {counts['fields']} summary field(s) "
          f"recomputed from the rows: all match")
    return 0
