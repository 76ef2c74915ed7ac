"""The wake schedule: how long the loop may sleep before it looks at its sockets again.

Three waits (``[realtime]``): ``busy_poll`` never sleeps; ``wake_early = 0`` sleeps until
a datagram (or the watchdog's poll period); the hybrid wait sleeps until ``wake_early``
before an arm's next datagram is due (its period is learned from the stream), then polls
awake for at most ``awake_limit`` past the due time, so that the CPU is not in an idle
state when the datagram comes, and sleeps again for a robot later than that.

The periods and the robot's grid come from :mod:`~egm_dmp.daemon.period`. A sleep of
the hybrid wait is a few milliseconds with a fraction that matters: it goes to
``select(2)`` (microseconds, the timer slack lowered to 1 µs), not to epoll, whose
timeout Python rounds up to a whole millisecond (a 3.8 ms sleep became 4 ms, past the
datagram's due time, and the loop was never awake when it came). Longer sleeps, and
every sleep once a descriptor is beyond ``select``'s reach (1024), stay with epoll.
"""

from __future__ import annotations

import selectors
import time
from collections.abc import Sequence

from egm_dmp.config import RealtimeConfig
from egm_dmp.daemon.arm import ArmRuntime
from egm_dmp.sensors.netft import RejectionEvent
from egm_dmp.system.scheduling import set_timer_slack

__all__ = ["COMMANDS", "COMPILER", "SENSOR", "SUPERVISOR", "Waiter", "WakeSchedule"]

#: The timer slack the hybrid wait asks for [ns] (the kernel's default is 50 µs).
_TIMER_SLACK_NS = 1_000
#: ``select(2)`` takes descriptors below this only.
_FD_SETSIZE = 1024
#: Sleeps shorter than this go to ``select(2)``, whose timeout has microseconds; epoll's
#: has whole milliseconds (Python rounds a timeout up to the next one) [s].
_FINE_BELOW = 0.02


class WakeSchedule:
    """The longest sleep of each ``select`` of the loop, as ``[realtime]`` asks.

    The due time of an arm's datagram is its period after the robot's grid (both from the
    arm's :class:`~egm_dmp.daemon.period.PeriodLearner`): when its last datagram would
    have come had it not been late.

    Args:
        realtime: ``busy_poll``, ``wake_early`` and ``awake_limit``.
        arms: The arms whose datagrams are waited for.
        longest: The longest sleep at all [s] (the watchdog's poll period).
    """

    def __init__(
        self, realtime: RealtimeConfig, arms: Sequence[ArmRuntime], longest: float
    ) -> None:
        self._arms = arms
        self._longest = longest
        self._busy = realtime.busy_poll
        self._hybrid = not self._busy and realtime.wake_early > 0.0
        self._early_ns = int(realtime.wake_early * 1e9)
        self._awake_ns = int(realtime.awake_limit * 1e9)

    def start(self) -> None:
        """Ask for the timer slack the hybrid wait needs (once, before the loop)."""
        if self._hybrid:
            set_timer_slack(_TIMER_SLACK_NS)

    def timeout(self) -> float:
        """How long the next ``select`` may sleep [s]."""
        if self._busy:
            return 0.0
        if self._hybrid:
            return self.hybrid_timeout(time.perf_counter_ns())
        return self._longest

    def hybrid_timeout(self, now_ns: int) -> float:
        """The hybrid wait at ``now_ns`` (``perf_counter_ns``): until ``wake_early`` before
        the earliest datagram due, 0 (awake) from then until ``awake_limit`` past it, else
        the longest sleep (an arm whose datagram is later than that is waited for asleep)."""
        awake_ns = self._awake_ns
        due = 0
        for arm in self._arms:
            d = arm.period.due_ns
            if d and now_ns <= d + awake_ns and (not due or d < due):
                due = d
        if not due:
            return self._longest
        sleep_ns = due - self._early_ns - now_ns
        if sleep_ns <= 0:
            return 0.0
        return min(sleep_ns * 1e-9, self._longest)


