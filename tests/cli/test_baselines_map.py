"""The synthetic scenarios' map (navsim_lite.tools.synthetic) and the ``straight`` baseline
(navsim_lite.tools.baselines): the expert stays on the mapped road in its lane direction; a
planner that keeps its t0 heading leaves a curve. Geometry checked with shapely."""

from __future__ import annotations

import math

import numpy as np
import pyarrow.parquet as pq
import pytest
import shapely
from shapely.geometry import Point, Polygon

from navsim_lite.cli import main
from navsim_lite.tools.baselines import predict_clip
from navsim_lite.tools.synthetic import EGO, SCENARIOS, make_clip, write_synthetic_dataset

MARGIN = 0.5  # m: the expert's box stays this far inside the drivable area


def ego_box(x: float, y: float, yaw: float) -> Polygon:
    """The ego's box (the NC box, centred at the CG) for a rear-axle pose (world frame)."""
    c, s = math.cos(yaw), math.sin(yaw)
    cx, cy = x + EGO.rear_axle_to_bbox_center * c, y + EGO.rear_axle_to_bbox_center * s
    hl, hw = EGO.length / 2, EGO.width / 2
    return Polygon([(cx + c * a - s * b, cy + s * a + c * b)
                    for a, b in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))])


def drivable(clip) -> shapely.Geometry:
    return shapely.union_all([Polygon(a.outer, a.holes) for a in clip.map.areas])


def lane_heading(lane, p: Point) -> float:
    """Direction of the lane's centreline segment nearest to ``p`` (docs/protocol.md)."""
    c = lane.centerline
    d = [shapely.LineString(c[i:i + 2]).distance(p) for i in range(len(c) - 1)]
    i = int(np.argmin(d))
    return math.atan2(c[i + 1, 1] - c[i, 1], c[i + 1, 0] - c[i, 0])


def along(heading: float, yaw: float) -> bool:
    return abs(math.remainder(heading - yaw, 2 * math.pi)) <= math.pi / 2


@pytest.mark.parametrize("name", SCENARIOS)
def test_expert_stays_on_the_mapped_road_in_its_lane_direction(name):
    clip = make_clip(name, f"{name}_000", seed=7, with_map=True)
    area = drivable(clip).buffer(-MARGIN)
    lanes = [(ln, Polygon(ln.polygon())) for ln in clip.map.lanes]
    assert all(poly.is_valid for _, poly in lanes)
    e = clip.ego
    for x, y, yaw in zip(e.x, e.y, e.yaw):
        assert area.contains(ego_box(x, y, yaw)), (name, x, y)
        cg = Point(x + EGO.rear_axle_to_bbox_center * math.cos(yaw),
                   y + EGO.rear_axle_to_bbox_center * math.sin(yaw))
        mine = [ln for ln, poly in lanes if poly.covers(cg)]
        assert mine and all(along(lane_heading(ln, cg), yaw) for ln in mine), (name, x, y)


def test_oncoming_traffic_drives_in_a_lane_against_the_ego():
    clip = make_clip("oncoming", "oncoming_000", seed=7, with_map=True)
    lanes = [(ln, Polygon(ln.polygon())) for ln in clip.map.lanes]
    ob = clip.obstacles
    ego_yaw = float(clip.ego.yaw[0])
    n = 0
    for tid, x, y, yaw in zip(ob.track_id, ob.x, ob.y, ob.yaw):
        if not str(tid).startswith("oncoming") or not drivable(clip).covers(Point(x, y)):
            continue
        hit = [ln for ln, poly in lanes if poly.covers(Point(x, y))]
        assert hit and all(along(lane_heading(ln, Point(x, y)), yaw) for ln in hit)
        assert not along(lane_heading(hit[0], Point(x, y)), ego_yaw)
        n += 1
    assert n > 50
    # the other scenarios' left lane runs with the ego
    straight = make_clip("straight", "straight_000", seed=7, with_map=True)
    yaw0 = float(straight.ego.yaw[0])
    assert all(along(lane_heading(ln, Point(*ln.centerline[1])), yaw0)
               for ln in straight.map.lanes)


