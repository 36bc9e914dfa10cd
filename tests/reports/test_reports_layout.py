"""The HTML report's layout (docs/reports.md, "HTML report"): legends off the data, the per-clip
table usable with six runs, BEV titles never cut, one 0–100 scale for every score, and the
dataset attribution a source asks for."""

from __future__ import annotations

import dataclasses
import os
import re
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_reports_helpers import failure_row, summarise, synthetic_rows, write_run  # noqa: E402

from data_adapters.canonical import write_dataset  # noqa: E402
from navsim_lite.cli import main  # noqa: E402
from reports.attribution import read_sources  # noqa: E402
from reports.bev import bev_figure  # noqa: E402
from reports.html import build_html  # noqa: E402
from reports.loading import load_runs  # noqa: E402
from reports.plots import distribution_figure, violations_figure  # noqa: E402
from reports.tables import render_tables  # noqa: E402
from tests.fixtures.canonical_data import make_clips  # noqa: E402
from tests.fixtures.map_data import AV2_LOGS, REALDATA  # noqa: E402

NAMES = ("expert", "straight", "never_brakes", "constant_velocity",
         "fivevla-tiny (150×16 obs) [camera:front]",
         "fivevla-tiny+RAM (150×16 + 75×4×4 obs, memory) [camera:front]")
LONG_CLIP = "3b3570b4-7b0b-3268-a571-b0889dbf40b6-and-a-long-tail-of-an-import-tool"


def _run_dirs(tmp_path, names=NAMES, summary_extra=None):
    dirs = []
    for i, name in enumerate(names):
        rows = synthetic_rows(name, seed=i, ade_shift=0.05 * i)
        fails = [failure_row(r) for r in rows if 0.0 in (r["nc"], r["ttc"], r["comfort"])]
        summary = {**summarise(rows, name), **(summary_extra or {})}
        dirs.append(write_run(tmp_path / f"run{i}", rows, fails, summary=summary))
    return dirs


@pytest.fixture(scope="module")
def six(tmp_path_factory):
    return load_runs(_run_dirs(tmp_path_factory.mktemp("six")))


def _text(doc: str) -> str:
    """The page without its images (a base64 string may spell anything)."""
    return re.sub(r"data:image/png;base64,[^\"]+", "", doc)


def _drawn(fig):
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _inside(inner, outer, tol: float = 1.0) -> bool:
    return (inner.x0 >= outer.x0 - tol and inner.x1 <= outer.x1 + tol
            and inner.y0 >= outer.y0 - tol and inner.y1 <= outer.y1 + tol)


def _legends_off_the_data(fig) -> None:
    r = _drawn(fig)
    legends = list(fig.legends) + [a.get_legend() for a in fig.axes if a.get_legend()]
    assert legends
    for lg in legends:
        box = lg.get_window_extent(r)
        assert _inside(box, fig.bbox), "legend cut at the figure's edge"
        for ax in fig.axes:
            assert not box.overlaps(ax.get_window_extent(r)), "legend over an axes"


def test_chart_legends_sit_off_the_data(six):
    """Six runs with long names: every legend lies outside every axes and inside the figure
    (today's legends sit inside the histogram and the bar chart, over their data)."""
    _legends_off_the_data(distribution_figure(six, "pdms"))
    _legends_off_the_data(violations_figure(six))


def test_bev_legend_off_the_picture_and_long_title_fits(six):
    """A 70-character clip id: the title wraps inside the figure and keeps every character;
    the legend lies under the picture."""
    run = six[0]
    row = run.failures.to_pylist()[0]
    title = f"#12 {LONG_CLIP} @ t0 = 315971917.00 s"
    fig = bev_figure(row, title=title)
    r = _drawn(fig)
    shown = fig._suptitle
    assert shown is not None and "\n" in shown.get_text()
    assert "".join(shown.get_text().split()) == "".join(title.split())
    assert _inside(shown.get_window_extent(r), fig.bbox), "title cut"
    _legends_off_the_data(fig)


def test_clip_table_scrolls_with_a_sticky_header_and_clip_column(six):
    """With six runs (24 metric columns, wider than the 1,180 px page) the table sits in its
    own scroll box: the header sticks to the box's top, the clip column to its left, and
    each run's name heads its own four columns."""
    doc = build_html(six, compare=False, top_k=1)
    css = doc[doc.index("<style>"):doc.index("</style>")]
    assert re.search(r"\.scroll\{overflow:auto;[^}]*max-width:100%", css)
    assert re.search(r"\.scroll thead\{position:sticky;top:0", css)
    assert re.search(r"\.scroll \.stick\{position:sticky;left:0;background:#fff", css)
    section = doc[doc.index('<h2 id="clips">'):doc.index('<h2 id="gallery">')]
    assert '<div class="scroll"><table class="plain clips"><thead>' in section
    head = section[section.index("<thead>"):section.index("</thead>")]
    assert head.startswith('<thead><tr><th rowspan="2" class="stick">clip</th>')
    runs = re.findall(r'<th colspan="4" class="run">([^<]*)</th>', head)
    assert runs == [r.name.replace("&", "&amp;") for r in six]
    body = section[section.index("<tbody>"):section.index("</tbody>")]
    rows = re.findall(r"<tr>(.*?)</tr>", body)
    assert len(rows) == 6 and all(r.startswith('<td class="stick"><code>') for r in rows)
    assert all(len(re.findall(r"<td>", r)) == 1 + 6 * 4 for r in rows)  # obs + cells


