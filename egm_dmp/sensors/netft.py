"""A non-blocking UDP client for one RDT force/torque sensor (ATI Net F/T, OnRobot HEX).

Made for the daemon's single-threaded loop: no thread, no blocking call, no exception for a
network problem. The loop waits on :meth:`NetFtClient.fileno` together with its other sockets
and calls :meth:`NetFtClient.poll` once per cycle (whether the socket is readable or not, since
the retry timer runs in ``poll``); :meth:`NetFtClient.latest` then gives the newest valid reading
or None when it is stale.

``poll(now)`` drains every queued datagram without blocking and keeps only the newest valid one,
because a sensor streams faster (up to kilohertz) than the 250 Hz loop reads. Every datagram that
is not used is counted by reason:

=============  ===========================================================================
``length``     not exactly one 36-byte record (buffered streaming is not used, see
               :mod:`egm_dmp.sensors.rdt`)
``status``     non-zero status word (error, saturation, threshold monitoring)
``foreign``    not sent from the sensor's address and port
``overload``   a force component beyond ``force_limit`` or a torque component beyond
               ``torque_limit`` (absolute values)
``not_finite`` the scaled reading is not finite (only with an absurd scale: counts are ints)
``sequence``   ``rdt_sequence`` not newer than the last accepted one (duplicate, reordered)
=============  ===========================================================================

``recv_error`` and ``send_error`` count socket errors (an ICMP "port unreachable" reported on
the socket, no route to the sensor, a full buffer); they are counted, never raised.

**Start and retries.** A start request travels over UDP and can be lost, and a sensor that
restarts ends its stream. While streaming is wanted, ``poll`` re-sends the start request
whenever no valid sample arrived for ``restart_after`` seconds (and first ``restart_after``
after :meth:`start`), so a sensor that is unreachable or switched on late is picked up without
the caller doing anything. A new stream restarts ``rdt_sequence``; for ``restart_after`` after
each start request a backward jump is therefore taken as the new stream, not rejected.

**Logging.** The client does not log. ``poll`` returns :class:`RejectionEvent` items: the first
rejection of a reason at once, then at most one event per reason every ``log_interval``
seconds, each carrying the number of rejections since the previous event of that reason.

**Why not pynetft.** The PyPI client ``pynetft`` (2.x) runs its receive loop in a native
background thread, delivers samples through a queue or a callback thread, has no file
descriptor to wait on, and fetches the calibration over HTTP when it starts. None of that fits a
loop that must own its only thread and never block, and the HEX has no such calibration page.
The protocol is two fixed-size structs, so this module speaks it directly
(:mod:`egm_dmp.sensors.rdt`).

Times (``now``) are the caller's monotonic clock in seconds; a sample's ``time`` is the ``now``
of the ``poll`` that received it.
"""

from __future__ import annotations

import math
import socket
from dataclasses import dataclass
from types import TracebackType

import numpy as np
from numpy.typing import NDArray

from egm_dmp.errors import ConfigError
from egm_dmp.sensors.rdt import (
    CMD_SET_BIAS,
    CMD_START_STREAMING,
    CMD_STOP_STREAMING,
    DEFAULT_PORT,
    RdtError,
    decode_record,
    encode_request,
)
from egm_dmp.system.udp import open_udp

__all__ = [
    "ERROR_REASONS",
    "REJECTION_REASONS",
    "FtSample",
    "NetFtClient",
    "RejectionEvent",
]

FloatArray = NDArray[np.float64]

#: Why a datagram was not used (keys of :attr:`NetFtClient.counters`).
REJECTION_REASONS: tuple[str, ...] = (
    "length",
    "status",
    "foreign",
    "overload",
    "not_finite",
    "sequence",
)
#: Socket errors, counted and reported like rejections.
ERROR_REASONS: tuple[str, ...] = ("recv_error", "send_error")

