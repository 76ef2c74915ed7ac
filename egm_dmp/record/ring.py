"""The shared-memory ring between the recorder (loop side) and the MCAP writer process.

Both sides map one :class:`~multiprocessing.shared_memory.SharedMemory` block:

* a **control block** of :data:`CONTROL_WORDS` int64 words (indices below), then the
  UTF-8 text of the last error, :data:`CONTROL_BYTES` in all;
* ``capacity`` fixed-size **slots**, one record each: a :data:`HEADER`, the robot
  datagram (or an event's text), the sensor datagram and the telemetry vector, at the
  offsets of :class:`Geometry`.

Single producer, single consumer. The recorder writes slot ``w % capacity`` and then
publishes it by storing ``w + 1`` in word :data:`WRITE_INDEX`; the writer copies the
slot out and frees it by storing the next index in :data:`READ_INDEX`. The ring relies
on the store order of x86-64 (total store order): a slot is complete before the index
that publishes it. The other words are counters and the writer's :data:`STATE`.

The recorder hands the writer process a :class:`WriterConfig` (pickled once at start),
and the writer maps the block by its name (:class:`AttachedBlock`).
"""

from __future__ import annotations

import mmap
import os
import struct
from dataclasses import dataclass
from enum import IntEnum
from multiprocessing.shared_memory import SharedMemory
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from egm_dmp.record.logschema.egm_dmp_log_pb2 import Event as _Event

if TYPE_CHECKING:
    from egm_dmp.record.live import LiveSettings

__all__ = [
    "CONTROL_BYTES",
    "CONTROL_WORDS",
    "DROPPED",
    "ERROR_LENGTH",
    "ERROR_SEQUENCE",
    "FLUSHES",
    "HEADER",
    "HEADER_BYTES",
    "HIGH_WATER",
    "KIND_CYCLE",
    "KIND_EVENT",
    "LIVE_PORT",
    "LOST",
    "MAX_FLUSH_NS",
    "READ_INDEX",
    "REJECTED",
    "STATE",
    "STATE_FAILED",
    "STATE_FINISHED",
    "STATE_READY",
    "STATE_STARTING",
    "STOP",
    "WRITE_INDEX",
    "WRITTEN",
    "EventKind",
    "Geometry",
    "Level",
    "Ring",
    "WriterConfig",
]

# --- control block: indices of the int64 words ----------------------------------------------
#: Records published by the recorder (next slot to write).
WRITE_INDEX = 0
#: Records taken by the writer (next slot to read); slots below it are free.
READ_INDEX = 1
#: Set to 1 by the recorder: drain the ring, finish the file, exit.
STOP = 2
#: The writer's state, one of the ``STATE_*`` values.
STATE = 3
#: Records in the file as of the last successful flush.
WRITTEN = 4
#: Records accepted but not stored (storage failure).
LOST = 5
#: Incremented on every error report; the text follows the control words.
ERROR_SEQUENCE = 6
#: Length of the error text [bytes].
ERROR_LENGTH = 7
#: Successful flushes.
FLUSHES = 8
#: Most slots in use at once, as seen by the writer.
HIGH_WATER = 9
#: Records the recorder dropped because the ring was full.
DROPPED = 10
#: Records the recorder refused (oversize datagram, wrong telemetry shape).
REJECTED = 11
#: Longest flush of the writer [ns].
MAX_FLUSH_NS = 12
#: TCP port of the writer's live view (0 = none).
LIVE_PORT = 13

CONTROL_WORDS = 32
_ERROR_OFFSET = CONTROL_WORDS * 8
_ERROR_MAX = 1024
#: Size of the control block [bytes]; the slots follow it.
CONTROL_BYTES = 2048

#: Writer states (word :data:`STATE`).
STATE_STARTING, STATE_READY, STATE_FAILED, STATE_FINISHED = range(4)

