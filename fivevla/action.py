"""Action queries, the path and speed waypoint decoders, and the waypoint loss.

The LLM's hidden states at the ``N = n_path + n_speed`` action-query slots are the *output action
tokens*. The first ``n_path`` decode to path waypoints, the last ``n_speed`` to speed waypoints.
Each decoder predicts a per-waypoint increment (ego frame, metres) and the waypoints are the
cumulative sum along the query axis, which makes them continuous by construction.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


class ActionQueries(nn.Module):
    """Learnable action queries Q ∈ R^{N×d_model}, initialised N(0, std²). Not normalised."""

    def __init__(self, n_queries: int, d_model: int, init_std: float = 0.02) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.randn(1, n_queries, d_model) * init_std)

    def forward(self, batch_size: int) -> torch.Tensor:
        """(B, N, d_model), a broadcast view of the shared queries."""
        return self.weight.expand(batch_size, -1, -1)


def mlp(d_in: int, hidden: Sequence[int], d_out: int, *, act: type[nn.Module] = nn.SiLU,
        last_bias: bool = False) -> nn.Sequential:
    """Linear → act → … → Linear(d_out)."""
    layers: list[nn.Module] = []
    d = d_in
    for h in hidden:
        layers += [nn.Linear(d, h), act()]
        d = h
    layers.append(nn.Linear(d, d_out, bias=last_bias))
    return nn.Sequential(*layers)


class WaypointDecoder(nn.Module):
    """Per-token MLP → (Δx, Δy), then a cumulative sum: (B, K, d_model) → (B, K, 2), metres."""

    def __init__(self, d_model: int, hidden: Sequence[int]) -> None:
        super().__init__()
        self.net = mlp(d_model, hidden, 2)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return torch.cumsum(self.net(tokens), dim=1)


def waypoint_loss(pred: torch.Tensor, target: torch.Tensor,
                  valid: torch.Tensor | None = None) -> torch.Tensor:
    """Smooth-L1 per waypoint, summed over (x, y), averaged over waypoints and valid samples.

    ``pred``/``target``: (B, K, 2) metres; ``valid``: optional (B,) bool, samples without a
    ground truth (e.g. less than ``n_path`` metres of recorded path left) are excluded. Returns 0
    (with a graph) when no sample is valid."""
    per = F.smooth_l1_loss(pred, target, reduction="none").sum(-1).mean(-1)  # (B,)
    if valid is None:
        return per.mean()
    w = valid.to(per.dtype)
    return (per * w).sum() / w.sum().clamp_min(1.0)
