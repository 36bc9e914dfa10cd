"""The Python API a notebook can use (README "From Python").

- :func:`score_observation` scores one observation of a clip;
- :func:`score_frame` scores a table of predictions (the ``preds.parquet`` columns) against a
  dataset.

Both return a ``pandas.DataFrame`` with exactly the columns of ``scores.parquet``
(docs/outputs.md), one row per observation sorted by (clip_id, t0_us) — the map terms ``dac``,
``ddc`` and ``pdms_map`` among them, scored where a clip has a map (``Clip.map``; null with the
reason ``no map`` elsewhere; docs/protocol.md, "Map terms"; a map built in Python is held to
the map table's rules first, ``data_adapters.canonical.map_table.check_clip_map``) — computed
by the same engines as
``navsim-lite score``, after the same trust checks: the waypoint counts must match
the protocol (docs/protocol.md#8-protocol-lock), and the plausibility checks
(docs/protocol.md#10-plausibility-checks) run on the predictions. Their block is
``df.attrs["plausibility"]`` (as in ``summary.json``), their messages ``df.attrs["warnings"]``,
each also issued as a :class:`PlausibilityWarning`; with ``strict=True`` a check above its
threshold is an error. pandas is imported only when these are called (install the
``api`` extra: ``pip install 'navsim-lite[api]'``). Waypoints are in the ego frame of each
observation (x forward, y left, metres); ``path_xy`` (Np, 2) at ``path_spacing_m`` arc-length
spacing, ``speed_xy`` (Ns, 2) at t0 + i·Δ. The protocol settings are ``config``
(``metrics.ProtocolConfig``; None = the paper's protocol, docs/protocol.md), and the waypoint
counts must match it (docs/protocol.md#8-protocol-lock).
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from data_adapters.canonical import Clip, ClipMap
from data_adapters.canonical.map_table import check_clip_map
from data_adapters.errors import InputError
from data_adapters.predictions import (
    MAX_WAYPOINT_ABS_M,
    key_columns,
    model_of,
    waypoint_column,
)
from metrics.config import DEFAULT, ProtocolConfig
from navsim_lite.checks import plausibility
from navsim_lite.engines import get_engine
from navsim_lite.errors import RunError
from navsim_lite.protocol.selfdetect import remove_self_detections, set_removed_column
from navsim_lite.results import SCORES_SCHEMA

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = ["score_observation", "score_frame", "PlausibilityWarning"]


class PlausibilityWarning(UserWarning):
    """Predictions that a plausibility check flags (world-frame or mis-scaled waypoints, ...):
    the scores may be meaningless (docs/protocol.md#10-plausibility-checks)."""


def _pandas():
    try:
        import pandas
    except ModuleNotFoundError:
        raise ModuleNotFoundError("the Python API returns pandas DataFrames: pip install "
                                  "'navsim-lite[api]' (or pip install pandas)",
                                  name="pandas") from None
    return pandas


def _check_shapes(path_xy: np.ndarray, speed_xy: np.ndarray, config: ProtocolConfig,
                  where: str) -> None:
    for name, a, n in (("path_xy", path_xy, config.num_path),
                       ("speed_xy", speed_xy, config.num_speed)):
        if a.ndim != 3 or a.shape[1:] != (n, 2):
            raise InputError(f"{name} has shape {a.shape[1:]} per observation, the protocol "
                             f"expects ({n}, 2) (pass a config with other counts; "
                             f"docs/protocol.md#8-protocol-lock)", file=where, field=name)
        if not np.isfinite(a).all():
            raise InputError("non-finite waypoint value", file=where, field=name)
        if (np.abs(a) > MAX_WAYPOINT_ABS_M).any():  # the bound of preds.parquet's reader
            raise InputError(f"waypoint value more than {MAX_WAYPOINT_ABS_M:g} m from the "
                             f"ego: not an ego-frame trajectory", file=where, field=name)


def _score(engine: str, config: ProtocolConfig, jobs: list, model: str | None,
           strict: bool) -> pd.DataFrame:
    """The rows ``navsim-lite score`` writes for ``jobs`` ((clip, t0_us, path_xy, speed_xy),
    in clip order): ego self-detections removed first, then the engine (the same steps as
    ``worker.score_part``), then the plausibility checks (see the module docstring)."""
    eng = get_engine(engine, config)
    tables, cleaned = [], []
    maps: dict[int, ClipMap | None] = {}  # each map checked once (clips share maps)
    for clip, t0, path, speed in jobs:
        if id(clip.map) not in maps:
            maps[id(clip.map)] = check_clip_map(clip.map)
        clip = dataclasses.replace(clip, map=maps[id(clip.map)])
        clip, removed = remove_self_detections(clip, config)
        table, _failures = eng.score_clip(clip, t0, path, speed, model)
        tables.append(set_removed_column(table.cast(SCORES_SCHEMA), removed))
        cleaned.append((clip, t0, path, speed))
    table = pa.concat_tables(tables) if tables else SCORES_SCHEMA.empty_table()
    block = plausibility.merge_counts([plausibility.part_counts(cleaned, config)]) \
        if cleaned else None
    why = plausibility.strict_failure(block)
    if strict and why:
        raise RunError(why.replace("--strict", "strict=True", 1))
    messages = ([plausibility.WORLD_FRAME_TEXT] if (block or {}).get("world_frame") else []) \
        + list((block or {}).get("warnings") or [])
    for msg in messages:
        warnings.warn(f"plausibility: {msg}", PlausibilityWarning, stacklevel=3)
    out = table.to_pandas()
    out.attrs["plausibility"] = block
    out.attrs["warnings"] = messages
    return out


def score_observation(clip: Clip, t0_us: int, path_xy, speed_xy, *,
                      config: ProtocolConfig | None = None, engine: str = "reference",
                      model: str | None = None, strict: bool = False) -> pd.DataFrame:
    """Score one observation of ``clip`` at ``t0_us`` (µs on the clip clock).

    ``path_xy`` (Np, 2) and ``speed_xy`` (Ns, 2): the prediction in the ego frame at t0.
    Returns a one-row DataFrame with the columns of ``scores.parquet`` (``nc``, ``pdms``,
    their reasons, ``ade_speed``, the contact facts, ...)."""
    config = DEFAULT if config is None else config
    path = np.asarray(path_xy, dtype=np.float64)[None]
    speed = np.asarray(speed_xy, dtype=np.float64)[None]
    _check_shapes(path, speed, config, f"clip {clip.clip_id}")
    t0 = np.array([int(t0_us)], dtype=np.int64)
    return _score(engine, config, [(clip, t0, path, speed)], model, strict)


def _clips(data, clip_ids: list[str]) -> dict[str, Clip]:
    if isinstance(data, Clip):
        return {data.clip_id: data}
    if isinstance(data, Mapping):
        return dict(data)
    if isinstance(data, (str, os.PathLike)):
        from navsim_lite.run.pipeline import open_dataset

        data = open_dataset(data)
    if hasattr(data, "iter_clips"):
        return {c.clip_id: c for c in data.iter_clips(clip_ids=clip_ids)}
    if isinstance(data, Iterable):
        return {c.clip_id: c for c in data}
    raise TypeError("data must be a dataset path, an opened dataset, a Clip, or Clips")


def score_frame(preds: pd.DataFrame, data, *, config: ProtocolConfig | None = None,
                engine: str = "fast", strict: bool = False) -> pd.DataFrame:
    """Score a DataFrame of predictions (columns ``clip_id``, ``t0_us``, ``path_x``,
    ``path_y``, ``speed_x``, ``speed_y`` as in ``preds.parquet``; optional ``model``)
    against ``data``: a dataset path (any format ``score`` reads), an opened dataset, or
    Clips (a list or a ``{clip_id: Clip}`` mapping). Returns the ``scores.parquet`` rows,
    sorted by (clip_id, t0_us)."""
    pd = _pandas()
    config = DEFAULT if config is None else config
    where = "preds DataFrame"
    need = ("clip_id", "t0_us", "path_x", "path_y", "speed_x", "speed_y")
    missing = [c for c in need if c not in preds.columns]
    if missing:
        raise InputError(f"missing column(s) {', '.join(missing)}", file=where, field=missing[0])
    if preds.duplicated(["clip_id", "t0_us"]).any():
        i = int(np.flatnonzero(preds.duplicated(["clip_id", "t0_us"]).to_numpy())[0])
        raise InputError("duplicate key (clip_id, t0_us)", file=where, row=i, field="t0_us")
    # the checks of the predictions reader (preds.parquet), on the frame's columns
    table = pa.table({c: pa.array(list(preds[c])) for c in (*need, *(
        ["model"] if "model" in preds.columns else []))})
    cid_col, t_col = key_columns(table, where)
    lists = {c: waypoint_column(table.column(c), c, where) for c in need[2:]}
    for x, y in (("path_x", "path_y"), ("speed_x", "speed_y")):
        if lists[x].shape != lists[y].shape:
            raise InputError(f"{x} and {y} have different lengths ({lists[x].shape[1]} and "
                             f"{lists[y].shape[1]})", file=where, field=y)
    path = np.stack([lists["path_x"], lists["path_y"]], -1)
    speed = np.stack([lists["speed_x"], lists["speed_y"]], -1)
    _check_shapes(path, speed, config, where)
    cids = np.array(cid_col.to_pylist(), dtype=object)
    t0 = t_col.to_numpy().astype(np.int64)
    model = model_of(table, where) if "model" in preds.columns else None
    clips = _clips(data, sorted(set(cids)))
    jobs = []
    for cid in sorted(set(cids)):
        if cid not in clips:
            row = int(np.flatnonzero(cids == cid)[0])
            raise InputError(f"clip_id '{cid}' is not in the dataset", file=where, row=row,
                             field="clip_id")
        idx = np.flatnonzero(cids == cid)
        idx = idx[np.argsort(t0[idx], kind="stable")]
        jobs.append((clips[cid], t0[idx], path[idx], speed[idx]))
    out = _score(engine, config, jobs, model, strict)
    assert isinstance(out, pd.DataFrame)
    return out
