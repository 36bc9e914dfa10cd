"""Prompt construction: token ids plus the slots where non-text embeddings are spliced in.

The prompt follows FastVLM's ``qwen_2`` chat template with SimLingo's driving text::

    <|im_start|>system\\nYou are a helpful assistant.<|im_end|>\\n<|im_start|>user\\n<image>\\n
    Current speed: {v:.1f} m/s. Target waypoint: <TARGET_POINT><TARGET_POINT>. Predict the
    waypoints.<|im_end|>\\n<|im_start|>assistant\\n

The efficient driving mode appends the fixed answer SimLingo would generate, the paper's four
tokens ``Way``, ``points``, ``:`` and EOS (``Waypoints:`` then the tokenizer's end-of-turn id),
and then the N action-query slots, so one forward pass yields the trajectory. The
chain-of-thought mode ends the prompt at the assistant header (question "What should the ego do
next?"); the model generates text, and :func:`cot_answer_tail` decides what follows it before the
query slots: nothing when the model ended its answer with EOS, else ``Waypoints:`` + EOS.

Slots: the ``<image>`` placeholder expands to ``n_image`` slots (98 for 448×896 at stride 64),
``<TARGET_POINT>`` marks each of the two target points, and the query slots come last.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass
from typing import Protocol

import torch

SYSTEM = "You are a helpful assistant."
ANSWER_PREFIX = "Waypoints:"
EFFICIENT_QUESTION = "Predict the waypoints."
COT_QUESTION = "What should the ego do next?"
IMAGE = "<image>"
TARGET_POINT = "<TARGET_POINT>"
ACTION = "<ACTION>"


class Tokenizer(Protocol):
    """What the prompt builder needs: text → ids, and ids for the special placeholders."""

    def encode(self, text: str) -> list[int]: ...

    def special_id(self, token: str) -> int: ...

    @property
    def eos_id(self) -> int: ...


class HashTokenizer:
    """Deterministic test tokenizer: words, digits and punctuation hash into a fixed vocabulary.

    Ids below ``n_special`` are reserved for chat markers and placeholders. Not invertible; it
    exists so the tiny models see the same prompt structure as the real one."""

    SPECIALS = ("<pad>", "<|endoftext|>", "<|im_start|>", "<|im_end|>", IMAGE, TARGET_POINT,
                ACTION)
    _piece = re.compile(r"<\|[a-z_]+\|>|<[A-Z_a-z]+>|[A-Za-z]+|\d|\S|\n")

    def __init__(self, vocab_size: int = 512) -> None:
        self.vocab_size = vocab_size
        self.n_special = len(self.SPECIALS)
        self._special = {s: i for i, s in enumerate(self.SPECIALS)}

    def special_id(self, token: str) -> int:
        return self._special[token]

    def encode(self, text: str) -> list[int]:
        out = []
        for p in self._piece.findall(text):
            if p in self._special:
                out.append(self._special[p])
            else:
                out.append(self.n_special + zlib.crc32(p.encode()) % (self.vocab_size
                                                                      - self.n_special))
        return out

    @property
    def eos_id(self) -> int:
        return self._special["<|im_end|>"]


class HFTokenizer:
    """A ``transformers`` tokenizer from a local directory; the placeholders are added as
    special tokens when missing (resize the LLM embedding to ``len(tok)`` after that)."""

    def __init__(self, local_dir: str) -> None:
        from transformers import AutoTokenizer

        self.tok = AutoTokenizer.from_pretrained(local_dir, local_files_only=True)
        missing = [t for t in (IMAGE, TARGET_POINT, ACTION) if t not in self.tok.get_vocab()]
        if missing:
            self.tok.add_special_tokens({"additional_special_tokens": missing})
        self.eos_id = self.tok.convert_tokens_to_ids("<|im_end|>")
        check_tokenizer(self, local_dir)

    def encode(self, text: str) -> list[int]:
        return list(self.tok.encode(text, add_special_tokens=False))

    def special_id(self, token: str) -> int:
        return int(self.tok.convert_tokens_to_ids(token))


MIN_VOCAB = 16


def check_tokenizer(tok: HFTokenizer, where: str) -> None:
    """Raise ValueError unless ``tok`` can carry the driving prompt: a vocabulary of at least
    ``MIN_VOCAB`` entries, ``<|im_start|>``/``<|im_end|>`` encoded as one known id each, and the
    speed text surviving encoding (5.3 and 7.1 m/s give different ids). A directory with weights
    but no tokenizer files otherwise yields a near-empty vocabulary that silently drops the
    prompt."""
    hint = ("; put the LLM's tokenizer files (tokenizer.json, or vocab.json + merges.txt, and "
            "tokenizer_config.json) in that directory (docs/fivevla.md, 'Loading local weights')")
    n = len(tok.tok)
    if n < MIN_VOCAB:
        raise ValueError(f"{where}: tokenizer has a vocabulary of {n} tokens{hint}")
    unk = tok.tok.unk_token_id
    for marker in ("<|im_start|>", "<|im_end|>"):
        ids = tok.encode(marker)
        if len(ids) != 1 or (unk is not None and ids[0] == unk):
            raise ValueError(f"{where}: tokenizer encodes the chat marker {marker!r} as {ids}, "
                             f"not as one known token{hint}")
    a, b = (tok.encode(f"Current speed: {v} m/s.") for v in ("5.3", "7.1"))
    if not a or a == b:
        raise ValueError(f"{where}: tokenizer loses the speed text (5.3 and 7.1 m/s encode to "
                         f"{a} and {b}){hint}")


def cot_answer_tail(generated: list[int], prefix: list[int], eos: int) -> list[int]:
    """The CoT answer up to the action queries, from one sample's generated ids.

    When the model generated EOS, its answer ends there: the ids up to and including the first
    EOS, with nothing forced after it. Otherwise (the token budget ran out) ``prefix``
    (``Waypoints:``) is appended unless the text already ends with it, then EOS, so the
    queries always follow the same ``Waypoints:`` + EOS suffix as in efficient mode."""
    ids = [int(i) for i in generated]
    if eos in ids:
        return ids[:ids.index(eos) + 1]
    if len(prefix) and ids[-len(prefix):] == list(prefix):
        return ids + [eos]
    return ids + list(prefix) + [eos]


def driving_text(speed_mps: float, mode: str = "efficient") -> str:
    """The prompt up to the assistant header (and the answer prefix in efficient mode)."""
    question = {"efficient": EFFICIENT_QUESTION, "cot": COT_QUESTION}[mode]
    user = (f"{IMAGE}\nCurrent speed: {speed_mps:.1f} m/s. Target waypoint: "
            f"{TARGET_POINT}{TARGET_POINT}. {question}")
    text = (f"<|im_start|>system\n{SYSTEM}<|im_end|>\n<|im_start|>user\n{user}<|im_end|>\n"
            f"<|im_start|>assistant\n")
    return text + ANSWER_PREFIX if mode == "efficient" else text


@dataclass(frozen=True)
class PromptLayout:
    """One prompt's ids (placeholders included) and its slot indices."""

    ids: list[int]
    image_slots: list[int]
    target_slots: list[int]
    query_slots: list[int]