def test_road_is_three_lanes_wide():
    clip = make_clip("straight", "straight_000", seed=3, with_map=True)
    area = drivable(clip)
    x, y, yaw = clip.ego.x[20], clip.ego.y[20], clip.ego.yaw[20]
    left = (-math.sin(yaw), math.cos(yaw))
    for d, inside in ((5.24, True), (5.26, False), (-5.24, True), (-5.26, False)):
        assert area.covers(Point(x + d * left[0], y + d * left[1])) == inside, d


def world_boxes(clip, t0, speed_xy):
    """World-frame ego boxes at the speed waypoints (heading along the waypoint line)."""
    i = int(np.flatnonzero(clip.ego.t_us == t0)[0])
    x0, y0, psi = clip.ego.x[i], clip.ego.y[i], clip.ego.yaw[i]
    c, s = math.cos(psi), math.sin(psi)
    pts = np.vstack([[0.0, 0.0], speed_xy])
    heads = np.arctan2(np.diff(pts[:, 1]), np.diff(pts[:, 0]))
    return [ego_box(x0 + c * px - s * py, y0 + s * px + c * py, psi + h)
            for (px, py), h in zip(speed_xy, heads)]


def test_straight_keeps_the_t0_heading_and_leaves_the_curve():
    clip = make_clip("curve", "curve_000", seed=5, with_map=True)
    t0s = clip.ego.t_us[(clip.ego.t_us >= 0) & (clip.ego.t_us % 1_000_000 == 0)][:6]
    area = drivable(clip)
    preds = {n: predict_clip(clip, n, t0s) for n in ("expert", "straight", "constant_velocity")}
    assert all(len(t) == len(t0s) for t, _, _ in preds.values())
    _, e_path, e_speed = preds["expert"]
    _, s_path, s_speed = preds["straight"]
    _, cv_path, cv_speed = preds["constant_velocity"]
    assert np.all(s_speed[..., 1] == 0.0) and np.all(s_path[..., 1] == 0.0)
    # the expert's distance along its route, laid straight ahead
    e_dist = np.cumsum(np.hypot(*np.diff(np.concatenate(
        [np.zeros((len(t0s), 1, 2)), e_speed], axis=1), axis=1).transpose(2, 0, 1)), axis=1)
    np.testing.assert_allclose(s_speed[..., 0], e_dist, atol=1e-9)
    # 3 s at 8 m/s on a 60 m radius: the arc ends 24²/120 = 4.8 m to the left of the tangent
    assert np.all(e_speed[:, -1, 1] > 4.5)
    assert np.all(np.abs(s_speed[:, -1] - e_speed[:, -1])[:, 1] > 4.5)
    assert np.all(np.abs(cv_speed[:, -1] - e_speed[:, -1])[:, 1] > 4.5)
    for i, t0 in enumerate(t0s):
        assert all(area.covers(b) for b in world_boxes(clip, t0, e_speed[i]))
        assert not all(area.covers(b) for b in world_boxes(clip, t0, s_speed[i]))
        assert not all(area.covers(b) for b in world_boxes(clip, t0, cv_speed[i]))


def test_straight_follows_the_expert_speed_profile_on_a_straight_road():
    clip = make_clip("stopped_lead", "stopped_lead_000", seed=5)
    t0s = clip.ego.t_us[(clip.ego.t_us >= 2_000_000) & (clip.ego.t_us % 500_000 == 0)][:8]
    _, _, e_speed = predict_clip(clip, "expert", t0s)
    _, _, s_speed = predict_clip(clip, "straight", t0s)
    _, _, cv_speed = predict_clip(clip, "constant_velocity", t0s)
    np.testing.assert_allclose(s_speed, e_speed, atol=1e-6)  # braking, straight ahead
    assert np.max(cv_speed[:, -1, 0] - e_speed[:, -1, 0]) > 5.0  # keeps the t0 speed


