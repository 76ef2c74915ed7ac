"""The simulator's real-time clock: an absolute schedule ``t_k = t_0 + k·T`` that never drifts.

Each tick is scheduled from the start time, never as "sleep T after the work", so the
work's duration does not accumulate. A tick that wakes up more than ``late_threshold``
after its slot is counted as late. If the loop falls more than one period behind, the
missed slots are skipped and counted; the clock never bursts to catch up (what a real
controller does: its cycle is fixed, a missed EGM cycle is simply gone).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["ClockStats", "TickClock"]


@dataclass(frozen=True)
class ClockStats:
    """Counters of a real-time run.

    Attributes:
        ticks: Ticks executed.
        late: Ticks that started later than the threshold after their slot.
        skipped: Slots skipped because the loop was more than one period behind.
        max_lateness: Largest start delay of an executed tick [s].
    """

    ticks: int
    late: int
    skipped: int
    max_lateness: float


class TickClock:
    """Absolute-schedule ticker.

    Args:
        period: T [s].
        late_threshold: Lateness above which a tick counts as late [s].
        now: Monotonic time source [s] (injectable for tests).
        sleep: Sleep function [s].
    """

    def __init__(
        self,
        period: float,
        late_threshold: float,
        now: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self._period = period
        self._threshold = late_threshold
        self._now = now
        self._sleep = sleep
        self._t0 = 0.0
        self._k = 0
        self._ticks = 0
        self._late = 0
        self._skipped = 0
        self._max_lateness = 0.0

    def start(self) -> None:
        """Set ``t_0`` to now; slot 0 is now."""
        self._t0 = self._now()
        self._k = 0

    @property
    def slot(self) -> int:
        """Index k of the current slot."""
        return self._k

    def wait(self) -> int:
        """Sleep until the next slot.

        Returns:
            How many periods the new slot is after the previous one: 1 normally, more
            when slots were skipped.
        """
        target = self._k + 1
        deadline = self._t0 + target * self._period
        remaining = deadline - self._now()
        if remaining > 0.0:
            self._sleep(remaining)
        now = self._now()
        lateness = now - deadline
        if lateness > self._period:
            # Too far behind: jump to the slot we are in, count the ones we lost.
            current = math.floor((now - self._t0) / self._period)
            self._skipped += current - target
            target = current
            lateness = now - (self._t0 + target * self._period)
        if lateness > self._threshold:
            self._late += 1
        self._max_lateness = max(self._max_lateness, lateness)
        step = target - self._k
        self._k = target
        self._ticks += 1
        return step

    def stats(self) -> ClockStats:
        """The counters so far."""
        return ClockStats(self._ticks, self._late, self._skipped, self._max_lateness)
