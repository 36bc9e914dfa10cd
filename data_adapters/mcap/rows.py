"""The adapter's intermediate rows: what every message type is reduced to before assembly.

All times are ns on the file's clock; positions in m, quaternions (x, y, z, w), velocities in
m/s, each in the frame named next to it. Rows are kept as columns (:class:`Table`): a message
decoder appends one row at a time (:meth:`Table.add`, from the dataclasses below) or a batch of
arrays (:meth:`Table.extend`, the CDR column decoder), so a clip's rows cost a few numbers
each, not a Python object each."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Transform:
    t_ns: int
    parent: str
    child: str
    pos: tuple
    quat: tuple
    static: bool = False


@dataclass
class EgoRow:
    """Pose of ``child`` in ``parent`` (``child`` empty: the rig, as for PoseInFrame);
    ``vel_body`` = linear velocity in the child frame when the message records one
    (Odometry)."""

    t_ns: int
    parent: str
    child: str
    pos: tuple
    quat: tuple
    vel_body: tuple | None = None


@dataclass
class BoxRow:
    """One box in ``frame`` at ``t_ns``; ``vel`` = velocity in ``frame`` axes, or None."""

    t_ns: int
    frame: str
    track_id: str
    label: str
    center: tuple
    quat: tuple
    size: tuple  # length, width, height (height NaN when unknown)
    vel: tuple | None = None
    source: str | None = None
    yaw_hint: float | None = None  # an exact yaw the writer stored (world frame)
    missing: str = ""  # "z", "height": placeholders
    vel_in_box_axes: bool = False  # ``vel`` is along the box's own axes (Autoware twists)


# column name → (numpy dtype, width); ``has_X``: whether the row's ``X`` was not None (a
# float column holds NaN for None)
TRANSFORM_COLUMNS = {"t_ns": ("i8", 1), "parent": ("O", 1), "child": ("O", 1),
                     "pos": ("f8", 3), "quat": ("f8", 4), "static": ("?", 1)}
EGO_COLUMNS = {"t_ns": ("i8", 1), "parent": ("O", 1), "child": ("O", 1), "pos": ("f8", 3),
               "quat": ("f8", 4), "vel_body": ("f8", 3), "has_vel_body": ("?", 1)}
BOX_COLUMNS = {"t_ns": ("i8", 1), "frame": ("O", 1), "track_id": ("O", 1), "label": ("O", 1),
               "center": ("f8", 3), "quat": ("f8", 4), "size": ("f8", 3), "vel": ("f8", 3),
               "source": ("O", 1), "yaw_hint": ("f8", 1), "missing": ("O", 1),
               "vel_in_box_axes": ("?", 1)}
_FLUSH = 1 << 16  # single rows are packed into arrays every this many


class Table:
    """Append-only columns; :meth:`columns` returns them as numpy arrays (width > 1: 2-D)."""

    def __init__(self, spec: dict[str, tuple[str, int]]) -> None:
        self.spec = spec
        self._chunks: list[dict[str, np.ndarray]] = []
        self._pending: list[Any] = []
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def add(self, row: Any) -> None:
        """One row: a dataclass with (at least) the columns' names as attributes."""
        self._pending.append(row)
        self._n += 1
        if len(self._pending) >= _FLUSH:
            self._flush()

    def extend(self, **cols: np.ndarray) -> None:
        """A batch of rows, one array per column (all columns, equal lengths)."""
        self._flush()
        n = len(next(iter(cols.values())))
        if n:
            self._chunks.append({k: self._as(k, cols[k]) for k in self.spec})
            self._n += n

    def take(self, other: Table, **fill: Any) -> None:
        """Move the rows of ``other`` (same columns) here, without copying them; ``fill``:
        columns set to one value in all of them."""
        other._flush()
        self._flush()
        for chunk in other._chunks:
            n = len(chunk["t_ns"])
            self._chunks.append({**chunk, **{k: np.full(n, v) for k, v in fill.items()}})
            self._n += n
        other._chunks, other._n = [], 0

    def _as(self, name: str, values: Any) -> np.ndarray:
        dt, width = self.spec[name]
        if dt == "O":
            out = np.empty(len(values), dtype=object)
            out[:] = values
            return out
        return np.asarray(values, dtype=dt).reshape((-1, width) if width > 1 else (-1,))

    def _flush(self) -> None:
        rows, self._pending = self._pending, []
        if not rows:
            return
        cols = {}
        for name, (dt, width) in self.spec.items():
            if name.startswith("has_"):
                vals = [getattr(r, name[4:]) is not None for r in rows]
            elif dt == "f8":
                nan = (np.nan,) * width if width > 1 else np.nan
                vals = [nan if (v := getattr(r, name)) is None else v for r in rows]
            else:
                vals = [getattr(r, name) for r in rows]
            cols[name] = self._as(name, vals)
        self._chunks.append(cols)

    def pop_columns(self) -> dict[str, np.ndarray]:
        """:meth:`columns`, handed over: the table is left empty (the caller may change the
        arrays in place)."""
        cols = self.columns()
        self._chunks, self._n = [], 0
        return cols

    def columns(self) -> dict[str, np.ndarray]:
        self._flush()
        if len(self._chunks) != 1:
            out = {}
            for k in self.spec:  # one column at a time, its pieces freed as it is joined
                out[k] = np.concatenate([c.pop(k) for c in self._chunks] or [self._as(k, [])])
            self._chunks = [out]
        return self._chunks[0]


@dataclass
class Extracted:
    transforms: Table = field(default_factory=lambda: Table(TRANSFORM_COLUMNS))
    ego: Table = field(default_factory=lambda: Table(EGO_COLUMNS))
    boxes: Table = field(default_factory=lambda: Table(BOX_COLUMNS))
    box_msg_times: list[int] = field(default_factory=list)  # ns, for the label span
    warnings: list[str] = field(default_factory=list)
