"""Raw Data Transfer (RDT): the UDP protocol of ATI Net F/T and OnRobot HEX sensors, as bytes.

Pure functions, no sockets. Everything on the wire is big-endian.

Request, 8 bytes, client to sensor port 49152::

    uint16 header  = 0x1234
    uint16 command   0x0000 stop, 0x0002 start real-time streaming, 0x0042 set software bias
    uint32 count     number of records to stream, 0 = until stopped (unused by the other commands)

Record, 36 bytes, sensor to client::

    uint32 rdt_sequence   position of the record in the current stream (1 for the first)
    uint32 ft_sequence    the sensor's internal sample counter
    uint32 status         0 when healthy; any set bit is an error or warning condition
    int32  Fx Fy Fz       force in counts
    int32  Tx Ty Tz       torque in counts

Counts become SI units by dividing by the sensor's *counts per force* and *counts per torque*.
An ATI box publishes them in its calibration page with their units (often N and N·mm): convert
them to counts per newton and counts per newton-metre before use (counts per N·mm × 1000 =
counts per N·m). An OnRobot HEX has a fixed scale, see :data:`ONROBOT_HEX_COUNTS_PER_FORCE` and
:data:`ONROBOT_HEX_COUNTS_PER_TORQUE`.

**One record per datagram.** :func:`decode_record` accepts exactly 36 bytes. Real-time
streaming (the only mode the client requests) sends one record per datagram; buffered streaming
(command 0x0003) packs several into one datagram and is not used: at the rates these sensors
reach, draining one datagram per record each cycle is cheap, and with one record per datagram
``rdt_sequence`` orders the datagrams unambiguously. A datagram of any other length, a multiple
of 36 included, is rejected with reason ``"length"``.

**Status.** Any non-zero status word rejects the record (reason ``"status"``): the bits include
the error summary, transducer saturation and A/D errors, and the sensor's own threshold
monitoring; a record flagged by any of them is not a trustworthy contact measurement.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from egm_dmp.errors import ProtocolError

__all__ = [
    "CMD_SET_BIAS",
    "CMD_START_STREAMING",
    "CMD_STOP_STREAMING",
    "DEFAULT_PORT",
    "ONROBOT_HEX_COUNTS_PER_FORCE",
    "ONROBOT_HEX_COUNTS_PER_TORQUE",
    "RDT_HEADER",
    "RECORD_SIZE",
    "REQUEST_SIZE",
    "STATUS_ERROR",
    "STATUS_SATURATION",
    "RdtError",
    "RdtRecord",
    "RdtRequest",
    "decode_record",
    "decode_request",
    "encode_record",
    "encode_request",
]

FloatArray = NDArray[np.float64]
Bytes = bytes | bytearray | memoryview

#: The sensor's RDT port.
DEFAULT_PORT = 49152
#: First field of every request.
RDT_HEADER = 0x1234
#: Commands (second field of a request).
CMD_STOP_STREAMING = 0x0000
CMD_START_STREAMING = 0x0002
CMD_SET_BIAS = 0x0042
#: Status bits: the error summary, and transducer saturation or A/D error.
STATUS_ERROR = 0x8000_0000
STATUS_SATURATION = 0x0002_0000
#: Fixed scale of an OnRobot HEX: counts per N and counts per N·m.
ONROBOT_HEX_COUNTS_PER_FORCE = 10_000.0
ONROBOT_HEX_COUNTS_PER_TORQUE = 100_000.0

REQUEST_SIZE = 8
RECORD_SIZE = 36

_REQUEST = struct.Struct(">HHI")
_RECORD = struct.Struct(">IIIiiiiii")
_UINT16_MAX = 0xFFFF
_UINT32_MAX = 0xFFFF_FFFF
_INT32_MIN = -(1 << 31)
_INT32_MAX = (1 << 31) - 1

Counts = tuple[int, int, int, int, int, int]


class RdtError(ProtocolError):
    """An RDT datagram is malformed or flagged by the sensor, or a value does not fit the wire.

    ``reason`` is one of ``"length"`` (not exactly one request or one record), ``"header"``
    (a request without 0x1234), ``"status"`` (non-zero status word) or ``"range"`` (a value to
    encode does not fit its field).
    """


@dataclass(frozen=True, slots=True)
class RdtRequest:
    """One decoded request: ``command`` and ``count`` (samples to stream, 0 = endless)."""

    command: int
    count: int


@dataclass(frozen=True, slots=True)
class RdtRecord:
    """One decoded record.

    Attributes:
        rdt_sequence: Position in the current stream (uint32).
        ft_sequence: The sensor's sample counter (uint32).
        status: Status word (uint32); 0 for every record :func:`decode_record` returns.
        counts: ``(Fx, Fy, Fz, Tx, Ty, Tz)`` in counts (int32 each).
    """

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: Counts

    def wrench(self, counts_per_force: float, counts_per_torque: float) -> FloatArray:
        """The reading in SI units, ``(fx, fy, fz, tx, ty, tz)`` [N, N·m], sensor frame.

        Raises:
            ValueError: a scale that is not finite and > 0.
        """
        _check_scale(counts_per_force, counts_per_torque)
        out = np.array(self.counts, dtype=np.float64)
        out[:3] /= counts_per_force
        out[3:] /= counts_per_torque
        return out


def _check_scale(counts_per_force: float, counts_per_torque: float) -> None:
    for name, value in (
        ("counts_per_force", counts_per_force),
        ("counts_per_torque", counts_per_torque),
    ):
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} must be finite and > 0, got {value!r}")


def encode_request(command: int, count: int = 0) -> bytes:
    """The 8-byte request ``0x1234, command, count``.

    Raises:
        RdtError: ``"range"`` when ``command`` is not a uint16 or ``count`` not a uint32.
    """
    if not 0 <= command <= _UINT16_MAX:
        raise RdtError("range", f"command {command!r} is not a uint16")
    if not 0 <= count <= _UINT32_MAX:
        raise RdtError("range", f"count {count!r} is not a uint32")
    return _REQUEST.pack(RDT_HEADER, command, count)


def decode_request(data: Bytes) -> RdtRequest:
    """Parse one request (the sensor's side of the protocol).

    Raises:
        RdtError: ``"length"`` unless exactly 8 bytes; ``"header"`` without 0x1234.
    """
    if len(data) != REQUEST_SIZE:
        raise RdtError("length", f"request of {len(data)} bytes, expected {REQUEST_SIZE}")
    header, command, count = _REQUEST.unpack(data)
    if header != RDT_HEADER:
        raise RdtError("header", f"header 0x{header:04x}, expected 0x{RDT_HEADER:04x}")
    return RdtRequest(command, count)


def decode_record(data: Bytes) -> RdtRecord:
    """Parse one record of a healthy reading.

    Raises:
        RdtError: ``"length"`` unless exactly 36 bytes; ``"status"`` when the status word is
            not 0 (the detail names it in hex).
    """
    if len(data) != RECORD_SIZE:
        raise RdtError("length", f"datagram of {len(data)} bytes, expected {RECORD_SIZE}")
    rdt_seq, ft_seq, status, fx, fy, fz, tx, ty, tz = _RECORD.unpack(data)
    if status != 0:
        raise RdtError("status", f"status 0x{status:08x}")
    return RdtRecord(rdt_seq, ft_seq, status, (fx, fy, fz, tx, ty, tz))


def encode_record(rdt_sequence: int, ft_sequence: int, status: int, counts: Counts) -> bytes:
    """The 36-byte record (the sensor's side of the protocol).

    Raises:
        RdtError: ``"range"`` when a sequence or the status is not a uint32 or a count is not
            an int32 (saturate the counts first, as a sensor does).
    """
    for name, value in (
        ("rdt_sequence", rdt_sequence),
        ("ft_sequence", ft_sequence),
        ("status", status),
    ):
        if not 0 <= value <= _UINT32_MAX:
            raise RdtError("range", f"{name} {value!r} is not a uint32")
    if len(counts) != 6:
        raise RdtError("range", f"{len(counts)} counts, expected 6")
    for index, value in enumerate(counts):
        if not _INT32_MIN <= value <= _INT32_MAX:
            raise RdtError("range", f"counts[{index}] = {value!r} is not an int32")
    return _RECORD.pack(rdt_sequence, ft_sequence, status, *counts)
