"""Intermediate rows + tf tree → canonical ego poses and obstacles (world frame).

Ego: from a pose topic (pose of the rig in its message frame, lifted to the world through the
tf tree when that frame is not the world) or, without one, from the tf chain world → rig at the
times of its densest time-series edge. An Odometry twist (body frame) is rotated to the world:
``v_world = R(q_world_rig) · v_body``; recorded ``vx``, ``vy`` are its planar components and
``speed = hypot(vx, vy)``.

Boxes: a box in a frame other than the world is lifted with the chain world → frame at the box's
own time (the rig frame resolves through the ego track); its velocity is rotated likewise (not
compensated for the frame's own motion). Times are ``round((t_ns − time_offset_ns) / 1000)`` µs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from data_adapters import _rigid
from data_adapters.canonical import EgoPoses, Obstacles
from data_adapters.errors import InputError
from data_adapters.mcap.frames import TfTree, unit
from data_adapters.mcap.rows import Extracted, Table

_YAW_TOL = 1e-6  # rad; an explicit yaw must agree with the quaternion's yaw
_OBS_FIELDS = {f.name for f in dataclasses.fields(Obstacles)}


def ns_to_us(ns: np.ndarray | int, off: int) -> np.ndarray:
    d = np.asarray(ns, dtype=np.int64) - np.int64(off)
    return (d + 500) // 1000


def assemble_ego(path: str, table: Table, tree: TfTree, states: Table, world: str,
                 rig: str, off: int, topic: str, hint: str) -> tuple[EgoPoses, list[str]]:
    """The ego track in ``world`` (µs on the clip clock: ``off`` ns offset) from the pose rows
    of the rig frame, else sampled from the tf chain ``world``→``rig``; ``states`` override the
    velocities. Also the notes to warn with."""
    notes = tree.finish()
    vel = None
    rows = table.pop_columns()
    mine = (rows["child"] == "") | (rows["child"] == rig)
    if len(table) and not np.any(mine):
        kids = sorted(set(rows["child"]))
        raise InputError(f"the poses on '{topic}' are of frame(s) {', '.join(kids)}, not the "
                         f"rig frame '{rig}' (set -o rig_frame=…)", file=path,
                         field="child_frame_id")
    if not np.all(mine):  # other transforms (sensor extrinsics)
        rows = {k: v[mine] for k, v in rows.items()}
    if np.any(mine):
        t, pos, q, vel = _ego_from_poses(path, rows, tree, world, off, topic)
    else:
        t, pos, q = _ego_from_tf(path, tree, world, rig, topic, hint, notes)
    if t.size == 0:
        raise InputError(f"no ego pose messages on '{topic}'", file=path)
    t, pos, q, vel = _sorted_unique(path, topic, t, pos, q, vel)
    norms = np.linalg.norm(q, axis=1)
    bad = ~np.isfinite(np.concatenate([pos, q], axis=1)).all(axis=1) | (norms < 1e-9)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"non-finite ego pose or zero quaternion at t_us={t[i]}", file=path,
                         field=topic)
    q = unit(q)
    yaw = _rigid.yaw_from_quat(q)
    z = pos[:, 2].copy()
    vx = vy = speed = None
    if vel is not None:
        vw = _rigid.quat_rotate(q, vel)
        vx, vy = vw[:, 0].copy(), vw[:, 1].copy()
        speed = np.hypot(vx, vy)
    if len(states):
        vx, vy, speed = _join_states(path, states, t, yaw, z, off, vx, vy, speed)
    ego = EgoPoses(t_us=t, x=pos[:, 0].copy(), y=pos[:, 1].copy(), yaw=yaw,
                   z=None if np.all(np.isnan(z)) else z, vx=vx, vy=vy, speed=speed)
    if np.any(mine):  # boxes in the rig frame resolve through the ego track
        tree.add_track(world, rig, _rigid.PoseTrack(t, pos, q))
    return ego, notes


def _ego_from_poses(path: str, rows: dict[str, np.ndarray], tree: TfTree, world: str,
                    off: int, topic: str
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Times (µs), positions and quaternions in ``world`` and body velocities (or None) of
    the pose rows (columns, :data:`~.rows.EGO_COLUMNS`); poses in another parent frame go
    through the tf tree."""
    vel = None
    t = ns_to_us(rows["t_ns"], off)
    pos, q = rows["pos"].copy(), rows["quat"].copy()
    if np.any(rows["has_vel_body"]):
        vel = rows["vel_body"].copy()
    for parent in sorted(set(rows["parent"]) - {world}):
        sel = rows["parent"] == parent
        got = tree.lookup(world, parent, t[sel])
        if got is None:
            raise InputError(f"ego poses on '{topic}' are in frame '{parent}', and no "
                             f"transform chain leads from '{world}' to it (frames: "
                             f"{', '.join(sorted(tree.frames())) or 'none'}); set "
                             f"-o world_frame=…", file=path, field="frame_id")
        pw, qw, ok = got
        if not np.all(ok):
            i = int(np.flatnonzero(~ok)[0])
            raise InputError(f"ego pose at t_us={t[sel][i]} on '{topic}' is in frame "
                             f"'{parent}' but the transforms to '{world}' do not cover that "
                             f"time", file=path, field="timestamp")
        pos[sel] = pw + _rigid.quat_rotate(qw, pos[sel])
        q[sel] = _rigid.quat_mul(qw, _rigid.quat_normalize(q[sel]))
    return t, pos, q, vel


