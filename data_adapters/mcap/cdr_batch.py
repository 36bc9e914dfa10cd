"""A decoded batch of ROS 2 CDR messages (:class:`Batch`): the wanted fields' values read with
numpy from the concatenated payloads, at the places :class:`~data_adapters.mcap.cdr.Layout`'s
walk recorded; and the pieces both share (the primitive types, :class:`CdrError`,
:class:`Leaf`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

PRIM_SIZE = {"bool": 1, "byte": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2,
             "uint16": 2, "int32": 4, "uint32": 4, "int64": 8, "uint64": 8, "float32": 4,
             "float64": 8}
DTYPE = {"bool": "u1", "byte": "u1", "char": "i1", "int8": "i1", "uint8": "u1",
         "int16": "i2", "uint16": "u2", "int32": "i4", "uint32": "u4", "int64": "i8",
         "uint64": "u8", "float32": "f4", "float64": "f8"}


class CdrError(ValueError):
    """A message does not hold a field where its schema puts it (``field``: the path)."""

    def __init__(self, what: str, fld: str) -> None:
        super().__init__(what)
        self.field = fld
        self.index: int | None = None  # the message's position in its batch


@dataclass
class Leaf:
    path: str       # the wanted path, as given
    group: str      # the path of its sequence ("" = the message)
    prim: str       # primitive type
    count: int      # 1, or the size of a fixed array (uint8[16] uuid)
    slot: int = -1  # which recorded value of the row holds its block's start (or string)
    rel: tuple = ()  # offset from the block start, per start offset modulo 8 (fixed leaves)


class Batch:
    """The wanted fields of a batch: ``rows(group)`` (message index, parent row), ``get``."""

    def __init__(self, layout: Any, buf: bytes, starts: np.ndarray, little: np.ndarray,
                 payloads: list[bytes]) -> None:
        self._lay, self._buf, self._starts, self._little = layout, buf, starts, little
        self._payloads = payloads
        self._rows = {name: np.array(g.rows, dtype=np.int64).reshape(-1, 2 + g.width)
                      for name, g in layout.groups.items()}
        self._views: dict[str, np.ndarray] = {}

    def _view(self, dt: str) -> np.ndarray:
        v = self._views.get(dt)
        if v is None:
            v = self._views[dt] = np.frombuffer(self._buf, dtype=dt,
                                                count=len(self._buf) // np.dtype(dt).itemsize)
        return v

    def count(self, group: str) -> int:
        return self._rows[group].shape[0]

    def message(self, group: str) -> np.ndarray:
        """The message index of each row of ``group``."""
        return self._rows[group][:, 0]

    def parent(self, group: str) -> np.ndarray:
        """The row of the enclosing group of each row of ``group``."""
        return self._rows[group][:, 1]

    def _where(self, leaf: Leaf) -> tuple[np.ndarray, np.ndarray]:
        rows = self._rows[leaf.group]
        base = rows[:, 2 + leaf.slot]
        rel = np.asarray(leaf.rel, dtype=np.int64)[(base - 4) & 7]
        msg = rows[:, 0]
        return self._starts[msg] + base + rel, self._little[msg]

    def get(self, path: str) -> np.ndarray:
        """The values of one wanted primitive field, one per row of its group (a fixed
        array: one row of ``count`` values)."""
        leaf = self._lay.leaves[path]
        if leaf.prim == "string":
            return self._strings(leaf)
        at, le = self._where(leaf)
        dt = DTYPE[leaf.prim]
        s = PRIM_SIZE[leaf.prim]
        if leaf.count > 1:
            idx = at[:, None] + s * np.arange(leaf.count)
        else:
            idx = at
        out = self._view("<" + dt)[idx // s]
        if s > 1 and not np.all(le):
            be = self._view(">" + dt)[idx // s]
            out = np.where(~le if idx.ndim == 1 else ~le[:, None], be, out)
        return out.astype(dt)

    def _path_of(self, leaf: Leaf, row: int) -> str:
        """The field of one row with its indices (``transforms[2].child_frame_id``)."""
        path, group = leaf.path, leaf.group
        while group:
            parents = self._rows[group][:, 1]
            k = row - int(np.searchsorted(parents, parents[row]))
            head = group[:-2]
            path = f"{head}[{k}]{path[len(group):]}"
            row, group = int(parents[row]), self._lay.groups[group].parent
        return path

    def _strings(self, leaf: Leaf) -> np.ndarray:
        """Strings as the reference reads them: a length ≤ 1 is ``""``, else the bytes
        before the terminator, as UTF-8."""
        rows = self._rows[leaf.group]
        msg, pos, ln = rows[:, 0], rows[:, 2 + leaf.slot], rows[:, 3 + leaf.slot]
        out = np.empty(rows.shape[0], dtype=object)
        seen: dict[bytes, str] = {}
        for i in range(rows.shape[0]):
            L = int(ln[i])
            if L <= 1:
                out[i] = ""
                continue
            p = int(pos[i])
            raw = self._payloads[int(msg[i])][p:p + L - 1]
            s = seen.get(raw)
            if s is None:
                try:
                    s = seen[raw] = raw.decode("utf-8")
                except UnicodeDecodeError as exc:
                    err = CdrError(f"not UTF-8 ({exc.reason})", self._path_of(leaf, i))
                    err.index = int(msg[i])
                    raise err from None
            out[i] = s
        return out
