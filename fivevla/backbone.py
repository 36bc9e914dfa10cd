"""LLM backbones behind one small interface.

A backbone embeds token ids, runs a causal forward over ``inputs_embeds`` and returns the final
hidden states (after the final norm, as the action decoders expect). ``generate`` is only used by
the chain-of-thought mode; the efficient driving mode never calls it.

* :class:`TinyCausalLM` — pure torch, pre-LN, causal, learned absolute positions (tests, demo).
* :class:`HFQwen2Backbone` — ``transformers.Qwen2ForCausalLM``, loaded from a *local* directory
  (``local_files_only=True``: no hub access) or built randomly from a ``Qwen2Config``.
"""

from __future__ import annotations

import os

import torch
import torch.nn.functional as F
from torch import nn

from .config import BackboneConfig


class LLMBackbone(nn.Module):
    """Interface. ``attention_mask``: (B, L) with 1 for real tokens and 0 for left padding."""

    d_model: int
    vocab_size: int

    def embed(self, ids: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, inputs_embeds: torch.Tensor,
                attention_mask: torch.Tensor | None = None) -> torch.Tensor:
        raise NotImplementedError

    def logits(self, hidden: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    @torch.no_grad()
    def generate(self, inputs_embeds: torch.Tensor, attention_mask: torch.Tensor | None,
                 max_new_tokens: int, stop_ids: tuple[int, ...] = ()) -> torch.Tensor:
        """Greedy decoding: (B, ≤max_new_tokens) ids (no KV cache; CoT mode only)."""
        out: list[torch.Tensor] = []
        emb, mask = inputs_embeds, attention_mask
        for _ in range(max_new_tokens):
            nxt = self.logits(self.forward(emb, mask)[:, -1]).argmax(-1)  # (B,)
            out.append(nxt)
            emb = torch.cat([emb, self.embed(nxt[:, None])], dim=1)
            if mask is not None:
                mask = torch.cat([mask, torch.ones_like(mask[:, :1])], dim=1)
            if stop_ids and all(int(i) in stop_ids for i in nxt):
                break
        return torch.stack(out, dim=1) if out else inputs_embeds.new_zeros(
            (inputs_embeds.shape[0], 0), dtype=torch.long)


def positions_from_mask(attention_mask: torch.Tensor) -> torch.Tensor:
    """Position ids that start at 0 on the first real token of each (left-padded) row."""
    return (attention_mask.long().cumsum(-1) - 1).clamp_min(0)


class _Block(nn.Module):
    def __init__(self, d: int, n_heads: int, ffn: int) -> None:
        super().__init__()
        self.n_heads = n_heads
        self.norm1 = nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.norm2 = nn.LayerNorm(d)
        self.fc1 = nn.Linear(d, ffn)
        self.fc2 = nn.Linear(ffn, d)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        qkv = self.qkv(self.norm1(x)).view(b, n, 3, self.n_heads, d // self.n_heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, H, L, d_head)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        y = y.transpose(1, 2).reshape(b, n, d)
        x = x + self.proj(y)
        return x + self.fc2(F.gelu(self.fc1(self.norm2(x))))


class TinyCausalLM(LLMBackbone):
    """A small decoder-only transformer (pre-LN, final LayerNorm, tied output embedding)."""

    def __init__(self, cfg: BackboneConfig) -> None:
        super().__init__()
        self.d_model = cfg.d_model
        self.vocab_size = cfg.vocab_size
        self.tok = nn.Embedding(cfg.vocab_size, cfg.d_model)
        self.pos = nn.Embedding(cfg.max_positions, cfg.d_model)
        nn.init.normal_(self.tok.weight, std=0.02)
        nn.init.normal_(self.pos.weight, std=0.02)
        self.blocks = nn.ModuleList(_Block(cfg.d_model, cfg.n_heads, cfg.ffn_dim)
                                    for _ in range(cfg.n_layers))
        self.norm = nn.LayerNorm(cfg.d_model)

    def embed(self, ids: torch.Tensor) -> torch.Tensor:
        return self.tok(ids)

    def forward(self, inputs_embeds: torch.Tensor,
                attention_mask: torch.Tensor | None = None) -> torch.Tensor:
        b, n, _ = inputs_embeds.shape
        causal = torch.ones(n, n, dtype=torch.bool, device=inputs_embeds.device).tril()
        if attention_mask is None:
            pos = torch.arange(n, device=inputs_embeds.device).expand(b, n)
            mask = causal[None, None]
        else:
            pos = positions_from_mask(attention_mask)
            keys = attention_mask.bool()[:, None, None, :]
            mask = causal[None, None] & keys
            mask = mask | torch.eye(n, dtype=torch.bool, device=mask.device)  # padded rows
        x = inputs_embeds + self.pos(pos)
        for blk in self.blocks:
            x = blk(x, mask)
        return self.norm(x)

    def logits(self, hidden: torch.Tensor) -> torch.Tensor:
        return hidden @ self.tok.weight.T


class HFQwen2Backbone(LLMBackbone):
    """Qwen2 through ``transformers``. Only the base model runs in the driving forward (the
    vocabulary projection is skipped); ``hidden`` is the normed last hidden state."""

    def __init__(self, lm: nn.Module) -> None:
        super().__init__()
        self.lm = lm
        self.d_model = int(lm.config.hidden_size)
        self.vocab_size = int(lm.config.vocab_size)

    @classmethod
    def from_pretrained(cls, local_dir: str | os.PathLike, dtype: torch.dtype | None = None
                        ) -> HFQwen2Backbone:
        """Load weights from a local HF directory (config.json + safetensors); never the hub."""
        from transformers import Qwen2ForCausalLM

        kw = {} if dtype is None else {"dtype": dtype}
        lm = Qwen2ForCausalLM.from_pretrained(str(local_dir), local_files_only=True, **kw)
        return cls(lm)

    @classmethod
    def from_config(cls, cfg: BackboneConfig) -> HFQwen2Backbone:
        """Random initialisation with the sizes of ``cfg`` (tests, or training from scratch)."""
        from transformers import Qwen2Config, Qwen2ForCausalLM

        qcfg = Qwen2Config(vocab_size=cfg.vocab_size, hidden_size=cfg.d_model,
                           intermediate_size=cfg.ffn_dim, num_hidden_layers=cfg.n_layers,
                           num_attention_heads=cfg.n_heads, num_key_value_heads=cfg.n_kv_heads,
                           max_position_embeddings=cfg.max_positions, tie_word_embeddings=True,
                           rope_theta=1e6, rms_norm_eps=1e-6)
        return cls(Qwen2ForCausalLM(qcfg))

    def embed(self, ids: torch.Tensor) -> torch.Tensor:
        return self.lm.get_input_embeddings()(ids)

    def forward(self, inputs_embeds: torch.Tensor,
                attention_mask: torch.Tensor | None = None) -> torch.Tensor:
        kw = {}
        if attention_mask is not None:
            kw = {"attention_mask": attention_mask.long(),
                  "position_ids": positions_from_mask(attention_mask)}
        out = self.lm.model(inputs_embeds=inputs_embeds, use_cache=False, **kw)
        return out.last_hidden_state

    def logits(self, hidden: torch.Tensor) -> torch.Tensor:
        return self.lm.lm_head(hidden)


def build_backbone(cfg: BackboneConfig) -> LLMBackbone:
    """``tiny`` → :class:`TinyCausalLM`; ``qwen2`` → :class:`HFQwen2Backbone` (from
    ``cfg.local_dir`` when set, else random from the sizes)."""
    if cfg.kind == "tiny":
        return TinyCausalLM(cfg)
    if cfg.kind == "qwen2":
        if cfg.local_dir:
            return HFQwen2Backbone.from_pretrained(cfg.local_dir)
        return HFQwen2Backbone.from_config(cfg)
    raise ValueError(f"unknown backbone kind {cfg.kind!r}")