def _ego_from_tf(path: str, tree: TfTree, world: str, rig: str, topic: str, hint: str,
                 notes: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (µs), positions and quaternions of ``rig`` in ``world`` at the chain's sample
    times; samples the other transforms do not cover are dropped (and noted)."""
    times = tree.sample_times(world, rig)
    if times is None:
        path_ok = tree.path(world, rig) is not None
        raise InputError(
            (f"no ego pose: the transforms {world}→{rig} are all static" if path_ok else
             f"no ego pose: no pose topic, and no transform chain {world}→{rig} on "
             f"'{topic}' (frames: {', '.join(sorted(tree.frames())) or 'none'})") + hint,
            file=path)
    tt = np.asarray(times, dtype=np.int64)
    pos, q, ok = tree.lookup(world, rig, tt)
    if not np.all(ok):
        notes.append(f"{int((~ok).sum())} of {ok.size} ego samples dropped: the other "
                     f"transforms of the chain {world}→{rig} do not cover their times")
    return tt[ok], pos[ok], q[ok]  # the tree's times are µs already


def _sorted_unique(path: str, topic: str, t: np.ndarray, pos: np.ndarray, q: np.ndarray,
                   vel: np.ndarray | None):
    """The samples sorted by time, exact repeats of a sample dropped; two different poses at
    one time are an error."""
    order = np.argsort(t, kind="stable")
    t, pos, q = t[order], pos[order], q[order]
    vel = None if vel is None else vel[order]
    arr = np.concatenate([pos, q], axis=1)
    dup = np.flatnonzero(np.diff(t) == 0)
    if dup.size:
        same = np.all(arr[dup] == arr[dup + 1], axis=1)
        if not np.all(same):
            raise InputError(f"two different ego poses at t_us={t[dup[~same][0]]} on '{topic}'",
                             file=path, field="timestamp")
        keep = np.ones(t.size, dtype=bool)
        keep[dup + 1] = False
        t, pos, q = t[keep], pos[keep], q[keep]
        vel = None if vel is None else vel[keep]
    return t, pos, q, vel


def _join_states(path: str, states: Table, t, yaw, z, off, vx, vy, speed):
    """navsim.EgoState samples joined on t_us (they override the odometry's velocity; a
    state without a pose at its time carries nothing we use; a later state at one time
    replaces an earlier one)."""
    st = states.pop_columns()
    ref = st["ref"].copy()
    stamped = st["from_stamp"]
    ref[stamped] = ns_to_us(ref[stamped], off)  # µs on the clip clock
    ref = ref.tolist()
    idx = {int(tt): i for i, tt in enumerate(t)}
    at = [idx.get(r, -1) for r in ref]
    out = [np.full(t.size, np.nan) for _ in range(3)]
    cols = [st[key].tolist() for key in ("vx", "vy", "speed", "yaw")]
    z_invalid = st["z_invalid"]
    for k in [k for k, i in enumerate(at) if i >= 0]:
        i = at[k]
        for arr, col in zip(out, cols):
            arr[i] = col[k]
        yw = cols[3][k]
        if not math.isnan(yw):
            if abs(_rigid.wrap_angle(yw - yaw[i])) > _YAW_TOL:
                raise InputError(f"ego state yaw {yw} disagrees with the pose orientation "
                                 f"(yaw {yaw[i]}) at t_us={ref[k]}", file=path, row=k,
                                 field="yaw")
            yaw[i] = yw
        if z_invalid[k]:
            z[i] = np.nan
    res = [None if np.all(np.isnan(a)) else a for a in out]
    if all(r is None for r in res):
        return vx, vy, speed
    return tuple(res)


def _split_duplicates(tid: np.ndarray, t: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, list]:
    """Ids with two boxes at one time → sub-tracks ``id#1``, ``id#2`` …, linked over time by
    nearest centre (greedy, in order of distance)."""
    out = tid.copy()
    notes = []
    key = np.lexsort((t, tid))
    dup_ids = set()
    for a, b in zip(key[:-1], key[1:]):
        if tid[a] == tid[b] and t[a] == t[b]:
            dup_ids.add(tid[a])
    for did in sorted(dup_ids):
        idx = np.flatnonzero(tid == did)
        last: list[np.ndarray] = []  # last centre of each sub-track
        for tt in np.unique(t[idx]):
            now = idx[t[idx] == tt]
            pairs = sorted((float(np.hypot(*(c[i, :2] - last[s][:2]))), s, i)
                           for i in now for s in range(len(last)))
            taken_s, taken_i = set(), set()
            for _, s, i in pairs:
                if s not in taken_s and i not in taken_i:
                    taken_s.add(s)
                    taken_i.add(i)
                    out[i] = f"{did}#{s + 1}"
                    last[s] = c[i]
            for i in now:
                if i not in taken_i:
                    last.append(c[i])
                    out[i] = f"{did}#{len(last)}"
        notes.append(f"entity id '{did}' is shared by {len(last)} boxes at one time; read as "
                     f"distinct tracks {did}#1…#{len(last)}")
    return out, notes


_BLOCK = 1 << 16  # boxes moved to the world frame at a time
JUMP_SPEED = 60.0  # m/s: faster steps within one id are two instances sharing it


def _split_jumps(tid: np.ndarray, t: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, list]:
    """Cut a track where consecutive observations imply more than :data:`JUMP_SPEED` (a shared
    id taken over by another instance); the later part becomes ``id~2``, ``id~3`` …"""
    out = tid.copy()
    notes = []
    for did in sorted(set(tid)):
        idx = np.flatnonzero(tid == did)
        if idx.size < 2:
            continue
        idx = idx[np.argsort(t[idx], kind="stable")]
        dt = np.diff(t[idx]) * 1e-6
        step = np.hypot(*(np.diff(c[idx, :2], axis=0).T))
        cut = np.flatnonzero(step > JUMP_SPEED * np.maximum(dt, 1e-6))
        if cut.size == 0:
            continue
        part = np.zeros(idx.size, dtype=int)
        part[cut + 1] = 1
        part = np.cumsum(part)
        for i, k in zip(idx, part):
            if k:
                out[i] = f"{did}~{k + 1}"
        notes.append(f"track '{did}' jumps faster than {JUMP_SPEED:g} m/s {cut.size} time(s); "
                     f"read as {cut.size + 1} tracks {did}, {did}~2…")
    return out, notes


def assemble_boxes(path: str, ex: Extracted, tree: TfTree, world: str, off: int, topic: str,
                   duplicate_ids: str) -> tuple[Obstacles, tuple[int, int] | None, list[str]]:
    """The boxes of ``ex`` in ``world`` (µs on the clip clock: ``off`` ns offset), their time
    span (with the box messages' own, None without any) and the notes to warn with.
    ``duplicate_ids``: "split" reads an id shared by two boxes at one time, or jumping faster
    than :data:`JUMP_SPEED`, as distinct tracks; otherwise two boxes at one time are an error."""
    span = None
    if ex.box_msg_times:
        mt = ns_to_us(ex.box_msg_times, off)
        span = (int(mt.min()), int(mt.max()))
    if not len(ex.boxes):
        return Obstacles.empty(), span, []
    rows = ex.boxes.pop_columns()  # (changed in place below)
    t = ns_to_us(rows["t_ns"], off)
    tid, c, q, size = rows["track_id"], rows["center"], rows["quat"], rows["size"]
    vel, hint, frames = rows["vel"], rows["yaw_hint"], rows["frame"]
    norms = np.linalg.norm(q, axis=1)
    bad = ~np.isfinite(c).all(axis=1) | ~np.isfinite(q).all(axis=1) | (norms < 1e-9)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"non-finite box pose or zero quaternion (track '{tid[i]}', "
                         f"t_us={t[i]}) on '{topic}'", file=path, field="pose")
    q = unit(q)
    local = rows["vel_in_box_axes"]
    if np.any(local):  # a twist along the box's own axes → the message frame's axes
        vel[local] = _rigid.quat_rotate(q[local], vel[local])
    _boxes_to_world(path, topic, tree, world, frames, t, tid, c, q, vel, hint)
    yaw = _box_yaw(path, q, hint, tid, t)
    z = c[:, 2].copy()
    height = size[:, 2].copy()
    for i in np.flatnonzero(rows["missing"] != ""):
        parts = set(rows["missing"][i].split(","))
        if "z" in parts:
            z[i] = np.nan
        if "height" in parts:
            height[i] = np.nan
    tid, notes = _track_ids(path, topic, tid, t, c, duplicate_ids)
    for key, col in (("length", 0), ("width", 1)):
        badsz = ~(size[:, col] > 0) | ~np.isfinite(size[:, col])
        if np.any(badsz):
            i = int(np.flatnonzero(badsz)[0])
            raise InputError(f"box {key} must be positive, got {size[i, col]} (track "
                             f"'{tid[i]}', t_us={t[i]}) on '{topic}'", file=path, field="size")
    src = rows["source"]
    kw = dict(t_us=t, track_id=tid, label_class=rows["label"],
              x=c[:, 0].copy(), y=c[:, 1].copy(), yaw=yaw, length=size[:, 0].copy(),
              width=size[:, 1].copy(), z=None if np.all(np.isnan(z)) else z,
              height=None if np.all(np.isnan(height)) else height,
              source=None if all(s is None for s in src) else src)
    if "vx" in _OBS_FIELDS and np.any(np.isfinite(vel[:, :2])):
        kw["vx"], kw["vy"] = vel[:, 0].copy(), vel[:, 1].copy()
    obs = Obstacles(**kw)
    lo, hi = int(t.min()), int(t.max())
    span = (lo, hi) if span is None else (min(span[0], lo), max(span[1], hi))
    return obs, span, notes


def _boxes_to_world(path: str, topic: str, tree: TfTree, world: str, frames: np.ndarray,
                    t: np.ndarray, tid: np.ndarray, c: np.ndarray, q: np.ndarray,
                    vel: np.ndarray, hint: np.ndarray) -> None:
    """Centres ``c``, orientations ``q`` and velocities ``vel`` of the boxes in other frames
    than ``world`` moved into it, in place (their yaw hints dropped)."""
    for fr in sorted(set(frames) - {world}):
        sel = frames == fr
        got = tree.lookup(world, fr, t[sel])
        if got is None:
            i0 = int(np.flatnonzero(frames == fr)[0])
            raise InputError(f"box of track '{tid[i0]}' on '{topic}' is in unknown frame "
                             f"'{fr}' (no transform chain to '{world}'; frames: "
                             f"{', '.join(sorted(tree.frames())) or 'none'})", file=path,
                             field="frame_id")
        pw, qw, ok = got
        if not np.all(ok):
            i = int(np.flatnonzero(frames == fr)[np.flatnonzero(~ok)[0]])
            raise InputError(f"box of track '{tid[i]}' at t_us={t[i]} is in frame '{fr}' but "
                             f"the ego poses / transforms do not cover that time", file=path,
                             field="timestamp")
        idx = np.arange(len(frames))[sel]
        for lo in range(0, idx.size, _BLOCK):  # blocks bound the temporaries
            b, w = idx[lo:lo + _BLOCK], slice(lo, lo + _BLOCK)
            c[b] = pw[w] + _rigid.quat_rotate(qw[w], c[b])
            q[b] = _rigid.quat_mul(qw[w], q[b])
            vel[b] = _rigid.quat_rotate(qw[w], vel[b])
        hint[sel] = np.nan  # a yaw hint is only meaningful in the world frame


def _box_yaw(path: str, q: np.ndarray, hint: np.ndarray, tid: np.ndarray,
             t: np.ndarray) -> np.ndarray:
    """Box yaw (rad, world) from the orientations, the exact yaw hints where given (they must
    agree with the orientation to :data:`_YAW_TOL`)."""
    yaw = _rigid.yaw_from_quat(q)
    has = np.isfinite(hint)
    if np.any(has):
        diff = np.abs(_rigid.wrap_angle(hint[has] - yaw[has]))
        if np.any(diff > _YAW_TOL):
            i = int(np.flatnonzero(has)[np.argmax(diff)])
            raise InputError(f"box yaw metadata {hint[i]} disagrees with the cube orientation "
                             f"(track '{tid[i]}', t_us={t[i]})", file=path, field="yaw")
        yaw[has] = hint[has]
    return yaw


def _track_ids(path: str, topic: str, tid: np.ndarray, t: np.ndarray, c: np.ndarray,
               duplicate_ids: str) -> tuple[np.ndarray, list[str]]:
    """The track ids, with shared ids split into distinct tracks under ``duplicate_ids`` =
    "split" (else two boxes of one id at one time are an error), and the notes on it."""
    notes: list[str] = []
    order = np.lexsort((t, tid))
    dup = (tid[order][1:] == tid[order][:-1]) & (np.diff(t[order]) == 0)
    if np.any(dup):
        if duplicate_ids != "split":
            i = order[int(np.flatnonzero(dup)[0]) + 1]
            raise InputError(f"track '{tid[i]}' has two boxes at t_us={t[i]} on '{topic}' "
                             f"(-o duplicate_ids=split reads them as distinct tracks)",
                             file=path, field="id")
        tid, notes = _split_duplicates(tid, t, c)
    if duplicate_ids == "split":  # shared ids may also join instances one after the other
        tid, more = _split_jumps(tid, t, c)
        notes += more
    return tid, notes
