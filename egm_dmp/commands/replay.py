"""``egm-dmp replay SESSION.mcap --live [[HOST:]PORT] [--speed F]``: a recorded session
through the live view's server.

Every message of the log goes out on its topic with its schema at its recorded pace
(``--speed`` times real time), and the 3D channels of :mod:`egm_dmp.record.live` (URDF,
link transforms, goal frame, wrench arrows) are rebuilt from the telemetry, so that
the Foxglove layout of a live session shows a recorded one the same way. The URDF is
the one attached to the log (the bundled one if it has none). The pace and the playback
range start at the first record (the recorder's ``/recorder/stats`` do not count, so an
older log whose first statistics carry log time 0 does not make it wait). No services:
there is no daemon behind a file. Ends after the last message; Ctrl-C stops earlier.

Exit codes: 0 at the end of the file or on Ctrl-C, 2 for a file that cannot be read or
an address that cannot be served.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from egm_dmp.errors import ConfigError

__all__ = ["register", "run"]


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp replay``."""
    from egm_dmp.commands.run import add_live_argument

    parser.add_argument("log", type=Path, help="MCAP session log")
    add_live_argument(parser)
    parser.add_argument("--speed", type=float, default=1.0, help="times real time")
    parser.add_argument(
        "--allow-remote", action="store_true", help="accept a non-loopback --live address"
    )


def _vector(layout: Any, message: Any) -> npt.NDArray[np.float64]:
    """A ``CycleTelemetry`` message as the telemetry vector of ``layout``."""
    vector: npt.NDArray[np.float64] = layout.new_buffer()
    for f in layout.fields:
        if not message.DESCRIPTOR.fields_by_name.get(f.name):
            continue
        value = getattr(message, f.name)
        s = layout.slice(f.name)
        if f.size == 1 and not hasattr(value, "__len__"):
            vector[s.start] = float(value)
        else:
            values = list(value)
            vector[s.start : s.start + len(values)] = values
    return vector


def run(args: argparse.Namespace) -> int:
    """Execute ``egm-dmp replay``; returns the exit code."""
    from mcap.reader import make_reader

    import robot_description
    from egm_dmp.config import DEFAULT_LIVE_ADDRESS, LiveConfig
    from egm_dmp.control.telemetry import ARM_NAMES, LAYOUT
    from egm_dmp.record.live import LiveServer, LiveSettings
    from egm_dmp.record.logschema.egm_dmp_log_pb2 import CycleTelemetry

    if not args.speed > 0:
        print("egm-dmp replay: --speed must be > 0", file=sys.stderr)
        return 2
    try:
        live = LiveConfig(address=args.live or DEFAULT_LIVE_ADDRESS, allow_remote=args.allow_remote)
    except ConfigError as exc:
        print(f"egm-dmp replay: --live: {exc.reason}", file=sys.stderr)
        return 2
    try:
        handle = open(args.log, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        print(f"egm-dmp replay: {args.log}: {exc.strerror}", file=sys.stderr)
        return 2
    with handle:
        try:
            reader = make_reader(handle)
            summary = reader.get_summary()
            urdf = robot_description.urdf_text()
            for attachment in reader.iter_attachments():
                if attachment.name.endswith(".urdf"):
                    urdf = attachment.data.decode("utf-8", "replace")
            span = _record_span(reader, summary)
        except Exception as exc:
            detail = str(exc) or f"{type(exc).__name__} (empty or cut short)"
            print(f"egm-dmp replay: {args.log}: cannot read: {detail}", file=sys.stderr)
            return 2
        settings = LiveSettings(
            host=live.host, port=live.port, urdf=urdf, name="egm-dmp replay", playback_range=span
        )
        try:
            server = LiveServer(
                settings, arm_names=ARM_NAMES, base_frame="yumi_base_link", layout=LAYOUT
            )
        except RuntimeError as exc:
            print(f"egm-dmp replay: {exc}", file=sys.stderr)
            return 2
        print(
            f"egm-dmp replay: {args.log} on ws://{live.host}:{server.port} "
            f"at {args.speed:g}x (Foxglove: Open connection, Foxglove WebSocket)",
            file=sys.stderr,
            flush=True,
        )
        start = None if span is None else span[0]
        return _play(reader, server, args.speed, CycleTelemetry, LAYOUT, start)


def _record_span(reader: Any, summary: Any) -> tuple[int, int] | None:
    """``(first, last)`` log time [ns] of the log's records (every message but the
    recorder's ``/recorder/stats``, :func:`egm_dmp.record.reader.is_record`), or None for
    a log without records or without a summary."""
    from egm_dmp.record.reader import is_record

    if summary is None:
        return None
    topics = sorted(
        {
            channel.topic
            for channel in summary.channels.values()
            if is_record(getattr(summary.schemas.get(channel.schema_id), "name", ""))
        }
    )
    if not topics:
        return None
    ends = []
    for reverse in (False, True):
        for _schema, _channel, message in reader.iter_messages(topics=topics, reverse=reverse):
            ends.append(int(message.log_time))
            break
    return (ends[0], ends[1]) if len(ends) == 2 else None


def _play(
    reader: Any,
    server: Any,
    speed: float,
    telemetry_cls: Any,
    layout: Any,
    start: int | None = None,
) -> int:
    """Serve every message at its pace from ``start``, the first record's log time (a
    message stamped earlier goes out at once); None: from the first message."""
    start_wall = time.monotonic()
    first = start
    sent = 0
    try:
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            t = int(message.log_time)
            if first is None:
                first = t
            due = start_wall + (t - first) * 1e-9 / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            name = schema.name if schema is not None else ""
            if name in server.classes:
                server.publish(channel.topic, name, t, message.data)
                sent += 1
            if name == "egm_dmp.log.CycleTelemetry":
                arm = channel.topic.strip("/").split("/")[0]
                server.cycle(t, arm, _vector(layout, telemetry_cls.FromString(message.data)))
            server.poll()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    print(f"egm-dmp replay: {sent} messages served", file=sys.stderr)
    return 0
