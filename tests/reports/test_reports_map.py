"""The map terms in the reports: the NAVSIM-style table with map, the gallery's map geometry and
DAC/DDC failures, compare and gates on dac/ddc/pdms_map; a run without a map reads and renders
exactly like a run written before the map terms existed."""

from __future__ import annotations

import io
import os
import re
import sys

import matplotlib.image as mpimg
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_reports_helpers import failure_row, score_row, with_map, write_run  # noqa: E402

from data_adapters.errors import InputError  # noqa: E402
from navsim_lite.cli import main  # noqa: E402
from reports.bev import render_bev  # noqa: E402
from reports.browser import check_page, find_chromium  # noqa: E402
from reports.compare import COMPARE_METRICS, compare_runs  # noqa: E402
from reports.compare_render import render_compare  # noqa: E402
from reports.gallery import worst_failures  # noqa: E402
from reports.gates import check_gates, parse_gates  # noqa: E402
from reports.html import build_html, write_html_report  # noqa: E402
from reports.loading import load_run, load_runs  # noqa: E402
from reports.tables import render_tables  # noqa: E402

DAC_FAIL = dict(dac_outside_step=14, dac_outside_time_s=1.4, dac_outside_corner="front_left")
DDC_FAIL = dict(ddc_against_m=6.4, ddc_first_against_step=6)


def base_rows(model="alpha"):
    """Five observations (PDMS by hand: 11.5/12, 1, 10/12, 0, 11/12)."""
    return [score_row("c1", 0, model, nc=1.0, ttc=1.0, ep=0.9, comfort=1.0),
            score_row("c1", 100_000, model, nc=1.0, ttc=1.0, ep=1.0, comfort=1.0),
            score_row("c2", 0, model, nc=1.0, ttc=1.0, ep=0.6, comfort=1.0),
            score_row("c4", 0, model, nc=0.0, ttc=1.0, ep=0.9, comfort=1.0,
                      nc_fault_step=9, nc_fault_time_s=0.9, nc_fault_track="trk7",
                      nc_fault_class="car", nc_fault_kind="ahead"),
            score_row("c3", 0, model, nc=1.0, ttc=1.0, ep=0.8, comfort=1.0)]


def map_rows(model="alpha"):
    """c1, c2, c4 on a map; c3 without. DAC 1, 0, 1, 1 → 75.00; DDC 1, 1, 0, 0.5 → 62.50;
    PDMS+map = PDMS·DAC·DDC: 11.5/12, 0, 0, 0 → 100·(11.5/12)/4 = 23.958."""
    r = base_rows(model)
    return [with_map(r[0], 1.0, 1.0), with_map(r[1], 0.0, 1.0, **DAC_FAIL),
            with_map(r[2], 1.0, 0.0, **DDC_FAIL), with_map(r[3], 1.0, 0.5),
            with_map(r[4], map_id=None)]


def map_geometry(f: dict) -> dict:
    """A 7 m wide road along x (drivable area) with two lanes, in the row's ego frame."""
    f.update(map_areas_x=[[-10.0, 40.0, 40.0, -10.0]], map_areas_y=[[-5.0, -5.0, 2.0, 2.0]],
             map_lanes_x=[[-10.0, 40.0, 40.0, -10.0], [-10.0, 40.0, 40.0, -10.0]],
             map_lanes_y=[[-1.5, -1.5, 2.0, 2.0], [-5.0, -5.0, -1.5, -1.5]])
    return f


def map_run(tmp_path, name="alpha"):
    rows = map_rows(name)
    fails = [map_geometry(failure_row(r)) for r in rows
             if 0.0 in (r["nc"], r["dac"], r["ddc"])]
    for f in fails:
        if f["nc"] != 0.0:  # a map failure: no track involved
            f.update(highlight_track=None, explanation="the ego leaves the map")
    return write_run(tmp_path / name, rows, fails)


