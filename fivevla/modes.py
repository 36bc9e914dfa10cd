"""RAM inference schedules: which stored action tokens each step reads.

Schedules are pure state machines; they never touch the model and treat tokens as opaque, so
they are tested on plain integers. Per step the caller does::

    plan = schedule.plan()                  # what every instance reads at this step
    ...run the model once per instance...
    schedule.commit(tokens_per_instance, descriptors_per_instance)

``plan.reads[i]`` is a :class:`MemoryEntry` or ``None`` (empty memory: the decoder is skipped).
The output trajectory of the step is the one of instance ``plan.primary``.

Schedules (t counts steps from the start of a clip; ``tok_t`` are the tokens written at t):

* :class:`Bypass` — every read is empty: exactly the model without RAM.
* :class:`Unbounded` — read_t = tok_{t-1}; the chain grows forever.
* :class:`PeriodicReset` (T) — empty at t % T == 0, else tok_{t-1}.
* :class:`Accumulation` (T) — a primary and a secondary instance, each reading its own previous
  tokens; at every t > 0 with t % (T/2) == 0 the secondary's chain becomes the primary's and the
  secondary restarts empty. After warm-up the primary's memory depth cycles T/2 … T-1 and never
  cold-starts. Two model passes per step.
* :class:`FpsAligned` (k, reset period) — read_t = tok_{t-k} (empty while t < k): k
  interleaved chains, so a model trained at f Hz can run at k·f Hz; the FIFO is cleared every
  reset period (default the paper's fps-aligned reset: k = 5, period 20).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class MemoryEntry:
    """Tokens written at ``step``. ``depth`` counts the chain: 1 + depth of what was read when
    they were written (1 for tokens produced from an empty memory). ``previous`` is the entry
    of the same chain one link earlier, kept one level deep (its own ``previous`` is dropped), so
    a stale read (dropped-frame probe) can use it without holding the whole history.
    ``descriptor`` is optional metadata of the prediction (the wrong-action probe uses the 3 s
    speed-waypoint endpoint)."""

    tokens: Any
    step: int
    depth: int
    descriptor: Any = None
    previous: MemoryEntry | None = None

    @property
    def age(self) -> int:
        """Depth of memory a step reading this entry sees (same as ``depth``)."""
        return self.depth


@dataclass(frozen=True)
class StepPlan:
    step: int
    reads: tuple[MemoryEntry | None, ...]
    primary: int = 0
    swapped: bool = False

    @property
    def primary_read(self) -> MemoryEntry | None:
        return self.reads[self.primary]


def _entry(tokens: Any, step: int, read: MemoryEntry | None, descriptor: Any) -> MemoryEntry:
    prev = None if read is None else MemoryEntry(read.tokens, read.step, read.depth,
                                                 read.descriptor, None)
    return MemoryEntry(tokens, step, (0 if read is None else read.depth) + 1, descriptor, prev)


class RAMSchedule:
    """Base class: a step counter and the plan/commit protocol."""

    name = "base"
    n_instances = 1

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Back to t = 0 with empty memory (call at every clip boundary)."""
        self.t = 0
        self._plan: StepPlan | None = None

    def plan(self) -> StepPlan:
        if self._plan is not None:
            raise RuntimeError("plan() called twice without commit()")
        self._plan = self._make_plan()
        return self._plan

    def commit(self, tokens: Sequence[Any], descriptors: Sequence[Any] | None = None) -> None:
        """Store the tokens each instance produced at this step and advance t."""
        if self._plan is None:
            raise RuntimeError("commit() without plan()")
        if len(tokens) != self.n_instances:
            raise ValueError(f"{self.name}: expected {self.n_instances} token sets, "
                             f"got {len(tokens)}")
        descriptors = [None] * len(tokens) if descriptors is None else list(descriptors)
        self._store([_entry(tok, self.t, read, d)
                     for tok, read, d in zip(tokens, self._plan.reads, descriptors)])
        self._plan = None
        self.t += 1

    def _make_plan(self) -> StepPlan:
        raise NotImplementedError

    def _store(self, entries: list[MemoryEntry]) -> None:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class Bypass(RAMSchedule):
    name = "bypass"

    def _make_plan(self) -> StepPlan:
        return StepPlan(self.t, (None,))

    def _store(self, entries: list[MemoryEntry]) -> None:
        pass


