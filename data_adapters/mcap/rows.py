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


@dataclass
class StateRow:
    """One ``navsim.EgoState``: ``ref`` is its ``t_us`` (µs, clip clock), or with
    ``from_stamp`` its ``timestamp`` (ns, file clock); vx, vy, speed, yaw NaN when absent or
    null; ``z_invalid``: ``pose_z_valid`` is false."""

    ref: int
    from_stamp: bool
    vx: float
    vy: float
    speed: float
    yaw: float
    z_invalid: bool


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
STATE_COLUMNS = {"ref": ("i8", 1), "from_stamp": ("?", 1),
                 "vx": ("f8", 1), "vy": ("f8", 1), "speed": ("f8", 1), "yaw": ("f8", 1),
                 "z_invalid": ("?", 1)}
_FLUSH = 1 << 13  # single rows are packed into the columns every this many


class Table:
    """Append-only columns; :meth:`columns` returns them as numpy arrays (width > 1: 2-D).

    Each column is one array grown by doubling, so appending is amortised O(1) and reading
    needs no concatenation; the unused tail of an array is never written, and the pages of a
    large array that are never written cost no memory."""

    def __init__(self, spec: dict[str, tuple[str, int]]) -> None:
        self.spec = spec
        self._cols = {k: self._empty(k, 0) for k in spec}
        self._pending: list[Any] = []
        self._n = 0
        self._same: dict[Any, Any] = {}  # one object per distinct text (labels, frames, ids)

    def __len__(self) -> int:
        return self._n + len(self._pending)

    def _empty(self, name: str, n: int) -> np.ndarray:
        dt, width = self.spec[name]
        return np.empty((n, width) if width > 1 else (n,), dtype=dt)

    def add(self, row: Any) -> None:
        """One row: a dataclass with (at least) the columns' names as attributes."""
        self._pending.append(row)
        if len(self._pending) >= _FLUSH:
            self._flush()

    def extend(self, **cols: Any) -> None:
        """A batch of rows, one array (or sequence) per column (all columns, equal lengths)."""
        self._flush()
        self._write(cols)

    def _write(self, cols: dict[str, Any]) -> None:
        n = len(next(iter(cols.values())))
        if n == 0:
            return
        cap = len(next(iter(self._cols.values())))
        if self._n + n > cap:
            new_cap = max(self._n + n, 2 * cap, 1024)
            for k, old in self._cols.items():
                grown = self._empty(k, new_cap)
                grown[:self._n] = old[:self._n]
                self._cols[k] = grown
        for k, col in self._cols.items():
            col[self._n:self._n + n] = cols[k]
        self._n += n

    def take(self, other: Table, **fill: Any) -> None:
        """Move the rows of ``other`` (same columns) here (without a copy when this table is
        empty); ``fill``: columns set to one value in all of them."""
        cols = other.pop_columns()
        for k, v in fill.items():
            cols[k][:] = v
        if self._n == 0 and not self._pending:
            self._cols, self._n = cols, len(next(iter(cols.values())))
        else:
            self.extend(**cols)

    def _flush(self) -> None:
        rows, self._pending = self._pending, []
        if not rows:
            return
        cols = {}
        for name, (dt, width) in self.spec.items():
            if name.startswith("has_"):
                cols[name] = [getattr(r, name[4:]) is not None for r in rows]
            elif dt == "f8":
                nan = (np.nan,) * width if width > 1 else np.nan
                cols[name] = [nan if (v := getattr(r, name)) is None else v for r in rows]
            elif dt == "O":
                same = self._same
                cols[name] = [same.setdefault(v, v) for v in (getattr(r, name) for r in rows)]
            else:
                cols[name] = [getattr(r, name) for r in rows]
        self._write(cols)

    def pop_columns(self) -> dict[str, np.ndarray]:
        """:meth:`columns`, handed over: the table is left empty (the caller may change the
        arrays in place)."""
        cols = self.columns()
        self._cols, self._n = {k: self._empty(k, 0) for k in self.spec}, 0
        return cols

    def columns(self) -> dict[str, np.ndarray]:
        self._flush()
        return {k: v[:self._n] for k, v in self._cols.items()}


@dataclass
class Extracted:
    transforms: Table = field(default_factory=lambda: Table(TRANSFORM_COLUMNS))
    ego: Table = field(default_factory=lambda: Table(EGO_COLUMNS))
    boxes: Table = field(default_factory=lambda: Table(BOX_COLUMNS))
    box_msg_times: list[int] = field(default_factory=list)  # ns, for the label span
    states: Table = field(default_factory=lambda: Table(STATE_COLUMNS))
    warnings: list[str] = field(default_factory=list)