def test_baseline_cli_straight_scored_with_the_written_map(tmp_path, capsys):
    data = tmp_path / "data"
    write_synthetic_dataset(data, scenarios=("curve", "straight"), duration_s=6.0,
                            with_map=True)
    runs = {}
    for name in ("straight", "expert"):
        preds = tmp_path / f"{name}.parquet"
        assert main(["baseline", name, "--data", str(data), "--out", str(preds)]) == 0
        assert f"{name} prediction(s)" in capsys.readouterr().out
        runs[name] = tmp_path / "runs" / name
        assert main(["score", str(preds), "--data", str(data), "--out", str(runs[name]),
                     "--quiet"]) == 0
    tbl = pq.read_table(tmp_path / "straight.parquet")
    assert all(y == 0.0 for row in tbl.column("speed_y").to_pylist() for y in row)
    capsys.readouterr()
    assert main(["report", str(runs["expert"]), str(runs["straight"]), "--table", "map"]) == 0
    rows = {ln.split()[0]: ln.split()[1:] for ln in capsys.readouterr().out.splitlines()
            if ln.startswith(("expert", "straight"))}
    # NC, DAC, DDC, ...: the expert keeps the road; straight leaves it on the curve only
    assert rows["expert"][1:3] == ["100.00*", "100.00*"]
    assert 0.0 < float(rows["straight"][1]) < 100.0
    assert main(["report", str(runs["expert"]), "--fail-under", "dac=100"]) == 0
    assert main(["report", str(runs["straight"]), "--fail-under", "dac=100"]) == 1


def scored(clips, name: str, engine: str):
    """``name``'s predictions for every 1 s observation of ``clips``, scored with the map."""
    import pandas as pd

    from navsim_lite.api import score_frame

    rows = []
    for clip in clips:
        t0s = clip.ego.t_us[(clip.ego.t_us >= 0) & (clip.ego.t_us % 1_000_000 == 0)]
        t, path, speed = predict_clip(clip, name, t0s)
        rows += [dict(clip_id=clip.clip_id, t0_us=int(k), path_x=p[:, 0], path_y=p[:, 1],
                      speed_x=s[:, 0], speed_y=s[:, 1]) for k, p, s in zip(t, path, speed)]
    return score_frame(pd.DataFrame(rows), clips, engine=engine)


def test_expert_keeps_dac_and_ddc_and_straight_loses_dac_on_the_curve():
    pytest.importorskip("pandas")
    clips = [make_clip(n, f"{n}_000", seed=11, duration_s=6.0, with_map=True)
             for n in ("curve", "oncoming", "parked_cars", "cut_in", "stopped_lead")]
    for engine in ("reference", "fast"):
        ex = scored(clips, "expert", engine)
        assert ex["dac"].notna().all() and ex["ddc"].notna().all(), engine
        assert (ex["dac"] == 1.0).all() and (ex["ddc"] == 1.0).all(), engine
        np.testing.assert_allclose(ex["pdms_map"], ex["pdms"])
        st = scored([c for c in clips if c.clip_id == "curve_000"], "straight", engine)
        assert (st["dac"] == 0.0).mean() > 0.5, engine
        assert st.loc[st["dac"] == 0.0, "dac_outside_corner"].notna().all()
        assert (st.loc[st["dac"] == 0.0, "pdms_map"] == 0.0).all()


def test_terminal_lists_map_reasons_only_where_a_clip_had_a_map():
    from navsim_lite.cli.display import unavailable_lines

    s = {"unavailable": {"nc": {"no obstacle labels": 2}, "dac": {"no map": 5},
                         "pdms_map": {"no map": 5}}, "map": {"n_clips": 0, "map_ids": []}}
    assert unavailable_lines(s) == "  nc unavailable: no obstacle labels (2)"
    s["map"] = {"n_clips": 1, "map_ids": ["city"]}
    lines = unavailable_lines(s).splitlines()
    assert lines[1:] == ["  dac unavailable: no map (5)", "  pdms_map unavailable: no map (5)"]
