"""What the daemon does with a command from its command channel.

The channel (:mod:`egm_dmp.remote`) delivers verified requests; :class:`CommandHandler`
acts on them between two cycles of the loop and builds the answer. Every command names
an arm (``right``, ``left`` or ``both``); a command for ``both`` is checked for both
arms first and then applied to both in the same loop iteration, so that both arms start
on their next cycle.

=========  ===========================================================================
status     mode, DMP, phase, τ_a/τ, measured tool0 pose, goal, contact wrench, queue,
           session and counters of each arm
list       the DMP library
start      a DMP from the measured pose (its start re-anchored there) to its own goal or
           the given one, optionally with another duration (τ); refused while a
           movement runs or brakes, or movements are queued (``busy``: use ``goal``,
           ``queue`` or ``stop``; a start never drops the queue; a queue held after a
           session end cut a movement short, ``[rws] cut_movement = "hold"``, follows it)
goal       moves the goal of the running movement (filtered, ``control.goal_time_constant``);
           converged or holding, runs the arm's last DMP again to the new goal
stop       decelerates the joint reference to rest within the speed and acceleration
           limits, then holds; the queue is cleared
queue      movements that start, in order, each when the one before has converged (at
           once for an arm that holds with no movement); with a blend radius, each as
           soon as the one before is within the radius of its goal, from the pose,
           velocity and acceleration of the reference (``docs/blending.md``)
wait       answers ``done`` once the arm has converged or holds with nothing queued
=========  ===========================================================================

Every goal (a DMP's own included) is checked for reachability by an IK from the
measured joints, within the joint limits, before it is accepted
(:func:`egm_dmp.robot.reach.check_reachable`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from egm_dmp.control.blend import DEFAULT_RADIUS, check_radius
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.daemon.command_state import (
    ArmCommandState,
    CommandedArm,
    arm_status,
    library_entries,
)
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.remote import control_pb2 as pb
from egm_dmp.remote import wire
from egm_dmp.remote.server import ControlServer
from egm_dmp.remote.wire import Refusal
from egm_dmp.robot.reach import check_reachable

__all__ = ["ArmCommandState", "CommandHandler", "CommandedArm"]


_ARMS: dict[int, tuple[str, ...]] = {
    pb.ARM_RIGHT: ("right",),
    pb.ARM_LEFT: ("left",),
    pb.ARM_BOTH: ("right", "left"),
}
_Q_MEAS = LAYOUT.slice("q_meas")


class CommandHandler:
    """Acts on verified requests; owned by the daemon's loop.

    Args:
        library: The DMPs each arm can run, by arm name and DMP name (a two-arm
            movement is one name with a DMP for each arm).
        arms: The daemon's arms.
        session_of: The arm's current session index.
        kernels: The ``"kernels"`` object of the run summary, for a status (None: none).
    """

    def __init__(
        self,
        library: Mapping[str, Mapping[str, DmpParameters]],
        arms: Sequence[CommandedArm],
        session_of: Callable[[CommandedArm], int],
        kernels: Callable[[], Mapping[str, Any]] | None = None,
        rws: Callable[[], Mapping[str, Any]] | None = None,
        restart_session: Callable[[], bool] | None = None,
    ) -> None:
        self.arms = {a.name: a for a in arms}
        self.library = {name: dict(library.get(name, {})) for name in self.arms}
        self._session_of = session_of
        self._kernels = kernels
        self._rws = rws
        self._restart_session = restart_session
        #: Answered commands by kind, and refusals by reason.
        self.handled: dict[str, int] = {}
        self.refused: dict[str, int] = {}

    # -- the loop's hooks -----------------------------------------------------------------

    def serve(self, server: ControlServer) -> None:
        """Act on what the command channel holds; each answer goes back at once."""
        for incoming in server.receive():
            server.respond(incoming, self.handle(incoming.request))

    def new_motion(self, arm: CommandedArm) -> bool:
        """Whether a movement was commanded for ``arm`` since its last cycle (consumed)."""
        cmd = arm.commands
        if cmd.new_motion:
            cmd.new_motion = False
            return True
        return False

    def after_cycle(self, arm: CommandedArm) -> None:
        """Start the next queued movement once the arm has converged, or at once when it
        holds with no movement (a queue taken while a stop braked)."""
        cmd = arm.commands
        if not cmd.queue or cmd.new_motion or cmd.held or arm.control.braking:
            return
        if len(cmd.blends) != len(cmd.queue):  # a queue filled from elsewhere: stop-and-go
            cmd.blends = [None] * len(cmd.queue)
        resting = arm.mode is Mode.HOLDING and arm.control.params is None
        if arm.mode is Mode.CONVERGED or resting:
            name = cmd.queue.pop(0)
            cmd.blends.pop(0)
            self._begin(arm, self.library[arm.name][name], name)
            return
        radius = cmd.blends[0]
        control = arm.control
        if (
            radius is not None
            and arm.mode is Mode.RUNNING
            and control.params is not None
            and not control.blending
            and control.goal_distance() <= radius
        ):
            name = cmd.queue[0]
            reason = control.blend_into(self.library[arm.name][name])
            if reason is not None:  # this hand-over waits for convergence instead
                cmd.blends[0] = None
                cmd.blend_fallbacks[reason] = cmd.blend_fallbacks.get(reason, 0) + 1
                return
            cmd.queue.pop(0)
            cmd.blends.pop(0)
            cmd.dmp = name
            cmd.started += 1

    # -- requests -------------------------------------------------------------------------

    def handle(self, request: pb.Request) -> pb.Response:
        """Act on one request; the answer (``ok`` false with a reason for a refusal)."""
        kind = request.WhichOneof("command")
        response = pb.Response(id=request.id, ok=True)
        try:
            if kind is None:
                raise Refusal(wire.EMPTY, "the request names no command")
            arms = self._arms(request.arm, kind)
            if kind == "list":
                self._list(response)
            elif kind == "start":
                self._start(arms, request.start)
            elif kind == "goal":
                self._goal(arms, request.goal)
            elif kind == "stop":
                for arm in arms:
                    self._stop(arm)
            elif kind == "queue":
                blend = request.queue.blend if request.queue.HasField("blend") else None
                self._queue(arms, list(request.queue.names), blend)
            elif kind == "wait":
                response.done = all(self.idle(a) for a in arms)
            elif kind == "restart_session":
                if self._restart_session is None:
                    raise Refusal(
                        wire.NO_RWS, "the daemon runs no RWS supervisor (egm-dmp run --rws)"
                    )
                if not self._restart_session():
                    raise Refusal(wire.BUSY, "the RWS supervisor did not take the request")
            if kind in ("status", "wait", "start", "goal", "stop", "queue", "restart_session"):
                self._status(arms, response)
        except Refusal as exc:
            response = pb.Response(id=request.id, ok=False, reason=exc.reason, detail=exc.detail)
            self.refused[exc.reason] = self.refused.get(exc.reason, 0) + 1
        self.handled[kind or "none"] = self.handled.get(kind or "none", 0) + 1
        if response.arms and self._kernels is not None:  # a status: the kernels too
            k = self._kernels()
            response.kernels.path = k["path"]
            response.kernels.cycles_compiled = k["cycles_compiled"]
            response.kernels.cycles_reference = k["cycles_reference"]
            response.kernels.fallbacks = k["fallbacks"]
            if k["compile_seconds"] is not None:
                response.kernels.compile_seconds = k["compile_seconds"]
        if response.arms and self._rws is not None:
            r = self._rws()
            response.rws.state = str(r["state"])
            response.rws.restarts = int(r["restarts"])
            response.rws.last_cause = str(r["last_cause"] or "")
            cut = r.get("cut_movement")
            if cut:
                c = response.rws.cut_movement
                c.policy, c.dmp, c.action = cut["policy"], cut["dmp"], cut["action"]
                c.arms.extend(cut["arms"])
                c.session = int(cut["session"])
        return response

    def idle(self, arm: CommandedArm) -> bool:
        """Converged, or holding with nothing to run; nothing queued or pending."""
        cmd, control = arm.commands, arm.control
        queued = bool(cmd.queue) and not cmd.held  # a held queue waits for the operator
        if queued or cmd.new_motion or control.braking or control.goal_moving:
            return False
        if control.blending:
            return False
        if arm.mode is Mode.CONVERGED:
            return True
        return arm.mode is Mode.HOLDING and control.params is None

    def _arms(self, arm: int, kind: str) -> list[CommandedArm]:
        names = _ARMS.get(arm)
        if names is None:
            raise Refusal(wire.WRONG_ARM, f"unknown arm code {arm}")
        if kind in ("status", "list", "restart_session") and arm == pb.ARM_BOTH:
            return list(self.arms.values())
        missing = [n for n in names if n not in self.arms]
        if missing:
            raise Refusal(
                wire.WRONG_ARM,
                f"the daemon serves {', '.join(self.arms) or 'no arm'}, not {missing[0]}",
            )
        return [self.arms[n] for n in names]

    def _dmp(self, arm: CommandedArm, name: str) -> DmpParameters:
        params = self.library[arm.name].get(name)
        if params is None:
            known = ", ".join(sorted(self.library[arm.name])) or "none"
            raise Refusal(wire.UNKNOWN_DMP, f"{arm.name}: no DMP named {name!r} (library: {known})")
        return params

    def _check_goal(self, arm: CommandedArm, position: Any, orientation: Any) -> None:
        control = arm.control
        seed = np.array(control.telemetry[_Q_MEAS])
        position = np.asarray(position, dtype=np.float64)
        orientation = np.asarray(orientation, dtype=np.float64)
        result = check_reachable(control.model, position, orientation, seed, control.config.limits)
        if not result.ok:
            raise Refusal(
                wire.UNREACHABLE,
                f"{arm.name}: goal {np.round(position, 4).tolist()} "
                f"{np.round(orientation, 4).tolist()}: {result.reason} (IK error "
                f"{result.error_position * 1e3:.1f} mm, {result.error_orientation:.3f} rad)",
            )

    def _ready(self, arm: CommandedArm) -> None:
        if arm.mode in (Mode.WAITING, Mode.STOPPING):
            raise Refusal(wire.NO_ROBOT, f"{arm.name}: {arm.mode.name.lower()}")

    def _busy(self, arm: CommandedArm) -> bool:
        control = arm.control
        if control.braking or arm.commands.new_motion:
            return True
        return arm.mode is Mode.RUNNING and control.params is not None

    def _start(self, arms: list[CommandedArm], start: pb.Start) -> None:
        position = wire.position_or_none(start.goal_position, "goal_position")
        orientation = wire.orientation_or_none(start.goal_orientation, "goal_orientation")
        duration = wire.check_duration(start.duration)
        planned = []
        for arm in arms:
            params = self._dmp(arm, start.name)
            self._ready(arm)
            if self._busy(arm):
                raise Refusal(wire.BUSY, f"{arm.name}: a movement is running (goal, queue or stop)")
            if arm.commands.queue and not arm.commands.held:
                # A start would drop them (the user clears them by stop); a held queue
                # waits for a commanded movement and follows it.
                queued = ", ".join(arm.commands.queue)
                raise Refusal(
                    wire.BUSY, f"{arm.name}: movements are queued ({queued}); stop clears the queue"
                )
            if position is not None or orientation is not None:
                params = params.with_goal(position, orientation)
            if duration is not None:
                params = params.with_tau(duration)
            self._check_goal(arm, params.goal_position, params.goal_orientation)
            planned.append((arm, params))
        for arm, params in planned:
            self._begin(arm, params, start.name)

    def _goal(self, arms: list[CommandedArm], goal: pb.Goal) -> None:
        position = wire.position_or_none(goal.position, "position")
        orientation = wire.orientation_or_none(goal.orientation, "orientation")
        if position is None and orientation is None:
            raise Refusal(wire.BAD_VALUE, "a goal needs a position, an orientation or both")
        planned: list[tuple[CommandedArm, DmpParameters | None, Any, Any]] = []
        for arm in arms:
            self._ready(arm)
            control = arm.control
            if control.braking:
                raise Refusal(wire.BUSY, f"{arm.name}: stopping")
            if control.params is not None and arm.mode is not Mode.CONVERGED:
                cur_p, cur_q = control.goal
                p = cur_p if position is None else position
                q = cur_q if orientation is None else orientation
                self._check_goal(arm, p, q)
                planned.append((arm, None, p, q))
                continue
            name = arm.commands.dmp
            if not name:
                raise Refusal(wire.UNKNOWN_DMP, f"{arm.name}: no movement has run yet")
            # The converged movement itself (its duration kept), else the last one's DMP.
            base = control.params if control.params is not None else self._dmp(arm, name)
            params = base.with_goal(position, orientation)
            self._check_goal(arm, params.goal_position, params.goal_orientation)
            planned.append((arm, params, None, None))
        for arm, again, p, q in planned:
            if again is None:
                arm.control.move_goal(p, q)
            else:
                self._begin(arm, again, arm.commands.dmp)

    def _stop(self, arm: CommandedArm) -> None:
        cmd = arm.commands
        cmd.queue.clear()
        cmd.blends.clear()
        cmd.held = False
        if arm.mode in (Mode.RUNNING, Mode.CONVERGED) and not cmd.new_motion:
            cmd.stopped = True
            arm.control.brake()  # moving (or regulating): decelerate to rest
        else:  # not moving yet: nothing to decelerate
            cmd.new_motion = False
            arm.control.cancel()

    def _queue(self, arms: list[CommandedArm], names: list[str], blend: float | None) -> None:
        if not names:
            raise Refusal(wire.BAD_VALUE, "queue needs at least one DMP name")
        if blend is not None:
            radius = DEFAULT_RADIUS if blend == 0.0 else blend  # 0: the default radius
            problem = check_radius(radius)
            if problem is not None:
                raise Refusal(wire.BAD_VALUE, problem)
            blend = float(radius)
        for arm in arms:
            for name in names:
                params = self._dmp(arm, name)
                if blend is not None:  # a blend hands over without a stop to check at
                    self._check_goal(arm, params.goal_position, params.goal_orientation)
            self._ready(arm)
        for arm in arms:
            cmd = arm.commands
            if len(cmd.blends) != len(cmd.queue):
                cmd.blends = [None] * len(cmd.queue)
            if self.idle(arm) and (not cmd.queue or cmd.held):
                cmd.queue.extend(names)  # behind a held queue: its first one starts now
                cmd.blends.extend([blend] * len(names))
                first = cmd.queue.pop(0)
                cmd.blends.pop(0)  # the hand-over into the first: none, it starts now
                self._begin(arm, self._dmp(arm, first), first)
            else:
                cmd.queue.extend(names)
                cmd.blends.extend([blend] * len(names))

    def _begin(self, arm: CommandedArm, params: DmpParameters, name: str) -> None:
        arm.control.begin(params)
        cmd = arm.commands
        cmd.dmp = name
        cmd.new_motion = True
        cmd.started += 1
        cmd.reached = cmd.stopped = cmd.held = False

    # -- answers --------------------------------------------------------------------------

    def _status(self, arms: Sequence[CommandedArm], response: pb.Response) -> None:
        del response.arms[:]
        for arm in arms:
            response.arms.append(self.arm_status(arm))

    def arm_status(self, arm: CommandedArm) -> pb.ArmStatus:
        """One arm's status message."""
        return arm_status(arm, self._session_of(arm))

    def _list(self, response: pb.Response) -> None:
        library_entries(self.library, response)

    def counters(self) -> dict[str, Any]:
        """What the handler did, for the summary."""
        return {
            "handled": dict(self.handled),
            "refused": dict(self.refused),
            "blends": {name: arm.control.blends for name, arm in self.arms.items()},
            "blend_fallbacks": {
                name: dict(arm.commands.blend_fallbacks) for name, arm in self.arms.items()
            },
        }