class Unbounded(RAMSchedule):
    name = "unbounded"

    def reset(self) -> None:
        super().reset()
        self._last: MemoryEntry | None = None

    def _make_plan(self) -> StepPlan:
        return StepPlan(self.t, (self._last,))

    def _store(self, entries: list[MemoryEntry]) -> None:
        self._last = entries[0]


class PeriodicReset(Unbounded):
    """Cold start every ``period`` steps (the training stream length T)."""

    name = "reset"

    def __init__(self, period: int = 4) -> None:
        if period < 1:
            raise ValueError(f"reset period must be >= 1, got {period}")
        self.period = int(period)
        super().__init__()

    def _make_plan(self) -> StepPlan:
        read = None if self.t % self.period == 0 else self._last
        return StepPlan(self.t, (read,))

    def __repr__(self) -> str:
        return f"PeriodicReset(period={self.period})"


class Accumulation(RAMSchedule):
    """Primary (instance 0) and secondary (instance 1); swap every T/2 steps."""

    name = "accumulation"
    n_instances = 2

    def __init__(self, period: int = 4) -> None:
        if period < 2 or period % 2:
            raise ValueError(f"accumulation needs an even period T >= 2, got {period}")
        self.period = int(period)
        super().__init__()

    def reset(self) -> None:
        super().reset()
        self._chains: list[MemoryEntry | None] = [None, None]

    def _make_plan(self) -> StepPlan:
        swapped = self.t > 0 and self.t % (self.period // 2) == 0
        if swapped:
            self._chains = [self._chains[1], None]
        return StepPlan(self.t, tuple(self._chains), primary=0, swapped=swapped)

    def _store(self, entries: list[MemoryEntry]) -> None:
        self._chains = list(entries)

    def __repr__(self) -> str:
        return f"Accumulation(period={self.period})"


class FpsAligned(RAMSchedule):
    """read_t = tok_{t-lag}; with ``reset_period`` the FIFO is cleared at t % reset_period == 0.

    The defaults are the paper's "fps-aligned reset": lag 5 (20 fps inference, 4 fps training)
    and a reset every T·lag = 4·5 = 20 steps (T = 4 training steps ↔ 20 inference steps).
    ``reset_period=None`` never resets (the FIFO runs forever)."""

    name = "fps_aligned"

    def __init__(self, lag: int = 5, reset_period: int | None = 20) -> None:
        if lag < 1:
            raise ValueError(f"lag must be >= 1, got {lag}")
        if reset_period is not None and reset_period < 1:
            raise ValueError(f"reset_period must be >= 1, got {reset_period}")
        self.lag = int(lag)
        self.reset_period = reset_period
        super().__init__()

    def reset(self) -> None:
        super().reset()
        self._fifo: deque[MemoryEntry] = deque(maxlen=self.lag)

    def _make_plan(self) -> StepPlan:
        if self.reset_period is not None and self.t > 0 and self.t % self.reset_period == 0:
            self._fifo.clear()
        read = self._fifo[0] if len(self._fifo) == self.lag else None
        return StepPlan(self.t, (read,))

    def _store(self, entries: list[MemoryEntry]) -> None:
        self._fifo.append(entries[0])

    def __repr__(self) -> str:
        return f"FpsAligned(lag={self.lag}, reset_period={self.reset_period})"


def make_schedule(mode: str, *, period: int = 4, lag: int = 5,
                  reset_period: int | None = 20) -> RAMSchedule:
    """``mode``: bypass | unbounded | reset | accumulation | fps_aligned (the paper's
    fps-aligned reset by default: lag 5, reset every 20 steps; ``reset_period=None``: none)."""
    if mode == "bypass":
        return Bypass()
    if mode == "unbounded":
        return Unbounded()
    if mode == "reset":
        return PeriodicReset(period)
    if mode == "accumulation":
        return Accumulation(period)
    if mode == "fps_aligned":
        return FpsAligned(lag, reset_period)
    raise ValueError(f"unknown RAM inference mode {mode!r}")
