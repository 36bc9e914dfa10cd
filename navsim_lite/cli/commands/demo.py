"""``navsim-lite demo [--out DIR]``: synthetic dataset → baselines → scores → comparison."""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

from navsim_lite.cli.commands.common import int_in, seed
from navsim_lite.cli.display import result_tables, unavailable_lines
from navsim_lite.errors import RunError
from navsim_lite.run.pipeline import open_dataset, score
from navsim_lite.tools.baselines import BASELINES, write_baseline
from navsim_lite.tools.synthetic import write_synthetic_dataset


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="generate a synthetic dataset, score the baselines, compare",
                       description="The main job on an embedded default: writes a seeded "
                                   "synthetic dataset, runs the baseline planners and a tiny "
                                   "FIVE-VLA (random init, briefly trained on the same data: "
                                   "stage 1, a matched stage-2 control without memory, and "
                                   "stage 2 with RAM, each labelled with its training budget), "
                                   "scores each, prints the comparison table and writes an "
                                   "HTML report (docs/fivevla.md).")
    p.add_argument("--out", default="navsim_lite_demo", help="output directory "
                                                            "(default: %(default)s)")
    p.add_argument("--repeats", type=int_in(1, 1000), default=2, help="clips per scenario (default: 2)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the synthetic dataset and the "
                   "tiny models (default 0)")
    p.add_argument("--engine", default="fast", choices=("reference", "fast"),
                   help="scoring engine (default: %(default)s)")
    p.add_argument("--no-report", action="store_true", help="skip the HTML report")
    p.add_argument("--no-model", action="store_true",
                   help="skip the tiny FIVE-VLA rows (they need torch)")
    p.add_argument("--input", default="camera", choices=("camera", "oracle-perception"),
                   help="what the FIVE-VLA rows see: the rendered front camera of the "
                        "synthetic dataset (default), or the oracle-perception BEV raster "
                        "drawn from the ground-truth boxes (labelled so in every output)")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda", "auto"),
                   help="device of the FIVE-VLA rows' training and prediction "
                        "(default: %(default)s)")
    p.set_defaults(func=run)


# What each baseline planner does (navsim_lite/tools/baselines.py), printed by the demo.
BASELINE_TEXT = {
    "expert": "replays the recorded drive (the ceiling: ADE = 0)",
    "constant_velocity": "drives straight ahead at the t0 speed (brakes for nothing)",
    "never_brakes": "follows the recorded path without ever slowing down",
    "straight": "keeps its t0 heading at the expert's speed (leaves the curve: DAC catches it)",
}


def _step(text: str) -> float:
    """A progress line (flushed at once, so no phase is silent)."""
    print(text, flush=True)
    return time.perf_counter()


def _find_spec_safe(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def _image_source(kind: str, data: Path):
    """The FIVE-VLA rows' input: the dataset's ``front`` camera frames, or the
    oracle-perception raster (``fivevla.images``)."""
    from fivevla.images import CameraSource, OraclePerception

    if kind == "oracle-perception":
        return OraclePerception()
    from data_adapters.camera import CameraFrames

    return CameraSource(CameraFrames(data), camera="front")


def run(args: argparse.Namespace) -> int:
    if not args.no_report and not _find_spec_safe("matplotlib"):
        raise RunError("the demo's HTML report needs matplotlib: pip install "
                       "'navsim-lite[reports]' (or pass --no-report)")
    out = Path(args.out)
    data = out / "data"
    t = _step(f"writing the synthetic dataset ({args.repeats} clip(s) per scenario) ...")
    camera = not args.no_model and args.input == "camera"
    n = write_synthetic_dataset(data, repeats=args.repeats, seed=args.seed, camera=camera,
                                with_map=True)
    print(f"synthetic dataset: {n} clips in {data}{' with a rendered front camera' * camera} "
          f"({time.perf_counter() - t:.1f} s)")
    print("baselines (reference points, docs/protocol.md):")
    for k, v in BASELINE_TEXT.items():
        if k in BASELINES:
            print(f"  {k} {v}")
    dataset = open_dataset(data)
    summaries = []
    runs = []
    (out / "preds").mkdir(parents=True, exist_ok=True)
    for name in BASELINES:
        preds = out / "preds" / f"{name}.parquet"
        t = _step(f"  {name}: predicting and scoring ...")
        rows = write_baseline(dataset, name, preds)
        res = score(preds, data, out / "runs" / name, engine=args.engine, command=args.argv,
                    overwrite=True)
        summaries.append((name, res.summary))
        runs.append(out / "runs" / name)
        print(f"  {name}: {rows} observations, {res.summary['n_scored']} scored → "
              f"{out / 'runs' / name} ({time.perf_counter() - t:.1f} s)")
    if not args.no_model:
        try:
            from fivevla.demo import tiny_rows  # lazy: the only torch import
        except ImportError as exc:
            print(f"  FIVE-VLA rows skipped: {exc} (install the 'model' extra)")
        else:
            _step("  FIVE-VLA: training the tiny models (stage 1, control, RAM) and "
                  "predicting; this takes a while ...")
            for name, label, preds in tiny_rows(data, out / "preds", seed=args.seed,
                                                 device=args.device,
                                                 source=_image_source(args.input, data)):
                t = _step(f"  {name}: scoring ...")
                res = score(preds, data, out / "runs" / name, engine=args.engine,
                            command=args.argv, overwrite=True)
                summaries.append((label, res.summary))
                runs.append(out / "runs" / name)
                print(f"  {name}: {res.summary['n_observations']} observations, "
                      f"{res.summary['n_scored']} scored → {out / 'runs' / name} "
                      f"({time.perf_counter() - t:.1f} s)")
    print()
    print(result_tables(runs, [name for name, _ in summaries]))
    _print_unavailable(summaries)
    if not args.no_report:
        from reports.html import write_html_report

        _step("writing the HTML report (plots and the failure gallery) ...")
        html = write_html_report(runs, out / "report.html", data=data, by="scenario")
        print(f"\nreport: {html}  (open it in a browser)")
    return 0


def _print_unavailable(summaries) -> None:
    """Why values are unavailable, once (the same for every run on the same data)."""
    seen = set()
    for name, s in summaries:
        text = unavailable_lines(s)
        if text and text not in seen:
            seen.add(text)
            print(f"unavailable values ({name}; counts of observations, docs/outputs.md):")
            print(text)
    sys.stdout.flush()