_OTHER_COUNTERS = ("datagrams", "accepted", "start_requests", "stop_requests", "bias_requests")
_RECV_BUFFER = 2048
_SO_RCVBUF = 1 << 18
_HALF_RANGE = 1 << 31
_UINT32_MASK = 0xFFFF_FFFF


@dataclass(frozen=True, slots=True)
class FtSample:
    """One valid reading.

    Attributes:
        wrench: ``(fx, fy, fz, tx, ty, tz)`` [N, N·m] in the sensor frame, about the sensor
            origin, as the sensor reports it (read-only array).
        rdt_sequence: The record's position in its stream.
        ft_sequence: The sensor's sample counter.
        time: ``now`` of the :meth:`NetFtClient.poll` that received it [s].
    """

    wrench: FloatArray
    rdt_sequence: int
    ft_sequence: int
    time: float


@dataclass(frozen=True, slots=True)
class RejectionEvent:
    """Something for the caller to log: rejections (or socket errors) of one reason.

    Attributes:
        reason: One of :data:`REJECTION_REASONS` or :data:`ERROR_REASONS`.
        new: How many since the previous event of this reason.
        total: How many since the client was made.
        detail: What the latest one was (length, status word, sender, component...).
        time: ``now`` of the poll that reported it [s].
    """

    reason: str
    new: int
    total: int
    detail: str
    time: float


def _positive(name: str, value: float, *, allow_inf: bool = False) -> float:
    v = float(value)
    if math.isnan(v) or v <= 0.0 or (math.isinf(v) and not allow_inf):
        raise ConfigError(name, value, "must be > 0" + ("" if allow_inf else " and finite"))
    return v


