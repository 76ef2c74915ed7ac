"""The robot's period, learned from the receive times of the datagrams the loop answers.

The period is the median of the most recent intervals (at most :data:`WINDOW`) between
1 ms and 100 ms; it is forgotten at a session start, whose first interval may be a pause
(a robot's stream often begins with one of 60 ms). A lost or late datagram, a burst or a
pause moves a median of nine by one rank at most, where a running mean that had locked
onto the first interval of a session threw away every interval after it as an outlier.

When the next datagram is due is another matter: a robot sends on its own clock, each
datagram a little late (its own jitter, the network, and the loop's wake-up when the
datagram woke it), never early, and a late one does not delay the next. A period after
the last receive time is as late as the last datagram was: the wait then wakes after the
next one has come, and its receive time is late again. :attr:`PeriodLearner.grid_ns`
follows the earliest arrivals instead, a lower envelope of the receive times on the
robot's grid: a datagram earlier than the grid predicted moves it there; a later one moves
it later by at most :data:`CREEP_NS` (so that a period learned a little short, or a
robot's clock that drifts, is followed, while a late datagram moves the grid by almost
nothing). The grid advances by the learned period; for a robot late by up to 0.05 ms,
and one datagram in ten by up to 0.5 ms (``tests/unit/daemon/test_period_learner.py``),
98 % of the due times are within -0.03 and +0.08 ms of its clock, where one in a hundred
periods after the last receive time was more than 0.4 ms late.
"""

from __future__ import annotations

__all__ = ["CREEP_NS", "MAX_PERIOD_NS", "MIN_PERIOD_NS", "WINDOW", "PeriodLearner"]

#: The intervals the learner believes in [ns]: longer ones are a pause, shorter a burst.
MIN_PERIOD_NS = 1_000_000
MAX_PERIOD_NS = 100_000_000
#: How many recent intervals the median is taken of.
WINDOW = 9
#: The most a late datagram moves the grid later [ns].
CREEP_NS = 10_000


class PeriodLearner:
    """One arm's period (no objects per datagram once the window is full).

    Attributes:
        period_ns: The learned period [ns] (0 = not known yet).
        last_ns: Receive time of the newest datagram noted [ns] (0 = none since a reset).
        grid_ns: When the newest datagram noted would have come had it not been late
            [ns] (module docstring; 0 = none since a reset).
        due_ns: When the next datagram is due: a period after the grid [ns] (0 = not
            known yet).
    """

    __slots__ = ("_count", "_intervals", "_sorted", "due_ns", "grid_ns", "last_ns", "period_ns")

    def __init__(self) -> None:
        self.period_ns = 0
        self.last_ns = 0
        self.grid_ns = self.due_ns = 0
        self._intervals = [0] * WINDOW  # a ring, the newest at (_count - 1) % WINDOW
        self._sorted = [0] * WINDOW
        self._count = 0

    def reset(self) -> None:
        """Forget the period (a session starts): the next interval is the first again."""
        self.period_ns = 0
        self.last_ns = 0
        self.grid_ns = self.due_ns = 0
        self._count = 0

    def note(self, recv_ns: int) -> None:
        """Note the receive time [ns, ``perf_counter_ns``] of the datagram a cycle ran on."""
        last, self.last_ns = self.last_ns, recv_ns
        if last:
            self._note_interval(recv_ns - last)
        self._follow_grid(recv_ns)

    def _note_interval(self, interval: int) -> None:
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

    def _follow_grid(self, recv_ns: int) -> None:
        """Move the grid to ``recv_ns`` if it came early, or by at most :data:`CREEP_NS`
        toward it if late (module docstring); then the next due time."""
        grid, period = self.grid_ns, self.period_ns
        if not grid or not period or recv_ns - grid > MAX_PERIOD_NS:
            # The first datagram, no period yet, or after a pause: the grid starts here.
            self.grid_ns = recv_ns
        else:
            predicted = grid + max(1, (recv_ns - grid + period // 2) // period) * period
            late = recv_ns - predicted
            self.grid_ns = recv_ns if late <= 0 else predicted + min(late, CREEP_NS)
        self.due_ns = self.grid_ns + period if period else 0
