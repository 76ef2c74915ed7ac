"""Reading session logs back: time series for plots, summaries, and recovery.

Session logs are written by :class:`egm_dmp.record.recorder.SessionRecorder`. This
module reads them with the record-level MCAP stream reader, in file order,
so that the same code path works for a finished file and for a file cut short
by a crash (SIGKILL, power loss): everything up to the last complete chunk is
returned, and the error at the truncated tail is reported instead of raised.

* :func:`read_session` -> :class:`SessionData`: telemetry per arm as numpy
  arrays (:class:`ArmTelemetry`), events, metadata, attachments and message
  counts per topic.
* :func:`recover` re-writes a truncated file as a finished, indexed MCAP file
  (schemas, channels, metadata, attachments and every complete message).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt
from mcap.records import Attachment, Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from egm_dmp.control.telemetry import LAYOUT, TelemetryLayout
from egm_dmp.errors import SessionLogError
from egm_dmp.record.logschema.egm_dmp_log_pb2 import CycleTelemetry, Event, RecorderStats

__all__ = [
    "ArmTelemetry",
    "AttachmentRecord",
    "EventRecord",
    "RecoverReport",
    "SessionData",
    "figure_series",
    "is_record",
    "iter_cycles",
    "metadata_json",
    "read_session",
    "recover",
]

_MAGIC = b"\x89MCAP0\r\n"
_TELEMETRY_SCHEMA = "egm_dmp.log.CycleTelemetry"
_STATS_SCHEMA = "egm_dmp.log.RecorderStats"


@dataclass(frozen=True)
class ArmTelemetry:
    """The telemetry of one arm, one row per recorded cycle, in log-time order.

    Attributes:
        arm: Arm name (topic prefix).
        layout: Column layout of ``data``.
        log_time_ns: Log time of each cycle [ns], shape (N,).
        data: Telemetry vectors, shape (N, layout.size).
    """

    arm: str
    layout: TelemetryLayout
    log_time_ns: npt.NDArray[np.int64]
    data: npt.NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.data.shape[0])

    def series(self, name: str) -> npt.NDArray[np.float64]:
        """Column(s) of field ``name``: shape (N,) for a scalar, (N, k) otherwise."""
        s = self.layout.slice(name)
        block = self.data[:, s]
        return block[:, 0] if block.shape[1] == 1 else block

    def time(self, t0_ns: int | None = None) -> npt.NDArray[np.float64]:
        """Log time relative to ``t0_ns`` (default: this arm's first cycle) [s], shape (N,)."""
        if len(self) == 0:
            return np.zeros(0)
        origin = int(self.log_time_ns[0]) if t0_ns is None else t0_ns
        return (self.log_time_ns - origin).astype(np.float64) * 1e-9


@dataclass(frozen=True)
class EventRecord:
    """One ``/events`` message."""

    log_time_ns: int
    level: int
    kind: int
    arm: int
    text: str
    mode_from: int
    mode_to: int


@dataclass(frozen=True)
class AttachmentRecord:
    """One embedded file."""

    name: str
    media_type: str
    data: bytes


@dataclass(frozen=True)
class SessionData:
    """Everything :func:`read_session` found in a log.

    Attributes:
        path: The file read.
        complete: True if the file was finished (footer present).
        tail_error: Why reading stopped early ("" for a complete file).
        telemetry: Arm name -> :class:`ArmTelemetry`.
        events: Events in file order.
        metadata: Metadata record name -> key/value pairs.
        attachments: Embedded files.
        topic_counts: Topic -> number of messages read.
        topic_schemas: Topic -> schema name.
        recorder_stats: The last ``/recorder/stats`` message as a dict (None if none).
        start_ns: Smallest log time of the session's records [ns]: every message but
            the recorder's own ``/recorder/stats`` (:func:`is_record`); 0 without records.
        end_ns: Largest log time of the records [ns] (0 without records).
    """

    path: str
    complete: bool
    tail_error: str
    telemetry: Mapping[str, ArmTelemetry]
    events: tuple[EventRecord, ...]
    metadata: Mapping[str, Mapping[str, str]]
    attachments: tuple[AttachmentRecord, ...]
    topic_counts: Mapping[str, int]
    topic_schemas: Mapping[str, str]
    recorder_stats: Mapping[str, Any] | None
    start_ns: int
    end_ns: int

    @property
    def duration(self) -> float:
        """Span of the records' log times [s]."""
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def message_count(self) -> int:
        """Messages read, all topics."""
        return sum(self.topic_counts.values())


@dataclass(frozen=True)
class RecoverReport:
    """What :func:`recover` copied.

    Attributes:
        messages: Messages copied.
        schemas: Schemas copied.
        channels: Channels copied.
        metadata: Metadata records copied.
        attachments: Attachments copied.
        topic_counts: Topic -> messages copied.
        source_complete: The source was already a finished file.
        tail_error: Why reading the source stopped ("" if it was complete).
        skipped: Messages whose channel was unknown (not copied).
    """

    messages: int
    schemas: int
    channels: int
    metadata: int
    attachments: int
    topic_counts: Mapping[str, int]
    source_complete: bool
    tail_error: str
    skipped: int = 0


@dataclass
class _Stream:
    """Records of a file, tolerant of a truncated tail (set after iteration)."""

    path: str
    complete: bool = False
    tail_error: str = ""
    _file: BinaryIO | None = field(default=None, repr=False)

    def records(self) -> Iterator[Any]:
        try:
            self._file = open(self.path, "rb")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise SessionLogError(self.path, exc.strerror or str(exc)) from exc
        try:
            if self._file.read(len(_MAGIC)) != _MAGIC:
                raise SessionLogError(self.path, "not an MCAP file (bad magic)")
            self._file.seek(0)
            reader = StreamReader(self._file, record_size_limit=1 << 30)
            try:
                for record in reader.records:
                    if isinstance(record, Footer):
                        self.complete = True
                    yield record
            except Exception as exc:  # whatever a cut-off tail looks like, keep what we have
                self.tail_error = f"{type(exc).__name__}: {exc}".rstrip(": ")
        finally:
            self._file.close()


class _TelemetryDecoder:
    """``CycleTelemetry`` bytes -> row of the telemetry vector (NaN for absent vectors)."""

    def __init__(self, layout: TelemetryLayout) -> None:
        self.layout = layout
        names = CycleTelemetry.DESCRIPTOR.fields_by_name
        self.plan = [
            (f.name, layout.slice(f.name).start, f.size, names[f.name].is_repeated)
            for f in layout.fields
            if f.name in names
        ]

    def decode(self, data: bytes) -> list[float]:
        msg = CycleTelemetry.FromString(data)
        row = [float("nan")] * self.layout.size
        for name, start, size, repeated in self.plan:
            value = getattr(msg, name)
            if repeated:
                if len(value) == size:
                    row[start : start + size] = value
            else:
                row[start] = float(value)
        return row


def is_record(schema_name: str) -> bool:
    """Whether a message of this schema is one of the session's records (a cycle's or an
    event's message), whose log times are the session's times. The writer's
    ``egm_dmp.log.RecorderStats`` are not: older logs stamped their first one 0, and a
    session's span must not depend on when the writer flushed."""
    return schema_name != _STATS_SCHEMA


def read_session(path: str | os.PathLike[str]) -> SessionData:
    """Read a session log written by :class:`~egm_dmp.record.recorder.SessionRecorder`.

    Args:
        path: The ``.mcap`` file; a truncated file is read up to its last
            complete chunk (see ``SessionData.complete`` / ``tail_error``).

    Returns:
        The telemetry per arm (sorted by log time), events, metadata,
        attachments and message counts.

    Raises:
        SessionLogError: If the file is missing, unreadable, or not MCAP.
    """
    stream = _Stream(str(path))
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: list[AttachmentRecord] = []
    counts: dict[str, int] = {}
    rows: dict[str, list[list[float]]] = {}
    times: dict[str, list[int]] = {}
    events: list[EventRecord] = []
    stats: dict[str, Any] | None = None
    decoder = _TelemetryDecoder(LAYOUT)
    start_ns, end_ns = None, 0
    for record in stream.records():
        if isinstance(record, Message):
            topic, schema = channels.get(record.channel_id, ("", ""))
            counts[topic] = counts.get(topic, 0) + 1
            if is_record(schema):
                start_ns = record.log_time if start_ns is None else min(start_ns, record.log_time)
                end_ns = max(end_ns, record.log_time)
            if schema == _TELEMETRY_SCHEMA and topic.endswith("/telemetry"):
                arm = topic.strip("/").split("/")[0]
                rows.setdefault(arm, []).append(decoder.decode(record.data))
                times.setdefault(arm, []).append(record.log_time)
            elif schema == "egm_dmp.log.Event":
                e = Event.FromString(record.data)
                events.append(
                    EventRecord(
                        record.log_time, e.level, e.kind, e.arm, e.text, e.mode_from, e.mode_to
                    )
                )
            elif schema == "egm_dmp.log.RecorderStats":
                msg = RecorderStats.FromString(record.data)
                stats = {f.name: getattr(msg, f.name) for f in msg.DESCRIPTOR.fields}
        elif isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
            if record.name == "telemetry_layout" and "fields" in record.metadata:
                # An unreadable layout keeps the default one.
                with contextlib.suppress(ValueError):
                    decoder = _TelemetryDecoder(
                        TelemetryLayout.from_json(record.metadata["fields"])
                    )
        elif isinstance(record, Attachment):
            attachments.append(AttachmentRecord(record.name, record.media_type, record.data))
    telemetry: dict[str, ArmTelemetry] = {}
    for arm, arm_rows in rows.items():
        t = np.asarray(times[arm], dtype=np.int64)
        data = np.asarray(arm_rows, dtype=np.float64).reshape(len(arm_rows), decoder.layout.size)
        order = np.argsort(t, kind="stable")
        telemetry[arm] = ArmTelemetry(arm, decoder.layout, t[order], data[order])
    topic_schemas = {topic: schema for topic, schema in channels.values()}
    return SessionData(
        path=str(path),
        complete=stream.complete,
        tail_error=stream.tail_error,
        telemetry=telemetry,
        events=tuple(events),
        metadata=metadata,
        attachments=tuple(attachments),
        topic_counts=counts,
        topic_schemas=topic_schemas,
        recorder_stats=stats,
        start_ns=0 if start_ns is None else start_ns,
        end_ns=end_ns,
    )


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> RecoverReport:
    """Re-write a (possibly truncated) MCAP file as a finished, indexed file.

    Streams the source record by record and copies every schema, channel,
    metadata record, attachment and complete message into a new ZSTD file,
    which is then finished (summary, indexes, footer). The partial chunk at a
    truncated tail is what is lost.

    Args:
        src: The broken file.
        dst: The new file (must differ from ``src``).

    Returns:
        What was copied.

    Raises:
        SessionLogError: If ``src`` is missing or not MCAP, ``dst`` equals
            ``src``, or ``dst`` cannot be written.
    """
    if Path(src).resolve() == Path(dst).resolve():
        raise SessionLogError(str(dst), "the output must differ from the input")
    stream = _Stream(str(src))
    records = stream.records()
    first = next(records, None)  # raises SessionLogError for a missing / non-MCAP source
    try:
        out = open(dst, "wb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise SessionLogError(str(dst), exc.strerror or str(exc)) from exc
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    n_meta = n_att = skipped = 0
    try:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="protobuf", library="egm-dmp recover")
        for record in _chain(first, records):
            if isinstance(record, Message):
                channel = channel_ids.get(record.channel_id)
                if channel is None:
                    skipped += 1
                    continue
                writer.add_message(
                    channel, record.log_time, record.data, record.publish_time, record.sequence
                )
                topic = topics[record.channel_id]
                counts[topic] = counts.get(topic, 0) + 1
            elif isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data
                )
            elif isinstance(record, Channel) and record.id not in channel_ids:
                channel_ids[record.id] = writer.register_channel(
                    record.topic,
                    record.message_encoding,
                    schema_ids.get(record.schema_id, 0),
                    dict(record.metadata),
                )
                topics[record.id] = record.topic
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
                n_meta += 1
            elif isinstance(record, Attachment):
                writer.add_attachment(
                    record.create_time, record.log_time, record.name, record.media_type, record.data
                )
                n_att += 1
            elif isinstance(record, DataEnd):
                continue
        writer.finish()  # type: ignore[no-untyped-call]
    except OSError as exc:
        raise SessionLogError(str(dst), exc.strerror or str(exc)) from exc
    finally:
        out.close()
    return RecoverReport(
        messages=sum(counts.values()),
        schemas=len(schema_ids),
        channels=len(channel_ids),
        metadata=n_meta,
        attachments=n_att,
        topic_counts=counts,
        source_complete=stream.complete,
        tail_error=stream.tail_error,
        skipped=skipped,
    )


