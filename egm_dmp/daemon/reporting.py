"""What the daemon says about itself: the status line, the dropped-datagram events, the
contact sensing line at start, and the run summary (:class:`DaemonSummary`)."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from egm_dmp.daemon.arm import LATENCY_WINDOW, ArmRuntime
from egm_dmp.daemon.commanding import CommandHandler
from egm_dmp.daemon.events import REJECT_LOG_INTERVAL, EventLog
from egm_dmp.daemon.kernels import KernelLoader
from egm_dmp.daemon.realtime import GcGuard
from egm_dmp.dmp import jit
from egm_dmp.record.ring import EventKind
from egm_dmp.remote.server import ControlServer
from egm_dmp.sensors.netft import RejectionEvent

__all__ = [
    "STATUS_LOGGER_NAME",
    "DaemonSummary",
    "contact_line",
    "report_drops",
    "report_sensor_rejections",
    "rws_status_part",
    "status_line",
    "summarize",
]

#: Logger of the status line.
STATUS_LOGGER_NAME = "egm_dmp.daemon.status"
_STATUS_LOG = logging.getLogger(STATUS_LOGGER_NAME)

_CONTACT_SOURCES = {
    "torque": "torque (EGM torqueRef, momentum observer)",
    "egm_force": "egm_force (EGM measuredForce, ABB Force Control)",
    "none": "none (no contact estimate)",
}


@dataclass(frozen=True)
class DaemonSummary:
    """What a finished run did, per arm and overall."""

    cycles: dict[str, int]
    replies: dict[str, int]
    rejections: dict[str, dict[str, int]]
    transport: dict[str, dict[str, int]]
    sessions: dict[str, int]
    watchdogs: dict[str, int]
    final_mode: dict[str, str]
    modes_seen: dict[str, list[str]]
    safety_events: dict[str, int]
    max_latency_ms: float
    gc_collections: int
    gc_pause_max_ms: float
    contact: dict[str, dict[str, Any]] = field(default_factory=dict)
    control: dict[str, Any] = field(default_factory=dict)
    kernels: dict[str, Any] = field(default_factory=dict)
    #: Commands the joint-space limiter clamped (part of ``safety_events``).
    limiter_clamps: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> str:
        """The summary as JSON."""
        return json.dumps(asdict(self), indent=2, sort_keys=True)


def contact_line(arm: ArmRuntime, source: str) -> str:
    """What the arm's contact sensing uses, in one line."""
    if arm.sensor is not None:
        ip, port = arm.sensor.sensor_address
        local = arm.sensor.local_address
        text = f"netft (RDT sensor at {ip}:{port}, from local port {local[1]})"
    else:
        text = _CONTACT_SOURCES.get(source, source)
    return f"{arm.name}: contact sensing: {text}"


def report_drops(arms: Sequence[ArmRuntime], events: EventLog) -> None:
    """An event for the datagrams each transport dropped since the last one (foreign
    sources, oversized), at most once per second per arm."""
    for arm in arms:
        ch = arm.channel.counters
        dropped = ch.foreign + ch.oversized
        now = time.monotonic()
        if dropped > arm.foreign_logged and now - arm.last_drop_log >= REJECT_LOG_INTERVAL:
            arm.last_drop_log = now
            new = dropped - arm.foreign_logged
            arm.foreign_logged = dropped
            who = ch.last_foreign
            where = f", last from {who[0]}:{who[1]}" if who else ""
            events.warning(
                arm.index,
                f"{arm.name}: dropped {new} datagram(s) (foreign {ch.foreign}, oversized "
                f"{ch.oversized}{where})",
                EventKind.REJECTION,
            )


def report_sensor_rejections(
    arm: ArmRuntime, rejected: list[RejectionEvent], events: EventLog
) -> None:
    """An event for each reason the arm's F/T sensor client rejected datagrams for."""
    for event in rejected:
        events.warning(
            arm.index,
            f"{arm.name}: {arm.control.contact.sensor_name}: {event.new} datagram(s) "
            f"rejected: {event.reason} [{event.total} so far], last: {event.detail}",
            EventKind.REJECTION,
        )


