"""Reply latency seen by the simulated controller: EgmRobot sent → its EgmSensor received.

What is measured, per message: from just before the simulator's ``sendto`` of an
EgmRobot (``time.time_ns``) to the kernel's receive timestamp of the reply on the
simulator's socket (``SO_TIMESTAMPNS``, same clock: CLOCK_REALTIME). The kernel
timestamp is taken when the reply enters the simulator's socket, so the figure is the
sensor's turnaround (its wake-up, its work, both system calls) and not the
simulator's own wake-up, which happens only at its next tick.

Matching is by arrival order: the i-th reply answers the i-th EgmRobot. That is exact
when every message gets exactly one reply in order, which loopback UDP and a sensor that
answers each message (oldest first) guarantee. The record says whether the counts
agree (:attr:`LatencyRecord.exact`); a reply that would precede its request
(``negative``) shows that the matching broke.

A probe is attached to a channel with ``ArmChannel.attach_latency_probe``; the program
``python -m sim_server.latency`` (:mod:`sim_server.latency`) runs the simulator with one
probe per channel.
"""

from __future__ import annotations

import socket
import struct
import time
from array import array
from dataclasses import dataclass

__all__ = ["LatencyRecord", "ReplyLatency"]

_TIMESPEC = struct.Struct("@qq")
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size)
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


@dataclass(frozen=True)
class LatencyRecord:
    """The matched latencies of one channel.

    Attributes:
        latencies_ns: Reply latency per answered message [ns], in send order.
        sent: EgmRobot datagrams sent.
        replies: Datagrams received from the sensor address.
        kernel_timestamps: Replies that carried a kernel receive timestamp (the others
            fell back to the time of ``recvmsg``).
        negative: Matched pairs whose reply came before the request (broken matching).
    """

    latencies_ns: tuple[int, ...]
    sent: int
    replies: int
    kernel_timestamps: int
    negative: int

    @property
    def unanswered(self) -> int:
        """EgmRobot messages without a reply."""
        return max(self.sent - self.replies, 0)

    @property
    def exact(self) -> bool:
        """True if order matching is exact: one reply per message, none before its request."""
        return self.sent == self.replies and self.negative == 0


class ReplyLatency:
    """Latency probe of one channel (``ArmChannel.attach_latency_probe``).

    Per message the probe appends one integer to an array; nothing else happens in
    the simulator's tick.
    """

    def __init__(self) -> None:
        self._sent = array("q")
        self._received = array("q")
        self._kernel = 0

    def attach(self, sock: socket.socket) -> None:
        """Ask the kernel to timestamp every datagram received on ``sock``."""
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)

    def receive(self, sock: socket.socket, bufsize: int) -> tuple[bytes, tuple[str, int], int]:
        """``recvfrom`` with the receive time.

        Returns:
            ``(data, address, receive time [ns, CLOCK_REALTIME])``.

        Raises:
            OSError: as ``socket.recvmsg`` (BlockingIOError when nothing is queued).
        """
        data, ancillary, _flags, address = sock.recvmsg(bufsize, _ANCILLARY)
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                seconds, nanoseconds = _TIMESPEC.unpack(payload[: _TIMESPEC.size])
                self._kernel += 1
                return data, address, seconds * 1_000_000_000 + nanoseconds
        return data, address, time.time_ns()

    def sent(self, t_ns: int) -> None:
        """An EgmRobot left at ``t_ns`` [ns, CLOCK_REALTIME]."""
        self._sent.append(t_ns)

    def replied(self, rx_ns: int) -> None:
        """A datagram from the sensor arrived at ``rx_ns`` [ns] (from :meth:`receive`)."""
        self._received.append(rx_ns)

    def record(self) -> LatencyRecord:
        """The latencies matched so far (module docstring)."""
        n = min(len(self._sent), len(self._received))
        latencies = tuple(self._received[i] - self._sent[i] for i in range(n))
        return LatencyRecord(
            latencies_ns=latencies,
            sent=len(self._sent),
            replies=len(self._received),
            kernel_timestamps=self._kernel,
            negative=sum(1 for v in latencies if v < 0),
        )
