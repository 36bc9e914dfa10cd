"""One part of a canonical read (``reader``): the rows of its clips in each table, checked once
over whole columns (``checks``), as the pieces of :class:`~data_adapters.canonical.Clip`.

The one-row-per-clip tables (``clips``, ``vehicle``) are read whole once per process while
their files are unchanged (:func:`whole_table`) and checked per part; egomotion and obstacles
are read by row ranges (``rows``) into numeric and coded-string columns, then viewed clip by
clip. Every problem is recorded in a :class:`~data_adapters.canonical.checks.Problems` (its
first bad clip, and the file/row/field ``InputError`` to raise for it).

Units and frames as in ``types``: metres, radians, m/s; int64 µs on the clip clock; the clip's
world frame.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pyarrow as pa

from data_adapters.canonical.checks import (
    Problems,
    check_boxes,
    check_columns,
    check_ego,
    check_track_times,
)
from data_adapters.canonical.files import _cached_parquet, stat_key
from data_adapters.canonical.index import TableIndex
from data_adapters.canonical.rows import Rows, read_rows
from data_adapters.canonical.types import CodedStrings, EgoPoses, Obstacles, vehicle_from_row
from data_adapters.errors import InputError

_EGO_REQ = ("t_us", "x", "y", "yaw")
_OBS_REQ = ("t_us", "x", "y", "yaw", "length", "width")


@lru_cache(maxsize=8)
def whole_table(keys: tuple, columns: tuple[str, ...]) -> tuple[list[dict], np.ndarray]:
    """The rows of a one-row-per-clip table (its files' stat keys), as dicts, and the first
    row of each file (then the total): read once per process while the files are unchanged."""
    out, starts = [], [0]
    for key in keys:
        pf = _cached_parquet(*key)
        try:
            out += pf.read(columns=list(columns), use_threads=False).to_pylist()
        except (OSError, pa.ArrowException) as exc:
            raise InputError(f"not a readable Parquet file ({exc})", file=key[0]) from None
        starts.append(len(out))
    return out, np.array(starts, np.int64)


def clip_rows(files: list[Path], columns: list[str], want: np.ndarray, map_keys: set[str],
              p: Problems, map_id_problem: str) -> list[dict]:
    """The ``clips`` rows (``files``, ``columns`` read) of the clips at positions ``want``,
    checked: label coverage both set or both null and not reversed, a source, a map_id among
    ``map_keys`` (those of a map table keyed by map_id, else empty; ``map_id_problem`` says
    why another one is wrong)."""
    rows, starts = whole_table(tuple(stat_key(f) for f in files), tuple(columns))
    crows = [rows[k] for k in want.tolist()]
    at = lambda k, msg, field: lambda _: _file_error(  # noqa: E731
        files, starts, int(want[k]), msg, field)
    rules = [
        (lambda r: (r.get("label_t_min_us") is None) != (r.get("label_t_max_us") is None),
         "label_t_min_us and label_t_max_us must both be set or both null", "label_t_min_us"),
        (lambda r: r.get("label_t_min_us") is not None and r.get("label_t_max_us") is not None
         and r["label_t_max_us"] < r["label_t_min_us"], "label_t_max_us < label_t_min_us",
         "label_t_max_us"),
        (lambda r: r["source"] is None, "null value in a required column", "source"),
        (lambda r: r.get("map_id") is not None and r["map_id"] not in map_keys,
         map_id_problem, "map_id"),
    ]
    for rule, msg, field in rules:
        bad = np.array([bool(rule(r)) for r in crows], bool)
        k = np.flatnonzero(bad)
        p.add(k, want, at(int(k[0]), msg, field) if k.size else None)
    return crows


def vehicles(files: list[Path], columns: list[str], idx: TableIndex, clip_ids: list[str],
             want: np.ndarray, p: Problems) -> list[tuple]:
    """(geometry or None, why None) of each clip of ``want`` from the ``vehicle`` table
    (``files``, ``columns`` read, its index ``idx``); a clip with two vehicle rows, or a
    present but impossible value, is a problem."""
    rows, starts = whole_table(tuple(stat_key(f) for f in files), tuple(columns))
    r0, r1 = idx.runs(want)
    counts = np.cumsum(np.concatenate([[0], idx.end - idx.start]))
    n_rows = (counts[r1] - counts[r0]).tolist()
    run_file, first = idx.file.tolist(), idx.start.tolist()
    out: list[tuple] = []
    twice, bad, errors = [], [], {}
    for k, (a, n) in enumerate(zip(r0.tolist(), n_rows)):
        if n == 0:
            out.append((None, None))
            continue
        f, row = run_file[a], first[a]
        path = str(files[f])
        if n != 1:
            twice.append(k)
            errors[("twice", k)] = InputError(
                f"clip '{clip_ids[want[k]]}' has {n} vehicle rows", file=path, row=row,
                field="clip_id")
            out.append((None, None))
            continue
        try:
            out.append(vehicle_from_row(rows[int(starts[f]) + row], path, row))
        except InputError as exc:
            bad.append(k)
            errors[("value", k)] = exc
            out.append((None, None))
    for kind, ks in (("twice", twice), ("value", bad)):
        ks = np.array(ks, np.int64)
        p.add(ks, want, (lambda _, e=errors[(kind, int(ks[0]))]: e) if ks.size else None)
    return out


def _file_error(files: list[Path], starts: np.ndarray, row: int, msg: str,
                field: str) -> InputError:
    f = int(np.searchsorted(starts, row, "right")) - 1
    return InputError(msg, file=str(files[f]), row=row - int(starts[f]), field=field)


def ego_columns(files: list[Path], idx: TableIndex, want: np.ndarray, optional: list[str],
                p: Problems) -> tuple[Rows, dict[str, np.ndarray]]:
    """The ``ego_poses`` rows of the clips ``want`` (required columns and ``optional``) and
    their columns, checked (required values present and finite, time stamps strictly
    increasing, a recorded speed in range)."""
    ego = read_rows("ego_poses", files, idx, want, _EGO_REQ + tuple(optional))
    cols = {"t_us": ego.column("t_us", np.int64)}
    for c in _EGO_REQ[1:] + tuple(optional):
        cols[c] = ego.column(c, np.float64)
    check_columns(p, ego, cols, _EGO_REQ)
    check_ego(p, ego, cols)
    return ego, cols


def ego_poses(cols: dict[str, np.ndarray], a: int, b: int) -> EgoPoses:
    """One clip's egomotion: rows [a, b) of :func:`ego_columns`, as views."""
    if a == b:
        f = np.zeros(0)
        return EgoPoses(np.zeros(0, dtype=np.int64), f, f.copy(), f.copy())
    s = slice(a, b)
    opt = {c: cols[c][s] for c in ("z", "vx", "vy", "speed") if c in cols}
    return EgoPoses(t_us=cols["t_us"][s], x=cols["x"][s], y=cols["y"][s], yaw=cols["yaw"][s],
                    **opt)


def obstacle_columns(files: list[Path], idx: TableIndex, want: np.ndarray, optional: list[str],
                     p: Problems) -> tuple[Rows, dict]:
    """The ``obstacles`` rows of the clips ``want`` (required columns and ``optional``) and
    their columns, checked (required values present and finite, positive box sizes, each
    track's time stamps increasing); strings as (sorted names, codes)."""
    obs = read_rows("obstacles", files, idx, want,
                    [*_OBS_REQ, "track_id", "label_class", *optional])
    cols: dict = {"t_us": obs.column("t_us", np.int64)}
    for c in _OBS_REQ[1:] + tuple(c for c in optional if c != "source"):
        cols[c] = obs.column(c, np.float64)
    check_columns(p, obs, cols, _OBS_REQ)
    check_boxes(p, obs, cols)
    for c in ("track_id", "label_class"):
        cols[c] = obs.strings(c)
        p.add(obs.nulls(c), obs.clip, lambda i, c=c: InputError(
            "null value in a required column", file=obs.where(i)[0], row=obs.where(i)[1],
            field=c))
    check_track_times(p, obs, cols["t_us"], cols["track_id"][1], cols["track_id"][0])
    if "source" in optional:
        names, codes = obs.strings("source")
        cols["source"] = (np.append(names, None).astype(object), codes)
    return obs, cols


def obstacles(cols: dict, a: int, b: int) -> Obstacles:
    """One clip's obstacles: views of the part's numeric arrays; the strings as
    :class:`CodedStrings` (the part's sorted names, the clip's codes), an object array only
    when read."""
    if a == b:
        return Obstacles.empty()
    s = slice(a, b)
    tnames, tcodes = cols["track_id"]
    lnames, lcodes = cols["label_class"]
    opt = {c: cols[c][s] for c in ("z", "height", "vx", "vy") if c in cols}
    if "source" in cols:
        snames, scodes = cols["source"]
        opt["source"] = snames.take(scodes[s])  # (code -1: the None at the end)
    return Obstacles(t_us=cols["t_us"][s], track_id=CodedStrings(tnames, tcodes[s]),
                     label_class=CodedStrings(lnames, lcodes[s]), x=cols["x"][s],
                     y=cols["y"][s], yaw=cols["yaw"][s], length=cols["length"][s],
                     width=cols["width"][s], **opt)
