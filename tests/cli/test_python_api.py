"""The Python API (README "From Python"): the README's example runs as written, and
``score_observation`` / ``score_frame`` / ``reports.load_run`` give exactly the rows of
``navsim-lite score`` (same columns as scores.parquet, same values)."""

from __future__ import annotations

import pydoc
import re
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

pd = pytest.importorskip("pandas", reason="the Python API needs pandas (the api extra)")

import metrics  # noqa: E402
import navsim_lite  # noqa: E402
import reports  # noqa: E402
from data_adapters.canonical import CanonicalDataset  # noqa: E402
from data_adapters.predictions import read_predictions  # noqa: E402
from navsim_lite.cli import main  # noqa: E402
from navsim_lite.protocol.scene import box_time_offsets  # noqa: E402
from navsim_lite.results import SCORES_SCHEMA  # noqa: E402
from navsim_lite.tools.baselines import write_baseline  # noqa: E402
from navsim_lite.tools.synthetic import write_synthetic_dataset  # noqa: E402

README = Path(__file__).resolve().parents[2] / "README.md"


def _from_python_block() -> str:
    text = README.read_text()
    sec = text.split("## From Python", 1)[1]
    m = re.search(r"```python\n(.*?)```", sec, re.S)
    assert m, "README section 'From Python' has no python code block"
    return m.group(1)


def test_readme_from_python_example_runs(capsys):
    code = _from_python_block()
    ns: dict = {}
    exec(compile(code, "README.md#from-python", "exec"), ns)
    # what the README says the example shows: the rollout hits the stopped car
    assert ns["row"]["nc"].iloc[0] == 0.0 and ns["row"]["pdms"].iloc[0] == 0.0
    assert ns["row"]["nc_contact_track"].iloc[0] == "stopped_car"
    assert ns["res"].nc.facts["contact_track"] == "stopped_car"
    assert list(ns["scores"].columns) == SCORES_SCHEMA.names


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("api")
    write_synthetic_dataset(root / "data", scenarios=("straight", "stopped_lead", "cut_in"),
                            duration_s=8.0)
    write_baseline(CanonicalDataset(root / "data"), "constant_velocity", root / "cv.parquet")
    assert main(["score", str(root / "cv.parquet"), "--data", str(root / "data"), "--out",
                 str(root / "out"), "--quiet", "--backend", "serial"]) == 0
    return root


def _preds_frame(path) -> pd.DataFrame:
    p = read_predictions(path)
    return pd.DataFrame({"clip_id": list(p.clip_id), "t0_us": p.t0_us,
                         "path_x": list(p.path[..., 0]), "path_y": list(p.path[..., 1]),
                         "speed_x": list(p.speed[..., 0]), "speed_y": list(p.speed[..., 1]),
                         "model": "constant_velocity"})


def test_score_frame_equals_cli_scores(run):
    got = navsim_lite.score_frame(_preds_frame(run / "cv.parquet"), run / "data")
    want = pq.read_table(run / "out" / "scores.parquet").to_pandas()
    assert list(got.columns) == list(want.columns) == SCORES_SCHEMA.names
    pd.testing.assert_frame_equal(got.reset_index(drop=True), want.reset_index(drop=True))


def test_score_observation_is_one_row_of_score_frame(run):
    frame = _preds_frame(run / "cv.parquet")
    clips = {c.clip_id: c for c in CanonicalDataset(run / "data").iter_clips()}
    r = frame.iloc[5]
    one = navsim_lite.score_observation(clips[r.clip_id], int(r.t0_us),
                                        np.stack([r.path_x, r.path_y], -1),
                                        np.stack([r.speed_x, r.speed_y], -1),
                                        model="constant_velocity")
    want = pq.read_table(run / "out" / "scores.parquet").to_pandas()
    w = want[(want.clip_id == r.clip_id) & (want.t0_us == r.t0_us)].reset_index(drop=True)
    pd.testing.assert_frame_equal(one, w)


