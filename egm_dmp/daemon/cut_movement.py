"""A movement cut short by the end of an EGM session, with the RWS supervisor running
(``[rws] cut_movement``).

A session ends when RAPID stops (a fault, an operator's stop) or the robot falls silent
longer than ``daemon.watchdog_timeout``; the supervisor then restarts RAPID and a new
session begins. At the first message of that session, before its first cycle, the daemon
decides what happens to the movement the arm had when the old session ended:

=========  =====================================================================
hold       (default) the movement is dropped and the arm holds its measured pose;
           movements queued behind it wait too. Nothing moves until the operator
           commands a movement (``ctl start``, ``goal``, ``queue``); ``ctl start``
           is then taken although movements are queued (they follow it), ``stop``
           clears them.
restart    the cut DMP (its goal as last commanded) runs again from the measured
           pose, after the session's initial hold; the queue follows it as before.
drop       the movement and the queue are forgotten; the arm holds.
=========  =====================================================================

A movement counts as cut short when it is loaded and has not converged since it began
(an arm that regulates at its goal keeps doing so, as without a supervisor). A movement
that a ``stop`` was braking is dropped whatever the policy. Without the supervisor the
daemon keeps its behaviour at any new session: the movement goes on, or restarts from the
measured pose when the arm is farther than ``daemon.restart_tolerance`` from it.

Each decision is a session event (``right: movement h cut short by the end of session 1:
held ...``) and the latest one is in ``ctl status`` (``"rws": {"cut_movement": {"policy",
"dmp", "action", "arms", "session"}}``).
"""

from __future__ import annotations

from typing import Any, Protocol

from egm_dmp.control.cycle import ControlCycle
from egm_dmp.daemon.commanding import ArmCommandState
from egm_dmp.daemon.events import EventLog
from egm_dmp.egm.session import SessionState
from egm_dmp.record.ring import EventKind

__all__ = ["CutMovements"]

_DONE = {
    "hold": "held at the measured pose; ctl start runs it again",
    "restart": "restarted from the measured pose",
    "drop": "dropped with the queue; the arm holds",
}


class _Arm(Protocol):
    name: str
    index: int
    control: ControlCycle
    commands: ArmCommandState
    session: SessionState
    sessions: int


class CutMovements:
    """Applies ``[rws] cut_movement`` at each new session and keeps the latest decision.

    Args:
        policy: ``"hold"``, ``"restart"`` or ``"drop"``.
        events: Where the decision is written (a session event).
    """

    def __init__(self, policy: str, events: EventLog) -> None:
        self.policy = policy
        self._events = events
        self.latest: dict[str, Any] = {"dmp": "", "action": "none", "arms": [], "session": 0}
        #: Decisions by action (held, restarted, dropped).
        self.counts: dict[str, int] = {}

    def snapshot(self) -> dict[str, Any]:
        """The ``"cut_movement"`` object of a status."""
        latest = self.latest
        return {"policy": self.policy, **latest, "arms": list(latest["arms"])}

    def on_session_start(self, arm: _Arm) -> None:
        """The first message of a new session arrived (before its first cycle)."""
        if arm.sessions <= 1:
            return  # the first session runs what was loaded for it
        control, cmd = arm.control, arm.commands
        if control.params is None or cmd.reached:
            return  # no movement, or one that had converged: not cut short
        dmp = cmd.dmp or "configured"
        if cmd.stopped or control.braking:
            action, text = "dropped", "dropped (a stop was braking it); the arm holds"
            self._forget(arm, clear_queue=False)
        elif self.policy == "restart":
            action, text = "restarted", _DONE["restart"]
            control.begin(control.params)  # re-anchored at the next running cycle's pose
            cmd.new_motion = False
        elif self.policy == "drop":
            action, text = "dropped", _DONE["drop"]
            self._forget(arm, clear_queue=True)
        else:
            action, text = "held", _DONE["hold"]
            self._forget(arm, clear_queue=False)
            cmd.held = True
        self.counts[action] = self.counts.get(action, 0) + 1
        session = arm.session.index
        latest = self.latest
        if latest["dmp"] == dmp and latest["action"] == action and arm.name not in latest["arms"]:
            latest["arms"].append(arm.name)  # the other arm of the same movement
        else:
            self.latest = {"dmp": dmp, "action": action, "arms": [arm.name], "session": session}
        queued = f"; queued: {', '.join(cmd.queue)}" if cmd.queue else ""
        self._events.info(
            arm.index,
            f"{arm.name}: movement {dmp} cut short by the end of session {session - 1}: "
            f'{text} (rws.cut_movement = "{self.policy}"){queued}',
            EventKind.SESSION,
        )

    @staticmethod
    def _forget(arm: _Arm, *, clear_queue: bool) -> None:
        arm.control.cancel()
        arm.commands.new_motion = False
        arm.commands.stopped = False
        if clear_queue:
            arm.commands.queue.clear()
