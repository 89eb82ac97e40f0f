"""A fixed-rate pacer on absolute deadlines with skip-forward on overrun (docs/rig.md).

Deadlines are ``t_k = t0 + k T`` on a monotonic clock: the loop sleeps ``max(0, t_k - now)``, so work never
accumulates as drift. If the loop wakes a whole period late (``now >= t_k + T``), it skips forward to
``k = floor((now - t0) / T) + 1`` and reports the skipped ticks instead of bursting steps (which would shrink the
physical time step), as ros2_control does.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple


class Tick(NamedTuple):
    """One wake-up: tick index k, its deadline t_k, the wake time, and the ticks skipped before it."""

    k: int
    deadline: float
    wake: float
    skipped: int


class Pacer:
    """Absolute-deadline pacing.

    Args:
        period: T [s] (in the clock's units).
        now: the clock, a callable returning seconds (monotonic).
        sleep: sleeps a duration in the clock's units.
        t0: the time of tick 0 (default: now at construction).
    """

    def __init__(self, period: float, now: Callable[[], float], sleep: Callable[[float], None],
                 t0: float | None = None):
        self.period, self.now, self.sleep = float(period), now, sleep
        self.t0 = now() if t0 is None else float(t0)
        self.k = 0
        self.skipped_total = 0

    def restart(self, t0: float | None = None) -> None:
        """A new grid from now (after a disconnect: the old grid is meaningless)."""
        self.t0 = self.now() if t0 is None else float(t0)
        self.k = 0

    def wait(self) -> Tick:
        """Sleep until the next deadline and return the tick (skipping forward if a period or more late)."""
        self.k += 1
        deadline = self.t0 + self.k * self.period
        now = self.now()
        skipped = 0
        if now >= deadline + self.period:
            k_new = math.floor((now - self.t0) / self.period) + 1
            skipped = k_new - self.k
            self.k = k_new
            deadline = self.t0 + self.k * self.period
        if deadline > now:
            self.sleep(deadline - now)
        self.skipped_total += skipped
        return Tick(self.k, deadline, self.now(), skipped)


__all__ = ["Pacer", "Tick"]