class NetFtClient:
    """Client for one sensor: sends requests, drains and checks its records.

    Args:
        host: The sensor's IPv4 address or name (resolved once, here).
        counts_per_force: Counts per newton, > 0.
        counts_per_torque: Counts per newton-metre, > 0.
        port: The sensor's RDT port.
        bind: Local address to bind.
        local_port: Local port (0 picks a free one).
        force_limit: A reading with ``|f_i|`` above this is rejected [N]; inf for none.
        torque_limit: A reading with ``|t_i|`` above this is rejected [N·m]; inf for none.
        stale_after: :meth:`latest` returns None when the newest valid sample is older [s].
        restart_after: Re-send the start request after this long without a valid sample [s].
        log_interval: Least time between two :class:`RejectionEvent` of one reason [s].
        bias_data: The count field of the bias request. An ATI box ignores it; an OnRobot HEX
            reads it as on (255) or off (0).
        max_batch: At most this many datagrams per :meth:`poll`, so that a flood cannot hold
            the loop.

    Raises:
        ConfigError: an argument out of range, or a host that does not resolve.
        OSError: the local socket cannot be bound.
    """

    def __init__(
        self,
        host: str,
        *,
        counts_per_force: float,
        counts_per_torque: float,
        port: int = DEFAULT_PORT,
        bind: str = "0.0.0.0",
        local_port: int = 0,
        force_limit: float = math.inf,
        torque_limit: float = math.inf,
        stale_after: float = 0.05,
        restart_after: float = 0.1,
        log_interval: float = 1.0,
        bias_data: int = 0,
        max_batch: int = 1024,
    ) -> None:
        self._cpf = _positive("counts_per_force", counts_per_force)
        self._cpt = _positive("counts_per_torque", counts_per_torque)
        self._force_limit = _positive("force_limit", force_limit, allow_inf=True)
        self._torque_limit = _positive("torque_limit", torque_limit, allow_inf=True)
        self._stale_after = _positive("stale_after", stale_after)
        self._restart_after = _positive("restart_after", restart_after)
        self._log_interval = _positive("log_interval", log_interval)
        if not 1 <= port <= 0xFFFF:
            raise ConfigError("port", port, "must be in 1..65535")
        if not 0 <= bias_data <= 0xFFFF_FFFF:
            raise ConfigError("bias_data", bias_data, "must be a uint32")
        if max_batch < 1:
            raise ConfigError("max_batch", max_batch, "must be >= 1")
        try:
            ip = socket.gethostbyname(host)
        except OSError as exc:
            raise ConfigError("host", host, f"does not resolve: {exc}") from None
        self._sensor: tuple[str, int] = (ip, port)
        self._start_request = encode_request(CMD_START_STREAMING, 0)
        self._stop_request = encode_request(CMD_STOP_STREAMING, 0)
        self._bias_request = encode_request(CMD_SET_BIAS, bias_data)
        self._max_batch = max_batch
        self._buffer = bytearray(_RECV_BUFFER)
        self._view = memoryview(self._buffer)

        self._counters: dict[str, int] = dict.fromkeys(
            REJECTION_REASONS + ERROR_REASONS + _OTHER_COUNTERS, 0
        )
        self._pending: dict[str, int] = {}
        self._detail: dict[str, str] = {}
        self._last_event: dict[str, float] = {}

        self._streaming = False
        self._start_time: float | None = None  # now of the first poll after a start request
        self._stamp_pending = False
        self._resync_until = -math.inf
        self._last_rdt: int | None = None
        self._latest: FtSample | None = None
        self._closed = False

        self._sock = open_udp(bind, local_port, _SO_RCVBUF)

    # -- properties -------------------------------------------------------------------------

    @property
    def sensor_address(self) -> tuple[str, int]:
        """``(ip, port)`` of the sensor; records from anywhere else are ``foreign``."""
        return self._sensor

    @property
    def local_address(self) -> tuple[str, int]:
        """``(ip, port)`` the sensor streams to."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    @property
    def streaming(self) -> bool:
        """True between :meth:`start` and :meth:`stop`."""
        return self._streaming

    @property
    def counters(self) -> dict[str, int]:
        """Counts by name (a copy): every rejection reason, ``recv_error``, ``send_error``,
        ``datagrams`` (read from the socket), ``accepted``, and the requests sent."""
        return dict(self._counters)

    def fileno(self) -> int:
        """The socket's file descriptor, readable when datagrams wait."""
        return self._sock.fileno()

    # -- requests ---------------------------------------------------------------------------

    def start(self) -> None:
        """Ask the sensor to stream until stopped; ``poll`` repeats it while nothing arrives."""
        self._streaming = True
        self._send_start()

    def stop(self) -> None:
        """Ask the sensor to stop streaming, and stop re-sending the start request."""
        self._streaming = False
        self._start_time = None
        self._stamp_pending = False
        self._send(self._stop_request, "stop_requests")

    def request_bias(self) -> None:
        """Ask the sensor to zero its current reading (its software bias).

        Later readings change by the reading at that moment, so a tare made before
        (:class:`egm_dmp.robot.sensor_wrench.SensorWrench`) must be made again afterwards.
        """
        self._send(self._bias_request, "bias_requests")

    def _send_start(self, now: float | None = None) -> None:
        """Send a start request and restart the retry timer and the sequence check.

        ``start`` has no time: the timer then runs from the next :meth:`poll`.
        """
        self._send(self._start_request, "start_requests")
        if now is None:
            self._start_time = None
            self._stamp_pending = True
        else:
            self._stamp_start(now)

    def _stamp_start(self, now: float) -> None:
        self._stamp_pending = False
        self._start_time = now
        self._resync_until = now + self._restart_after
        self._last_rdt = None

    def _send(self, request: bytes, counter: str) -> None:
        if self._closed:
            return
        try:
            self._sock.sendto(request, self._sensor)
        except OSError as exc:
            self._reject(
                "send_error", f"{exc.strerror or exc} (to {self._sensor[0]}:{self._sensor[1]})"
            )
            return
        self._counters[counter] += 1

    # -- receiving --------------------------------------------------------------------------

    def poll(self, now: float) -> list[RejectionEvent]:
        """Drain the socket without blocking, keep the newest valid sample, re-send start if due.

        Args:
            now: The caller's monotonic time [s].

        Returns:
            Rejection events to log (usually none).
        """
        if self._closed:
            return []
        if self._stamp_pending:
            self._stamp_start(now)
        newest = self._drain(now)
        if newest is not None:
            self._latest = newest
        if self._streaming and self._start_time is not None:
            last_ok = self._start_time
            if self._latest is not None and self._latest.time > last_ok:
                last_ok = self._latest.time
            if now - last_ok >= self._restart_after:
                self._send_start(now)
        return self._events(now)

    def _drain(self, now: float) -> FtSample | None:
        sock, view, sensor = self._sock, self._view, self._sensor
        cpf, cpt = self._cpf, self._cpt
        flim, tlim = self._force_limit, self._torque_limit
        counters = self._counters
        best: tuple[int, int, list[float]] | None = None
        for _ in range(self._max_batch):
            try:
                n, source = sock.recvfrom_into(self._buffer)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._reject("recv_error", str(exc.strerror or exc))
                break
            counters["datagrams"] += 1
            if source[0] != sensor[0] or source[1] != sensor[1]:
                self._reject("foreign", f"from {source[0]}:{source[1]}")
                continue
            try:
                record = decode_record(view[:n])
            except RdtError as exc:
                self._reject(exc.reason, exc.detail)
                continue
            c = record.counts
            values = [c[0] / cpf, c[1] / cpf, c[2] / cpf, c[3] / cpt, c[4] / cpt, c[5] / cpt]
            if not all(math.isfinite(v) for v in values):
                self._reject("not_finite", f"counts {c}")
                continue
            over = _over_limit(values, flim, tlim)
            if over:
                self._reject("overload", over)
                continue
            seq = record.rdt_sequence
            if self._last_rdt is not None:
                ahead = (seq - self._last_rdt) & _UINT32_MASK
                if ahead == 0 or (ahead >= _HALF_RANGE and now >= self._resync_until):
                    self._reject("sequence", f"rdt_sequence {seq} after {self._last_rdt}")
                    continue
            self._last_rdt = seq
            counters["accepted"] += 1
            best = (seq, record.ft_sequence, values)
        if best is None:
            return None
        wrench = np.array(best[2], dtype=np.float64)
        wrench.setflags(write=False)
        return FtSample(wrench, best[0], best[1], now)

    def latest(self, now: float) -> FtSample | None:
        """The newest valid sample, or None if there is none or it is older than ``stale_after``."""
        sample = self._latest
        if sample is None or now - sample.time > self._stale_after:
            return None
        return sample

    # -- rejection bookkeeping --------------------------------------------------------------

    def _reject(self, reason: str, detail: str) -> None:
        self._counters[reason] += 1
        self._pending[reason] = self._pending.get(reason, 0) + 1
        self._detail[reason] = detail

    def _events(self, now: float) -> list[RejectionEvent]:
        if not self._pending:
            return []
        events: list[RejectionEvent] = []
        for reason in list(self._pending):
            last = self._last_event.get(reason)
            if last is not None and now - last < self._log_interval:
                continue
            events.append(
                RejectionEvent(
                    reason,
                    self._pending.pop(reason),
                    self._counters[reason],
                    self._detail[reason],
                    now,
                )
            )
            self._last_event[reason] = now
        return events

    # -- lifetime ---------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the stream (best effort) and release the socket (idempotent)."""
        if self._closed:
            return
        if self._streaming:
            self.stop()
        self._closed = True
        self._sock.close()

    def __enter__(self) -> NetFtClient:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _over_limit(values: list[float], force_limit: float, torque_limit: float) -> str:
    """Empty when within the limits, else which component is beyond which limit."""
    for index, v in enumerate(values):
        limit = force_limit if index < 3 else torque_limit
        if abs(v) > limit:
            return f"component {index} = {v:.6g} beyond {limit:.6g}"
    return ""
