"""The rest of each loop iteration, after the answers: the stop, the watchdog, the
compiled kernels' switch, an arm that hears no robot, the status line and the idle GC
(:class:`Supervisor`)."""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from types import FrameType
from typing import Any

from egm_dmp.config import Config
from egm_dmp.control.modes import ModeInputs, next_mode
from egm_dmp.control.telemetry import Mode
from egm_dmp.daemon.arm import ArmRuntime, set_mode
from egm_dmp.daemon.events import EventLog
from egm_dmp.daemon.kernels import KernelLoader
from egm_dmp.daemon.realtime import GcGuard
from egm_dmp.daemon.reporting import report_drops, status_line
from egm_dmp.egm.session import is_silent
from egm_dmp.record.ring import EventKind

__all__ = ["SILENCE_REPORT_INTERVAL", "Stop", "Supervisor", "stop_on_signals"]

#: How often an arm that hears no robot says so [s].
SILENCE_REPORT_INTERVAL = 10.0


def stop_on_signals(request: Callable[[str], None]) -> None:
    """SIGINT and SIGTERM call ``request`` with the signal's name (main thread only)."""

    def handler(signum: int, _frame: FrameType | None) -> None:
        request(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


class Stop:
    """A graceful stop: requested once (safe from a signal handler), for a reason.

    Attributes:
        requested: The daemon stops (the mode machine brakes the arms).
        reason: Why, until the stop event is written (then empty).
    """

    __slots__ = ("reason", "requested")

    def __init__(self) -> None:
        self.requested = False
        self.reason = ""

    def request(self, reason: str) -> None:
        """Ask for the stop (the first reason is kept)."""
        if not self.requested:
            self.requested = True
            self.reason = reason


class Supervisor:
    """What the loop does between its answers (module docstring).

    Args:
        config: ``[daemon]``: the watchdog, the stop's hold replies, the status line.
        arms: The daemon's arms.
        events: Where the events go.
        kernels: The compiled kernels, switched to when no arm has a session.
        gc: Collects the young generation while the loop is idle.
        stop: The daemon's stop.
        rws: The RWS supervisor's status for the status line (None: no supervisor).
    """

    def __init__(
        self,
        config: Config,
        arms: Sequence[ArmRuntime],
        events: EventLog,
        kernels: KernelLoader,
        gc: GcGuard,
        stop: Stop,
        rws: Callable[[], Mapping[str, Any]] | None = None,
    ) -> None:
        self._daemon = config.daemon
        self._rws = rws
        self._arms = arms
        self._events = events
        self._kernels = kernels
        self._gc = gc
        self._stop = stop
        self._should_stop: Callable[[], bool] | None = None
        self.idle_after = min(config.daemon.watchdog_timeout / 2.0, 0.05)
        self._duration = 0.0
        self._deadline = self._next_status = self._status_from = self._last_event = 0.0

    def begin(self, duration: float, should_stop: Callable[[], bool] | None) -> None:
        """A run of ``duration`` [s] (0 = until stopped) starts now."""
        start = time.monotonic()
        self._duration = duration
        self._deadline = start + duration if duration > 0 else math.inf
        self._should_stop = should_stop
        self._next_status = start + self._daemon.status_interval
        self._status_from = time.monotonic()
        self._last_event = start

    def after_answers(self, now: float, ready: bool) -> bool:
        """The rest of one iteration at ``now`` (``ready``: a channel had datagrams);
        True once a stop is done."""
        if ready:
            self._last_event = now
        if self._stopping(now):
            return True
        self.check_watchdog(now)
        if self._kernels.pending:
            self._load_kernels_if_idle()
        self._report_silence(now)
        if now >= self._next_status:
            report_drops(self._arms, self._events)
            status_line(
                self._arms,
                self._kernels,
                now - self._status_from,
                quiet=self._daemon.quiet,
                rws=None if self._rws is None else self._rws(),
            )
            self._status_from = now
            self._next_status = now + self._daemon.status_interval
        if not ready and now - self._last_event >= self.idle_after:
            self._gc.collect_if_idle(now)
        return False

    def _stopping(self, now: float) -> bool:
        """Request the stop when due; True once a requested stop is done."""
        stop = self._stop
        if not stop.requested:
            if now >= self._deadline:
                stop.request(f"run time of {self._duration:g} s reached")
            elif self._should_stop is not None and self._should_stop():
                stop.request("stop requested")
        if not stop.requested:
            return False
        if stop.reason:
            self._events.info(-1, f"stopping: {stop.reason}", EventKind.SESSION)
            stop.reason = ""
        return self._stop_done(now)

    def _stop_done(self, now: float) -> bool:
        """Every arm with a robot has sent ``daemon.stop_hold_cycles`` hold replies after
        braking, or its robot is silent."""
        need, timeout = self._daemon.stop_hold_cycles, self._daemon.watchdog_timeout
        for arm in self._arms:
            if arm.mode is Mode.WAITING or arm.session.last_receive is None:
                continue
            silent = is_silent(arm.session, now, timeout)
            if arm.stop_replies < need and not silent:
                return False
        return True

    def check_watchdog(self, now: float) -> None:
        """An arm whose robot was silent longer than ``daemon.watchdog_timeout`` waits."""
        timeout = self._daemon.watchdog_timeout
        for arm in self._arms:
            if arm.mode is not Mode.WAITING and is_silent(arm.session, now, timeout):
                if arm.mode is Mode.STOPPING:
                    continue
                silence = now - (arm.session.last_receive or now)
                arm.watchdogs += 1
                set_mode(arm, next_mode(arm.mode, ModeInputs(silent=True)), self._events)
                self._events.warning(
                    arm.index,
                    f"{arm.name}: robot silent for {silence * 1e3:.0f} ms (watchdog)",
                    EventKind.WATCHDOG,
                )

    def _load_kernels_if_idle(self) -> None:
        """Load the compiled kernels while no arm has a session (no reply can wait)."""
        idle = not self._stop.requested and all(a.mode is Mode.WAITING for a in self._arms)
        line = self._kernels.load_if_idle(idle)
        if line:
            self._events.info(-1, line, EventKind.KERNELS)

    def _report_silence(self, now: float) -> None:
        """Every so often, say which arm hears no robot, naming its address."""
        for arm in self._arms:
            if arm.mode is not Mode.WAITING:
                arm.silence_reported = now
                continue
            if not arm.silence_reported:
                arm.silence_reported = now
            elif now - arm.silence_reported >= SILENCE_REPORT_INTERVAL:
                arm.silence_reported = now
                host, port = arm.channel.local_address
                last = arm.session.last_receive
                since = "yet" if last is None else f"for {now - last:.0f} s"
                self._events.warning(
                    arm.index,
                    f"{arm.name}: no robot heard on {host}:{port} {since} (is the robot's "
                    "EGM program running and sending to this address?)",
                    EventKind.WATCHDOG,
                )
