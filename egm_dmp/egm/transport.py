"""UDP transport for one EGM channel: bytes in, bytes out, nothing else.

The robot is the UDP client and we are the server: we bind one port per arm and
answer each datagram to its source address. This module knows nothing of
protobuf or of the math; it only

* drains the socket without blocking, returning every queued datagram (oldest
  first) with its source address and its receive time, because a sender that
  outruns us would otherwise build a queue that delays motion by tens of
  cycles; after each datagram it asks the kernel whether another one is queued
  (``FIONREAD``) rather than calling ``recvfrom`` until it raises, so that a drain
  of one datagram raises no exception;
* drops datagrams that do not come from the configured robot address (IP, and
  optionally port) and datagrams larger than the configured limit, counting
  each, so that they are never answered;
* sends replies and counts send failures instead of raising, because a full
  socket buffer or an ICMP "port unreachable" echo must not stop control.

Receive times are :func:`time.perf_counter_ns` values taken right after the
``recvfrom`` call returned, the start of the daemon's receive-to-send latency.

:class:`Transport` is what the daemon needs of a channel; :class:`UdpChannel` is
the one the product uses. Another implementation (an in-memory one in the
tests, a different network stack) only has to provide the same members.
"""

from __future__ import annotations

import array
import fcntl
import socket
import termios
import time
from dataclasses import dataclass, field
from typing import Protocol

from egm_dmp.system.udp import open_udp

__all__ = [
    "Datagram",
    "Transport",
    "TransportCounters",
    "UdpChannel",
    "resolve_host",
]

_DEFAULT_MAX_BATCH = 512
_RECV_BUFFER_BYTES = 1 << 18


def resolve_host(host: str) -> str:
    """Resolve a host name or dotted quad to an IPv4 dotted quad.

    Raises:
        OSError: when the name does not resolve; the message names the host.
    """
    try:
        return socket.gethostbyname(host)
    except OSError as exc:
        raise OSError(exc.errno, f"cannot resolve robot host {host!r}: {exc.strerror}") from None


class Datagram:
    """One accepted datagram (read-only by convention; slots, no ``__dict__``: one is
    made per datagram, in less than half the time of a frozen dataclass).

    Attributes:
        data: The UDP payload.
        source: ``(ip, port)`` it came from, where the reply goes.
        recv_ns: :func:`time.perf_counter_ns` right after ``recvfrom`` returned [ns].
    """

    __slots__ = ("data", "recv_ns", "source")

    def __init__(self, data: bytes, source: tuple[str, int], recv_ns: int) -> None:
        self.data = data
        self.source = source
        self.recv_ns = recv_ns

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Datagram):
            return NotImplemented
        return (self.data, self.source, self.recv_ns) == (other.data, other.source, other.recv_ns)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Datagram(data={self.data!r}, source={self.source!r}, recv_ns={self.recv_ns})"


@dataclass(slots=True)
class TransportCounters:
    """Running counts of one channel (mutable, owned by its :class:`UdpChannel`).

    Attributes:
        received: Datagrams read from the socket, accepted or not.
        accepted: Datagrams returned to the caller.
        foreign: Dropped because the source is not the configured robot.
        oversized: Dropped because larger than ``max_datagram``.
        recv_errors: ``recvfrom`` failures other than "would block" (e.g. ICMP
            errors reported on the socket).
        sent: Replies handed to the kernel.
        send_errors: Replies that could not be sent.
        max_batch: Largest number of datagrams drained in one call.
        bytes_received: Payload bytes of accepted datagrams.
    """

    received: int = 0
    accepted: int = 0
    foreign: int = 0
    oversized: int = 0
    recv_errors: int = 0
    sent: int = 0
    send_errors: int = 0
    max_batch: int = 0
    bytes_received: int = 0
    last_foreign: tuple[str, int] | None = field(default=None)

    def as_dict(self) -> dict[str, int]:
        """The integer counters by name."""
        return {
            "received": self.received,
            "accepted": self.accepted,
            "foreign": self.foreign,
            "oversized": self.oversized,
            "recv_errors": self.recv_errors,
            "sent": self.sent,
            "send_errors": self.send_errors,
            "max_batch": self.max_batch,
            "bytes_received": self.bytes_received,
        }


