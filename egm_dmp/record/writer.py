"""The writer process of :class:`egm_dmp.record.recorder.SessionRecorder`.

Runs in its own process (never in the control loop's), drains the shared-memory
ring and writes the MCAP file with the low-level ``mcap.writer.Writer``:

* schemas are registered once; channels on the first record of each arm;
* the raw EgmRobot / EgmSensor datagrams are copied as they are (schema
  ``abb.egm.*`` from ABB's egm.proto), the telemetry vector becomes an
  ``egm_dmp.log.CycleTelemetry``, and the Foxglove topics (PoseInFrame per
  cycle, FrameTransforms at ``tf_rate``) are built here, off the loop;
* ``flush()`` every ``flush_interval`` bounds what a crash can lose; each flush after
  the first record adds a ``/recorder/stats`` message stamped with the latest record's
  log time, so that every message of the file lies within its records' span;
* the file is finished on a stop request, SIGTERM, SIGINT (unless ignored), or
  when the parent process disappears;
* with ``live`` settings it also serves every message, and the 3D channels built
  from the telemetry, to Foxglove over WebSocket (:mod:`egm_dmp.record.live`); a
  slow client loses messages for itself only, the file is written all the same;
* a storage error (EACCES, ENOENT, ENOSPC...) puts the writer in a failed
  state: it keeps draining the ring and counts every record as lost, so that
  the loop never sees a full ring because the disk is full.

Accounting: a record counts as *written* only once a flush that contains it has
succeeded; records of a failed flush count as *lost*.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import json
import os
import platform
import signal
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import FrameType
from typing import IO, Any

import numpy as np
import numpy.typing as npt
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from google.protobuf.descriptor import FieldDescriptor
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from egm_dmp.control.telemetry import TelemetryLayout
from egm_dmp.record.live import LiveServer, log_message_classes
from egm_dmp.record.logschema.egm_dmp_log_pb2 import CycleTelemetry, Event, RecorderStats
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
    STATE_FAILED,
    STATE_FINISHED,
    STATE_READY,
    STOP,
    WRITE_INDEX,
    WRITTEN,
    AttachedBlock,
    EventKind,
    Ring,
    WriterConfig,
)
from egm_dmp.system.scheduling import apply_scheduling

__all__ = [
    "EVENTS_TOPIC",
    "LOG_TOPIC",
    "STATS_TOPIC",
    "TF_TOPIC",
    "TelemetryEncoder",
    "Topics",
    "package_versions",
    "run_writer",
]


@dataclass(frozen=True)
class Topics:
    """Topic names of one arm (table in :mod:`egm_dmp.record.recorder`)."""

    arm: str

    @property
    def robot(self) -> str:
        """Raw EgmRobot datagrams."""
        return f"/egm/{self.arm}/robot"

    @property
    def sensor(self) -> str:
        """Raw EgmSensor datagrams."""
        return f"/egm/{self.arm}/sensor"

    @property
    def telemetry(self) -> str:
        """``egm_dmp.log.CycleTelemetry`` per cycle."""
        return f"/{self.arm}/telemetry"

    @property
    def tcp_pose(self) -> str:
        """The measured TCP pose (y_a, q_a)."""
        return f"/{self.arm}/tcp_pose"

    @property
    def coupled_pose(self) -> str:
        """The coupled pose (y_c, q_c)."""
        return f"/{self.arm}/coupled_pose"


TF_TOPIC = "/tf"
EVENTS_TOPIC = "/events"
LOG_TOPIC = "/log"
STATS_TOPIC = "/recorder/stats"

_VERSIONED = (
    "egm-dmp",
    "numpy",
    "pin",
    "protobuf",
    "mcap",
    "mcap-protobuf-support",
    "foxglove-schemas-protobuf",
)


def package_versions() -> dict[str, str]:
    """Versions of Python and the packages that shape a session (no heavy imports)."""
    versions = {"python": platform.python_version()}
    for name in _VERSIONED:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


@dataclass(frozen=True)
class _FieldPlan:
    name: str
    start: int
    stop: int
    convert: Callable[[list[float]], Any]


class TelemetryEncoder:
    """Telemetry vector -> serialized ``egm_dmp.log.CycleTelemetry``."""

    def __init__(self, layout: TelemetryLayout) -> None:
        descriptor = CycleTelemetry.DESCRIPTOR
        plans: list[_FieldPlan] = []
        for f in layout.fields:
            fd = descriptor.fields_by_name.get(f.name)
            if fd is None:
                continue  # a field this schema version does not know
            s = layout.slice(f.name)
            plans.append(_FieldPlan(f.name, s.start, s.stop, _converter(fd, s.start, s.stop)))
        self._plans = tuple(plans)

    def encode(self, vector: npt.NDArray[np.float64]) -> bytes:
        values = vector.tolist()
        kwargs = {p.name: p.convert(values) for p in self._plans}
        data: bytes = CycleTelemetry(**kwargs).SerializeToString()
        return data


def _converter(fd: Any, start: int, stop: int) -> Callable[[list[float]], Any]:
    if fd.is_repeated:
        return lambda v: v[start:stop]
    if fd.cpp_type == FieldDescriptor.CPPTYPE_DOUBLE:
        return lambda v: v[start]
    if fd.cpp_type == FieldDescriptor.CPPTYPE_BOOL:
        return lambda v: v[start] != 0.0

    def to_int(v: list[float]) -> int:
        x = v[start]
        return int(x) if x == x and abs(x) < 2.0**63 and x >= 0.0 else 0

    return to_int


class _Writer:
    """State of the writer process."""

    def __init__(self, config: WriterConfig, ring: Ring) -> None:
        self.config = config
        self.ring = ring
        self.geometry = ring.geometry
        self.layout = TelemetryLayout.from_json(config.layout_json)
        self.encoder = TelemetryEncoder(self.layout)
        self.arm_index = self.layout.index("arm")
        self.y_a = self.layout.slice("y_a")
        self.q_a = self.layout.slice("q_a")
        self.y_c = self.layout.slice("y_c")
        self.q_c = self.layout.slice("q_c")
        self.file: IO[bytes] | None = None
        self.mcap: Writer | None = None
        self.failed = False
        self.pending = 0
        self.written = 0
        self.lost = 0
        self.flushes = 0
        self.max_flush_ns = 0
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.tf_period_ns = int(1e9 / config.tf_rate)
        self.last_tf_ns: int | None = None
        self.latest_pose: dict[str, tuple[npt.NDArray[np.float64], ...]] = {}
        self.pose_msg = PoseInFrame()
        self.pose_msg.frame_id = config.base_frame
        self.live: LiveServer | None = None
        self.feed: socket.socket | None = None
        if config.ros_feed is not None:
            self.feed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.feed.setblocking(False)

    # --- storage -----------------------------------------------------------------------------
    def open(self) -> None:
        try:
            self.file = open(self.config.path, "wb")  # noqa: SIM115 - closed in finish()
            self.mcap = Writer(
                self.file, chunk_size=self.config.chunk_size, compression=CompressionType.ZSTD
            )
            self.mcap.start(profile="protobuf", library=f"egm-dmp {package_versions()['egm-dmp']}")
            for cls in log_message_classes():
                self.schemas[cls.DESCRIPTOR.full_name] = register_schema(self.mcap, cls)
            for topic, schema in (
                (EVENTS_TOPIC, "egm_dmp.log.Event"),
                (LOG_TOPIC, "foxglove.Log"),
                (STATS_TOPIC, "egm_dmp.log.RecorderStats"),
                (TF_TOPIC, "foxglove.FrameTransforms"),
            ):
                self.channel(topic, schema)
            self.mcap.add_metadata("session", dict(self.config.metadata))
            self.mcap.add_metadata("versions", package_versions())
            self.mcap.add_metadata("telemetry_layout", {"fields": self.config.layout_json})
            self.mcap.add_metadata(
                "recorder",
                {
                    "flush_interval_s": repr(self.config.flush_interval),
                    "chunk_size": str(self.config.chunk_size),
                    "ring_capacity": str(self.geometry.capacity),
                    "arm_names": ",".join(self.config.arm_names),
                    "base_frame": self.config.base_frame,
                    "log_time_clock": "time.monotonic_ns of the control loop",
                    "monotonic_ns_at_start": str(time.monotonic_ns()),
                    "wall_time_ns_at_start": str(time.time_ns()),
                },
            )
            now = time.time_ns()
            for name, media_type, data in self.config.attachments:
                self.mcap.add_attachment(now, time.monotonic_ns(), name, media_type, data)
            self.mcap.flush()  # type: ignore[no-untyped-call]
        except Exception as exc:  # any storage failure: report, keep draining
            self.fail(exc)

    def fail(self, exc: BaseException) -> None:
        errno_text = getattr(exc, "strerror", None)
        text = f"{type(exc).__name__}: {errno_text or exc} ({self.config.path})"
        if not self.failed:
            self.failed = True
            self.ring.ctrl[STATE] = STATE_FAILED
        self.ring.set_error(text)
        self.lost += self.pending
        self.pending = 0
        self.ring.ctrl[LOST] = self.lost

    def channel(self, topic: str, schema_name: str) -> int:
        channel_id = self.channels.get(topic)
        if channel_id is None:
            assert self.mcap is not None
            channel_id = self.mcap.register_channel(
                topic, message_encoding="protobuf", schema_id=self.schemas[schema_name]
            )
            self.channels[topic] = channel_id
            if self.live is not None:
                self.live.channel(topic, schema_name)
        return channel_id

    def add(self, topic: str, schema_name: str, log_time_ns: int, data: bytes) -> None:
        assert self.mcap is not None
        self.mcap.add_message(self.channel(topic, schema_name), log_time_ns, data, log_time_ns)
        if self.live is not None:
            self.live.publish(topic, schema_name, log_time_ns, data)

    def start_live(self) -> None:
        """Start the live view; a failure is reported like a storage error's text, and the
        recording goes on without it."""
        settings = self.config.live
        if settings is None:
            return
        try:
            self.live = LiveServer(
                settings,
                arm_names=self.config.arm_names,
                base_frame=self.config.base_frame,
                layout=self.layout,
            )
        except RuntimeError as exc:
            self.ring.set_error(str(exc))
            return
        self.ring.ctrl[LIVE_PORT] = self.live.port

    def flush(self, log_time_ns: int | None) -> None:
        """Flush the file; with ``log_time_ns`` (the latest record's log time) a
        ``/recorder/stats`` message at that time first. Before the first record there is
        none: the loop's clock has no time of this session yet, and a message stamped
        earlier than its records would make the log's start (``inspect``, ``replay``,
        Foxglove) an instant before the session."""
        if self.failed or self.mcap is None:
            return
        try:
            if log_time_ns is not None:
                stats = self.stats_bytes()
                self.add(STATS_TOPIC, "egm_dmp.log.RecorderStats", log_time_ns, stats)
            t0 = time.perf_counter_ns()
            self.mcap.flush()  # type: ignore[no-untyped-call]
            self.max_flush_ns = max(self.max_flush_ns, time.perf_counter_ns() - t0)
        except Exception as exc:
            self.fail(exc)
            return
        self.written += self.pending
        self.pending = 0
        self.flushes += 1
        ctrl = self.ring.ctrl
        ctrl[WRITTEN] = self.written
        ctrl[FLUSHES] = self.flushes
        ctrl[MAX_FLUSH_NS] = self.max_flush_ns

    def stats_bytes(self) -> bytes:
        ctrl = self.ring.ctrl
        msg = RecorderStats(
            recorded=int(ctrl[WRITE_INDEX]),
            written=self.written + self.pending,
            dropped=int(ctrl[DROPPED]),
            rejected=int(ctrl[REJECTED]),
            lost=self.lost,
            ring_capacity=self.geometry.capacity,
            ring_high_water=int(ctrl[HIGH_WATER]),
            flushes=self.flushes,
            max_flush_time=self.max_flush_ns * 1e-9,
            last_error=self.ring.error() if int(ctrl[ERROR_SEQUENCE]) else "",
        )
        data: bytes = msg.SerializeToString()
        return data

    def finish(self, log_time_ns: int | None) -> None:
        """Write the last ``/recorder/stats`` (at the latest record's log time, or now on
        the loop's clock for a log without records) and finish the file."""
        if not self.failed and self.mcap is not None:
            try:
                t = time.monotonic_ns() if log_time_ns is None else log_time_ns
                self.add(STATS_TOPIC, "egm_dmp.log.RecorderStats", t, self.stats_bytes())
                self.mcap.finish()  # type: ignore[no-untyped-call]
                assert self.file is not None
                self.file.close()
                self.file = None
                self.written += self.pending
                self.pending = 0
                self.ring.ctrl[WRITTEN] = self.written
            except Exception as exc:
                self.fail(exc)
        if self.file is not None:
            # The failure is already reported; nothing else can be saved.
            with contextlib.suppress(OSError):
                self.file.close()
        self.ring.ctrl[STATE] = STATE_FINISHED

    # --- records -----------------------------------------------------------------------------
    def consume(self, index: int) -> int:
        """Copy record ``index`` out of the ring, release its slot, store it; returns log time."""
        ring = self.ring
        geometry = self.geometry
        base = ring.slot_base(index)
        header = HEADER.unpack_from(ring.buf, base)
        log_time_ns, kind, n_robot, n_sensor, level, event_kind, arm, mode_from, mode_to = header
        start = base + geometry.robot_offset
        first = bytes(ring.buf[start : start + n_robot])
        start = base + geometry.sensor_offset
        second = bytes(ring.buf[start : start + n_sensor])
        is_cycle = kind == KIND_CYCLE
        telemetry = ring.telemetry[index % geometry.capacity].copy() if is_cycle else None
        ring.ctrl[READ_INDEX] = index + 1  # the slot is free from here on
        if self.failed:
            self.lost += 1
            ring.ctrl[LOST] = self.lost
            return int(log_time_ns)
        try:
            if telemetry is not None:
                self.store_cycle(log_time_ns, first, second, telemetry)
            elif kind == KIND_EVENT:
                self.store_event(log_time_ns, first, level, event_kind, arm, mode_from, mode_to)
            self.pending += 1
        except Exception as exc:
            self.pending += 1
            self.fail(exc)
        return int(log_time_ns)

    def arm_name(self, index: int) -> str:
        names = self.config.arm_names
        return names[index] if 0 <= index < len(names) else f"arm{index}"

    def store_cycle(
        self, t: int, robot: bytes, sensor: bytes, telemetry: npt.NDArray[np.float64]
    ) -> None:
        arm = self.arm_name(int(telemetry[self.arm_index]))
        topics = Topics(arm)
        if robot:
            self.add(topics.robot, "abb.egm.EgmRobot", t, robot)
        if sensor:
            self.add(topics.sensor, "abb.egm.EgmSensor", t, sensor)
        self.add(topics.telemetry, "egm_dmp.log.CycleTelemetry", t, self.encoder.encode(telemetry))
        poses = (telemetry[self.y_a], telemetry[self.q_a], telemetry[self.y_c], telemetry[self.q_c])
        if _unit(poses[1]):
            self.add(topics.tcp_pose, "foxglove.PoseInFrame", t, self.pose(t, poses[0], poses[1]))
        if _unit(poses[3]):
            coupled = self.pose(t, poses[2], poses[3])
            self.add(topics.coupled_pose, "foxglove.PoseInFrame", t, coupled)
        self.latest_pose[arm] = poses
        if self.last_tf_ns is None or t - self.last_tf_ns >= self.tf_period_ns:
            self.last_tf_ns = t
            self.add(TF_TOPIC, "foxglove.FrameTransforms", t, self.transforms(t))
        if self.live is not None:
            self.live.cycle(t, arm, telemetry)
        self.forward(b"C" + telemetry.tobytes())

    def forward(self, data: bytes) -> None:
        """One datagram to the ROS 2 bridge; never waits (a slow or absent bridge loses it)."""
        if self.feed is not None and self.config.ros_feed is not None:
            with contextlib.suppress(OSError):
                self.feed.sendto(data, self.config.ros_feed)

    def pose(self, t: int, y: npt.NDArray[np.float64], q: npt.NDArray[np.float64]) -> bytes:
        msg = self.pose_msg
        msg.timestamp.FromNanoseconds(t)
        p, o = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z = float(y[0]), float(y[1]), float(y[2])
        o.w, o.x, o.y, o.z = float(q[0]), float(q[1]), float(q[2]), float(q[3])  # Foxglove xyzw
        data: bytes = msg.SerializeToString()
        return data

    def transforms(self, t: int) -> bytes:
        msg = FrameTransforms()
        for arm, (y_a, q_a, y_c, q_c) in self.latest_pose.items():
            for child, y, q in ((f"{arm}_tcp", y_a, q_a), (f"{arm}_coupled", y_c, q_c)):
                if not _unit(q):
                    continue
                tf = msg.transforms.add()
                tf.timestamp.FromNanoseconds(t)
                tf.parent_frame_id = self.config.base_frame
                tf.child_frame_id = child
                tf.translation.x, tf.translation.y, tf.translation.z = (float(v) for v in y)
                tf.rotation.w, tf.rotation.x = float(q[0]), float(q[1])
                tf.rotation.y, tf.rotation.z = float(q[2]), float(q[3])
        data: bytes = msg.SerializeToString()
        return data

    def store_event(
        self,
        t: int,
        text_bytes: bytes,
        level: int,
        kind: int,
        arm: int,
        mode_from: int,
        mode_to: int,
    ) -> None:
        text = text_bytes.decode("utf-8", "replace")
        event = Event(level=level, kind=kind, arm=arm, text=text)  # type: ignore[arg-type]
        if kind == EventKind.MODE_CHANGE:
            event.mode_from = mode_from  # type: ignore[assignment]
            event.mode_to = mode_to  # type: ignore[assignment]
        self.add(EVENTS_TOPIC, "egm_dmp.log.Event", t, event.SerializeToString())
        if self.feed is not None:
            fields = {"t_ns": t, "level": level, "kind": kind, "arm": arm, "text": text}
            if kind == EventKind.MODE_CHANGE:
                fields.update(mode_from=mode_from, mode_to=mode_to)
            self.forward(b"E" + json.dumps(fields).encode())
        name = "egm_dmp" if arm < 0 else self.arm_name(arm)
        log = Log(level=level, message=text, name=name)  # type: ignore[arg-type]
        log.timestamp.FromNanoseconds(t)
        self.add(LOG_TOPIC, "foxglove.Log", t, log.SerializeToString())


def _unit(q: npt.NDArray[np.float64]) -> bool:
    """True for a usable quaternion (zeros mean "not known yet" in the telemetry)."""
    n = float(q @ q)
    return abs(n - 1.0) < 1e-3


def run_writer(config: WriterConfig) -> None:
    """Writer process main loop (see the module docstring)."""
    stop = {"signal": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop["signal"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, signal.SIG_IGN if config.ignore_sigint else on_signal)
    if config.cpus is not None:
        apply_scheduling(config.cpus)  # pinning is an optimisation only: refusals ignored
    if config.nice > 0:
        with contextlib.suppress(OSError):  # an optimisation only
            os.nice(config.nice)

    ring = Ring(AttachedBlock(config.shm_name), config.geometry)
    writer = _Writer(config, ring)
    ctrl = ring.ctrl
    last_time_ns: int | None = None  # the latest record's log time (None: no record yet)
    try:
        # After the niceness (the server's threads inherit it), before the file's
        # channels (each is declared to the live view as it is registered).
        writer.start_live()
        writer.open()
        if not writer.failed:
            ctrl[STATE] = STATE_READY
        flush_ns = int(config.flush_interval * 1e9)
        next_flush = time.monotonic_ns() + flush_ns
        read = 0
        high = 0
        while True:
            # Read the stop conditions before the write index: a record published
            # before the stop request is then always drained.
            stopping = bool(ctrl[STOP]) or stop["signal"] or os.getppid() != config.parent_pid
            available = int(ctrl[WRITE_INDEX]) - read
            if available > high:
                high = available
                ctrl[HIGH_WATER] = high
            for _ in range(min(available, 256)):
                last_time_ns = writer.consume(read)
                read += 1
            if time.monotonic_ns() >= next_flush:
                writer.flush(last_time_ns)
                next_flush = time.monotonic_ns() + flush_ns
            if writer.live is not None:
                writer.live.poll()
            if available == 0:
                if stopping:
                    break
                time.sleep(config.poll_interval)
    finally:
        writer.finish(last_time_ns)
        if writer.live is not None:
            writer.live.close()
        ring.release()
