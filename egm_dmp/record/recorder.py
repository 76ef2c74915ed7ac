"""MCAP session recorder that never stalls the control loop.

Real-time contract: closing a 1 MiB ZSTD chunk stalls the writing process for
milliseconds, and a writer *thread* would delay the loop by as much through the GIL.
So the MCAP writer runs in a **separate process**, and the loop side does only this
per cycle:

* :meth:`SessionRecorder.record_cycle` copies the raw EgmRobot datagram, the
  EgmSensor reply and the telemetry vector (:mod:`egm_dmp.control.telemetry`) into the
  next fixed-size slot of a shared-memory ring (:mod:`egm_dmp.record.ring`), then
  publishes the slot by advancing a write index. No pickling, no allocation beyond two small slices,
  no system call, no lock.
* If the ring is full the record is **dropped and counted**; the call never
  blocks and never raises after construction.

Single producer: call ``record_cycle`` and ``record_event`` from one thread
(the control loop).

The writer process drains the ring, writes the MCAP file with the low-level
``mcap.writer.Writer`` (ZSTD chunks), flushes about once per ``flush_interval``
so that a SIGKILL of the whole session loses at most the last interval
(recover with :func:`egm_dmp.record.reader.recover`), and finishes the file on
close, SIGTERM, or when its parent dies. Storage failures (unwritable path,
disk full) are reported in :meth:`SessionRecorder.stats` and every record that
could not be stored is counted as lost; control continues.

Topics (``<arm>`` from ``arm_names``):

==========================  =============================  ======================
topic                       schema                         rate
==========================  =============================  ======================
/egm/<arm>/robot            abb.egm.EgmRobot (raw bytes)   every cycle
/egm/<arm>/sensor           abb.egm.EgmSensor (raw bytes)  every cycle with a reply
/<arm>/telemetry            egm_dmp.log.CycleTelemetry     every cycle
/<arm>/tcp_pose             foxglove.PoseInFrame           every cycle (y_a, q_a)
/<arm>/coupled_pose         foxglove.PoseInFrame           every cycle (y_c, q_c)
/tf                         foxglove.FrameTransforms       ``tf_rate``
/events                     egm_dmp.log.Event              on event
/log                        foxglove.Log                   on event
/recorder/stats             egm_dmp.log.RecorderStats      every flush and at the end
==========================  =============================  ======================

``log_time`` of every message is the loop's monotonic clock in ns. A ``/recorder/stats``
message carries the log time of the latest record before it (none is written before
the first record; a log without records gets one at its end), so the session's times
are its records': :func:`egm_dmp.record.reader.read_session` takes the start and the
duration from them alone, which also reads older logs right, whose first statistics
could carry log time 0.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import pickle
import signal
import subprocess
import sys
import time
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from multiprocessing.context import ForkServerContext, SpawnContext
from multiprocessing.process import BaseProcess
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from egm_dmp.control.telemetry import ARM_NAMES, LAYOUT, TelemetryLayout
from egm_dmp.errors import ConfigError
from egm_dmp.record.ring import (
    DROPPED,
    ERROR_SEQUENCE,
    FLUSHES,
    HEADER,
    HIGH_WATER,
    KIND_CYCLE,
    KIND_EVENT,
    LIVE_PORT,
    LOST,
    MAX_FLUSH_NS,
    READ_INDEX,
    REJECTED,
    STATE,
    STATE_FINISHED,
    STATE_STARTING,
    STOP,
    WRITE_INDEX,
    WRITTEN,
    EventKind,
    Geometry,
    Level,
    Ring,
    WriterConfig,
)

__all__ = [
    "EventKind",
    "Level",
    "RecorderStats",
    "SessionRecorder",
]

if TYPE_CHECKING:
    from egm_dmp.record.live import LiveSettings

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecorderStats:
    """Counters of a :class:`SessionRecorder` (all counts are records, i.e. cycles or events).

    Attributes:
        recorded: Records accepted into the ring.
        written: Records in the file as of the writer's last successful flush.
        dropped: Records dropped because the ring was full.
        rejected: Records refused (datagram longer than its slot, wrong telemetry shape).
        lost: Records accepted but never stored (storage failure or writer death).
        pending: Records accepted, not yet written nor lost (in the ring or unflushed).
        ring_high_water: Most slots in use at once.
        flushes: Successful flushes of the writer.
        max_flush_time: Longest flush in the writer process [s].
        writer_alive: The writer process is running.
        finished: The writer finished the file (summary and footer written).
        last_error: The last storage or writer error, "" if none.
    """

    recorded: int
    written: int
    dropped: int
    rejected: int
    lost: int
    pending: int
    ring_high_water: int
    flushes: int
    max_flush_time: float
    writer_alive: bool
    finished: bool
    last_error: str


class SessionRecorder:
    """Record EGM cycles and events to an MCAP file from a separate writer process.

    Args:
        path: Output file (``.mcap``). Storage errors on it are reported in
            :meth:`stats`, not raised.
        metadata: Session metadata (e.g. ``{"config": <json>, "dmp": <json>}``),
            written as the MCAP metadata record ``"session"``. Versions of the
            packages are added as the record ``"versions"``.
        attachments: ``(name, media_type, data)`` files to embed (URDF, DMP file).
        flush_interval: Writer flush period [s]; bounds the loss on a crash.
        capacity: Ring slots; one slot per cycle of one arm or per event.
        layout: Telemetry layout of the vectors given to :meth:`record_cycle`.
        arm_names: Arm index (telemetry slot ``arm``) -> topic prefix.
        chunk_size: MCAP chunk size [bytes] (ZSTD); only affects the writer process.
        tf_rate: Rate of ``/tf`` messages [Hz].
        base_frame: Foxglove frame id of the robot base.
        max_robot_bytes: Largest EgmRobot datagram accepted [bytes].
        max_sensor_bytes: Largest EgmSensor datagram accepted [bytes].
        ignore_sigint: The writer ignores SIGINT, so that Ctrl-C reaches only
            the parent, which then calls :meth:`close`.
        writer_cpus: CPUs to pin the writer process to (None = no pinning).
        writer_nice: Niceness increment of the writer process, so that it yields
            the CPU to a control loop that does not run with a real-time policy.
        start_method: ``"subprocess"`` (the default): the writer is an interpreter of
            its own, ``python -m egm_dmp.record.writer_process`` with this process's
            ``sys.executable``, which imports nothing of this process, so a script
            without an ``if __name__ == "__main__":`` guard (or one read from stdin)
            runs once. ``"spawn"`` or ``"forkserver"``: a ``multiprocessing`` child,
            as before; Python then re-imports the parent's ``__main__`` in the writer,
            which must be a file with that guard. Never fork a threaded process.
        start_timeout: How long the constructor waits for the writer to open the file [s].
        live: Serve the session live to Foxglove from the writer process
            (:mod:`egm_dmp.record.live`); None = no live view.
        ros_feed: ``(host, port)`` of the ROS 2 bridge the writer process forwards each
            cycle's telemetry and each event to (UDP, never waited for); None = none.

    Raises:
        ConfigError: If an argument is invalid (the only exception, at construction).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: Mapping[str, str] | None = None,
        attachments: Sequence[tuple[str, str, bytes]] = (),
        flush_interval: float = 1.0,
        capacity: int = 2048,
        layout: TelemetryLayout = LAYOUT,
        arm_names: Sequence[str] = ARM_NAMES,
        chunk_size: int = 1024 * 1024,
        tf_rate: float = 25.0,
        base_frame: str = "yumi_base_link",
        max_robot_bytes: int = 2048,
        max_sensor_bytes: int = 1024,
        ignore_sigint: bool = True,
        writer_cpus: Sequence[int] | None = None,
        writer_nice: int = 10,
        start_method: str = "subprocess",
        start_timeout: float = 30.0,
        live: LiveSettings | None = None,
        ros_feed: tuple[str, int] | None = None,
    ) -> None:
        meta = dict(metadata or {})
        for key, value in meta.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise ConfigError("recording.metadata", key, "keys and values must be str")
        for item in attachments:
            if len(item) != 3 or not isinstance(item[2], bytes | bytearray):
                raise ConfigError("recording.attachments", item, "expected (name, type, bytes)")
        if not flush_interval > 0.0:
            raise ConfigError("recording.flush_interval", flush_interval, "must be > 0 s")
        if capacity < 2:
            raise ConfigError("recording.capacity", capacity, "must be >= 2 slots")
        if not tf_rate > 0.0:
            raise ConfigError("recording.tf_rate", tf_rate, "must be > 0 Hz")
        if start_method not in ("subprocess", "spawn", "forkserver"):
            raise ConfigError(
                "recording.start_method", start_method, "subprocess, spawn or forkserver"
            )
        if max_robot_bytes < 64 or max_sensor_bytes < 64:
            raise ConfigError("recording.max_bytes", (max_robot_bytes, max_sensor_bytes), ">= 64")

        self._path = str(path)
        self._layout = layout
        self._geometry = Geometry(capacity, max_robot_bytes, max_sensor_bytes, layout.size)
        shm = SharedMemory(create=True, size=self._geometry.total_bytes)
        self._ring = Ring(shm, self._geometry)
        # Touch every page now, so that no record pays for a first-touch page fault.
        np.frombuffer(self._ring.buf, dtype=np.uint8)[:] = 0
        self._shm_name = shm.name

        config = WriterConfig(
            path=self._path,
            shm_name=shm.name,
            geometry=self._geometry,
            layout_json=layout.to_json(),
            arm_names=tuple(arm_names),
            metadata=meta,
            attachments=tuple((str(n), str(t), bytes(d)) for n, t, d in attachments),
            flush_interval=float(flush_interval),
            chunk_size=int(chunk_size),
            tf_rate=float(tf_rate),
            base_frame=base_frame,
            ignore_sigint=ignore_sigint,
            parent_pid=os.getpid(),
            cpus=None if writer_cpus is None else tuple(writer_cpus),
            nice=int(writer_nice),
            live=live,
            ros_feed=ros_feed,
        )
        self._process: _WriterProcess | BaseProcess
        if start_method == "subprocess":
            self._process = _WriterProcess(config)
        else:
            ctx: SpawnContext | ForkServerContext = (
                mp.get_context("spawn") if start_method == "spawn" else mp.get_context("forkserver")
            )
            self._process = ctx.Process(
                target=_writer_main, args=(config,), name="egm-dmp-recorder", daemon=True
            )
        self._start_process(ignore_sigint)

        # Hot-path state, kept as plain attributes for cheap access.
        self._capacity = capacity
        self._write_index = 0
        self._dropped = 0
        self._rejected = 0
        self._lost_dead = 0
        self._writer_dead = False
        self._death_logged = False
        self._closed = False
        self._final: RecorderStats | None = None
        self._live_port = 0
        self._seen_error_seq = 0
        self._finalizer = weakref.finalize(self, _emergency_close, self._ring, self._process)

        deadline = time.monotonic() + start_timeout
        while int(self._ring.ctrl[STATE]) == STATE_STARTING and time.monotonic() < deadline:
            if not self._process.is_alive():
                break
            time.sleep(0.005)
        if int(self._ring.ctrl[STATE]) == STATE_STARTING and self._process.is_alive():
            self._ring.set_error(f"writer did not start within {start_timeout} s")
        self.stats()  # log a start-up error once, now

    def _start_process(self, ignore_sigint: bool) -> None:
        # An ignored SIGINT survives exec, and CPython then installs no
        # KeyboardInterrupt handler: Ctrl-C during the child's imports cannot kill it.
        import threading

        if not (ignore_sigint and threading.current_thread() is threading.main_thread()):
            self._process.start()
            return
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            self._process.start()
        finally:
            signal.signal(signal.SIGINT, previous)

    @property
    def path(self) -> str:
        """The output file."""
        return self._path

    @property
    def writer_pid(self) -> int | None:
        """Process id of the writer process."""
        pid: int | None = self._process.pid
        return pid

    @property
    def live_port(self) -> int | None:
        """TCP port of the live view once the writer serves it, else None."""
        port = int(self._ring.ctrl[LIVE_PORT]) if self._final is None else self._live_port
        return port or None

    @property
    def layout(self) -> TelemetryLayout:
        """The telemetry layout this recorder expects."""
        return self._layout

    def record_cycle(
        self,
        log_time_ns: int,
        robot_bytes: bytes,
        sensor_bytes: bytes,
        telemetry: npt.NDArray[np.float64],
    ) -> bool:
        """Record one control cycle of one arm. Never blocks, never raises.

        Args:
            log_time_ns: The loop's monotonic clock [ns] (``time.monotonic_ns()``).
            robot_bytes: The EgmRobot datagram as received (b"" if none).
            sensor_bytes: The EgmSensor datagram as sent (b"" if no reply).
            telemetry: Telemetry vector, shape (layout.size,), float64; its
                ``arm`` slot selects the topics.

        Returns:
            True if the record was queued; False if it was dropped (ring full),
            rejected (oversize datagram, wrong shape) or the recorder is closed.
        """
        if self._closed:
            return False
        w = self._write_index
        ring = self._ring
        if w - int(ring.ctrl[READ_INDEX]) >= self._capacity:
            self._count_full()
            return False
        n_robot = len(robot_bytes)
        n_sensor = len(sensor_bytes)
        geometry = self._geometry
        if (
            n_robot > geometry.max_robot_bytes
            or n_sensor > geometry.max_sensor_bytes
            or telemetry.shape != ring.telemetry.shape[1:]
        ):
            self._rejected += 1
            ring.ctrl[REJECTED] = self._rejected
            return False
        base = ring.slot_base(w)
        buf = ring.buf
        HEADER.pack_into(buf, base, log_time_ns, KIND_CYCLE, n_robot, n_sensor, 0, 0, 0, 0, 0)
        start = base + geometry.robot_offset
        buf[start : start + n_robot] = robot_bytes
        start = base + geometry.sensor_offset
        buf[start : start + n_sensor] = sensor_bytes
        ring.telemetry[w % self._capacity] = telemetry
        self._write_index = w + 1
        ring.ctrl[WRITE_INDEX] = w + 1  # publish: after the slot is complete
        return True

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
    ) -> bool:
        """Record an event (mode change, rejection, watchdog...). Never blocks, never raises.

        Args:
            log_time_ns: The loop's monotonic clock [ns].
            level: A :class:`Level`.
            text: Human-readable text (truncated to ``max_robot_bytes`` UTF-8 bytes).
            kind: An :class:`EventKind`.
            arm: Arm index, -1 if not arm specific.
            mode_from: Previous mode (``EventKind.MODE_CHANGE``).
            mode_to: New mode (``EventKind.MODE_CHANGE``).

        Returns:
            True if queued, False if dropped or closed.
        """
        if self._closed:
            return False
        w = self._write_index
        ring = self._ring
        if w - int(ring.ctrl[READ_INDEX]) >= self._capacity:
            self._count_full()
            return False
        data = text.encode("utf-8", "replace")[: self._geometry.max_robot_bytes]
        data = data.decode("utf-8", "ignore").encode("utf-8")  # no split character
        base = ring.slot_base(w)
        HEADER.pack_into(
            ring.buf,
            base,
            int(log_time_ns),
            KIND_EVENT,
            len(data),
            0,
            int(level),
            int(kind),
            int(arm),
            int(mode_from),
            int(mode_to),
        )
        start = base + self._geometry.robot_offset
        ring.buf[start : start + len(data)] = data
        self._write_index = w + 1
        ring.ctrl[WRITE_INDEX] = w + 1
        return True

    def _count_full(self) -> None:
        # Only reached when the ring is full, so the liveness check costs nothing normally.
        if self._writer_dead or not self._process.is_alive():
            self._writer_dead = True
            self._lost_dead += 1
        else:
            self._dropped += 1
            self._ring.ctrl[DROPPED] = self._dropped

    def stats(self) -> RecorderStats:
        """Current counters. Not for the hot path (one ``waitpid``); logs a new error once."""
        if self._final is not None:
            return self._final
        ctrl = self._ring.ctrl
        state = int(ctrl[STATE])
        alive = self._process.is_alive()
        written = int(ctrl[WRITTEN])
        error = self._ring.error() if int(ctrl[ERROR_SEQUENCE]) else ""
        if not alive and state != STATE_FINISHED:
            # Everything accepted but not confirmed by a flush is gone.
            lost_in_writer = self._write_index - written
            if self._process.exitcode is not None:
                died = f"writer process exited unexpectedly (exit code {self._process.exitcode})"
                error = f"{error}; {died}" if error else died
        else:
            lost_in_writer = int(ctrl[LOST])
        seq = int(ctrl[ERROR_SEQUENCE])
        if seq != self._seen_error_seq:
            self._seen_error_seq = seq
            _log.error("session recorder %s: %s", self._path, self._ring.error())
        if not alive and state != STATE_FINISHED and not self._death_logged:
            self._death_logged = True
            _log.error("session recorder %s: %s", self._path, error)
        return RecorderStats(
            recorded=self._write_index,
            written=written,
            dropped=self._dropped,
            rejected=self._rejected,
            lost=lost_in_writer + self._lost_dead,
            pending=max(0, self._write_index - written - lost_in_writer),
            ring_high_water=int(ctrl[HIGH_WATER]),
            flushes=int(ctrl[FLUSHES]),
            max_flush_time=int(ctrl[MAX_FLUSH_NS]) * 1e-9,
            writer_alive=alive,
            finished=state == STATE_FINISHED,
            last_error=error,
        )

    def close(self, timeout: float = 10.0) -> RecorderStats:
        """Stop the writer, which drains the ring and finishes the file. Idempotent.

        Args:
            timeout: How long to wait for the writer [s]; then SIGTERM, then SIGKILL.

        Returns:
            The final counters.
        """
        if self._final is not None:
            return self._final
        self._closed = True
        self._ring.ctrl[STOP] = 1
        self._process.join(timeout)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(2.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(2.0)
        final = self.stats()
        self._live_port = int(self._ring.ctrl[LIVE_PORT])
        self._final = final
        self._finalizer.detach()
        self._ring.release()
        _unlink(self._shm_name)
        return final

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _unlink(name: str) -> None:
    try:
        shm = SharedMemory(name=name)
    except FileNotFoundError:
        return
    shm.close()
    shm.unlink()


def _emergency_close(ring: Ring, process: Any) -> None:
    """Finaliser for a recorder that was never closed: let the writer finish the file."""
    ring.ctrl[STOP] = 1
    process.join(10.0)
    name = ring.shm.name
    ring.release()
    _unlink(name)


class _WriterProcess:
    """The writer as ``python -m egm_dmp.record.writer_process`` (``start_method``
    ``"subprocess"``), with the part of ``multiprocessing.Process`` the recorder uses.

    The configuration goes to the child's stdin, pickled. The child finds egm-dmp where
    this process found it (its folder leads ``PYTHONPATH``), and ``-P`` keeps the
    working directory, which may hold the user's own modules, off its path.
    """

    def __init__(self, config: WriterConfig) -> None:
        self._config = config
        self._popen: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        root = str(Path(__file__).resolve().parents[2])  # the folder holding egm_dmp/
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
        argv = [sys.executable, "-P", "-m", "egm_dmp.record.writer_process"]
        self._popen = subprocess.Popen(argv, stdin=subprocess.PIPE, env=env, close_fds=True)
        assert self._popen.stdin is not None
        try:
            self._popen.stdin.write(pickle.dumps(self._config))
            self._popen.stdin.close()
        except BrokenPipeError:  # it died at once: stats() reports its exit code
            pass

    @property
    def pid(self) -> int | None:
        return None if self._popen is None else self._popen.pid

    @property
    def exitcode(self) -> int | None:
        return None if self._popen is None else self._popen.poll()

    def is_alive(self) -> bool:
        return self._popen is not None and self._popen.poll() is None

    def join(self, timeout: float | None = None) -> None:
        if self._popen is None:
            return
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._popen.wait(timeout)

    def terminate(self) -> None:
        if self.is_alive():
            assert self._popen is not None
            self._popen.terminate()

    def kill(self) -> None:
        if self.is_alive():
            assert self._popen is not None
            self._popen.kill()


def _writer_main(config: WriterConfig) -> None:
    """Entry point of the writer process (``start_method`` spawn or forkserver)."""
    from egm_dmp.record.writer import run_writer

    run_writer(config)