def _chain(first: Any, rest: Iterator[Any]) -> Iterator[Any]:
    if first is not None:
        yield first
    yield from rest


def metadata_json(data: SessionData, record: str, key: str) -> Any:
    """Decode a JSON value stored in the metadata (e.g. ``("session", "config")``).

    Returns:
        The decoded value, or None if absent or not JSON.
    """
    text = data.metadata.get(record, {}).get(key)
    if text is None:
        return None
    try:
        return json.loads(text)
    except ValueError:
        return None


def iter_cycles(
    path: str | os.PathLike[str],
) -> Iterator[tuple[str, int, npt.NDArray[np.float64]]]:
    """Stream the telemetry of a log, cycle by cycle, in file order.

    Args:
        path: The ``.mcap`` file (a truncated tail ends the iteration quietly).

    Yields:
        ``(arm, log_time_ns, vector)`` with ``vector`` of shape (layout.size,)
        in the log's own telemetry layout.

    Raises:
        SessionLogError: If the file is missing or not MCAP.
    """
    stream = _Stream(str(path))
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    decoder = _TelemetryDecoder(LAYOUT)
    for record in stream.records():
        if isinstance(record, Message):
            topic, schema = channels.get(record.channel_id, ("", ""))
            if schema == _TELEMETRY_SCHEMA and topic.endswith("/telemetry"):
                row = np.asarray(decoder.decode(record.data), dtype=np.float64)
                yield topic.strip("/").split("/")[0], record.log_time, row
        elif isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Channel):
            channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
        elif isinstance(record, Metadata) and record.name == "telemetry_layout":
            with contextlib.suppress(KeyError, ValueError):  # else keep the default layout
                decoder = _TelemetryDecoder(TelemetryLayout.from_json(record.metadata["fields"]))


