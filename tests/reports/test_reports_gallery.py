"""Failure gallery (reports/gallery.py, reports/bev.py): worst-first choice, words, pictures."""

from __future__ import annotations

import io
import os
import sys

import matplotlib.image as mpimg
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_reports_helpers import failure_row, score_row, write_run  # noqa: E402

from reports.bev import box_corners, contact_point, render_bev  # noqa: E402
from reports.gallery import explain, worst_failures, worst_order  # noqa: E402
from reports.loading import load_run  # noqa: E402


def failing_run(tmp_path):
    nc_fault = dict(nc_fault_step=15, nc_fault_time_s=1.5, nc_fault_track="trk7",
                    nc_fault_class="car", nc_fault_kind="stopped", nc_contact_step=15,
                    nc_contact_time_s=1.5, nc_contact_track="trk7", nc_contact_class="car",
                    nc_contact_at_fault=True, ep_progress_m=9.0, ep_reference_length_m=18.0)
    ttc_fault = dict(ttc_step=8, ttc_time_s=0.8, ttc_dt_s=0.6, ttc_track="trk3", ttc_class="truck")
    rows = [
        score_row("a", 0, nc=1.0, ttc=1.0, ep=0.9, comfort=0.0, comfort_failed="a_long_lower",
                  comfort_a_long_min=-5.55, speed_t0=8.0),                        # pdms 0.75
        score_row("b", 0, nc=0.0, ttc=0.0, ep=0.5, comfort=1.0, speed_t0=8.0,
                  **nc_fault, **ttc_fault),                                       # pdms 0
        score_row("c", 0, nc=1.0, ttc=0.0, ep=0.8, comfort=1.0, **ttc_fault),     # pdms 0.5
        score_row("d", 0, nc=0.0, ttc=1.0, ep=1.0, comfort=1.0, **nc_fault),      # pdms 0
        score_row("e", 0, nc=1.0, ttc=1.0, ep=1.0, comfort=1.0),                  # no failure
        score_row("f", 0, comfort=0.0, comfort_failed="yaw_rate",
                  comfort_yaw_rate_max_abs=1.2, ep=None),                         # pdms 0
    ]
    fails = [failure_row(r, snapshot_time_s=1.5) for r in rows if r["clip_id"] != "e"]
    for f in fails:
        if f["clip_id"] == "c":
            f["highlight_track"] = "trk3"
            f["box_track"] = ["trk3", "trk9"]
    return write_run(tmp_path / "run", rows, fails)


def test_worst_order_pdms_then_nc_then_ttc_nulls_last():
    rows = [dict(clip_id="x", t0_us=0, pdms=None, nc=None, ttc=None),
            dict(clip_id="y", t0_us=0, pdms=0.0, nc=1.0, ttc=0.0),
            dict(clip_id="z", t0_us=0, pdms=0.0, nc=0.0, ttc=1.0),
            dict(clip_id="w", t0_us=0, pdms=0.0, nc=0.0, ttc=0.0),
            dict(clip_id="v", t0_us=0, pdms=0.4, nc=1.0, ttc=0.0)]
    assert [rows[i]["clip_id"] for i in worst_order(rows)] == ["w", "z", "y", "v", "x"]


def test_gallery_picks_the_worst(tmp_path):
    run = load_run(failing_run(tmp_path))
    items = worst_failures(run, k=3)
    # pdms 0 for b, d (nc 0) and f (no nc): b has ttc 0 before d's ttc 1; f's nc is null
    assert [i.failure["clip_id"] for i in items] == ["b", "d", "f"]
    assert [i.rank for i in items] == [1, 2, 3]
    assert [i.failure["clip_id"] for i in worst_failures(run, k=10)] == ["b", "d", "f", "c", "a"]


def test_explanations_say_metric_track_time_amount(tmp_path):
    run = load_run(failing_run(tmp_path))
    by = {i.failure["clip_id"]: i for i in worst_failures(run, k=10)}
    b = " ".join(by["b"].lines)
    assert "NC = 0: at-fault contact with car trk7 at +1.5 s (step 15)" in b
    assert "because it is stopped" in b and "overlap by" in b and "m²" in b
    assert "TTC = 0: at +0.8 s (step 8)" in b and "0.6 s ahead" in b and "truck trk3" in b
    assert "EP = 50.00 (9.0 m of the expert's 18.0 m)" in b  # the report's 0–100 scale
    assert by["b"].headline.startswith("NC = 0: at-fault contact")  # the scorer's sentence
    a = " ".join(by["a"].lines)
    assert "Comfort = 0: braking -5.55 m/s² below -4.05 (by 1.50)" in a
    assert "yaw rate| 1.20 rad/s above 0.95 (by 0.25)" in " ".join(by["f"].lines)


def test_contact_point_of_overlapping_boxes():
    ego = box_corners(0.0, 0.0, 0.0, 4.0, 2.0)
    other = box_corners(3.0, 0.0, 0.0, 4.0, 2.0)
    c, area = contact_point(ego, other)
    assert area == pytest.approx(2.0) and c == pytest.approx([1.5, 0.0])
    rot = box_corners(0.0, 0.0, np.pi / 2, 4.0, 2.0)  # same box turned: a 2 × 2 square overlap
    assert contact_point(ego, rot)[1] == pytest.approx(4.0)
    far = box_corners(10.0, 0.0, 0.0, 4.0, 2.0)
    c, area = contact_point(ego, far)
    assert area == 0.0 and c[0] == pytest.approx(5.0)


def test_bev_png_shows_the_scene(tmp_path):
    run = load_run(failing_run(tmp_path))
    item = worst_failures(run, k=1)[0]
    png = render_bev(item.failure, title="t")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(io.BytesIO(png))
    assert img.shape[0] > 300 and img.shape[1] > 300 and img[..., :3].std() > 0.05
    red = (img[..., 0] > 0.75) & (img[..., 1] < 0.3) & (img[..., 2] < 0.3)
    assert red.sum() > 30  # the contact cross and its time label


def test_explain_tolerates_missing_details():
    f = dict(nc=0.0, ttc=None, comfort=None, ep=None, explanation=None, box_track=[])
    assert explain(f, {})[0].startswith("NC = 0: at-fault contact with object None at +n/a s")
