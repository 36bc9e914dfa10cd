"""The demo's FIVE-VLA rows: a tiny FIVE-VLA, briefly trained on a dataset's own recorded futures.

The tiny model (:func:`fivevla.experiment.demo_config`: d_model 32, 2 layers, 32 vision tokens
from a 64×128 current-frame BEV raster) is trained from random initialisation for a few seconds
on CPU, so its numbers say that the pipeline works end to end, not how well FIVE-VLA drives.
Three rows, each labelled with its training budget (:mod:`fivevla.experiment`):

* ``stage 1``: the model without memory;
* ``control``: stage 1 + a stage 2 without memory (the matched control);
* ``RAM``: stage 1 + the same stage 2 with memory, run with RAM accumulation (T = 4).

"RAM − control" is the memory's effect; "control − stage 1" is the extra training alone.
"""

from __future__ import annotations

import os
from pathlib import Path

from data_adapters import CanonicalDataset

from .experiment import (
    ARMS,
    Budget,
    default_schedule,
    demo_config,
    observations,
    one_thread,
    predictor_config,
    train_arms,
    write_predictions,
)
from .raster import RasterConfig

RUN_NAMES = {"stage1": "fivevla-tiny", "control": "fivevla-tiny-control",
             "ram": "fivevla-tiny+RAM"}
ARM_TITLES = {"stage1": "stage 1", "control": "matched control", "ram": "RAM"}


def model_name(arm: str, budget: Budget, history_s: float = 0.0) -> str:
    """The row label, e.g. ``fivevla-tiny+RAM (150×16 + 75×4×4 obs, memory)``; the history
    ablation is named (``+history 2s``)."""
    hist = RasterConfig(history_s=history_s).label
    return f"{RUN_NAMES[arm]}{hist} ({budget.label(arm)})"


def tiny_rows(data_dir: str | os.PathLike, out_dir: str | os.PathLike, *, seed: int = 0,
              budget: Budget | None = None, stride_s: float = 0.5
              ) -> list[tuple[str, str, str]]:
    """Train the three arms on ``data_dir`` and write one ``preds.parquet`` per arm into
    ``out_dir`` (``{run name}.parquet``). Returns ``(run name, row label, path)`` per arm, in
    the order stage 1, control, RAM. Predicted t0 are recorded ego sample times every
    ``stride_s`` seconds where egomotion covers [t0, t0 + 3.0 s]."""
    budget = budget or Budget()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with one_thread():
        cfg = demo_config()
        pcfg = predictor_config(cfg, seed, stride_s)
        dataset = CanonicalDataset(data_dir)
        obs = observations(dataset, cfg, pcfg)
        models, _ = train_arms(obs, cfg, budget, seed)
        rows = []
        for arm in ARMS:
            name = model_name(arm, budget)
            path = write_predictions(models[arm], dataset, out_dir / f"{RUN_NAMES[arm]}.parquet",
                                     name, pcfg, default_schedule(arm), obs=obs)
            rows.append((RUN_NAMES[arm], name, path))
    return rows