def figure_series(arm: ArmTelemetry, *, from_first_run: bool = True) -> dict[str, Any]:
    """The time series :mod:`egm_dmp.offline.figures` expects, from one arm's telemetry.

    Keys: ``t`` [s]; ``norm_<c>`` for every ξ component of
    :data:`egm_dmp.control.telemetry.XI_COMPONENTS` (|x| for the phase); ``tau_a`` [s];
    ``pushed`` (the contact flag); ``q_a``, ``q_c`` (n, 4) wxyz;
    ``goal_orientation`` (4,) wxyz, reconstructed as
    ``q_g = conj(exp(d_cg / 2)) ⊗ q_c`` at the last sample; ``wrench`` (n, 6)
    [N, N·m]; ``latency``, ``compute_time`` [s]; ``mode``; ``tau_ratio`` (τ_a/τ),
    ``limit_ratio`` (n, 2) and ``limit_bound`` (:mod:`egm_dmp.control.timescale`; NaN in a
    log that predates them).

    Args:
        arm: One arm's telemetry (non-empty).
        from_first_run: Start at the first RUNNING cycle, where the DMP state is
            meaningful (all cycles if the DMP never ran).

    Returns:
        A dict of arrays.

    Raises:
        ValueError: If ``arm`` has no cycles.
    """
    from egm_dmp.control.telemetry import XI_COMPONENTS, Mode
    from egm_dmp.dmp import quaternion as quat

    if len(arm) == 0:
        raise ValueError(f"arm {arm.arm!r} has no telemetry")
    mode = arm.series("mode")
    start = 0
    if from_first_run:
        running = np.flatnonzero(mode == float(Mode.RUNNING))
        start = int(running[0]) if running.size else 0
    data = arm.data[start:]
    times = arm.log_time_ns[start:]
    layout = arm.layout

    def column(name: str) -> npt.NDArray[np.float64]:
        block = data[:, layout.slice(name)]
        return block[:, 0] if block.shape[1] == 1 else block

    out: dict[str, Any] = {"t": (times - times[0]).astype(np.float64) * 1e-9}
    for name in XI_COMPONENTS:
        block = data[:, layout.slice(name)]
        out[f"norm_{name}"] = np.linalg.norm(block, axis=1)
    q_c = column("q_c")
    q_a = column("q_a")
    out.update(
        tau_a=column("tau_a"),
        pushed=column("contact"),
        q_a=q_a,
        q_c=q_c,
        wrench=column("wrench"),
        latency=column("latency"),
        compute_time=column("compute_time"),
        mode=column("mode"),
    )
    for name in ("tau_ratio", "limit_ratio", "limit_bound"):
        out[name] = column(name) if name in layout.names else np.full(len(data), np.nan)
    if out["limit_ratio"].ndim == 1:
        out["limit_ratio"] = np.full((len(data), 2), np.nan)
    e = quat.exp_difference(column("d_cg")[-1])
    out["goal_orientation"] = quat.multiply(quat.conjugate(e), q_c[-1])
    return out
