"""Column checks of the canonical tables (docs/adapters.md#0-the-canonical-dataset): schemas and
types, and the per-clip conversions of Arrow columns to numpy that name the file, row and field
of the first bad value (nulls, non-finite values, track time stamps).

``row0`` is the row, within its file, of a table's first row (-1 when unknown: then no row is
named)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from .canonical_types import OPTIONAL, REQUIRED, CodedStrings, _ranked
from .errors import InputError


def _check_schema(name: str, path: Path, schema: pa.Schema) -> list[str]:
    """Check required columns and dtypes; return the optional columns present."""
    for col, typ in REQUIRED[name]:
        if col not in schema.names:
            raise InputError(f"missing required column '{col}' in table '{name}'",
                             file=str(path), field=col)
        _check_type(name, path, col, schema.field(col).type, typ)
    present = []
    for col, typ in OPTIONAL[name]:
        if col in schema.names:
            _check_type(name, path, col, schema.field(col).type, typ)
            present.append(col)
    return present


def _check_type(name: str, path: Path, col: str, got: pa.DataType, want: pa.DataType) -> None:
    if pa.types.is_dictionary(got):
        got = got.value_type
    ok = (
        (pa.types.is_string(want) and (pa.types.is_string(got) or pa.types.is_large_string(got)))
        or (pa.types.is_int64(want) and pa.types.is_integer(got))
        or (pa.types.is_float64(want) and (pa.types.is_floating(got) or pa.types.is_integer(got)))
    )
    if not ok:
        raise InputError(f"column '{col}' of table '{name}' has type {got}, expected {want}",
                         file=str(path), field=col)


def _tracks_ok_fast(t: np.ndarray, codes: np.ndarray) -> bool:
    """True when the rows are sorted by t_us and no track has two rows at one time stamp,
    which together mean every track's time stamps strictly increase: one sort of an int64
    key (time offset × tracks + track code) instead of a two-key lexsort. False means "look
    closer" (:func:`_check_track_times` finds and reports the first bad row)."""
    n = len(t)
    if n < 2:
        return True
    if np.any(t[1:] < t[:-1]):
        return False
    k = int(codes.max()) + 1
    span = int(t[-1]) - int(t[0])
    if span >= (1 << 62) // k:  # the key would overflow int64
        return False
    key = (t - t[0]) * k + codes
    key.sort(kind="stable")
    return not bool(np.any(key[1:] == key[:-1]))


def _check_track_times(t: np.ndarray, codes: np.ndarray, track: np.ndarray, path: str,
                       row0: int) -> None:
    """Raise :class:`InputError` at the first row whose track's time stamps do not strictly
    increase (rows in (track, time) order), else at the first row out of t_us order."""
    order = np.lexsort((t, codes))
    ts, tr = t[order], track[order]
    same = codes[order][1:] == codes[order][:-1]
    bad = np.flatnonzero(same & (np.diff(ts) <= 0))
    if bad.size:
        raise InputError(
            f"time stamps of track '{tr[bad[0] + 1]}' are not strictly increasing",
            file=path, row=_row(row0, order[bad[0] + 1]), field="t_us")
    bad = np.flatnonzero(np.diff(t) < 0)
    if bad.size:
        raise InputError("rows are not sorted by t_us within the clip", file=path,
                         row=_row(row0, bad[0] + 1), field="t_us")


def _row(row0: int, i: int) -> int | None:
    return None if row0 < 0 else int(row0 + i)


def _np(tbl: pa.Table, col: str, path: str, row0: int, required: bool) -> np.ndarray:
    arr = tbl.column(col)
    if arr.null_count and required:
        i = pc.index(pc.is_null(arr), True).as_py()
        raise InputError("null value in a required column", file=path, row=_row(row0, i),
                         field=col)
    if col == "t_us":
        return arr.to_numpy().astype(np.int64)
    out = arr.cast(pa.float64()).to_numpy(zero_copy_only=False).astype(np.float64)
    if required:
        bad = np.flatnonzero(~np.isfinite(out))
        if bad.size:
            raise InputError(f"non-finite value {out[bad[0]]}", file=path,
                             row=_row(row0, bad[0]), field=col)
    return out


def _str_col(tbl: pa.Table, col: str, path: str, row0: int, nullable: bool = False) -> np.ndarray:
    """A string column as an object array (None where null, when ``nullable``), from one
    dictionary encoding: one Python object per distinct string, not per row."""
    arr = tbl.column(col)
    if pa.types.is_dictionary(arr.type):
        arr = arr.cast(pa.string())
    if arr.null_count and not nullable:
        i = pc.index(pc.is_null(arr), True).as_py()
        raise InputError("null value in a required column", file=path, row=_row(row0, i),
                         field=col)
    arr = arr.combine_chunks() if arr.num_chunks != 1 else arr.chunk(0)
    enc = arr.dictionary_encode()
    names = np.array(enc.dictionary.to_pylist() + [None], dtype=object)
    idx = enc.indices.fill_null(len(names) - 1) if enc.null_count else enc.indices
    return names[idx.to_numpy(zero_copy_only=False)]


def _str_codes(tbl: pa.Table, col: str, path: str, row0: int) -> CodedStrings:
    """A required string column as sorted names and a code per row (``string_codes``), from
    one dictionary encoding: each distinct string becomes one Python object, and the object
    array of the rows is made only when asked for."""
    arr = tbl.column(col)
    if arr.null_count:
        i = pc.index(pc.is_null(arr), True).as_py()
        raise InputError("null value in a required column", file=path, row=_row(row0, i),
                         field=col)
    if pa.types.is_dictionary(arr.type):
        arr = arr.cast(pa.string())
    arr = arr.combine_chunks() if arr.num_chunks != 1 else arr.chunk(0)
    return CodedStrings(*_ranked(arr.dictionary_encode()))