def test_api_protocol_lock_and_unknown_clip(run):
    from data_adapters.errors import InputError

    frame = _preds_frame(run / "cv.parquet")
    short = frame.assign(speed_x=[v[:8] for v in frame.speed_x],
                         speed_y=[v[:8] for v in frame.speed_y])
    with pytest.raises(InputError, match=r"speed_xy has shape \(8, 2\).*expects \(30, 2\)"):
        navsim_lite.score_frame(short, run / "data")
    bad = frame.assign(clip_id="nope")
    with pytest.raises(InputError, match="clip_id 'nope' is not in the dataset"):
        navsim_lite.score_frame(bad.iloc[:1], run / "data")


def test_score_frame_checks_as_the_predictions_reader_does(run):
    """The same contract as preds.parquet: one model per frame, the ego-frame bound, x and y of
    one length (the frame used to label each clip by its first row's model)."""
    from data_adapters.errors import InputError

    frame = _preds_frame(run / "cv.parquet")
    two = frame.copy()
    two["model"] = ["a"] * (len(two) - 1) + ["b"]
    with pytest.raises(InputError, match="two models"):
        navsim_lite.score_frame(two, run / "data")
    far = frame.copy()
    far.at[0, "speed_x"] = np.r_[1e307, far.at[0, "speed_x"][1:]]
    with pytest.raises(InputError, match="not an ego-frame trajectory"):
        navsim_lite.score_frame(far, run / "data")
    short = frame.copy()
    short["path_y"] = [v[:-1] for v in short["path_y"]]
    with pytest.raises(InputError, match="different lengths"):
        navsim_lite.score_frame(short, run / "data")


def _bad_maps():
    from data_adapters.canonical import ClipMap, MapArea, MapLane
    from tests.fixtures.map_data import rect, small_map

    m = small_map()
    road = m.areas[0]
    lane = m.lanes[0]

    def area(outer, holes=()):
        return ClipMap("town", (MapArea("road", outer, holes), *m.areas[1:]), m.lanes)

    return [  # (map, field, message part)
        ("town", "map", "Clip.map must be a ClipMap or None, got str"),
        (area(np.array([[np.nan, 0.0], [1.0, 0.0], [1.0, 1.0]])), "areas[0].outer",
         "non-finite coordinate nan"),
        (area(road.outer + 1e307), "areas[0].outer", "beyond ±1e+07 m"),
        (area(road.outer.ravel()), "areas[0].outer", "(k, 2) array of x, y points, got shape "
         "(8,)"),
        (area(road.outer[:2]), "areas[0].outer", "at least 3 distinct vertices, got 2"),
        (area(road.outer, (rect(200.0, 0.0, 201.0, 1.0),)), "areas[0].holes[0]",
         "not inside its outer ring"),
        (area(road.outer[[0, 2, 1, 3]]), "areas[0].outer", "edges 0 and 2 cross"),
        (ClipMap("town", m.areas, (MapLane("l", np.zeros((5, 3)), lane.left, lane.right),)),
         "lanes[0].centerline", "got shape (5, 3)"),
        (area(road.outer, None), "areas[0].holes", "must be a tuple, got NoneType"),
        (ClipMap("town", (road, lane)), "areas[1]", "must be a MapArea, got MapLane"),
        (ClipMap("town", m.areas, None), "lanes", "must be a tuple, got NoneType"),
    ]


@pytest.mark.parametrize("case", range(len(_bad_maps())))
def test_hand_built_maps_are_held_to_the_map_table_rules(run, case):
    """A Clip.map built in Python reaches the engines only through the map table's checks
    (an InputError naming the map and element, never a numpy error or a silent number)."""
    import dataclasses

    from data_adapters.errors import InputError

    bad, field, msg = _bad_maps()[case]
    frame = _preds_frame(run / "cv.parquet")
    clip = CanonicalDataset(run / "data").read_clip(frame.clip_id.iloc[0])
    one = frame[frame.clip_id == clip.clip_id].iloc[:2]
    for engine in ("fast", "reference"):
        with pytest.raises(InputError) as exc:
            navsim_lite.score_frame(one, [dataclasses.replace(clip, map=bad)], engine=engine)
        assert exc.value.field == field and msg in str(exc.value)