def status_line(
    arms: Sequence[ArmRuntime],
    kernels: KernelLoader,
    interval: float,
    *,
    quiet: bool,
    rws: Mapping[str, Any] | None = None,
) -> None:
    """Log the status line of the last ``interval`` [s] (not with ``quiet``, nor when
    nobody listens), and start the next interval's latency window. ``rws``: the RWS
    supervisor's status (:func:`rws_status_part`), None without one."""
    if quiet or not _STATUS_LOG.isEnabledFor(logging.INFO):
        for arm in arms:
            arm.n_latencies = 0
        return
    parts = [_arm_status(arm, interval) for arm in arms]
    for arm in arms:
        arm.n_latencies = 0
    state = "compiling" if kernels.compiling else ("loading" if kernels.pending else kernels.path)
    fallbacks = jit.FALLBACKS.total
    parts.append(f"kernels {state}" + (f" fallbacks {fallbacks}" if fallbacks else ""))
    if rws:
        parts.append(rws_status_part(rws))
    _STATUS_LOG.info("  ".join(parts), extra={"kind": "status"})


#: The longest cause the status line quotes (an operator's instruction can be long).
_CAUSE_CHARS = 60


def rws_status_part(rws: Mapping[str, Any]) -> str:
    """The RWS supervisor on the status line: ``rws running restarts 1 last cause 50204
    Motion supervision cut h held`` (the cause shortened to 60 characters)."""
    text = f"rws {rws.get('state', '?')} restarts {rws.get('restarts', 0)}"
    cause = rws.get("last_cause")
    if cause:
        cause = str(cause)
        if len(cause) > _CAUSE_CHARS:
            cause = cause[: _CAUSE_CHARS - 3] + "..."
        text += f" last cause {cause}"
    cut = rws.get("cut_movement")
    if cut and cut.get("action", "none") != "none":
        text += f" cut {cut['dmp']} {cut['action']}"
    return text


def _arm_status(arm: ArmRuntime, interval: float) -> str:
    n = min(arm.n_latencies, LATENCY_WINDOW)
    lat = arm.latencies_ns[:n]
    p50 = float(np.median(lat)) * 1e-6 if n else 0.0
    mx = float(lat.max()) * 1e-6 if n else 0.0
    rate = arm.n_latencies / interval if interval > 0 else 0.0
    res = arm.last_result
    tau = arm.control.run_params.tau if arm.control.run_params else 0.0
    tau_ratio = res.tau_a / tau if res is not None and tau > 0 and res.tau_a else 0.0
    err = res.pose_error if res is not None else 0.0
    counters = arm.channel.counters
    drops = sum(arm.rejections.values()) + counters.foreign + counters.oversized
    return (
        f"[{arm.name}] {rate:5.1f} Hz lat p50 {p50:.2f} max {mx:.2f} ms "
        f"{arm.mode.name.lower():9s} |e| {err * 1e3:6.2f} mm "
        f"tau_a/tau {tau_ratio:5.2f} drops {drops} "
        f"contact {arm.control.contact.describe()}"
    )


def summarize(
    arms: Sequence[ArmRuntime],
    *,
    gc: GcGuard,
    kernels: KernelLoader,
    server: ControlServer | None,
    commands: CommandHandler | None,
) -> DaemonSummary:
    """The run summary of ``arms`` so far."""
    return DaemonSummary(
        cycles={a.name: a.cycles for a in arms},
        replies={a.name: a.replies for a in arms},
        rejections={a.name: dict(a.rejections) for a in arms},
        transport={a.name: a.channel.counters.as_dict() for a in arms},
        sessions={a.name: a.sessions for a in arms},
        watchdogs={a.name: a.watchdogs for a in arms},
        final_mode={a.name: a.mode.name.lower() for a in arms},
        modes_seen={a.name: sorted(m.name.lower() for m in a.modes_seen) for a in arms},
        safety_events={a.name: a.control.safety_events for a in arms},
        limiter_clamps={a.name: a.control.limiter_clamps for a in arms},
        max_latency_ms=max((a.max_latency_ns for a in arms), default=0) * 1e-6,
        gc_collections=gc.collections,
        gc_pause_max_ms=gc.pause_ns_max * 1e-6,
        contact={a.name: _contact_summary(a) for a in arms},
        control=_control_summary(server, commands),
        kernels=kernels.summary(),
    )


def _control_summary(
    server: ControlServer | None, commands: CommandHandler | None
) -> dict[str, Any]:
    if server is None or commands is None:
        return {}
    return {
        "address": "{}:{}".format(*server.local_address),
        "requests": server.requests,
        "answered": server.answered,
        "retries": server.retries,
        "rejected": dict(server.rejections),
        **commands.counters(),
    }


def _contact_summary(arm: ArmRuntime) -> dict[str, Any]:
    out: dict[str, Any] = dict(arm.control.contact.summary())
    if arm.sensor is not None:
        out["netft"] = arm.sensor.counters
    return out
