"""What the loop keeps for one arm: its channel, codec, control cycle, mode, session and
counters (:class:`ArmRuntime`), and the change of its mode."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from egm_dmp.control.cycle import ControlCycle, CycleResult
from egm_dmp.control.telemetry import Mode
from egm_dmp.daemon.commanding import ArmCommandState
from egm_dmp.daemon.events import EventLog
from egm_dmp.daemon.period import PeriodLearner
from egm_dmp.egm.codec import RobotDecoder, SensorEncoder
from egm_dmp.egm.session import SessionState
from egm_dmp.egm.transport import Transport
from egm_dmp.sensors.netft import NetFtClient

__all__ = ["LATENCY_WINDOW", "ArmRuntime", "note_latency", "set_mode"]

#: Latencies kept per arm for the status line's median (the newest ones).
LATENCY_WINDOW = 4096


@dataclass
class ArmRuntime:
    """Everything the loop keeps for one arm (mutable, owned by the daemon)."""

    name: str
    index: int
    channel: Transport
    decoder: RobotDecoder
    encoder: SensorEncoder
    control: ControlCycle
    mode: Mode = Mode.WAITING
    session: SessionState = field(default_factory=SessionState)
    last_result: CycleResult | None = None
    rejections: dict[str, int] = field(default_factory=dict)
    last_reject_log: dict[str, float] = field(default_factory=dict)
    cycles: int = 0
    replies: int = 0
    stale: int = 0
    missed: int = 0
    watchdogs: int = 0
    sessions: int = 0
    stop_replies: int = 0
    last_recv_ns: int = 0
    modes_seen: set[Mode] = field(default_factory=set)
    latencies_ns: Any = field(default_factory=lambda: np.zeros(LATENCY_WINDOW, dtype=np.int64))
    n_latencies: int = 0
    max_latency_ns: int = 0
    foreign_logged: int = 0
    last_drop_log: float = -math.inf
    sensor: NetFtClient | None = None
    contact_logged: dict[str, int] = field(default_factory=dict)
    contact_log_time: dict[str, float] = field(default_factory=dict)
    commands: ArmCommandState = field(default_factory=ArmCommandState)
    #: The robot's period, for the hybrid wait.
    period: PeriodLearner = field(default_factory=PeriodLearner)
    silence_reported: float = 0.0


def set_mode(arm: ArmRuntime, mode: Mode, events: EventLog) -> None:
    """Put ``arm`` in ``mode``; a change is an event."""
    if mode is arm.mode:
        return
    old = arm.mode
    arm.mode = mode
    arm.modes_seen.add(mode)
    if mode is Mode.CONVERGED:
        arm.commands.reached = True  # the movement is done: a session end no longer cuts it
    events.mode_change(
        arm.index, f"{arm.name}: mode {old.name.lower()} -> {mode.name.lower()}", old, mode
    )


def note_latency(arm: ArmRuntime, latency_ns: int) -> None:
    """Keep one receive-to-send latency for the status line and the summary."""
    arm.latencies_ns[arm.n_latencies % LATENCY_WINDOW] = latency_ns
    arm.n_latencies += 1
    if latency_ns > arm.max_latency_ns:
        arm.max_latency_ns = latency_ns