class Transport(Protocol):
    """One arm's channel as the daemon uses it (:class:`UdpChannel` is the real one).

    The daemon waits on :meth:`fileno` with ``selectors`` when it returns a file
    descriptor; a transport whose :meth:`fileno` returns None is drained once per
    loop iteration instead (an in-memory transport in a test). Nothing here may
    raise for a network problem: failures are counted in :attr:`counters`.
    """

    @property
    def counters(self) -> TransportCounters:
        """Running counts; the daemon reports them in its summary and log."""
        ...

    @property
    def local_address(self) -> tuple[str, int]:
        """``(ip, port)`` the robot sends to."""
        ...

    @property
    def robot_filter(self) -> tuple[str | None, int | None]:
        """``(ip, port)`` accepted; None means any."""
        ...

    def fileno(self) -> int | None:
        """A file descriptor that becomes readable when datagrams wait, or None."""
        ...

    def drain(self) -> list[Datagram]:
        """Every accepted datagram queued now, oldest first (possibly none); never blocks."""
        ...

    def send(self, data: bytes, address: tuple[str, int]) -> bool:
        """Send one reply; True if it left. Never raises for network errors."""
        ...

    def close(self) -> None:
        """Release the channel (idempotent)."""
        ...


class UdpChannel:
    """A bound, non-blocking UDP socket serving one robot arm.

    Args:
        name: Channel name for messages (``"right"``, ``"left"``).
        bind: Local address to bind (the robot-facing interface).
        port: Local UDP port (0 picks a free one; see :attr:`local_address`).
        robot_host: The only IP allowed to talk to this channel (a name is
            resolved once, here). ``None`` accepts any source (tests only).
        robot_port: Also require this source port, or None for any port.
        max_datagram: Larger datagrams are dropped and counted [bytes].
        max_batch: At most this many datagrams per :meth:`drain`, so that a
            flood cannot keep the loop inside one drain forever.

    Raises:
        OSError: when the socket cannot be bound or the robot host is unknown.
    """

    def __init__(
        self,
        name: str,
        bind: str,
        port: int,
        *,
        robot_host: str | None,
        robot_port: int | None = None,
        max_datagram: int = 4096,
        max_batch: int = _DEFAULT_MAX_BATCH,
    ) -> None:
        if max_datagram < 1 or max_batch < 1:
            raise ValueError("max_datagram and max_batch must be >= 1")
        self.name = name
        self.counters = TransportCounters()
        self._robot_ip = None if robot_host is None else resolve_host(robot_host)
        self._robot_port = robot_port
        # One byte more than allowed: a datagram that fills it is too large.
        self._bufsize = max_datagram + 1
        self._max_datagram = max_datagram
        self._max_batch = max_batch
        self._sock = open_udp(bind, port, _RECV_BUFFER_BYTES)
        self._queued = array.array("i", [0])  # FIONREAD's answer, reused

    @property
    def local_address(self) -> tuple[str, int]:
        """``(ip, port)`` actually bound."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def robot_filter(self) -> tuple[str | None, int | None]:
        """``(ip, port)`` accepted; None means any."""
        return self._robot_ip, self._robot_port

    def fileno(self) -> int:
        """The socket's file descriptor (for ``selectors``)."""
        return self._sock.fileno()

    def _allowed(self, source: tuple[str, int]) -> bool:
        if self._robot_ip is not None and source[0] != self._robot_ip:
            return False
        return self._robot_port is None or source[1] == self._robot_port

    def drain(self) -> list[Datagram]:
        """Read every queued datagram without blocking.

        Returns:
            Accepted datagrams, oldest first (possibly empty). Foreign and
            oversized datagrams are counted and left out.
        """
        out: list[Datagram] = []
        counters = self.counters
        recvfrom = self._sock.recvfrom
        bufsize = self._bufsize
        fd, queued = self._sock.fileno(), self._queued
        for n in range(self._max_batch):
            # Another datagram queued? (The first read needs no asking: the loop drains
            # a channel its selector found readable.) A zero-length datagram reads as
            # none: it stays queued, and the next drain's first read takes it.
            if n:
                try:
                    fcntl.ioctl(fd, termios.FIONREAD, queued, True)
                except OSError:  # a closed socket
                    break
                if not queued[0]:
                    break
            try:
                data, source = recvfrom(bufsize)
            except BlockingIOError:  # woken without a datagram
                break
            except OSError:
                # ECONNREFUSED & co: an ICMP error from an earlier send, reported here.
                counters.recv_errors += 1
                continue
            recv_ns = time.perf_counter_ns()
            counters.received += 1
            if not self._allowed(source):
                counters.foreign += 1
                counters.last_foreign = source
                continue
            if len(data) > self._max_datagram:
                counters.oversized += 1
                continue
            counters.accepted += 1
            counters.bytes_received += len(data)
            out.append(Datagram(data, source, recv_ns))
        if len(out) > counters.max_batch:
            counters.max_batch = len(out)
        return out

    def send(self, data: bytes, address: tuple[str, int]) -> bool:
        """Send one reply; never raises for network errors.

        Returns:
            True if the kernel took the datagram.
        """
        try:
            self._sock.sendto(data, address)
        except OSError:
            self.counters.send_errors += 1
            return False
        self.counters.sent += 1
        return True

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> UdpChannel:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
