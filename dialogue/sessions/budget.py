"""A turn's time budget: how long the robot may take to answer, counted from the request's arrival.

Waiting for the model and the model's work are what make a turn slow (on a busy machine a model
call can take a second, and requests queue for it), so the language steps spend from the budget
and fall back when it is spent: the wording to the template, the reading to grounding alone.
The rest of a turn (the belief update, rendering, the write) takes milliseconds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

DEFAULT_TURN_BUDGET_S = 1.5
# What a turn needs after its language steps: the engine, rendering and the write, with margin
# for a loaded machine (measured at a few ms quiet, tens of ms loaded).
RESERVE_S = 0.15


@dataclass(frozen=True, slots=True)
class TurnBudget:
    """`total_s` seconds from `started` (a `time.monotonic()` reading) to answer the turn."""

    total_s: float
    started: float

    def __post_init__(self) -> None:
        if not self.total_s > 0:
            raise ValueError(f"a turn budget must be positive, got {self.total_s!r}")

    @classmethod
    def start(cls, total_s: float, started: float | None = None) -> TurnBudget:
        """A budget from `started`, or from now."""
        return cls(total_s, time.monotonic() if started is None else started)

    def spent_s(self) -> float:
        return time.monotonic() - self.started

    def left_s(self) -> float:
        """Seconds left for the language steps (the reserve for the rest of the turn kept)."""
        return self.total_s - RESERVE_S - self.spent_s()