class _Mark:
    """Selector data of a file descriptor that is not an arm's channel."""

    __slots__ = ("name",)

    def __init__(self, name: str) -> None:
        self.name = name


#: Selector data of the command channel's socket, of an F/T sensor's socket (its
#: datagrams are read by ``poll`` on every iteration), of the compiler's output pipe and of
#: the RWS supervisor's output pipe.
COMMANDS, SENSOR, COMPILER = _Mark("commands"), _Mark("sensor"), _Mark("compiler")
SUPERVISOR = _Mark("supervisor")


class Waiter:
    """What the loop waits on: the arms' channels, the F/T sensors' sockets, the command
    channel and the compiler's output pipe, in one selector.

    Attributes:
        polled: Arms whose channel has no file descriptor (drained on every iteration).
        sensed: Arms with an F/T sensor (polled on every iteration).
    """

    def __init__(self) -> None:
        self._selector = selectors.DefaultSelector()  # epoll: whole milliseconds
        self._fine: selectors.SelectSelector | None = selectors.SelectSelector()  # µs
        self.polled: list[ArmRuntime] = []
        self.sensed: list[ArmRuntime] = []
        self._compiler_fd: int | None = None

    def add_arm(self, arm: ArmRuntime) -> None:
        """Wait for the arm's channel (or drain it on every iteration without a file)."""
        fd = arm.channel.fileno()
        if fd is None:
            self.polled.append(arm)
        else:
            self._register(fd, arm)

    def add_sensor(self, arm: ArmRuntime, fd: int) -> None:
        """Wake for the arm's F/T sensor too."""
        self._register(fd, SENSOR)
        self.sensed.append(arm)

    def add(self, fd: int, mark: _Mark) -> None:
        """Wake for the command channel (:data:`COMMANDS`) or the compiler (:data:`COMPILER`)."""
        self._register(fd, mark)
        if mark is COMPILER:
            self._compiler_fd = fd

    def remove(self, fd: int) -> None:
        """Stop waking for ``fd`` (a pipe that reached its end)."""
        self._selector.unregister(fd)
        if self._fine is not None:
            self._fine.unregister(fd)

    def remove_compiler(self) -> None:
        """The compiler's pipe is closed."""
        fd, self._compiler_fd = self._compiler_fd, None
        if fd is not None:
            self._selector.unregister(fd)
            if self._fine is not None:
                self._fine.unregister(fd)

    def _register(self, fd: int, data: object) -> None:
        self._selector.register(fd, selectors.EVENT_READ, data)
        fine = self._fine
        if fine is not None and fd < _FD_SETSIZE:
            fine.register(fd, selectors.EVENT_READ, data)
        elif fine is not None:  # beyond select's reach: epoll only, whole milliseconds
            fine.close()
            self._fine = None

    def poll_sensors(self) -> Sequence[tuple[ArmRuntime, list[RejectionEvent]]]:
        """Poll every F/T sensor, readable or not (``poll`` re-sends the start request when
        due); the arms whose sensor rejected datagrams, with what it rejected."""
        if not self.sensed:
            return ()  # no list per iteration (the awake wait iterates fast)
        out = []
        for arm in self.sensed:
            assert arm.sensor is not None
            events = arm.sensor.poll(time.monotonic())
            if events:
                out.append((arm, events))
        return out

    def select(self, timeout: float) -> list[tuple[selectors.SelectorKey, int]]:
        """What became readable within ``timeout`` [s] (module docstring: which wait)."""
        if 0.0 < timeout < _FINE_BELOW and self._fine is not None:
            return self._fine.select(timeout)
        return self._selector.select(timeout)

    def close(self) -> None:
        """Close the selectors (not the files)."""
        self._selector.close()
        if self._fine is not None:
            self._fine.close()
