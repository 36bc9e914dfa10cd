"""Issue 13, case 3 — wrong frames are scored as valid: world-frame predictions, swapped x/y
and a mirrored y axis passed `score` without a word
(docs/protocol.md#10-plausibility-checks)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from metrics.config import DEFAULT
from navsim_lite.cli import main
from navsim_lite.plausibility import observation_flags
from navsim_lite.synthetic import make_clip

from .trustdata import make_inputs, mirror_y, swap_xy, transformed, world_offset


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    root = tmp_path_factory.mktemp("plaus")
    p = make_inputs(root)
    p["root"] = root
    for name, fn in (("world", world_offset), ("swap", swap_xy), ("mirror", mirror_y)):
        p[name] = transformed(p["expert"], root / f"{name}.parquet", fn)
    return p


def _run(env, name, *extra):
    out = env["root"] / f"run_{name}{'_'.join(extra)}"
    rc = main(["score", str(env[name]), "--data", str(env["data"]), "--out", str(out),
               "--backend", "serial", *extra])
    s = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() \
        else None
    return rc, s


def _raised(s):
    return {k for k, v in s["plausibility"]["checks"].items() if v["warning"]}


def test_expert_and_baseline_raise_nothing(env, capsys):
    for name in ("expert", "constant_velocity"):
        rc, s = _run(env, name)
        assert rc == 0 and _raised(s) == set() and not s["plausibility"]["world_frame"]
        assert s["plausibility"]["n_checked"] == s["n_scored"]
    assert "Plausibility: no check above its threshold" in capsys.readouterr().out


def test_world_frame_is_flagged_loudly(env, capsys):
    rc, s = _run(env, "world")
    assert rc == 0
    cap = capsys.readouterr()
    assert "WORLD-FRAME" in cap.err and "WORLD-FRAME" in cap.out
    assert s["plausibility"]["world_frame"] is True
    assert {"first_waypoint", "speed"} <= _raised(s)
    assert s["plausibility"]["checks"]["first_waypoint"]["n"] == s["n_scored"]
    capsys.readouterr()
    main(["report", str(env["root"] / "run_world")])
    assert "world-frame" in capsys.readouterr().out.splitlines()[0]


def test_swapped_axes_are_flagged(env):
    rc, s = _run(env, "swap")
    assert rc == 0 and {"swapped_axes", "path_direction"} <= _raised(s)
    assert "mirrored_y" not in _raised(s)


def test_mirrored_y_is_flagged(env):
    rc, s = _run(env, "mirror")
    assert rc == 0 and _raised(s) == {"mirrored_y"}
    # only where the recorded future curves: the curve clip, not the straight ones
    c = s["plausibility"]["checks"]["mirrored_y"]
    assert 0 < c["n"] < s["n_scored"] and c["example"][0].startswith("curve")


def test_strict_makes_them_errors(env, capsys):
    rc, s = _run(env, "swap", "--strict")
    assert rc == 2 and s is None
    assert "--strict" in capsys.readouterr().err
    rc, s = _run(env, "expert", "--strict")
    assert rc == 0


def test_html_report_shows_them_at_the_top(env, tmp_path):
    pytest.importorskip("matplotlib")
    if not (env["root"] / "run_world" / "summary.json").exists():
        _run(env, "world")
    out = tmp_path / "r.html"
    assert main(["report", str(env["root"] / "run_world"), "--out", str(out)]) == 0
    doc = out.read_text()
    box = doc.index('class="warnbox"')
    assert box < doc.index('id="tables"') and "world-frame" in doc[box:box + 2000]


# -- per-observation thresholds, hand-derived ---------------------------------------------------
def _flags(speed_xy, path_xy=None, t0=2_000_000, clip=None):
    clip = clip or make_clip("straight", "s_000")
    if path_xy is None:
        path_xy = np.stack([np.arange(1.0, 31.0), np.zeros(30)], -1)
    f = observation_flags(clip, np.array([t0]), path_xy[None], speed_xy[None], DEFAULT)
    return {k: bool(v[0]) for k, v in f.items()}


def _const(v, n=30, dt=0.1):
    return np.stack([v * dt * np.arange(1, n + 1), np.zeros(n)], -1)


def test_speed_threshold():
    clip = make_clip("straight", "s_000")
    v0 = float(np.interp(2e6, clip.ego.t_us, clip.ego.speed))
    # constant speed at v0: nothing; 80 m/s from the first step: speed, accel, first waypoint
    assert not any(v for k, v in _flags(_const(v0), clip=clip).items() if k != "checked")
    f = _flags(_const(80.0), clip=clip)
    assert f["speed"] and f["acceleration"]
    # 69 m/s stays under the 70 m/s bound (accelerating to it is still flagged)
    assert not _flags(_const(69.0), clip=clip)["speed"]


def test_acceleration_threshold():
    clip = make_clip("straight", "s_000")
    v0 = float(np.interp(2e6, clip.ego.t_us, clip.ego.speed))
    t = 0.1 * np.arange(1, 31)
    for a, flagged in ((10.0, False), (20.0, True)):
        x = v0 * t + 0.5 * a * t ** 2  # constant acceleration a from v0
        assert _flags(np.stack([x, np.zeros(30)], -1), clip=clip)["acceleration"] is flagged


def test_first_waypoint_and_direction():
    clip = make_clip("straight", "s_000")
    speed = _const(float(np.interp(2e6, clip.ego.t_us, clip.ego.speed)))
    far_path = np.stack([np.arange(1.0, 31.0) + 7.0, np.zeros(30)], -1)
    assert _flags(speed, far_path, clip=clip)["first_waypoint"]
    back = np.stack([-np.arange(1.0, 31.0), np.zeros(30)], -1)
    assert _flags(speed, back, clip=clip)["path_direction"]
    side = np.stack([np.zeros(30), np.arange(1.0, 31.0)], -1)  # 90° to the left
    assert _flags(speed, side, clip=clip)["path_direction"]
    # 45° is a sharp but possible turn: not flagged
    diag = np.stack([np.arange(1.0, 31.0), np.arange(1.0, 31.0)], -1) / np.sqrt(2)
    assert not _flags(speed, diag, clip=clip)["path_direction"]


def test_sharded_run_reports_the_same_block(env, tmp_path):
    if not (env["root"] / "run_world" / "summary.json").exists():
        _run(env, "world")
    out = tmp_path / "sh"
    for i in range(3):
        assert main(["score", str(env["world"]), "--data", str(env["data"]), "--out", str(out),
                     "--shard", f"{i}/3", "--backend", "serial", "--quiet",
                     "--part-size", "10"]) == 0
    assert main(["merge", str(out), "--out", str(out), "--quiet"]) == 0
    merged = json.loads((out / "summary.json").read_text())["plausibility"]
    single = json.loads((env["root"] / "run_world" / "summary.json").read_text())
    assert merged == single["plausibility"]


# -- one pass over a part: the same flags and counts as clip by clip ---------------------------
def test_part_counts_equal_clip_by_clip_counting():
    from navsim_lite.plausibility import count_flags, part_counts

    rng = np.random.default_rng(3)
    clips = [make_clip(name, f"{name}_{i}", seed=i, speed_source=src)
             for i, (name, src) in enumerate((("curve", "speed"), ("straight", "none"),
                                              ("stopped_lead", "velocity")))]
    jobs = []
    for k, clip in enumerate(clips):
        t0 = np.arange(-2_000_000, 13_000_000, 500_000, dtype=np.int64)[k::2]  # some outside
        v = 10.0 * (1 + k)
        speed = _const(v)[None].repeat(len(t0), 0) + rng.normal(0, 0.05, (len(t0), 30, 2))
        speed[::3] = speed[::3, :, ::-1]  # swapped axes on every third observation
        speed[1::5, :, 0] *= 9  # implausibly fast on some
        path = np.stack([np.arange(1.0, 31.0), np.zeros(30)], -1)[None].repeat(len(t0), 0)
        path[2::4] *= -1  # pointing backwards on some
        jobs.append((clip, t0, path, speed))
    jobs.insert(1, (clips[0], np.zeros(0, np.int64), np.zeros((0, 30, 2)),
                    np.zeros((0, 30, 2))))  # a clip without observations
    acc = None
    for clip, t0, path, speed in jobs:
        acc = count_flags(clip.clip_id, t0, observation_flags(clip, t0, path, speed, DEFAULT),
                          acc)
    got = part_counts(jobs, DEFAULT)
    assert got == acc and list(got["examples"]) == list(acc["examples"])
    assert got["counts"]["swapped_axes"] and got["counts"]["speed"]
    assert got["counts"]["path_direction"] and 0 < got["n_checked"] < sum(len(j[1]) for j in jobs)


def test_compiled_loops_equal_the_numpy_expressions():
    from navsim_lite import check_kernels as kern

    rng = np.random.default_rng(7)
    for trial in range(30):
        n, ns = int(rng.integers(1, 60)), int(rng.integers(1, 50))
        scale = 10.0 ** rng.uniform(-3, 5)
        speed = rng.standard_normal((n, ns, 2)) * scale
        if trial % 5 == 0:
            speed[0, -1, 0] = np.nan  # numpy's max propagates it: so must the loop
        v0 = np.abs(rng.standard_normal(n)) * 10
        dt = float(rng.choice([0.05, 0.1, 0.25]))
        m = max(1, round(0.5 / dt))
        idx = np.arange(0, ns + 1, m)
        steps = np.full(max(idx.size - 1, 0), m * dt)
        if steps.size:
            steps[0] = m * dt / 2
        pts = np.concatenate([np.zeros((n, 1, 2)), speed], axis=1)
        seg, acc = kern.speed_accel_max(speed, v0, idx, m * dt, steps)
        want = np.hypot(*np.moveaxis(np.diff(pts, axis=1), -1, 0)).max(axis=1)
        assert np.array_equal(seg, want, equal_nan=True)
        if idx.size >= 2:
            win = np.hypot(*np.moveaxis(np.diff(pts[:, idx], axis=1), -1, 0)) / (m * dt)
            v = np.concatenate([v0[:, None], win], axis=1)
            want = (np.abs(np.diff(v, axis=1)) / steps).max(axis=1)
            assert np.array_equal(acc, want, equal_nan=True)
        rows = np.flatnonzero(rng.random(n) < 0.7)
        r = rows.size
        xw, yw = rng.standard_normal((2, r, ns)) * scale + 4e5
        x0, y0 = rng.standard_normal((2, r)) * scale + 4e5
        yaw = rng.uniform(-7, 7, r)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        dx, dy = xw - x0[:, None], yw - y0[:, None]
        ex, ey = c * dx + s * dy, -s * dx + c * dy
        sx, sy = speed[rows, :, 0], speed[rows, :, 1]
        got = kern.axis_errors(speed, rows, xw, yw, x0, y0, np.cos(yaw), np.sin(yaw))
        for g, w in zip(got, (np.hypot(sx - ex, sy - ey), np.hypot(sy - ex, sx - ey),
                              np.hypot(sx - ex, -sy - ey))):
            assert np.array_equal(g, w, equal_nan=True)


def _random_ego(rng, n, trial):
    """Egomotion with the cases the compiled pass must treat as numpy does: yaw jumps of
    ±π and beyond (np.unwrap's corrections, its ±π boundary), speed columns with NaN and
    infinite values, velocity-only and position-only speeds, one sample."""
    from data_adapters.canonical import EgoPoses

    t = np.cumsum(rng.integers(1, 12_000, n)).astype(np.int64) + int(rng.integers(-10**9, 10**9))
    yaw = np.cumsum(rng.normal(0, 0.05, n))
    jumps = rng.random(n) < 0.1
    yaw[jumps] += rng.choice([np.pi, -np.pi, 2 * np.pi, 3.5, -4.0], jumps.sum())
    if trial % 5 == 0 and n > 4:  # exactly ±π steps: np.unwrap's boundary rule
        yaw[1:5] = [np.pi, 0.0, -np.pi, 2 * np.pi]
    x, y = np.cumsum(rng.normal(0, 0.3, (2, n)), axis=1) + 3e5
    if trial % 8 == 2 and n > 4:  # a finite difference that overflows: nan_to_num's max
        x[n // 2], x[n // 2 + 1] = 1.7e308, -1.7e308
    if trial % 8 == 6 and n > 4:  # an infinite sample: np.interp's NaN fallbacks beside it
        x[rng.random(n) < 0.1] = np.inf
        x[n // 3:n // 3 + 2] = np.inf  # two in a row: NaN slope, equal ends
    kind = trial % 4
    sp = vx = vy = None
    if kind in (0, 3):
        sp = np.abs(rng.normal(10, 3, n))
        sp[rng.random(n) < 0.2] = np.nan
        if n > 2:
            sp[1] = np.inf
    if kind in (1, 3):
        vx, vy = rng.normal(0, 8, (2, n))
        vx[rng.random(n) < 0.2] = np.nan
    return EgoPoses(t, x, y, yaw, vx=vx, vy=vy, speed=sp)


def test_compiled_ego_pass_equals_numpy():
    """The one pass per clip (``check_ego.clip_ego_queries``: galloping searches from the
    previous answer, np.unwrap and sample_speeds per sample) gives numpy's values bit for bit:
    speed at every t0, pose at t0 and the recorded future of the full observations."""
    from navsim_lite import plausibility as pl

    rng = np.random.default_rng(11)
    for trial in range(80):
        n = 1 if trial % 20 == 6 else int(rng.integers(1, 300))  # one sample: speed unknown
        ego = _random_ego(rng, n, trial)
        m = int(rng.integers(1, 120))
        span = int(ego.t_us[-1] - ego.t_us[0])
        t0 = ego.t_us[0] + rng.integers(-span // 5 - 10, span + span // 5 + 10, m)
        if trial % 2:  # the scoring order: increasing t0, some exactly at samples
            t0 = np.sort(t0)
            t0[::7] = ego.t_us[rng.integers(0, n, t0[::7].size)]
        t0 = t0.astype(np.int64)
        offsets = np.round(np.arange(1, int(rng.integers(1, 40)) + 1)
                           * float(rng.choice([0.05, 0.1, 0.5])) * 1e6).astype(np.int64)
        full = (t0 >= ego.t_us[0]) & (t0 + offsets[-1] <= ego.t_us[-1])
        full &= rng.random(m) < 0.9
        r = int(full.sum())
        got = [np.full(m, -1.0)] + [np.full(r, -1.0) for _ in range(3)] + \
            [np.full((r, offsets.size), -1.0) for _ in range(2)]
        want = [np.full(m, -1.0)] + [np.full(r, -1.0) for _ in range(3)] + \
            [np.full((r, offsets.size), -1.0) for _ in range(2)]
        clip = type("C", (), {"ego": ego})()
        assert pl._compiled(ego)
        got = pl._ego_values([(clip,)], [m], t0, full, r, offsets)
        with np.errstate(over="ignore", invalid="ignore"):
            k = pl._ego_values_numpy(ego, t0, full, offsets, want[0], 0, want[1:])
        assert k == r
        for g, w in zip(got, want):
            assert np.array_equal(g, w, equal_nan=True), trial


def _axis_case(rng, r, ns):
    """Speed waypoints against a recorded future (world frame, ego at (x0, y0, yaw0)): as
    recorded plus noise, a third of them with x and y swapped, a third mirrored."""
    yaw0 = rng.uniform(-7, 7, r)
    x0, y0 = rng.uniform(-5e5, 5e5, (2, r))
    ex = np.cumsum(np.abs(rng.normal(1, 0.5, (r, ns))), axis=1) * rng.uniform(0, 3, (r, 1))
    ey = np.cumsum(rng.normal(0, 0.3, (r, ns)), axis=1)
    c, s = np.cos(yaw0)[:, None], np.sin(yaw0)[:, None]
    xw, yw = x0[:, None] + c * ex - s * ey, y0[:, None] + s * ex + c * ey
    speed = np.stack([ex, ey], -1) + rng.normal(0, 0.2, (r, ns, 2))
    speed[::3] = speed[::3, :, ::-1]
    speed[1::3, :, 1] *= -1
    return speed, np.arange(r), xw, yw, x0, y0, yaw0


def test_axis_flags_quick_decision_equals_the_exact_expressions():
    """``check_ego.axis_flags`` decides each row as numpy's exact expressions do, or leaves
    it undecided; part_flags then asks the exact expressions."""
    from navsim_lite import check_ego as kern
    from navsim_lite.plausibility import AXIS_GAIN, AXIS_MIN_M, axis_flags_exact

    rng = np.random.default_rng(5)
    n_flagged = 0
    for _trial in range(40):
        r, ns = int(rng.integers(1, 80)), int(rng.integers(1, 40))
        speed, rows, xw, yw, x0, y0, yaw0 = _axis_case(rng, r, ns)
        sw, mi, und = kern.axis_flags(speed, rows, xw, yw, x0, y0, yaw0, AXIS_GAIN,
                                      AXIS_MIN_M, kern.DECIDE_TOL)
        want_sw, want_mi = axis_flags_exact(speed, rows, xw, yw, x0, y0, yaw0)
        d = ~und
        assert np.array_equal(sw[d], want_sw[d]) and np.array_equal(mi[d], want_mi[d])
        assert not (sw & und).any() and not (mi & und).any()
        n_flagged += int(want_sw.sum() + want_mi.sum())
    assert n_flagged > 100


def test_axis_flags_leave_a_row_at_a_threshold_undecided():
    """A row whose exact means sit exactly on a threshold is never decided by the quick pass
    (its rounding differs from numpy's in the last bits)."""
    from navsim_lite import check_ego
    from navsim_lite import check_kernels as kern

    rng = np.random.default_rng(6)
    speed, rows, xw, yw, x0, y0, yaw0 = _axis_case(rng, 30, 30)
    err, sw, _ = kern.axis_errors(speed, rows, xw, yw, x0, y0, np.cos(yaw0), np.sin(yaw0))
    e, e2 = err.mean(axis=1), sw.mean(axis=1)
    q = 0  # swapped: e2 far below e
    assert e2[q] < 0.5 * e[q] and e[q] - e2[q] > 1.0
    for gain, min_m in ((e2[q] / e[q], 1.0), (0.5, e[q] - e2[q])):
        _, _, und = check_ego.axis_flags(speed, rows, xw, yw, x0, y0, yaw0, gain, min_m,
                                    check_ego.DECIDE_TOL)
        assert und[q]
    # a stopped ego with a stopped prediction (all distances 0) is decided: not flagged
    speed[5], xw[5], yw[5] = 0.0, x0[5], y0[5]
    sw, mi, und = check_ego.axis_flags(speed, rows, xw, yw, x0, y0, yaw0, 0.5, 1.0,
                                  check_ego.DECIDE_TOL)
    assert not (und[5] or sw[5] or mi[5])


def test_speed_accel_quick_decision_equals_the_exact_loop():
    """``plausibility.speed_accel`` (the quick sqrt pass of ``check_ego.speed_accel_flags``,
    the exact loop where it is unsure) flags exactly what the exact loop flags, NaN rows
    included; a row exactly at a threshold is left to the exact loop."""
    from navsim_lite import check_ego
    from navsim_lite.plausibility import speed_accel, speed_accel_exact

    rng = np.random.default_rng(8)
    n_flagged = [0, 0]
    n_rows = 0
    for trial in range(40):
        n, ns = int(rng.integers(1, 80)), int(rng.integers(1, 50))
        dt = float(rng.choice([0.05, 0.1, 0.25]))
        # steps near 70 m/s·dt and accelerations near 15 m/s², both sides
        speed = np.cumsum(rng.uniform(0.6, 1.1, (n, ns, 2)) * 70 * dt / np.sqrt(2), axis=1)
        v0 = rng.uniform(0, 80, n)
        if trial % 5 == 0:
            speed[0, -1, 0] = np.nan
            v0[-1] = np.nan
        m = max(1, round(0.5 / dt))
        idx = np.arange(0, ns + 1, m)
        steps = np.full(max(idx.size - 1, 0), m * dt)
        if steps.size:
            steps[0] = m * dt / 2
        got = speed_accel(speed, v0, idx, m * dt, steps, dt)
        want = speed_accel_exact(speed, v0, idx, m * dt, steps, dt)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]), trial
        n_rows += n
        n_flagged[0] += int(want[0].sum())
        n_flagged[1] += int(want[1].sum())
        # exactly at the thresholds: never decided by the quick pass
        seg, acc = kern_speed_accel_max(speed, v0, idx, m * dt, steps)
        for q in range(n):
            if np.isfinite(seg[q]):
                _, _, und = check_ego.speed_accel_flags(speed[q:q + 1], v0[q:q + 1], idx,
                                                        m * dt, steps, dt, seg[q] / dt, 1e9,
                                                        check_ego.DECIDE_TOL)
                assert und[0]
            if idx.size >= 2 and np.isfinite(acc[q]) and np.all(seg[q] / dt < 1e8):
                _, _, und = check_ego.speed_accel_flags(speed[q:q + 1], v0[q:q + 1], idx,
                                                        m * dt, steps, dt, 1e9, acc[q],
                                                        check_ego.DECIDE_TOL)
                assert und[0]
    assert 10 < min(n_flagged) and max(n_flagged) < n_rows - 10  # both outcomes seen


def kern_speed_accel_max(*args):
    from navsim_lite import check_kernels

    return check_kernels.speed_accel_max(*args)
