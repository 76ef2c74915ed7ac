"""The robot's period, learned from the receive times of the datagrams the loop answers.

The period is the median of the most recent intervals (at most :data:`WINDOW`) between
1 ms and 100 ms; it is forgotten at a session start, whose first interval may be a pause
(a robot's stream often begins with one of 60 ms). A lost or late datagram, a burst or a
pause moves a median of nine by one rank at most, where a running mean that had locked
onto the first interval of a session threw away every interval after it as an outlier.
"""

from __future__ import annotations

__all__ = ["MAX_PERIOD_NS", "MIN_PERIOD_NS", "WINDOW", "PeriodLearner"]

#: The intervals the learner believes in [ns]: longer ones are a pause, shorter a burst.
MIN_PERIOD_NS = 1_000_000
MAX_PERIOD_NS = 100_000_000
#: How many recent intervals the median is taken of.
WINDOW = 9


class PeriodLearner:
    """One arm's period (no objects per datagram once the window is full).

    Attributes:
        period_ns: The learned period [ns] (0 = not known yet).
        last_ns: Receive time of the newest datagram noted [ns] (0 = none since a reset).
    """

    __slots__ = ("_count", "_intervals", "_sorted", "last_ns", "period_ns")

    def __init__(self) -> None:
        self.period_ns = 0
        self.last_ns = 0
        self._intervals = [0] * WINDOW  # a ring, the newest at (_count - 1) % WINDOW
        self._sorted = [0] * WINDOW
        self._count = 0

    def reset(self) -> None:
        """Forget the period (a session starts): the next interval is the first again."""
        self.period_ns = 0
        self.last_ns = 0
        self._count = 0

    def note(self, recv_ns: int) -> None:
        """Note the receive time [ns, ``perf_counter_ns``] of the datagram a cycle ran on."""
        last, self.last_ns = self.last_ns, recv_ns
        if not last:
            return
        interval = recv_ns - last
        if not MIN_PERIOD_NS <= interval <= MAX_PERIOD_NS:
            return
        n = self._count
        self._intervals[n % WINDOW] = interval
        self._count = n = n + 1
        if n < WINDOW:
            ordered = sorted(self._intervals[:n])
        else:
            ordered = self._sorted
            ordered[:] = self._intervals
            ordered.sort()
            n = WINDOW
        self.period_ns = ordered[(n - 1) // 2]  # the lower median
