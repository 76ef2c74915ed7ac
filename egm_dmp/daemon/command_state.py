"""What the command channel keeps per arm, the part of an arm a command looks at, and the
answers built from them (``status``, ``list``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from egm_dmp.control.cycle import ControlCycle
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.remote import control_pb2 as pb

__all__ = ["ArmCommandState", "CommandedArm", "arm_status", "library_entries"]

_Y_A = LAYOUT.slice("y_a")
_Q_A = LAYOUT.slice("q_a")
_WRENCH = LAYOUT.slice("wrench")
_TAU_A = LAYOUT.index("tau_a")


@dataclass
class ArmCommandState:
    """What the command channel keeps for one arm."""

    #: The DMP of the latest movement begun (kept after it ends, for a later ``goal``).
    dmp: str = ""
    queue: list[str] = field(default_factory=list)
    #: The blend radius [m] of each queued movement's hand-over (None: stop-and-go).
    blends: list[float | None] = field(default_factory=list)
    new_motion: bool = False
    started: int = 0
    #: Blended hand-overs that fell back to stop-and-go, by reason.
    blend_fallbacks: dict[str, int] = field(default_factory=dict)
    #: The movement begun last has converged (set by the mode change to converged).
    reached: bool = False
    #: A ``stop`` was taken since the movement began.
    stopped: bool = False
    #: A movement a session end cut short was held (``[rws] cut_movement = "hold"``): the
    #: queue waits until a movement is commanded.
    held: bool = False


class CommandedArm(Protocol):
    """The part of the daemon's per-arm runtime a command looks at."""

    name: str
    mode: Mode
    control: ControlCycle
    commands: ArmCommandState
    cycles: int
    replies: int
    missed: int
    stale: int
    watchdogs: int
    sessions: int
    rejections: dict[str, int]


def arm_status(arm: CommandedArm, session: int) -> pb.ArmStatus:
    """One arm's status message (``session``: its current session index)."""
    control = arm.control
    buf = control.telemetry
    state = control.loop_state
    run = control.run_params
    params = control.params
    mode = "braking" if control.braking else arm.mode.name.lower()
    has_motion = params is not None
    phase = tau = tau_a = tau_ratio = 0.0
    if params is not None and (run is None or state is None):
        # Begun, its first running cycle still to come: at its start, not slowed.
        phase, tau, tau_a, tau_ratio = 1.0, params.tau, params.tau, 1.0
    elif params is not None and run is not None and state is not None:
        phase, tau = state.x, run.tau
        tau_a = float(buf[_TAU_A])
        tau_ratio = tau_a / tau
    goal_p, goal_q = control.goal if has_motion else (np.zeros(3), np.zeros(4))
    return pb.ArmStatus(
        arm=arm.name,
        mode=mode,
        dmp=arm.commands.dmp if has_motion else "",
        phase=phase,
        tau_ratio=tau_ratio,
        tau_a=tau_a,
        tau=tau,
        position=buf[_Y_A].tolist(),
        orientation=buf[_Q_A].tolist(),
        goal_position=goal_p.tolist() if has_motion else [],
        goal_orientation=goal_q.tolist() if has_motion else [],
        wrench=buf[_WRENCH].tolist(),
        queue=list(arm.commands.queue),
        session=session,
        converged=arm.mode is Mode.CONVERGED and has_motion and not control.braking,
        counters={
            "cycles": arm.cycles,
            "replies": arm.replies,
            "missed": arm.missed,
            "stale": arm.stale,
            "watchdogs": arm.watchdogs,
            "sessions": arm.sessions,
            "rejected": sum(arm.rejections.values()),
            "safety_events": control.safety_events,
            "limiter_clamps": control.limiter_clamps,
            "movements": arm.commands.started,
        },
    )


def library_entries(
    library: Mapping[str, Mapping[str, DmpParameters]], response: pb.Response
) -> None:
    """The ``list`` answer: one entry per arm and DMP (a two-arm movement's DMPs differ
    by arm)."""
    for arm, dmps in library.items():
        for name in sorted(dmps):
            p = dmps[name]
            response.library.append(
                pb.DmpInfo(
                    name=name,
                    arm=arm,
                    tau=p.tau,
                    start_position=p.start_position.tolist(),
                    start_orientation=p.start_orientation.tolist(),
                    goal_position=p.goal_position.tolist(),
                    goal_orientation=p.goal_orientation.tolist(),
                )
            )
