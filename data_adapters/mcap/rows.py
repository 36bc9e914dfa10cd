"""The adapter's intermediate rows: what every message type is reduced to before assembly.

All times are ns on the file's clock; positions in m, quaternions (x, y, z, w), velocities in
m/s, each in the frame named next to it."""

from __future__ import annotations

from dataclasses import dataclass, field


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
class Extracted:
    transforms: list[Transform] = field(default_factory=list)
    ego: list[EgoRow] = field(default_factory=list)
    boxes: list[BoxRow] = field(default_factory=list)
    box_msg_times: list[int] = field(default_factory=list)  # ns, for the label span
    warnings: list[str] = field(default_factory=list)