def test_map_table_hand_checked(tmp_path):
    run = load_run(map_run(tmp_path))
    assert run.has_map
    assert run.aggregate("dac") == (pytest.approx(75.0), 4)
    assert run.aggregate("ddc") == (pytest.approx(62.5), 4)
    assert run.aggregate("pdms_map") == (pytest.approx(100 * 11.5 / 12 / 4), 4)
    assert run.summary_mismatches() == []
    text = render_tables([run], "text")
    assert "NAVSIM-style with map" in text
    line = next(ln for ln in text.splitlines() if ln.startswith("alpha") and "75.00" in ln)
    assert line.split()[1:] == ["80.00*", "75.00*", "62.50*", "84.00*", "100.00*", "100.00*",
                                "23.96*"]  # NC, DAC, DDC, EP, TTC, C, PDMS+map
    counts = text.splitlines()[text.splitlines().index(line) + 1].split()
    assert counts == ["n", "5", "4", "4", "5", "5", "5", "4"]
    md = render_tables([run], "md")
    assert "| DAC ↑ | DDC ↑ |" in md and "PDMS+map ↑" in md
    tex = render_tables([run], "latex")
    assert r"\label{tab:navsim_lite_map}" in tex and r"\textbf{PDMS+map}" in tex
    # the paper's five-score table is the same with or without the map columns
    plain = load_run(write_run(tmp_path / "plain", base_rows()))
    assert render_tables([run], "text", ("five",)) == render_tables([plain], "text", ("five",))


def test_without_a_map_nothing_changes(tmp_path):
    """A run whose map columns are all null (no map) renders byte for byte like one written
    without them (an older run): no map table, no map rows, no map figures."""
    plain = write_run(tmp_path / "plain", base_rows())
    nomap = write_run(tmp_path / "nomap", [with_map(r, map_id=None) for r in base_rows()])
    a, b = load_run(plain), load_run(nomap)
    assert not a.has_map and not b.has_map
    for fmt in ("text", "md", "latex"):
        assert render_tables([a], fmt) == render_tables([b], fmt)
        assert "with map" not in render_tables([b], fmt)
    def page(run, d) -> str:  # the run's folder, also as the runs table writes it
        doc = build_html([run], compare=False).replace(str(d), "DIR")
        return doc.replace(str(d).replace("/", "/<wbr>"), "DIR")

    doc_a, doc_b = page(a, plain), page(b, nomap)
    text_b = re.sub(r"base64,[^\"]+", "", doc_b)  # an image's base64 may spell "DAC"
    assert doc_a == doc_b and "PDMS+map" not in text_b and "DAC" not in text_b
    with pytest.raises(InputError, match="no run has a map"):
        render_tables([a], "text", ("map",))


def test_gates_on_map_figures(tmp_path, capsys):
    d = map_run(tmp_path)
    assert main(["report", str(d), "--fail-under", "dac=70", "--fail-under", "pdms_map=20"]) == 0
    assert main(["report", str(d), "--fail-under", "ddc=70"]) == 1
    assert "DDC = 62.5000 is below 70" in capsys.readouterr().err
    plain = write_run(tmp_path / "plain", base_rows())
    capsys.readouterr()
    assert main(["report", str(plain), "--fail-under", "dac=10"]) == 2  # an error, not a pass
    err = capsys.readouterr().err
    assert "has no map" in err and "--fail-under dac=10" in err and err.count("\n") == 1
    with pytest.raises(InputError, match="no map"):
        check_gates(load_runs([d, plain]), parse_gates(["pdms_map=1"], []))
    assert main(["report", str(d), "--fail-over", "dac=1"]) == 2  # higher is better


def test_compare_shows_map_figures_where_both_runs_have_them(tmp_path, capsys):
    a, b = map_run(tmp_path, "alpha"), map_run(tmp_path, "beta")
    res = compare_runs(load_runs([a, b]), resamples=50)
    keys = [d.metric for d in res.comparisons[0].deltas]
    assert keys == [*COMPARE_METRICS, "dac", "ddc", "pdms_map"]
    dac = res.comparisons[0].deltas[keys.index("dac")]
    assert (dac.n, dac.baseline, dac.delta) == (4, pytest.approx(75.0), pytest.approx(0.0))
    assert {"dac", "ddc"} <= set(res.comparisons[0].flips)
    assert "PDMS+map" in render_compare(res, "text")
    assert main(["compare", str(a), str(b), "--resamples", "50"]) == 0
    out = capsys.readouterr().out
    assert "DAC ↑" in out and "PDMS+map ↑" in out and "DAC: 0 new failures" in out
    plain = write_run(tmp_path / "plain", base_rows("gamma"))
    res = compare_runs(load_runs([a, plain]), resamples=50)
    assert [d.metric for d in res.comparisons[0].deltas] == list(COMPARE_METRICS)
    assert not {"dac", "ddc"} & set(res.comparisons[0].flips)


