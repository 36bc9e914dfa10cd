"""Recurrent Action Memory (RAM): memory encoder, memory decoder and the identity initialisation.

At step t the previous step's output action tokens A^{t-1} (B, N, D) are encoded into the RAM
state M^{t-1} = Enc(A^{t-1}) by one pre-LN self-attention block. The memory decoder is one pre-LN
cross-attention block in which the LayerNorm'd action queries attend to M^{t-1}; its output is
*not* normalised before it goes to the LLM. With the attention output projections and the second
MLP linear of both blocks set to zero, both blocks reduce to their skip connections, so
RAM(Q, ·) = Q exactly. "Empty memory" (t = 0, or a reset) is an explicit branch that returns Q
unchanged, whatever the weights: a zero-length memory through attention would not be identity.
"""

from __future__ import annotations

import torch
from torch import nn

from .config import RAMConfig


class _MLP(nn.Module):
    def __init__(self, d: int, ratio: float) -> None:
        super().__init__()
        h = int(round(d * ratio))
        self.fc1 = nn.Linear(d, h)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(h, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


class MemoryEncoder(nn.Module):
    """x + SA(LN(x)); then + MLP(LN(·)). (B, N, D) → (B, N, D), the RAM state."""

    def __init__(self, d_model: int, cfg: RAMConfig) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(d_model)
        self.attn = nn.MultiheadAttention(d_model, cfg.n_heads, batch_first=True)
        self.norm2 = nn.LayerNorm(d_model)
        self.mlp = _MLP(d_model, cfg.mlp_ratio)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        h = self.norm1(tokens)
        x = tokens + self.attn(h, h, h, need_weights=False)[0]
        return x + self.mlp(self.norm2(x))


class MemoryDecoder(nn.Module):
    """q + CA(LN(q), state); then + MLP(LN(·)). No output normalisation."""

    def __init__(self, d_model: int, cfg: RAMConfig) -> None:
        super().__init__()
        self.norm_q = nn.LayerNorm(d_model)
        self.attn = nn.MultiheadAttention(d_model, cfg.n_heads, batch_first=True)
        self.norm2 = nn.LayerNorm(d_model)
        self.mlp = _MLP(d_model, cfg.mlp_ratio)

    def forward(self, queries: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        x = queries + self.attn(self.norm_q(queries), state, state, need_weights=False)[0]
        return x + self.mlp(self.norm2(x))


class RecurrentActionMemory(nn.Module):
    """Encoder + decoder with the identity initialisation (see :meth:`zero_init_`)."""

    def __init__(self, d_model: int, cfg: RAMConfig) -> None:
        super().__init__()
        self.encoder = MemoryEncoder(d_model, cfg)
        self.decoder = MemoryDecoder(d_model, cfg)
        self.zero_init_()

    def zero_init_(self) -> None:
        """Zero the attention output projections and the second MLP linear (weight and bias) of
        both blocks; everything else keeps its default initialisation."""
        for name in self.zero_init_names():
            with torch.no_grad():
                self.get_parameter(name).zero_()

    @staticmethod
    def zero_init_names() -> list[str]:
        """Names (relative to this module) of exactly the parameters that start at zero."""
        return [f"{blk}.{layer}.{p}" for blk in ("encoder", "decoder")
                for layer in ("attn.out_proj", "mlp.fc2") for p in ("weight", "bias")]

    def read(self, queries: torch.Tensor, memory_tokens: torch.Tensor | None,
             has_memory: torch.Tensor | None = None) -> torch.Tensor:
        """Action tokens to feed the LLM, (B, N, D).

        ``memory_tokens``: the retrieved previous output action tokens (B, N, D), already detached
        by the caller (gradients stop across steps), or ``None`` for an empty memory, which
        returns ``queries`` unchanged. ``has_memory``: optional (B,) bool; rows with False get
        ``queries`` exactly (per-sample resets inside a batch)."""
        if memory_tokens is None:
            return queries
        if has_memory is not None and not bool(has_memory.any()):
            return queries
        out = self.decoder(queries, self.encoder(memory_tokens))
        if has_memory is None:
            return out
        return torch.where(has_memory.view(-1, 1, 1), out, queries)
