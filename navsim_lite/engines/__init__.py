"""Scoring engines. Each has ``score_clip(clip, t0_us, path_xy, speed_xy, model)`` returning
(a ``scores`` table in the order of ``t0_us``, failure detail rows); the fast engine must agree
with the reference exactly."""

from __future__ import annotations

from metrics.config import ProtocolConfig

ENGINES = ("reference", "fast")


def get_engine(name: str, config: ProtocolConfig):
    if name == "reference":
        from .reference import ReferenceEngine

        return ReferenceEngine(config)
    if name == "fast":
        from .fast import FastEngine

        return FastEngine(config)
    raise ValueError(f"unknown engine {name!r}; choose from {', '.join(ENGINES)}")