def build_prompt(tok: Tokenizer, speed_mps: float, n_image: int, n_queries: int,
                 mode: str = "efficient") -> PromptLayout:
    """Ids of the driving prompt with ``<image>`` expanded to ``n_image`` slots; in efficient
    mode ``Waypoints:``, EOS and ``n_queries`` action slots end the sequence (CoT: no query
    slots, they are appended after generation)."""
    raw = tok.encode(driving_text(speed_mps, mode))
    if mode == "efficient":
        raw = raw + [int(tok.eos_id)]
    img, tp, act = tok.special_id(IMAGE), tok.special_id(TARGET_POINT), tok.special_id(ACTION)
    ids: list[int] = []
    for i in raw:
        ids.extend([img] * n_image if i == img else [i])
    image_slots = [k for k, i in enumerate(ids) if i == img]
    target_slots = [k for k, i in enumerate(ids) if i == tp]
    if len(image_slots) != n_image or len(target_slots) != 2:
        raise ValueError("tokenizer split the placeholders; register them as special tokens")
    query_slots = []
    if mode == "efficient":
        query_slots = list(range(len(ids), len(ids) + n_queries))
        ids = ids + [act] * n_queries
    return PromptLayout(ids, image_slots, target_slots, query_slots)


def left_pad(layouts: list[PromptLayout], pad_id: int) -> tuple[torch.Tensor, torch.Tensor,
                                                                list[PromptLayout]]:
    """Batch prompts of different lengths by left padding (so the query slots are the last N
    positions of every row). Returns ids (B, L), attention mask (B, L) and shifted layouts."""
    n = max(len(lay.ids) for lay in layouts)
    ids = torch.full((len(layouts), n), pad_id, dtype=torch.long)
    mask = torch.zeros((len(layouts), n), dtype=torch.long)
    shifted = []
    for b, lay in enumerate(layouts):
        off = n - len(lay.ids)
        ids[b, off:] = torch.as_tensor(lay.ids)
        mask[b, off:] = 1
        shifted.append(PromptLayout(ids[b].tolist(), [k + off for k in lay.image_slots],
                                    [k + off for k in lay.target_slots],
                                    [k + off for k in lay.query_slots]))
    return ids, mask, shifted