SCORE_LABELS = r"NC|TTC|EP|C|Comfort|PDMS|PDMS\+map|DAC|DDC"
LABELLED = re.compile(rf"(?<![\w+-])({SCORE_LABELS})(?![\w+-])\s*[=:]?\s*(\d+\.\d+|\d+)\b")


def test_every_score_in_the_page_is_on_0_to_100(six, tmp_path):
    """Every score named with a number anywhere in the page (tables, gallery cards and their
    sentences, the comparison, the sensitivity section's table) is on 0–100: the fixture's
    scores are all 0, 1 or above 0.5 on 0–1, so a 0–1 number shows as 0 < v ≤ 1. The
    charts: the EP distribution's values and the CDF's axis run on 0–100."""
    doc = _text(build_html(six[:3], top_k=3, resamples=50))
    found = LABELLED.findall(doc)
    assert len(found) > 20
    bad = [(k, v) for k, v in found if "." in v and 0.0 < float(v) <= 1.0]
    assert bad == [], bad
    assert re.findall(r'<div class="note">Scores \(0–100\): [^<]*</div>', doc)
    assert "EP = " in doc and not re.search(r"EP = 0\.\d", doc)
    section = doc[doc.index('<h2 id="clips">'):doc.index('<h2 id="gallery">')]
    pdms = [float(v) for v in re.findall(r'<td class="stick"><code>[^<]*</code></td>'
                                         r"<td>\d+</td><td>([\d.]+)/\d+</td>", section)]
    assert pdms and all(v > 1.0 for v in pdms)
    fig = distribution_figure(six[:3], "ep")
    hist_ax, cdf_ax = fig.axes
    assert cdf_ax.get_ylim()[1] >= 100.0
    xs = [x for line in cdf_ax.get_lines() for x in line.get_xdata()]
    assert max(xs) > 1.0 and max(xs) <= 100.0
    assert "(0-100)" in hist_ax.get_title()


AV2_READER = {"inputs": {"data": {"path": "/data/av2", "fingerprint": "f" * 64,
                                  "reader": {"format": "av2"}}}}


def _attribution_paragraphs(doc: str) -> list[str]:
    return re.findall(r'<p class="[a-z ]*attribution">([^<]*)</p>', doc)


def test_argoverse_runs_carry_the_attribution_and_synthetic_ones_none(tmp_path):
    """A run scored on Argoverse 2 logs (summary ``inputs.data.reader.format`` = av2): the page
    names "Argoverse 2 (Argo AI)", the copyright and CC BY-NC-SA 4.0 with its address, at the
    top and beside its figures; the tables' captions and the text/Markdown/LaTeX tables carry
    it too. Synthetic runs: no attribution anywhere."""
    av2 = load_runs(_run_dirs(tmp_path / "a", NAMES[:1], AV2_READER))
    top = _attribution_paragraphs(build_html(av2, compare=False, top_k=1))
    assert len(top) == 3  # top of the page, distributions, the run's gallery
    for p in top:
        assert "Argoverse 2 (Argo AI)" in p and "© Argo AI, LLC" in p
        assert "CC BY-NC-SA 4.0" in p and "non-commercial" in p
        assert "https://creativecommons.org/licenses/by-nc-sa/4.0/" in p
    for fmt in ("text", "md", "latex"):
        text = render_tables(av2, fmt)
        assert "Argoverse 2 (Argo AI)" in text and "CC BY-NC-SA 4.0" in text
    plain = load_runs(_run_dirs(tmp_path / "s", NAMES[:2]))
    doc = build_html(plain, compare=False, top_k=1)
    assert _attribution_paragraphs(doc) == [] and "Argo" not in _text(doc)
    assert all("Argo" not in render_tables(plain, fmt) for fmt in ("text", "md", "latex"))


