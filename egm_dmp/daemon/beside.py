"""The processes beside the loop: the kernels' compiler and the RWS supervisor, each an
output pipe in the loop's selector and lines in its event log (:class:`Beside`)."""

from __future__ import annotations

from typing import Any

from egm_dmp.daemon.cut_movement import CutMovements
from egm_dmp.daemon.events import EventLog
from egm_dmp.daemon.kernels import KernelLoader
from egm_dmp.daemon.rws_link import RwsLink
from egm_dmp.daemon.wake import COMPILER, SUPERVISOR, Waiter
from egm_dmp.record.ring import EventKind

__all__ = ["Beside"]


class Beside:
    """Starts the compiler (when the cache is cold) and the RWS supervisor (``[rws] url``),
    waits on their output pipes, and logs what they say.

    Args:
        kernels: The kernels' loader (its compiler process).
        rws: The RWS supervisor's process, None without one.
        waiter: The loop's selector.
        events: Where their lines go.
        cut_movement: ``[rws] cut_movement``, what happens to a movement a session end
            cut short (applied with a supervisor only).
    """

    def __init__(
        self,
        kernels: KernelLoader,
        rws: RwsLink | None,
        waiter: Waiter,
        events: EventLog,
        *,
        cut_movement: str = "hold",
    ) -> None:
        self._kernels = kernels
        #: The RWS supervisor's process, None without one.
        self.rws = rws
        self._rws = rws
        self._waiter = waiter
        self._events = events
        self._lines: list[tuple[str, EventKind]] = []  # said at the loop's start
        #: The policy for a movement a session end cut short (None without a supervisor).
        self.cut = CutMovements(cut_movement, events) if rws is not None else None

    def rws_status(self) -> dict[str, Any]:
        """The ``"rws"`` object of a status: the supervisor's ``state``, ``restarts``,
        ``last_cause``, and ``cut_movement`` (empty without a supervisor)."""
        if self._rws is None:
            return {}
        status = self._rws.snapshot()
        if self.cut is not None:
            status["cut_movement"] = self.cut.snapshot()
        return status

    def begin(self) -> None:
        """Start both, once the arms' sockets are bound: no cycle waits for the compiler
        from here on (a warm cache was loaded before they were, a cold one is filled by
        another process)."""
        kernels, rws, waiter = self._kernels, self._rws, self._waiter
        self._lines.append((kernels.begin(), EventKind.KERNELS))
        if (fd := kernels.fileno()) is not None:
            waiter.add(fd, COMPILER)
        if rws is not None:
            self._lines.append((rws.begin(), EventKind.SESSION))
            if (fd := rws.fileno()) is not None:
                waiter.add(fd, SUPERVISOR)

    def announce(self) -> None:
        """Log what starting them said (the loop starts)."""
        for line, kind in self._lines:
            if line:
                self._events.info(-1, line, kind)
        self._lines.clear()

    def kernel_output(self) -> None:
        """The compiler process wrote or ended; unregister its pipe at its end."""
        line = self._kernels.on_readable()
        if self._kernels.fileno() is None:
            self._waiter.remove_compiler()
        if line:
            self._events.info(-1, line, EventKind.KERNELS)

    def rws_output(self) -> None:
        """The RWS supervisor wrote a state (or ended); each change is a session event."""
        rws = self._rws
        if rws is None:
            return
        fd = rws.fileno()
        lines = rws.on_readable()
        if fd is not None and rws.fileno() is None:
            self._waiter.remove(fd)
        for line in lines:
            self._events.info(-1, line, EventKind.SESSION)
