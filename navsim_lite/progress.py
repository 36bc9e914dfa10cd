"""A progress bar with observations/s and ETA on a terminal; silent when stderr is not a TTY."""

from __future__ import annotations

import sys


class Progress:
    def __init__(self, total: int | None = None, enabled: bool = True,
                 unit: str = "obs") -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self.total = total
        self.unit = unit
        self._bar = None

    def __enter__(self) -> Progress:
        if self.enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, unit=self.unit, file=sys.stderr, smoothing=0.1)
        return self

    def update(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.close()