#: Slot header: log_time_ns, kind, robot_len, sensor_len, level, event_kind, arm,
#: mode_from, mode_to.
HEADER = struct.Struct("<qiiiiiiii")
HEADER_BYTES = 64
#: Slot kinds (header field ``kind``).
KIND_CYCLE, KIND_EVENT = 1, 2


class Level(IntEnum):
    """Event levels: the log schema's ``egm_dmp.log.Event.Level`` (the numbers of
    ``foxglove.Log.Level``), without its unset ``LEVEL_UNKNOWN``."""

    DEBUG = _Event.LEVEL_DEBUG
    INFO = _Event.LEVEL_INFO
    WARNING = _Event.LEVEL_WARNING
    ERROR = _Event.LEVEL_ERROR
    FATAL = _Event.LEVEL_FATAL


class EventKind(IntEnum):
    """Event kinds: the log schema's ``egm_dmp.log.Event.Kind``, the one definition
    (``proto/egm_dmp_log.proto``), named without its ``KIND_`` prefix; a test holds the
    two to the same members."""

    GENERIC = _Event.KIND_GENERIC
    MODE_CHANGE = _Event.KIND_MODE_CHANGE
    REJECTION = _Event.KIND_REJECTION
    WATCHDOG = _Event.KIND_WATCHDOG
    SESSION = _Event.KIND_SESSION
    SAFETY = _Event.KIND_SAFETY
    RECORDER = _Event.KIND_RECORDER
    KERNELS = _Event.KIND_KERNELS


def _round_up(n: int, k: int) -> int:
    return (n + k - 1) // k * k


@dataclass(frozen=True)
class Geometry:
    """Byte layout of the ring, shared by both processes.

    Attributes:
        capacity: Slots.
        max_robot_bytes: Largest robot datagram (or event text) per slot [bytes].
        max_sensor_bytes: Largest sensor datagram per slot [bytes].
        telemetry_size: Length of the telemetry vector (float64 values).
    """

    capacity: int
    max_robot_bytes: int
    max_sensor_bytes: int
    telemetry_size: int

    @property
    def robot_offset(self) -> int:
        """Offset of the robot datagram in a slot [bytes]."""
        return HEADER_BYTES

    @property
    def sensor_offset(self) -> int:
        """Offset of the sensor datagram in a slot [bytes]."""
        return HEADER_BYTES + _round_up(self.max_robot_bytes, 8)

    @property
    def telemetry_offset(self) -> int:
        """Offset of the telemetry vector in a slot [bytes]."""
        return self.sensor_offset + _round_up(self.max_sensor_bytes, 8)

    @property
    def slot_bytes(self) -> int:
        """Size of one slot [bytes] (a multiple of 64)."""
        return _round_up(self.telemetry_offset + 8 * self.telemetry_size, 64)

    @property
    def total_bytes(self) -> int:
        """Size of the shared memory block [bytes]."""
        return CONTROL_BYTES + self.capacity * self.slot_bytes