def test_hand_built_map_with_lists_scores_like_arrays(run):
    import dataclasses

    from data_adapters.canonical import ClipMap, MapArea
    from tests.fixtures.map_data import small_map

    frame = _preds_frame(run / "cv.parquet")
    clip = CanonicalDataset(run / "data").read_clip(frame.clip_id.iloc[0])
    one = frame[frame.clip_id == clip.clip_id].iloc[:2]
    x0, y0 = float(clip.ego.x[0]), float(clip.ego.y[0])
    m = small_map()
    square = np.array([[x0 - 500, y0 - 500], [x0 + 500, y0 - 500], [x0 + 500, y0 + 500],
                       [x0 - 500, y0 + 500]])
    as_array = ClipMap("m", (MapArea("a", square),), m.lanes)
    as_list = ClipMap("m", (MapArea("a", square.tolist()),), m.lanes)
    want = navsim_lite.score_frame(one, [dataclasses.replace(clip, map=as_array)],
                                   engine="reference")
    assert (want.dac == 1.0).all()
    for engine in ("fast", "reference"):
        got = navsim_lite.score_frame(one, [dataclasses.replace(clip, map=as_list)],
                                      engine=engine)
        pd.testing.assert_frame_equal(got, want)


def test_reports_load_run_frames(run):
    fr = reports.load_run(run / "out")
    assert isinstance(fr.scores, pd.DataFrame) and isinstance(fr.failures, pd.DataFrame)
    assert len(fr.scores) == fr.summary["n_observations"]
    assert fr.scores["pdms"].mean() * 100 == pytest.approx(fr.summary["pdms"])


def test_short_signatures_and_box_times():
    for fn in (metrics.pdms, navsim_lite.score_observation, navsim_lite.score_frame,
               metrics.no_at_fault_collision):
        head = pydoc.render_doc(fn, renderer=pydoc.plaintext).splitlines()[2]
        assert len(head) < 250, head
    assert repr(metrics.DEFAULT) == "ProtocolConfig()"
    assert repr(metrics.DEFAULT.replace(num_speed=8)) == "ProtocolConfig(num_speed=8)"
    # t0, the 30 steps of 0.1 s and each + 0.3/0.6/0.9 s: 0 .. 3.9 s every 0.1 s
    assert np.array_equal(metrics.box_times_us(), np.arange(40) * 100_000)
    assert np.array_equal(metrics.box_times_us(), box_time_offsets())


def test_import_navsim_lite_is_light():
    import subprocess
    import sys

    code = ("import sys, navsim_lite; "
            "assert 'pandas' not in sys.modules and 'navsim_lite.api' not in sys.modules")
    assert subprocess.run([sys.executable, "-c", code], cwd=README.parent).returncode == 0


def test_metrics_pdms_docstring_example_runs():
    import importlib
    import textwrap

    doc = importlib.import_module("metrics.pdms").__doc__  # the module (metrics.pdms is also
    # the function)
    code = textwrap.dedent(doc.split("::", 1)[1].strip("\n"))
    ns: dict = {}
    exec(compile(code, "metrics/pdms.py docstring", "exec"), ns)
    res = ns["res"]
    # the recorded driver's speed brakes for the stopped car: no contact, PDMS near the top
    assert res.nc.value == 1.0 and res.pdms.value > 0.9
    assert "contact_track" not in res.nc.facts
    assert np.array_equal(ns["scene"].boxes.t_us, metrics.box_times_us(ns["cfg"]))
