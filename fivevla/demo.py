"""The lead's demo row: a tiny FIVE-VLA, briefly trained on a dataset's own recorded futures.

The tiny model (d_model 32, 2 layers, stride-64 conv vision on a 64×128 BEV raster) is trained
from random initialisation for a few seconds on CPU, so its numbers say that the pipeline works
end to end, not how well FIVE-VLA drives. Stage 1 trains without memory; with ``use_ram`` a
second stage fine-tunes RAM + decoders + LLM on streams of T = 4 and the predictor runs RAM
accumulation (T = 4). Both rows start from the same stage-1 weights for the same seed, so the
"without RAM" row is exactly the "with RAM" model's bypass before stage 2.
"""

from __future__ import annotations

import os

import torch

from data_adapters import CanonicalDataset

from .config import tiny_config
from .model import FiveVLA
from .modes import Accumulation, Bypass
from .predictor import FiveVLAPredictor, PredictorConfig
from .raster import RasterConfig
from .targets import NavigationConfig
from .train import dataset_observations, stream_windows, train_stage

MODEL_NAME = "fivevla-tiny (briefly trained)"
MODEL_NAME_RAM = "fivevla-tiny+RAM (briefly trained)"


def tiny_predictions(data_dir: str | os.PathLike, out_path: str | os.PathLike, *,
                     use_ram: bool, seed: int = 0, train_steps: int = 150,
                     stride_s: float = 0.5) -> str:
    """Train a tiny FIVE-VLA on ``data_dir`` and write its ``preds.parquet`` to ``out_path``.

    ``train_steps`` optimiser steps of stage 1 (batches of 16 observations) and, with
    ``use_ram``, ``train_steps // 2`` steps of stage 2 (4 streams of T = 4). Predicted t0 are
    recorded ego sample times every ``stride_s`` seconds where egomotion covers
    [t0, t0 + 3.0 s]. Returns ``str(out_path)``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny tensors: one thread is faster than two on a shared host
    try:
        return _run(data_dir, out_path, use_ram=use_ram, seed=seed, train_steps=train_steps,
                    stride_s=stride_s)
    finally:
        torch.set_num_threads(threads)


def _run(data_dir, out_path, *, use_ram: bool, seed: int, train_steps: int,
         stride_s: float) -> str:
    torch.manual_seed(seed)
    cfg = tiny_config(d_model=32, n_layers=2, n_heads=4, image_hw=(64, 128), use_ram=True)
    pcfg = PredictorConfig(stride_s=stride_s, raster=RasterConfig(hw=cfg.vision.image_hw),
                           navigation=NavigationConfig(), seed=seed)
    dataset = CanonicalDataset(data_dir)
    obs = dataset_observations(dataset, cfg, pcfg.raster, pcfg.navigation, stride_s=stride_s,
                               seed=seed)
    model = FiveVLA(cfg)
    singles = stream_windows(obs, 1)
    if not singles:
        raise ValueError(f"{data_dir}: no observation with 3 s of recorded egomotion")
    train_stage(model, singles, "base", steps=train_steps, batch_streams=16, lr=3e-3, seed=seed)
    if use_ram:
        streams = stream_windows(obs, 4)
        if streams:
            train_stage(model, streams, "ram", steps=max(train_steps // 2, 1), batch_streams=4,
                        lr=1e-3, seed=seed + 1)
    predictor = FiveVLAPredictor(model, Accumulation(4) if use_ram else Bypass(), config=pcfg)
    return predictor.write(dataset, out_path, MODEL_NAME_RAM if use_ram else MODEL_NAME,
                           observations=obs)