class Ring:
    """Views on the shared memory; owns nothing but the mapping.

    Attributes:
        shm: The mapping.
        geometry: Its layout.
        buf: The whole block.
        ctrl: The control words (int64).
        telemetry: The telemetry vector of every slot, shape (capacity, telemetry_size).
    """

    def __init__(self, shm: SharedMemory | AttachedBlock, geometry: Geometry) -> None:
        self.shm = shm
        self.geometry = geometry
        buf = shm.buf
        assert buf is not None  # an open mapping always has a buffer
        self.buf: memoryview = buf
        self.ctrl: npt.NDArray[np.int64] = np.ndarray((CONTROL_WORDS,), np.int64, buffer=shm.buf)
        self.telemetry: npt.NDArray[np.float64] = np.ndarray(
            (geometry.capacity, geometry.telemetry_size),
            np.float64,
            buffer=shm.buf,
            offset=CONTROL_BYTES + geometry.telemetry_offset,
            strides=(geometry.slot_bytes, 8),
        )

    def slot_base(self, index: int) -> int:
        """Offset of the slot of record ``index`` in :attr:`buf` [bytes]."""
        return CONTROL_BYTES + (index % self.geometry.capacity) * self.geometry.slot_bytes

    def set_error(self, text: str) -> None:
        """Report an error (truncated to 1 KiB of UTF-8)."""
        data = text.encode("utf-8", "replace")[:_ERROR_MAX]
        self.buf[_ERROR_OFFSET : _ERROR_OFFSET + len(data)] = data
        self.ctrl[ERROR_LENGTH] = len(data)
        self.ctrl[ERROR_SEQUENCE] += 1

    def error(self) -> str:
        """The last error reported ("" if none)."""
        n = int(self.ctrl[ERROR_LENGTH])
        return bytes(self.buf[_ERROR_OFFSET : _ERROR_OFFSET + n]).decode("utf-8", "replace")

    def release(self) -> None:
        """Drop the views so that the mapping can be closed."""
        del self.ctrl, self.telemetry
        self.buf.release()
        self.shm.close()


class AttachedBlock:
    """A shared-memory block created by another process, mapped by its name.

    ``SharedMemory(name=...)`` would register the block with a resource tracker of this
    process's own (the writer runs in an interpreter of its own, not a multiprocessing
    child), and that tracker would unlink the recorder's block when the writer exits.
    This maps ``/dev/shm/<name>`` (what POSIX ``shm_open`` opens on Linux) and only
    unmaps it on :meth:`close`; the creator unlinks it.

    Args:
        name: The block's name (``SharedMemory.name``).

    Raises:
        OSError: there is no such block.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        fd = os.open(os.path.join("/dev/shm", name), os.O_RDWR)
        try:
            self._mmap = mmap.mmap(fd, os.fstat(fd).st_size)
        finally:
            os.close(fd)
        self.buf: memoryview | None = memoryview(self._mmap)

    def close(self) -> None:
        """Unmap the block (views of it must be released first)."""
        if self.buf is not None:
            self.buf.release()
            self.buf = None
        self._mmap.close()


@dataclass(frozen=True)
class WriterConfig:
    """Everything the writer process needs; pickled once at start.

    Attributes:
        path: Output file.
        shm_name: Name of the shared memory block.
        geometry: Its layout.
        layout_json: The telemetry layout (``TelemetryLayout.to_json``).
        arm_names: Arm index -> topic prefix.
        metadata: The MCAP metadata record ``"session"``.
        attachments: ``(name, media_type, data)`` files to embed.
        flush_interval: Flush period [s].
        chunk_size: MCAP chunk size [bytes].
        tf_rate: Rate of ``/tf`` messages [Hz].
        base_frame: Foxglove frame id of the robot base.
        ignore_sigint: The writer ignores SIGINT.
        parent_pid: The recorder's process; the writer finishes the file when it is gone.
        cpus: CPUs to pin the writer to (None = no pinning).
        nice: Niceness increment of the writer.
        poll_interval: Sleep of the writer when the ring is empty [s].
        live: The live view the writer serves (None = none), see :mod:`egm_dmp.record.live`.
        ros_feed: ``(host, port)`` the writer sends each cycle's telemetry and each event
            to, one UDP datagram each, for the ROS 2 bridge (None = none).
    """

    path: str
    shm_name: str
    geometry: Geometry
    layout_json: str
    arm_names: tuple[str, ...]
    metadata: dict[str, str]
    attachments: tuple[tuple[str, str, bytes], ...]
    flush_interval: float
    chunk_size: int
    tf_rate: float
    base_frame: str
    ignore_sigint: bool
    parent_pid: int
    cpus: tuple[int, ...] | None
    nice: int = 0
    poll_interval: float = 0.002
    live: LiveSettings | None = None
    ros_feed: tuple[str, int] | None = None
