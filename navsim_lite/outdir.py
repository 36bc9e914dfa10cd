"""Which ``--out`` folders ``score`` may write into (docs/runs.md#resume-after-an-interruption).

The same run (same settings and inputs: the run key) resumes in its folder. A folder that holds
another run's results or parts, or the dataset folder itself, is refused unless ``--overwrite``
(then the other run's parts and outputs are removed first)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pyarrow.parquet as pq

from .errors import RunError
from .parts import PART_SUFFIX, RUN_META, read_part_meta, run_key_id


def _other_run_key(d: Path) -> dict | None:
    """The run key of a parts folder: from a shard manifest, else from a finished part."""
    for f in sorted(d.glob("*.manifest.json")):
        try:
            return json.loads(f.read_text()).get("run")
        except (OSError, ValueError):
            continue
    for f in sorted(d.glob(f"*.scores{PART_SUFFIX}")):
        meta = read_part_meta(f)
        if meta and meta.get("run"):
            return meta["run"]
    return None


def _describe(other: dict | None, run_key: dict) -> str:
    if not other:
        return "settings or inputs differ"
    keys = [k for k in sorted(set(other) | set(run_key)) if other.get(k) != run_key.get(k)]
    return "differs in " + ", ".join(keys) if keys else "settings or inputs differ"


def refuse_dataset_folder(out: str | os.PathLike, data_path: str | os.PathLike) -> None:
    """``--out`` must not be the dataset folder itself (``RunError``)."""
    out, data = Path(out), Path(data_path)
    if out.exists() and data.exists() and out.resolve() == data.resolve():
        raise RunError(f"--out {out} is the dataset folder itself; choose another folder (or "
                       f"pass --overwrite to write the results into it anyway)")


def check_out_dir(out: str | os.PathLike, run_key: dict, data_path: str | os.PathLike,
                  overwrite: bool = False) -> None:
    """Refuse (``RunError``) an ``out`` that is the dataset folder or holds another run,
    unless ``overwrite``; with ``overwrite``, remove the other run's parts and outputs."""
    out = Path(out)
    if not overwrite:
        refuse_dataset_folder(out, data_path)
    if not out.is_dir():
        return
    mine = run_key_id(run_key)
    others = [p for p in sorted((out / "parts").glob("*")) if p.is_dir() and p.name != mine]
    prev = None
    scores = out / "scores.parquet"
    if scores.is_file():
        try:
            meta = pq.read_schema(str(scores)).metadata or {}
            prev = json.loads(meta[RUN_META]) if RUN_META in meta else None
        except (OSError, ValueError, KeyError):
            prev = None
    stale_outputs = prev is not None and prev != run_key
    if not others and not stale_outputs:
        return
    if not overwrite:
        what = (f"parts of another run (parts/{others[0].name}: "
                f"{_describe(_other_run_key(others[0]), run_key)})" if others else
                f"the results of another run ({_describe(prev, run_key)})")
        raise RunError(f"--out {out} holds {what}; choose another --out, or pass --overwrite "
                       f"to replace it (the same command with the same inputs resumes)")
    for p in others:
        shutil.rmtree(p)
    for f in ("summary.json", "scores.parquet", "failures.parquet"):
        (out / f).unlink(missing_ok=True)
