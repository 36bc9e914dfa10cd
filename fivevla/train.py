"""Training: observations from canonical clips, streams of T consecutive observations, the
per-stream step with gradients stopped across time steps, and the two training stages.

Stage 1 (``"base"``): the model without memory (every read empty), i.i.d. observations (T = 1);
everything except RAM is trained. Stage 2 (``"ram"``): RAM fine-tuning on streams of T = 4
consecutive observations; RAM, the two action decoders and the LLM are trained, the vision
encoder, projector, target-point adapter and action queries are frozen (paper, "How to fine-tune
RAM"). Within a stream, step t reads the detached output action tokens of step t−1; each step's
loss is back-propagated on its own (gradient accumulation over the stream), then one optimiser
step is taken.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .action import waypoint_loss
from .config import ModelConfig
from .model import FiveVLA, FiveVLAOutput
from .raster import RasterConfig, TrackIndex, bev_raster
from .targets import (
    NavigationConfig,
    navigation_input,
    observation_times,
    path_targets,
    recorded_speed,
    speed_targets,
)


@dataclass
class Observation:
    """Model inputs (and, when known, targets) of one observation. Ego frame of t0, metres."""

    clip_id: str
    t0_us: int
    image: np.ndarray  # (3, H, W) float32 in [0, 1]
    speed_mps: float
    target_points: np.ndarray  # (2, 2)
    path: np.ndarray | None = None  # (Np, 2), None when < Np·spacing metres are recorded
    speed_wps: np.ndarray | None = None  # (Ns, 2), None when egomotion ends before t0 + Ns·dt


def clip_observations(clip, times_us: Sequence[int], cfg: ModelConfig,
                      raster: RasterConfig, nav: NavigationConfig, seed: int = 0,
                      with_targets: bool = True) -> list[Observation]:
    """Inputs (BEV raster, recorded speed, perturbed target points) and targets for each t0."""
    tracks = TrackIndex(clip.obstacles)
    out = []
    for t0 in times_us:
        t0 = int(t0)
        obs = Observation(clip.clip_id, t0, bev_raster(clip, t0, raster, tracks),
                          recorded_speed(clip.ego, t0),
                          navigation_input(clip.ego, clip.clip_id, t0, nav, seed))
        if with_targets:
            obs.path = path_targets(clip.ego, t0, cfg.n_path, cfg.path_spacing_m)
            obs.speed_wps = speed_targets(clip.ego, t0, cfg.n_speed, cfg.speed_dt_s)
        out.append(obs)
    return out


def dataset_observations(dataset, cfg: ModelConfig, raster: RasterConfig, nav: NavigationConfig,
                         *, stride_s: float = 0.5, seed: int = 0, clip_ids=None
                         ) -> dict[str, list[Observation]]:
    """Observations of every clip (t0 on the stride, horizon n_speed·dt covered), clip order."""
    horizon = cfg.n_speed * cfg.speed_dt_s
    return {clip.clip_id: clip_observations(
        clip, observation_times(clip.ego, stride_s, horizon), cfg, raster, nav, seed)
        for clip in dataset.iter_clips(clip_ids)}


def stream_windows(obs_by_clip: dict[str, list[Observation]], length: int
                   ) -> list[list[Observation]]:
    """All windows of ``length`` consecutive observations inside one clip."""
    out = []
    for obs in obs_by_clip.values():
        out += [obs[i:i + length] for i in range(len(obs) - length + 1)]
    return out


@dataclass
class StreamBatch:
    """K streams of T observations. Shapes: images (K, T, 3, H, W); speed (K, T);
    target_points (K, T, 2, 2); path (K, T, Np, 2) with path_valid (K, T); speed_wps
    (K, T, Ns, 2) with speed_valid (K, T)."""

    images: torch.Tensor
    speed: torch.Tensor
    target_points: torch.Tensor
    path: torch.Tensor
    path_valid: torch.Tensor
    speed_wps: torch.Tensor
    speed_valid: torch.Tensor

    @property
    def length(self) -> int:
        return int(self.images.shape[1])


def collate(streams: Sequence[Sequence[Observation]], cfg: ModelConfig) -> StreamBatch:
    def arr(get, shape):
        return np.stack([np.stack([get(o) if get(o) is not None else np.zeros(shape)
                                   for o in s]) for s in streams]).astype(np.float32)

    return StreamBatch(
        images=torch.from_numpy(arr(lambda o: o.image, None)),
        speed=torch.from_numpy(arr(lambda o: np.float32(o.speed_mps), None)),
        target_points=torch.from_numpy(arr(lambda o: o.target_points, None)),
        path=torch.from_numpy(arr(lambda o: o.path, (cfg.n_path, 2))),
        path_valid=torch.tensor([[o.path is not None for o in s] for s in streams]),
        speed_wps=torch.from_numpy(arr(lambda o: o.speed_wps, (cfg.n_speed, 2))),
        speed_valid=torch.tensor([[o.speed_wps is not None for o in s] for s in streams]),
    )


def step_loss(out: FiveVLAOutput, batch: StreamBatch, t: int) -> torch.Tensor:
    """Path + speed waypoint loss of time step t (each masked by its own validity)."""
    return (waypoint_loss(out.path, batch.path[:, t], batch.path_valid[:, t])
            + waypoint_loss(out.speed, batch.speed_wps[:, t], batch.speed_valid[:, t]))


def unroll(model: FiveVLA, batch: StreamBatch, *, use_memory: bool = True,
           reset_prob: float = 0.0, gen: torch.Generator | None = None,
           backward: bool = True) -> tuple[list[torch.Tensor], list[FiveVLAOutput]]:
    """Run a stream: step t reads the (detached) action tokens of step t−1. With ``backward``,
    each step's loss / T is back-propagated right away (gradients accumulate in .grad).
    ``reset_prob``: per stream and step > 0, probability of an empty memory (trains the
    t = 0 case at every position)."""
    memory = None
    losses, outs = [], []
    k = batch.images.shape[0]
    for t in range(batch.length):
        has = None
        if memory is not None and reset_prob > 0:
            has = torch.rand(k, generator=gen) >= reset_prob
        out = model(batch.images[:, t], batch.speed[:, t], batch.target_points[:, t],
                    memory_tokens=memory if use_memory else None, has_memory=has)
        loss = step_loss(out, batch, t)
        if backward:
            (loss / batch.length).backward()
        losses.append(loss.detach())
        outs.append(out)
        memory = out.action_tokens.detach()
    return losses, outs


def stream_step(model: FiveVLA, batch: StreamBatch, optimizer: torch.optim.Optimizer, *,
                use_memory: bool = True, reset_prob: float = 0.0,
                gen: torch.Generator | None = None, max_grad_norm: float | None = 1.0) -> float:
    """One optimiser step on a batch of streams; returns the mean step loss."""
    model.train()
    optimizer.zero_grad(set_to_none=True)
    losses, _ = unroll(model, batch, use_memory=use_memory, reset_prob=reset_prob, gen=gen)
    params = [p for g in optimizer.param_groups for p in g["params"]]
    if max_grad_norm is not None:
        nn.utils.clip_grad_norm_(params, max_grad_norm)
    optimizer.step()
    return float(torch.stack(losses).mean())


def stage_parameters(model: FiveVLA, stage: str) -> list[nn.Parameter]:
    """Set ``requires_grad`` for a stage and return the trainable parameters.

    ``"base"``: everything except RAM. ``"ram"``: RAM + path/speed decoders + LLM backbone."""
    if stage == "base":
        train = [m for n, m in model.named_children() if n != "ram"]
    elif stage == "ram":
        if model.ram is None:
            raise ValueError("stage 'ram' needs a model built with use_ram=True")
        train = [model.ram, model.path_decoder, model.speed_decoder, model.backbone]
    else:
        raise ValueError(f"unknown stage {stage!r}")
    for p in model.parameters():
        p.requires_grad_(False)
    params: list[nn.Parameter] = []
    for m in train:
        for p in m.parameters():
            p.requires_grad_(True)
            params.append(p)
    return params


def train_stage(model: FiveVLA, windows: Sequence[Sequence[Observation]], stage: str, *,
                steps: int, batch_streams: int = 8, lr: float = 1e-3, seed: int = 0,
                reset_prob: float = 0.0, log: list[float] | None = None,
                use_memory: bool | None = None) -> list[float]:
    """``steps`` optimiser steps on random batches of ``windows`` (AdamW). Returns the losses.

    ``use_memory`` defaults to ``stage == "ram"``. ``stage="ram", use_memory=False`` is the
    matched control of RAM fine-tuning: the same trainable parameters, batches (same ``seed``),
    streams and step count, with every memory read empty (RAM gets no gradient)."""
    use_memory = (stage == "ram") if use_memory is None else bool(use_memory)
    params = stage_parameters(model, stage)
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=0.0)
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    cfg = model.cfg
    losses = [] if log is None else log
    for _ in range(steps):
        pick = rng.choice(len(windows), size=min(batch_streams, len(windows)), replace=False)
        batch = collate([windows[i] for i in pick], cfg)
        losses.append(stream_step(model, batch, opt, use_memory=use_memory,
                                  reset_prob=reset_prob, gen=gen))
    for p in model.parameters():
        p.requires_grad_(True)
    model.eval()
    return losses
