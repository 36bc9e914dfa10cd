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


def test_compiled_interpolation_equals_np_interp():
    from navsim_lite.check_kernels import interp2

    rng = np.random.default_rng(9)
    for trial in range(60):
        n = int(rng.integers(1, 400))
        xp = (np.cumsum(rng.integers(1, 50_000, n)) + rng.integers(-10**12, 10**12)) \
            .astype(np.float64)
        f1 = np.cumsum(rng.standard_normal(n)) * 10.0 ** rng.uniform(-2, 6)
        f2 = np.unwrap(rng.uniform(-np.pi, np.pi, n))
        if trial % 6 == 0:
            f1[rng.integers(n)] = np.inf  # numpy's NaN fallbacks next to an infinite sample
        m = int(rng.integers(0, 300))
        if trial % 3 == 0:  # the plausibility pattern: rows of t0 + iΔ
            t0 = np.sort(rng.choice(xp, min(m, n)))
            q = (t0[:, None] + np.arange(1, 31) * 100_000.0).ravel()
        else:  # any order, beyond both ends, exactly at samples
            q = rng.uniform(xp[0] - 1e5, xp[-1] + 1e5, m)
            q[::5] = xp[rng.integers(0, n, q[::5].size)]
        a1, a2 = interp2(q, xp, f1, f2)
        assert np.array_equal(a1, np.interp(q, xp, f1), equal_nan=True)
        assert np.array_equal(a2, np.interp(q, xp, f2), equal_nan=True)
