"""What the sub-commands share: argparse types with bounds (an out-of-range value is a usage error
naming the flag, exit 2, no traceback, never a failure deep inside a command) and writing a
command's text output to ``--out``."""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path

from navsim_lite.errors import RunError

SEED_MAX = 2**32 - 1  # numpy's seeds are unsigned 32-bit words


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An integer in [lo, hi]."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must lie in [{lo:,}, {hi:,}], got {v:,}")
        return v
    return parse


def float_open(lo: float, hi: float) -> Callable[[str], float]:
    """A finite number strictly between lo and hi."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(v) and lo < v < hi):
            raise argparse.ArgumentTypeError(f"must lie strictly between {lo:g} and {hi:g}, "
                                             f"got {text}")
        return v
    return parse


seed = int_in(0, SEED_MAX)


def write_output(path: str | os.PathLike, text: str, flag: str = "--out") -> None:
    """Write a command's text output to ``path`` atomically (a temporary file beside it, then
    renamed); a path that cannot be written is a ``RunError`` naming it and its ``flag``."""
    out = Path(path)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    except OSError as exc:
        if tmp.parent.is_dir():
            tmp.unlink(missing_ok=True)
        raise RunError(f"{flag} {out}: cannot write it ({exc.strerror or exc})") from None
