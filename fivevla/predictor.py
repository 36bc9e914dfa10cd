"""Run a FIVE-VLA model over a canonical dataset and write ``preds.parquet`` (SPEC B.2).

Clips are visited in clip order and, inside a clip, observations in time order, so RAM sees
consecutive observations. The RAM schedule is reset at every clip boundary (memory never crosses
clips) and the probes are reseeded per clip from ``(seed, clip_id)``. Per observation, every
schedule instance (two for accumulation) runs the model on the same inputs with its own memory
read, batched into one forward; the primary instance's waypoints are written. Output goes
through :func:`data_adapters.predictions.write_predictions`, the format the scorer reads.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from data_adapters.predictions import write_predictions

from .model import FiveVLA
from .modes import RAMSchedule, StepPlan, make_schedule
from .probes import Probe, WrongActionBank
from .raster import RasterConfig
from .targets import NavigationConfig, observation_times
from .train import Observation, clip_observations


@dataclass
class PredictorConfig:
    """Which observations to predict and how inputs are built. ``stride_s``: spacing of t0
    (recorded ego sample times) within a clip; t0 needs egomotion up to t0 + n_speed·dt."""

    stride_s: float = 0.5
    raster: RasterConfig = field(default_factory=RasterConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    seed: int = 0


@dataclass
class ClipPrediction:
    clip_id: str
    t0_us: np.ndarray  # (n,) int64
    path: np.ndarray  # (n, Np, 2)
    speed: np.ndarray  # (n, Ns, 2)
    plans: list[StepPlan]
    action_tokens: list[torch.Tensor]  # primary output tokens per step, (N, D)


class FiveVLAPredictor:
    """``schedule``: a :class:`~fivevla.modes.RAMSchedule` (or a mode name); ``probes``: applied
    in order to every non-empty read before the memory encoder."""

    def __init__(self, model: FiveVLA, schedule: RAMSchedule | str = "bypass",
                 probes: Sequence[Probe] = (), config: PredictorConfig | None = None) -> None:
        self.model = model.eval()
        self.schedule = make_schedule(schedule) if isinstance(schedule, str) else schedule
        if model.ram is None and not _is_bypass(self.schedule):
            raise ValueError("a model without RAM can only run the bypass schedule")
        self.probes = list(probes)
        self.config = config or PredictorConfig()

    # --------------------------------------------------------------------------------------
    def observations(self, clip) -> list[Observation]:
        cfg = self.model.cfg
        times = observation_times(clip.ego, self.config.stride_s, cfg.n_speed * cfg.speed_dt_s)
        return clip_observations(clip, times, cfg, self.config.raster, self.config.navigation,
                                 self.config.seed, with_targets=False)

    def _read_tokens(self, plan: StepPlan) -> list[torch.Tensor | None]:
        reads = []
        for entry in plan.reads:
            if entry is None:
                reads.append(None)
                continue
            tokens = entry.tokens
            for probe in self.probes:
                tokens = probe.apply(_replace_tokens(entry, tokens))
            reads.append(tokens)
        return reads

    @torch.no_grad()
    def predict_observations(self, clip_id: str, observations: Sequence[Observation]
                             ) -> ClipPrediction:
        """Predict one clip's observations in order, starting from an empty memory."""
        self.schedule.reset()
        for probe in self.probes:
            probe.reseed(clip_id)
        cfg = self.model.cfg
        n_inst = self.schedule.n_instances
        paths, speeds, plans, toks = [], [], [], []
        for obs in observations:
            plan = self.schedule.plan()
            reads = self._read_tokens(plan)
            image = torch.from_numpy(obs.image)[None].expand(n_inst, -1, -1, -1)
            speed = torch.full((n_inst,), float(obs.speed_mps))
            tp = torch.from_numpy(np.asarray(obs.target_points, np.float32))[None].expand(
                n_inst, -1, -1)
            if all(r is None for r in reads):
                out = self.model(image[:1], speed[:1], tp[:1])
                idx = [0] * n_inst
            else:
                d = cfg.d_model
                mem = torch.stack([torch.zeros(cfg.n_queries, d) if r is None else r.reshape(
                    cfg.n_queries, d) for r in reads])
                has = torch.tensor([r is not None for r in reads])
                out = self.model(image, speed, tp, memory_tokens=mem, has_memory=has)
                idx = list(range(n_inst))
            tokens = [out.action_tokens[i:i + 1].clone() for i in idx]
            descs = [out.speed[i, -1].numpy().copy() for i in idx]
            self.schedule.commit(tokens, descs)
            p = idx[plan.primary]
            paths.append(out.path[p].numpy().astype(np.float64))
            speeds.append(out.speed[p].numpy().astype(np.float64))
            plans.append(plan)
            toks.append(out.action_tokens[p].clone())
        if observations:
            path, speed = np.stack(paths), np.stack(speeds)
        else:
            path = np.zeros((0, cfg.n_path, 2))
            speed = np.zeros((0, cfg.n_speed, 2))
        if not (np.all(np.isfinite(path)) and np.all(np.isfinite(speed))):
            raise FloatingPointError(f"non-finite waypoints predicted for clip {clip_id}")
        return ClipPrediction(clip_id, np.asarray([o.t0_us for o in observations], np.int64),
                              path, speed, plans, toks)

    def predict_dataset(self, dataset, clip_ids: Iterable[str] | None = None,
                        on_clip: Callable[[ClipPrediction], None] | None = None
                        ) -> list[ClipPrediction]:
        """Predict every clip (in clip order) of a :class:`data_adapters.CanonicalDataset`."""
        out = []
        for clip in dataset.iter_clips(clip_ids):
            pred = self.predict_observations(clip.clip_id, self.observations(clip))
            if on_clip is not None:
                on_clip(pred)
            out.append(pred)
        return out

    def write(self, dataset, out_path: str | os.PathLike, model_name: str,
              clip_ids: Iterable[str] | None = None) -> str:
        """Predict the dataset and write ``preds.parquet``; returns its path."""
        preds = [p for p in self.predict_dataset(dataset, clip_ids) if len(p.t0_us)]
        if not preds:
            raise ValueError("no observation to predict: no clip has egomotion covering "
                             "t0 + the speed horizon")
        cfg = self.model.cfg
        write_predictions(
            out_path,
            np.concatenate([[p.clip_id] * len(p.t0_us) for p in preds]),
            np.concatenate([p.t0_us for p in preds]),
            np.concatenate([p.path for p in preds]),
            np.concatenate([p.speed for p in preds]),
            model=model_name, speed_dt_s=cfg.speed_dt_s, path_spacing_m=cfg.path_spacing_m)
        return str(out_path)


def _is_bypass(schedule: RAMSchedule) -> bool:
    return schedule.name == "bypass"


def _replace_tokens(entry, tokens):
    return entry if tokens is entry.tokens else replace(entry, tokens=tokens)


def bank_from_predictions(preds: Sequence[ClipPrediction], size: int, start: int = 0
                          ) -> WrongActionBank:
    """A wrong-action bank from a predictor run: the primary output action tokens of every
    observation, described by the endpoint of its speed waypoints (x, y at the last step)."""
    tokens = torch.stack([tok for p in preds for tok in p.action_tokens])
    desc = np.concatenate([p.speed[:, -1] for p in preds])
    return WrongActionBank.build(tokens, desc, size, start)