def test_converted_argoverse_data_is_attributed_from_the_clips_table(tmp_path):
    """A converted copy records its source per clip (the clips table's ``source``): with the
    dataset given, the runs on those clips are attributed, by name when not all are."""
    clips = make_clips()
    clips[0] = dataclasses.replace(clips[0], source="av2")
    write_dataset(tmp_path / "data", clips)
    assert read_sources(tmp_path / "data") == {c.clip_id: c.source for c in clips}
    runs = load_runs([write_run(tmp_path / name, synthetic_rows(name, n_clips=n, seed=n))
                      for name, n in (("six_clips", 6), ("five_clips", 5))])
    both = _attribution_paragraphs(build_html(runs, compare=False, top_k=1,
                                              clip_sources={"clip00": "av2"}))
    assert both and "Argoverse 2 (Argo AI)" in both[0] and "(runs:" not in both[0]
    elsewhere = build_html(runs, compare=False, top_k=1, clip_sources={"nope": "av2"})
    assert "Argo" not in _text(elsewhere)
    first = _attribution_paragraphs(build_html(runs, compare=False, top_k=1,
                                               clip_sources={"clip05": "av2"}))  # the first run only
    assert first[0].endswith("(runs: six_clips)")


@pytest.mark.skipif(len(AV2_LOGS) < 2, reason=f"Argoverse 2 test logs not found under {REALDATA}")
def test_report_of_a_real_argoverse_run(tmp_path, capsys):
    """The README's AV2 commands, then ``report --out report.html``: the page carries the
    attribution, and every gallery card's scores are on 0–100."""
    av2 = str(REALDATA / "av2")
    preds = tmp_path / "nb.parquet"
    assert main(["baseline", "never-brakes", "--data", av2, "--out", str(preds)]) == 0
    assert main(["score", str(preds), "--data", av2, "--out", str(tmp_path / "run"), "--quiet",
                 "--backend", "serial"]) == 0
    out = tmp_path / "report.html"
    assert main(["report", str(tmp_path / "run"), "--out", str(out), "--top-k", "2"]) == 0
    capsys.readouterr()
    doc = out.read_text()
    paragraphs = _attribution_paragraphs(doc)
    assert len(paragraphs) == 3 and all("CC BY-NC-SA 4.0" in p for p in paragraphs)
    cards = re.findall(r'<div class="note">Scores \(0–100\): ([^<]*)</div>', doc)
    assert len(cards) == 2
    assert not [v for k, v in LABELLED.findall(" ".join(cards))
                if "." in v and 0.0 < float(v) <= 1.0]


def test_runs_table_wraps_paths_between_folders_never_inside_ids(six):
    """Run directories break after a separator (not inside a folder's name); the 12-character
    hashes never break."""
    doc = build_html(six, compare=False, top_k=1)
    css = doc[doc.index("<style>"):doc.index("</style>")]
    assert "table.runs td.id{white-space:nowrap}" in css
    assert "table.runs td{overflow-wrap:anywhere}" not in css
    section = doc[doc.index('<table class="plain runs">'):]
    section = section[:section.index("</table>")]
    for r in six:
        parts = str(r.path).split("/")
        assert "<code>" + "/<wbr>".join(parts) + "</code>" in section.replace("&amp;", "&")
    assert section.count('<td class="id"><code>') == 2 * len(six)


def test_a_run_on_a_converted_copy_records_its_sources_and_is_attributed(tmp_path, capsys):
    """score records a canonical dataset's clip sources (``inputs.data.reader.sources``), so
    a run on a converted Argoverse 2 copy is attributed without ``--data``."""
    from data_adapters.canonical import CanonicalDataset
    from navsim_lite.tools.synthetic import write_synthetic_dataset

    write_synthetic_dataset(tmp_path / "data", scenarios=("straight",), duration_s=8.0)
    clips = [dataclasses.replace(c, source="av2")
             for c in CanonicalDataset(tmp_path / "data").iter_clips()]
    write_dataset(tmp_path / "conv", clips)
    for name in ("data", "conv"):
        assert main(["baseline", "expert", "--data", str(tmp_path / name), "--out",
                     str(tmp_path / f"{name}.parquet")]) == 0
        assert main(["score", str(tmp_path / f"{name}.parquet"), "--data", str(tmp_path / name),
                     "--out", str(tmp_path / f"run_{name}"), "--quiet",
                     "--backend", "serial"]) == 0
    conv, synth = load_runs([tmp_path / "run_conv"]), load_runs([tmp_path / "run_data"])
    assert conv[0].summary["inputs"]["data"]["reader"] == {"format": "canonical",
                                                           "sources": ["av2"]}
    assert synth[0].summary["inputs"]["data"]["reader"]["sources"] == ["synthetic"]
    assert "Argoverse 2 (Argo AI)" in _attribution_paragraphs(
        build_html(conv, compare=False, top_k=1))[0]
    assert _attribution_paragraphs(build_html(synth, compare=False, top_k=1)) == []
