"""The daemon's event log: one line per rare event, to the session log and to :mod:`logging`.

An event raised inside a cycle (a session start, a mode change, a rejection) waits until
that cycle's last reply is sent (:meth:`EventLog.hold`, :meth:`EventLog.release`); one
raised between cycles is written at once. Each goes to the recorder (when there is one)
with its level, kind, arm and modes, and to the ``egm_dmp.daemon`` logger with a ``kind``
attribute (``"session"``, ``"mode"``, ``"rejection"``, ``"watchdog"``, ``"contact"``,
``"kernels"``).

Messages go through :mod:`logging`, never straight to a stream: events to the
``egm_dmp.daemon`` logger (WARNING for rejections, drops, the watchdog and
real-time requests not granted; INFO for sessions, mode changes, the stop and
the session log's final counts), each record with a ``kind`` attribute
(``"session"``, ``"mode"``, ``"rejection"``, ``"watchdog"``, ``"realtime"``,
``"log"``); the status line to ``egm_dmp.daemon.status`` (INFO, every
``daemon.status_interval``; never with ``daemon.quiet``). A program that
configures no logging sees nothing; ``egm-dmp run`` prints them as
``egm-dmp: ...`` lines on stderr.
"""

from __future__ import annotations

import logging
import time
from typing import Any, Protocol

from egm_dmp.control.telemetry import Mode
from egm_dmp.record.ring import EventKind, Level

__all__ = ["LOGGER_NAME", "LOG_KINDS", "REJECT_LOG_INTERVAL", "EventLog", "Recorder"]

#: Logger of the daemon's events; the status line goes to its child ``.status``.
LOGGER_NAME = "egm_dmp.daemon"
_LOG = logging.getLogger(LOGGER_NAME)

#: Least time between two log lines of one rejection reason [s].
REJECT_LOG_INTERVAL = 1.0

#: The ``kind`` attribute of each event's log record (the daemon's generic events are
#: what its contact sensing says).
LOG_KINDS = {
    EventKind.GENERIC: "contact",
    EventKind.MODE_CHANGE: "mode",
    EventKind.REJECTION: "rejection",
    EventKind.WATCHDOG: "watchdog",
    EventKind.SESSION: "session",
    EventKind.KERNELS: "kernels",
}
_LOG_LEVELS = {Level.INFO: logging.INFO, Level.WARNING: logging.WARNING}


class Recorder(Protocol):
    """The subset of :class:`egm_dmp.record.recorder.SessionRecorder` the daemon uses."""

    def record_cycle(
        self, log_time_ns: int, robot_bytes: bytes, sensor_bytes: bytes, telemetry: Any
    ) -> bool: ...

    def record_event(
        self,
        log_time_ns: int,
        level: int,
        text: str,
        *,
        kind: int = EventKind.GENERIC,
        arm: int = -1,
        mode_from: int = 0,
        mode_to: int = 0,
    ) -> bool: ...


class EventLog:
    """Writes the daemon's events, or holds them while a cycle is answered.

    Attributes:
        recorder: The session log the events go to as well (None: logging only).
    """

    def __init__(self, recorder: Recorder | None = None) -> None:
        self.recorder = recorder
        self._held = False
        self._deferred: list[tuple[int, Level, str, EventKind, Mode | None, Mode | None]] = []

    def hold(self) -> None:
        """From now on, keep the events until :meth:`release` (a cycle begins)."""
        self._held = True

    def release(self) -> None:
        """Write what was held (the cycle's replies are sent)."""
        self._held = False
        deferred = self._deferred
        if deferred:
            for event in deferred:
                self.emit(*event)
            deferred.clear()

    def info(self, arm_index: int, text: str, kind: EventKind) -> None:
        """An INFO event of ``kind`` (``arm_index`` -1: not arm specific)."""
        self.emit(arm_index, Level.INFO, text, kind)

    def warning(self, arm_index: int, text: str, kind: EventKind) -> None:
        """A WARNING event of ``kind``."""
        self.emit(arm_index, Level.WARNING, text, kind)

    def mode_change(self, arm_index: int, text: str, old: Mode, new: Mode) -> None:
        """An arm's change of mode from ``old`` to ``new``."""
        self.emit(arm_index, Level.INFO, text, EventKind.MODE_CHANGE, old, new)

    def emit(
        self,
        arm_index: int,
        level: Level,
        text: str,
        kind: EventKind,
        mode_from: Mode | None = None,
        mode_to: Mode | None = None,
    ) -> None:
        """Write one event now, or keep it until :meth:`release` while held."""
        if self._held:  # inside a cycle: after its replies are sent
            self._deferred.append((arm_index, level, text, kind, mode_from, mode_to))
            return
        if self.recorder is not None:
            self.recorder.record_event(
                time.monotonic_ns(),
                int(level),
                text,
                kind=int(kind),
                arm=arm_index,
                mode_from=int(mode_from or 0),
                mode_to=int(mode_to or 0),
            )
        _LOG.log(_LOG_LEVELS[level], text, extra={"kind": LOG_KINDS[kind]})