def test_gallery_has_map_failures_worst_by_pdms_map(tmp_path):
    run = load_run(map_run(tmp_path))
    items = worst_failures(run, k=10)
    # PDMS+map 0 for all three; NC 0 first (c4), then by clip: c1 (DAC) before c2 (DDC),
    # although c1's PDMS (1.0) is above c2's (10/12)
    assert [(i.failure["clip_id"], i.failure["t0_us"]) for i in items] == [
        ("c4", 0), ("c1", 100_000), ("c2", 0)]
    dac_lines = " ".join(items[1].lines)
    assert ("DAC = 0: the ego box leaves the drivable area at +1.4 s (step 14), its front left "
            "corner first") in dac_lines
    assert "DDC = 0: 6.4 m driven against the traffic direction within 1 s (first at step 6)" \
        in " ".join(items[2].lines)
    doc = build_html([run], compare=False)
    assert "off the drivable area at step 14 (front left corner)" in doc
    assert "6.4 m against traffic" in doc and "NAVSIM-style with map" in doc
    assert "DAC 0.00 · DDC 100.00 · PDMS+map 0.00" in doc  # the report's 0–100 scale


def _has_colour(png: bytes, rgb: tuple[int, int, int], tol: float = 3 / 255) -> bool:
    img = mpimg.imread(io.BytesIO(png))[..., :3]
    return bool((np.abs(img - np.array(rgb) / 255.0).max(axis=-1) < tol).any())


def test_bev_draws_map_under_the_boxes_and_marks_the_outside_corner(tmp_path):
    run = load_run(map_run(tmp_path))
    item = next(i for i in worst_failures(run, k=10) if i.failure["clip_id"] == "c1")
    area, mark = (0xE3, 0xF1, 0xDC), (0xD4, 0x00, 0x7A)
    png = render_bev(item.failure)
    assert _has_colour(png, area) and _has_colour(png, mark)
    bare = {k: v for k, v in item.failure.items() if not k.startswith(("map_", "dac"))}
    png = render_bev(bare)
    assert not _has_colour(png, area) and not _has_colour(png, mark)


def test_bev_leaves_the_holes_of_a_drivable_area_blank(tmp_path):
    run = load_run(map_run(tmp_path))
    f = next(i for i in worst_failures(run, k=10) if i.failure["clip_id"] == "c1").failure
    area = (0xE3, 0xF1, 0xDC)

    def area_pixels(png):
        img = mpimg.imread(io.BytesIO(png))[..., :3]
        return int((np.abs(img - np.array(area) / 255.0).max(axis=-1) < 3 / 255).sum())

    full = area_pixels(render_bev(f))
    f = {**f, "map_areas_x": f["map_areas_x"] + [[20.0, 30.0, 30.0, 20.0]],
         "map_areas_y": f["map_areas_y"] + [[-4.5, -4.5, -3.0, -3.0]]}
    assert area_pixels(render_bev(f)) < full - 50  # a 10 m × 1.5 m hole


@pytest.mark.integration
@pytest.mark.skipif(find_chromium() is None, reason="chromium not installed (Debian/Ubuntu: "
                                                     "apt-get install -y chromium)")
def test_map_report_renders_in_chromium(tmp_path):
    out = write_html_report([map_run(tmp_path, "alpha"), map_run(tmp_path, "beta")],
                            tmp_path / "report.html", resamples=100)
    res = check_page(out)
    assert res.console_errors == [] and res.broken_images == []
    assert all(i["naturalWidth"] > 100 for i in res.images)
