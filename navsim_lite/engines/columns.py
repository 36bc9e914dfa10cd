"""Columnar ``scores.parquet`` rows (docs/outputs.md): numpy columns → one ``pa.Table``, with
the null conventions of ``results.score_row`` / ``results.skipped_row`` (no per-row dicts).

Float columns carry an explicit validity mask, integer columns use −1 for null, string and
boolean columns are object arrays with None for null."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa

from ..results import FAILURES_SCHEMA, SCORES_SCHEMA

INT_COLS = ("nc_contact_step", "nc_fault_step", "n_excluded_t0", "ttc_step")
OBJ_COLS = tuple(f.name for f in SCORES_SCHEMA if pa.types.is_string(f.type)
                 or pa.types.is_boolean(f.type))
FLOAT_COLS = tuple(f.name for f in SCORES_SCHEMA if pa.types.is_floating(f.type))


class Columns:
    """Output columns of n observations; ``valid[name]`` marks the non-null floats."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.data: dict[str, np.ndarray] = {}
        self.valid: dict[str, np.ndarray] = {}
        for f in SCORES_SCHEMA:
            if f.name in INT_COLS:
                self.data[f.name] = np.full(n, -1, dtype=np.int64)
            elif f.name in OBJ_COLS:
                self.data[f.name] = np.full(n, None, dtype=object)
            elif f.name == "t0_us":
                self.data[f.name] = np.zeros(n, dtype=np.int64)
            else:
                self.data[f.name] = np.full(n, np.nan)
                self.valid[f.name] = np.zeros(n, dtype=bool)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    def set_float(self, name: str, rows, values, valid=True) -> None:
        """Write floats at ``rows``; ``valid`` (bool or array) marks which are non-null."""
        self.data[name][rows] = values
        self.valid[name][rows] = valid

    def table(self, lo: int = 0, hi: int | None = None) -> pa.Table:
        """Rows [lo, hi) as a table of ``SCORES_SCHEMA``."""
        s = slice(lo, self.n if hi is None else hi)
        arrays = []
        for f in SCORES_SCHEMA:
            a = self.data[f.name][s]
            if f.name in INT_COLS:
                arrays.append(pa.array(a, type=f.type, mask=a < 0))
            elif f.name in OBJ_COLS:
                arrays.append(pa.array(a, type=f.type, from_pandas=False))
            elif f.name == "t0_us":
                arrays.append(pa.array(a, type=f.type))
            else:
                arrays.append(pa.array(a, type=f.type, mask=~self.valid[f.name][s]))
        return pa.Table.from_arrays(arrays, schema=SCORES_SCHEMA)


def skipped_table(clip_id: str, t0_us: np.ndarray, model: str | None, reason: str) -> pa.Table:
    """``results.skipped_row`` for many observations of one clip, as a table."""
    cols = Columns(len(t0_us))
    fill_skipped(cols, slice(None), clip_id, np.asarray(t0_us, dtype=np.int64), model, reason)
    return cols.table()


def fill_skipped(cols: Columns, rows, clip_id, t0_us, model, reason) -> None:
    cols["clip_id"][rows] = clip_id
    cols["t0_us"][rows] = t0_us
    cols["model"][rows] = model
    cols["skip_reason"][rows] = reason
    for name in ("nc_reason", "ttc_reason", "ep_reason", "comfort_reason", "pdms_reason",
                 "speed_de_reason", "path_de_reason"):
        cols[name][rows] = reason


class FailureRows(Sequence):
    """Failure detail rows held as Arrow tables (8 bytes a float instead of a Python object),
    one per window: a sequence of row dicts (``results.failure_row``) for whoever iterates it,
    and :attr:`table` for the pipeline."""

    def __init__(self) -> None:
        self._tables: list[pa.Table] = []
        self._rows: list[dict] | None = None

    def add(self, rows: list[dict]) -> None:
        if rows:
            self._tables.append(pa.Table.from_pylist(rows, schema=FAILURES_SCHEMA))
            self._rows = None

    @property
    def table(self) -> pa.Table:
        return pa.concat_tables(self._tables) if self._tables else FAILURES_SCHEMA.empty_table()

    def __len__(self) -> int:
        return sum(t.num_rows for t in self._tables)

    def __getitem__(self, i):
        if self._rows is None:
            self._rows = self.table.to_pylist()
        return self._rows[i]

    def __eq__(self, other) -> bool:
        if isinstance(other, FailureRows):
            return self.table.equals(other.table)
        return list(self) == list(other)

    __hash__ = None
