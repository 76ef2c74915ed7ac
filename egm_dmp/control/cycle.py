"""One control cycle of one arm: plain feedback in, checked joint references out.

This is the paper's block diagram for one EGM tick. The daemon, the offline simulator
(:func:`egm_dmp.offline.simulator.simulate` with a joint-space arm) and the tests all
run it; it does no I/O. Per cycle:

1. measured state (:class:`~egm_dmp.control.feedback.FeedbackEstimator`): ``q``,
   ``q̇`` by a (optionally low-passed) finite difference over the robot's own clock,
   and the period; the TCP pose by the model's FK;
2. contact wrench (:class:`~egm_dmp.control.contact.ContactSensing`, ``wrench.source``):
   from the torque reading (:class:`egm_dmp.robot.wrench.ContactEstimator`, the reading
   aligned with ``q̇`` by
   :meth:`~egm_dmp.control.feedback.FeedbackEstimator.aligned_torque`) or from a
   force/torque sensor's reading (:attr:`Feedback.force`, at the measured orientation) →
   load-disturbance acceleration, plus any disturbance the caller injects (the paper's
   scripted push). Without a usable input the wrench is zero and ``contact`` false;
3. the temporally coupled DMP with PD and feedforward (:func:`egm_dmp.dmp.coupling.step`)
   → ``ÿ_r``, ``ω̇_r`` (Eqs. our_ddoty, our_dotomega), plus the disturbance; the DMP and
   its error filter are advanced over the period by ``daemon.dmp_substeps`` sub-steps of
   the explicit midpoint rule (two evaluations of the right-hand side each). The PD's
   "actual" state is chosen by ``daemon.pd_state`` (below);
4. acceleration-level IK (:func:`egm_dmp.robot.ik.ik_step`) → ``(q_r, q̇_r)``;
5. command limits (:class:`~egm_dmp.control.limiter.CommandLimiter`): finite, speed,
   acceleration with a ramp-in after a session start, position. A violation is
   clamped, or the cycle holds; it is counted, and never reaches the robot;
6. telemetry and ξ (:class:`~egm_dmp.control.views.TelemetryViews`).

The PD's actual state (``daemon.pd_state``):

* ``"reference"`` (default): ``y_a, q_a = FK(q_r)`` and ``[ẏ_a; ω_a] = J(q_r) q̇_r``
  of the joint reference this cycle integrates. This is the paper's model (the
  robot with its internal controller is a double integrator, ÿ_a = ÿ_r) and its
  experiment (contact enters only as the estimated load disturbance). The
  measured pose is supervised: a tracking error above ``limits.max_pose_error``
  holds the arm. With ``coupling.measured_deviation`` (default) that error is the
  measured pose against the reference delayed by the controller's estimated lag,
  and it also slows the DMP down (:mod:`egm_dmp.control.deviation`). Against an
  ideal robot (egm-sim ``--ideal``) the daemon's run is the offline simulation with
  the joint-space arm, sample by sample.
* ``"measured"``: FK of the measured joints and ``J q̇`` of their finite
  difference. The loop then closes through the servo's lag, which the paper's
  model leaves out and which eats into the PD's phase margin. Offered for robots
  whose servo lag is negligible, or for experiments; not the default.

``docs/control-cycle.md`` has the measurements behind both descriptions.

Modes (chosen by the caller, see :mod:`egm_dmp.control.modes`): HOLDING sends
the measured joints at zero speed and re-anchors the joint-reference
integrator on them; RUNNING and CONVERGED run the loop above; STOPPING brakes
a moving reference to rest within the joint speed and acceleration limits (as a
commanded stop) and then holds it at zero speed.

Lifecycle of the DMP: on the first running cycle the DMP start is re-anchored
at the measured pose (``params.with_start``), or the DMP starts converged at its
goal (``daemon.start_converged``). When a session resumes, the DMP state is kept
if the pose is within ``daemon.restart_tolerance`` of the coupled pose (the
temporal coupling absorbs the gap); otherwise the DMP restarts from the pose.

Commanded motion (the daemon's command channel): :meth:`ControlCycle.begin` makes a
DMP the next movement (re-anchored at the pose of the next running cycle);
:meth:`ControlCycle.move_goal` moves the goal of the running movement through a
:class:`~egm_dmp.control.goal.GoalFilter` (first order on the position, the geodesic
equivalent on the orientation), the state re-expressed against the filtered goal
each cycle by :func:`egm_dmp.dmp.coupling.retarget` with the forcing term's scale
frozen at the movement's start; :meth:`ControlCycle.brake` decelerates the joint
reference to rest within the speed and acceleration limits
(:class:`~egm_dmp.control.brake.Brake`), after which the arm has no movement and
the mode machine holds it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from egm_dmp.config import Config
from egm_dmp.control import compiled
from egm_dmp.control.blend import BlendOffset, blended_start, pose_distance
from egm_dmp.control.brake import Brake
from egm_dmp.control.contact import ContactSensing, ContactState
from egm_dmp.control.deviation import MeasuredDeviation
from egm_dmp.control.feedback import NOMINAL_PERIOD, Feedback, FeedbackEstimator
from egm_dmp.control.goal import GoalFilter
from egm_dmp.control.limiter import CommandLimiter
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.control.timescale import LimitTimeScale, coupling_rate, dmp_share
from egm_dmp.control.views import TelemetryViews
from egm_dmp.dmp import compiled as dmp_compiled
from egm_dmp.dmp import coupling, jit
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.errors import EgmDmpError, ModelError, SafetyLimitExceeded
from egm_dmp.robot.ik import IkConfig, JointReference, ik_constants, ik_step
from egm_dmp.robot.kinematics import ArmModel, pose_of
from egm_dmp.robot.wrench import ContactEstimator, SensorContactEstimator, WrenchConfig

__all__ = ["NOMINAL_PERIOD", "ControlCycle", "CycleResult", "Feedback", "StepTrace"]

FloatArray = NDArray[np.float64]


class CycleResult(NamedTuple):
    """The outcome of one cycle (a named tuple: the cheapest immutable record to build).

    Attributes:
        q_ref: Joint position reference to send (7,) [rad], chain order.
        qd_ref: Joint speed reference to send (7,) [rad/s].
        converged: Every component of ξ is below the convergence tolerance.
        diverged: ξ is well outside the tolerance (leave CONVERGED).
        pose_error: ‖y_a − y_c‖ [m] (0 when not running).
        tau_a: Adaptive time constant [s] (0 when not running).
        limited: A safety clamp acted on this command.
        held: The cycle held instead of tracking (fault or safety).
    """

    q_ref: FloatArray
    qd_ref: FloatArray
    converged: bool
    diverged: bool
    pose_error: float
    tau_a: float
    limited: bool
    held: bool


class StepTrace(NamedTuple):
    """The coupled step of the latest running cycle (for simulators and tests).

    Attributes:
        state: DMP state at the start of the step.
        measured: The pose and twist the PD closed on.
        output: What :func:`egm_dmp.dmp.coupling.step` returned.
    """

    state: coupling.LoopState
    measured: coupling.Measured
    output: coupling.StepOutput


class ControlCycle:
    """The per-arm controller state and its cycle function.

    Args:
        model: Kinematic model of the arm.
        config: The validated configuration.
        params: The DMP to execute, or None for hold-only (recording).
        arm_index: Telemetry ``arm`` slot (0 right, 1 left).
        velocity_cutoff: Low-pass cut-off of the finite-difference joint speed
            [Hz]; default ``config.daemon.velocity_cutoff``.
        substeps: Midpoint-rule sub-steps of the coupled DMP per cycle; default
            ``config.daemon.dmp_substeps``.

    Attributes:
        telemetry: The telemetry vector (:data:`~egm_dmp.control.telemetry.LAYOUT`),
            refilled in place by every cycle.
        feedback: The joint-state estimator.
        limiter: The command limits.
        contact: The contact input (``wrench.source``; ``"none"`` without a ``[wrench]``
            section).
        estimator: Its estimator (None for ``"none"``).
        safety_events: Commands clamped or replaced by a hold so far.
        limiter_clamps: Commands the limiter clamped so far (the safety net's share of
            :attr:`safety_events`; with ``limits = "time_scale"`` it should rarely act).
        fault_holds: Cycles held because the loop produced no valid command.
        dmp_restarts: Times the DMP was (re)started from the measured pose.
        tau_extra: External term ``c`` of the shared τ_a (set by the daemon to the
            other arm's latest ``k_c e_pᵀe_p + k_c,o e_oᵀe_o``; 0 = not shared).
        last_error_sq: ``(e_pᵀe_p, e_oᵀe_o)`` after the latest cycle [m², rad²].
    """

    #: Whether a running cycle may take the fused kernel
    #: (:data:`egm_dmp.control.compiled.CYCLE`, ``docs/control-cycle.md``) when the compiled
    #: kernels are selected (:data:`egm_dmp.dmp.jit.use_compiled`); False: the per-stage
    #: kernels. Set on an instance to compare the two.
    fused: bool = True

    def __init__(
        self,
        model: ArmModel,
        config: Config,
        params: DmpParameters | None,
        *,
        arm_index: int = 0,
        velocity_cutoff: float | None = None,
        substeps: int | None = None,
    ) -> None:
        daemon = config.daemon
        self.model = model
        self.config = config
        self.params = params
        if params is not None:
            _ = params.step_constants  # build the cached tables now, not in the loop
        self.gains: coupling.CouplingGains = config.coupling or coupling.CouplingGains()
        self.ik_config: IkConfig = config.ik or IkConfig()
        self.contact = ContactSensing(
            model,
            config.wrench if config.wrench is not None else WrenchConfig(source="none"),
            hold_before_start=daemon.hold_before_start,
        )
        self.estimator: ContactEstimator | SensorContactEstimator | None = self.contact.estimator
        self._torque_source = self.contact.source == "torque"
        self.substeps = daemon.dmp_substeps if substeps is None else substeps
        cutoff = daemon.velocity_cutoff if velocity_cutoff is None else velocity_cutoff
        self.feedback = FeedbackEstimator(cutoff, daemon.torque_alignment)
        self.limiter = CommandLimiter(model, config.limits)
        # Limit-aware time scaling (coupling.limits = "time_scale"); with "clip" the limit
        # ratios are only measured.
        self.time_scale = LimitTimeScale(
            self.limiter._vmax,
            config.limits.joint_accel_limit,
            adapts=self.gains.limits == "time_scale",
        )
        self._scaling = self.time_scale.adapts
        self.telemetry = LAYOUT.new_buffer()
        self.telemetry[LAYOUT.index("arm")] = arm_index
        self._views = TelemetryViews(self.telemetry)
        self._reference_pd = daemon.pd_state == "reference"
        # The measured deviation from the delayed reference (docs/control-cycle.md).
        self.deviation: MeasuredDeviation | None = None
        if self._reference_pd and self.gains.measured_deviation:
            self.deviation = MeasuredDeviation(self.gains)
        self._max_pose_error = config.limits.max_pose_error
        self._tol = daemon.convergence_tolerance
        self.safety_events = 0
        self.limiter_clamps = 0
        self.fault_holds = 0
        # Joint-reference integrator, DMP and session.
        self._ref = JointReference.at_rest(np.zeros(7))
        self._sent = JointReference.at_rest(np.zeros(7))
        self._q_pref = np.zeros(7)
        self._run_params: DmpParameters | None = None
        # The DMP state: an object, or (after a fused cycle) the fused arrays, turned into
        # an object when asked for (the _state property).
        self._state_obj: coupling.LoopState | None = None
        self._obj_stale = False  # the fused arrays hold a newer state than _state_obj
        self._flat_stale = True  # _state_obj is newer than the fused arrays
        self._session_time = 0.0
        self._resume_check = False
        self.dmp_restarts = 0
        self._zero7 = np.zeros(7)
        self._xdd = np.zeros(6)
        self.tau_extra = 0.0
        self._extra_prev = 0.0
        self._error_sq = (0.0, 0.0)
        self._norms: list[float] = []
        # (state, measured, output) of the latest step: a plain tuple is the cheapest to keep.
        self._trace: tuple[coupling.LoopState, coupling.Measured, coupling.StepOutput] | None
        self._trace = None
        # The fused cycle's arrays (None: this configuration always takes the stages), and
        # whether the trace, ξ's norms and the errors of the latest step are in them.
        self._fz = _Fused.of(self)
        self._trace_fused = False
        self._errors_fused = False
        self._norms_fused = False
        self._loop_t = 0.0
        # Commanded motion: the goal filter and the brake (module docstring).
        self._goal = GoalFilter(config.control.goal_time_constant)
        self._brake: Brake | None = None
        # A blended hand-over's virtual goal, on its way back to the goal (docs/blending.md).
        self._blend: BlendOffset | None = None
        #: Movements begun by a blended hand-over.
        self.blends = 0
        if params is not None:
            self._goal.reset(params.goal_position, params.goal_orientation)

    # -- lifecycle -------------------------------------------------------------------------

    @property
    def run_params(self) -> DmpParameters | None:
        """The DMP as re-anchored at the start pose (None before the first run)."""
        return self._run_params

    @property
    def _state(self) -> coupling.LoopState | None:
        if self._obj_stale:
            assert self._fz is not None
            self._state_obj = self._fz.loop_state(self._loop_t)
            self._obj_stale = False
        return self._state_obj

    @_state.setter
    def _state(self, value: coupling.LoopState | None) -> None:
        self._state_obj = value
        self._obj_stale = False
        self._flat_stale = True

    @property
    def loop_state(self) -> coupling.LoopState | None:
        """Current DMP and filter state (None before the first run)."""
        return self._state

    @property
    def last_error_sq(self) -> tuple[float, float]:
        """``(e_pᵀe_p, e_oᵀe_o)`` after the latest cycle [m², rad²]."""
        if self._errors_fused:
            assert self._fz is not None
            return self._fz.error_sq()
        return self._error_sq

    @property
    def session_time(self) -> float:
        """Robot time since the session started [s]."""
        return self._session_time

    @property
    def last_reference(self) -> JointReference:
        """The last reference produced."""
        return self._sent

    @property
    def last_step(self) -> StepTrace | None:
        """The coupled step of the latest running cycle (None before the first)."""
        if self._trace_fused:
            assert self._fz is not None
            return StepTrace(*self._fz.trace())
        return None if self._trace is None else StepTrace(*self._trace)

    @property
    def xi_norms(self) -> tuple[float, ...]:
        """Norms of the ξ components of the latest running cycle, in
        :data:`~egm_dmp.control.telemetry.XI_COMPONENTS` order (empty before the first)."""
        if self._norms_fused:
            assert self._fz is not None
            return self._fz.norms()
        return tuple(self._norms)

    def check_plausible(self, q: ArrayLike) -> None:
        """Refuse measured joints ``q`` the arm cannot have (see
        :meth:`~egm_dmp.control.limiter.CommandLimiter.check_plausible`).

        Raises:
            ProtocolError: reason ``out_of_range``.
        """
        self.limiter.check_plausible(q)

    def start_session(self, feedback: Feedback) -> None:
        """Re-anchor on a new session: estimators, joint integrator, session clock."""
        self.feedback.reset(feedback)
        q = np.array(feedback.q, dtype=np.float64)
        # The shared-τ rate restarts too: a pause's change is not a one-tick rate.
        self._extra_prev = self.tau_extra
        self._ref = JointReference.at_rest(q)
        self._sent = JointReference.at_rest(q)
        self._session_time = 0.0
        self._resume_check = self._state is not None
        self.contact.start_session(q)
        if self.deviation is not None:  # the path the daemon selected, from this session on
            self.deviation.use_kernel(jit.use_compiled)

    # -- commanded motion ------------------------------------------------------------------

    @property
    def braking(self) -> bool:
        """A commanded stop is decelerating the reference."""
        return self._brake is not None

    @property
    def goal_moving(self) -> bool:
        """The filtered goal has not yet reached the commanded one."""
        return self._goal.moving

    @property
    def goal(self) -> tuple[FloatArray, FloatArray]:
        """The commanded goal ``(position, orientation)`` of the movement (its target, when
        the goal is moving)."""
        return self._goal.target_position, self._goal.target_orientation

    def begin(self, params: DmpParameters) -> None:
        """Make ``params`` the next movement: it starts on the next running cycle,
        re-anchored at the pose of that cycle, toward ``params``' goal."""
        # Derived here, between two cycles, not in the first running cycle: the step
        # constants and the compiled kernel's arrays of its phase table (a re-anchored
        # copy shares the table).
        dmp_compiled.constants_of(params.step_constants)
        self.params = params
        self._state = None
        self._run_params = None
        self._brake = None
        self._blend = None
        self._goal.reset(params.goal_position, params.goal_orientation)

    @property
    def blending(self) -> bool:
        """A blended hand-over's virtual goal has not yet returned to the goal."""
        return self._blend is not None

    def goal_distance(self) -> float:
        """The coupled pose's distance to the commanded goal, the blend radius's measure
        (:func:`egm_dmp.control.blend.pose_distance`) [m]; inf without a running DMP."""
        state = self._state
        if state is None or self.params is None:
            return math.inf
        p, q = self.goal
        return pose_distance(state.y_c, state.q_c, p, q)

    def blend_into(self, params: DmpParameters) -> str | None:
        """Make ``params`` the movement now, started from the running DMP's coupled pose,
        velocity and acceleration (``docs/blending.md``); the first cycle after this one
        runs it. None when done; else why not (the running movement is kept)."""
        state, old = self._state, self._run_params
        if self._brake is not None or state is None or old is None or self.last_step is None:
            return "not_running"
        ref = self._sent
        if not (np.all(np.isfinite(ref.q)) and np.all(np.isfinite(ref.qd))):
            return "not_running"
        _ = params.step_constants
        # What the next cycle's PD closes on (the reference PD's actual state).
        y_a, q_a, jac, _drift = self.model.pose_and_task_terms(ref.q, ref.qd)
        twist = jac @ ref.qd
        measured = coupling.Measured(y_a, q_a, twist[:3], twist[3:])
        extra = self.tau_extra
        rate = 0.0
        if self.deviation is not None:
            extra += self.deviation.term
            rate += self.deviation.term_rate
        # The running DMP's next cycle: its reference acceleration and coupled twist (with
        # the time scaling's term, which the new movement starts without).
        scale = self.time_scale
        ahead = coupling.step(
            old, self.gains, state, measured, NOMINAL_PERIOD, substeps=self.substeps,
            tau_extra=extra + scale.term if self._scaling else extra,
            tau_extra_rate=rate + scale.term_rate if self._scaling else rate,
        )  # fmt: skip
        start = blended_start(
            params, self.gains, (state.y_c, state.q_c),
            np.concatenate([ahead.yd_c, ahead.w_c]),
            np.concatenate([ahead.ydd_r, ahead.wd_r]),
            tau_extra=extra, tau_extra_rate=rate, errors=(state.e_p, state.e_o),
            measured=measured, substeps=self.substeps,
        )  # fmt: skip
        if start is None:
            return "start_infeasible"
        self.params = params
        self._run_params = start.params
        self._state = start.state
        self._goal.reset(params.goal_position, params.goal_orientation)
        self._blend = start.offset
        self._extra_prev = self.tau_extra
        self.time_scale.reset()
        self.blends += 1
        return None

    def _blend_step(
        self, params: DmpParameters, state: coupling.LoopState, dt: float
    ) -> tuple[DmpParameters, coupling.LoopState]:
        """The running DMP re-goaled on the blend's virtual goal of this cycle."""
        blend = self._blend
        assert blend is not None
        goal_p, goal_q = self._goal.position, self._goal.orientation
        if blend.done:
            self._blend = None
            p, q = goal_p, goal_q
        else:
            p, q = blend.goal(goal_p, goal_q, dt)
        params, state = coupling.retarget(params, state, p, q)
        self._run_params = params
        self._state = state
        return params, state

    def move_goal(self, position: FloatArray | None, orientation: FloatArray | None) -> None:
        """Move the running movement's goal; the coupled loop follows the filtered goal.

        Later re-anchorings (a session resuming far from the coupled pose) use the new goal.
        """
        if self.params is None:
            raise ValueError("no movement to move the goal of")
        self._goal.set_target(position, orientation)
        self.params = self.params.with_goal(
            self._goal.target_position, self._goal.target_orientation
        )

    def brake(self) -> None:
        """Decelerate the joint reference to rest within the limits, then have no movement."""
        if self.params is None or self._brake is not None:
            return
        self._brake = self._planned_brake()
        if self._brake is None:  # no reference to brake from: drop the movement, hold
            self.cancel()

    def _planned_brake(self) -> Brake | None:
        """A brake from the reference last sent; None if that is not one to brake from
        (not finite: never sent)."""
        brake = Brake(self.model, self.config.limits)
        try:
            brake.start(self._sent.q, self._sent.qd)
        except ValueError:
            return None
        return brake

    def cancel(self) -> None:
        """Drop the movement at once (an arm that is not moving: holding or waiting).

        A goal still on its way through the filter goes with the movement: only a
        running cycle steps the filter, so a filter left moving would stay so for good
        (and the arm would never count as idle).
        """
        self.params = None
        self._state = None
        self._run_params = None
        self._brake = None
        self._blend = None
        self._trace = None
        self._trace_fused = False
        self._goal.settle()

    def _brake_step(self, q: FloatArray, dt: float) -> CycleResult:
        assert self._brake is not None
        q_ref, qd_ref, done = self._brake.step(dt)
        self._views.record_measured_pose(*self.model.fk(q))
        scale, views = self.time_scale, self._views
        scale.measure(qd_ref, self._sent.qd, dt)  # the brake's command against the limits
        views.limit_ratio[0] = scale.speed_ratio
        views.limit_ratio[1] = scale.accel_ratio
        views.limit_bound[0] = scale.bound
        self._ref = JointReference(q_ref, qd_ref)  # fresh arrays of the brake's
        self._sent = self._ref
        if done:  # at rest: no movement left
            self.cancel()
        return self._finish()

    def _stopping_step(self, q: FloatArray, dt: float) -> CycleResult:
        """A cycle of the daemon's shutdown: a moving reference is braked to rest within
        the limits (as a commanded stop), a reference at rest is held."""
        if self._brake is None and self._sent.qd.any():
            self._brake = self._planned_brake()
            if self._brake is None:  # not a reference to brake from: hold the pose
                self._sent = JointReference.at_rest(q)
        if self._brake is not None:
            return self._brake_step(q, dt)
        self._views.record_measured_pose(*self.model.fk(q))
        self._sent = JointReference(self._sent.q, self._zero7)
        return self._finish()

    def _restart_dmp(self, y_a: FloatArray, q_a: FloatArray, q: FloatArray) -> None:
        assert self.params is not None
        self._extra_prev = self.tau_extra
        self.time_scale.reset()
        self._blend = None
        # Starting from the pose: the DMP runs to the commanded goal itself, no filter.
        self._goal.reset(self.params.goal_position, self.params.goal_orientation)
        if self.config.daemon.start_converged:
            self._run_params = self.params
            self._state = coupling.converged_state(self.params)
        else:
            self._run_params = self.params.with_start(y_a, q_a)
            self._state = coupling.initial_state(self._run_params)
        self._q_pref = q.copy()
        self.dmp_restarts += 1

    # -- the cycle -------------------------------------------------------------------------

    def cycle(
        self, feedback: Feedback, mode: Mode, *, disturbance: FloatArray | None = None
    ) -> CycleResult:
        """Compute the reference answering ``feedback`` in ``mode``; fills :attr:`telemetry`.

        Args:
            feedback: The newest valid feedback (never a rejected one).
            mode: The mode decided for this cycle.
            disturbance: A load-disturbance acceleration ``[m/s²; rad/s²]`` (6,) to add
                to the reference this cycle, besides the contact estimator's (the
                paper's scripted push); recorded in the ``disturbance`` telemetry.
        """
        q, qd, dt = self.feedback.measure(feedback)
        self._session_time += dt
        v = self._views
        t = feedback.time_s
        v.t_robot[0] = 0.0 if t is None else t
        v.seqno[0] = feedback.seqno
        v.mode[0] = int(mode)
        v.q_meas[:] = q
        v.torque[:] = math.nan if feedback.torques is None else feedback.torques
        if mode is Mode.STOPPING:
            return self._stopping_step(q, dt)
        if mode not in (Mode.RUNNING, Mode.CONVERGED) or self.params is None:
            self._brake = None
            return self._hold(q, feedback=feedback)
        if self._brake is not None:
            return self._brake_step(q, dt)
        try:
            return self._run(feedback, q, qd, dt, disturbance)
        except EgmDmpError:
            # SafetyLimitExceeded (non-finite IK, tracking), ModelError: never send, hold.
            self.fault_holds += 1
            self.safety_events += 1
            return self._hold(q, fault=True)

    def _hold(
        self, q: FloatArray, fault: bool = False, feedback: Feedback | None = None
    ) -> CycleResult:
        y_m, q_m = self.model.fk(q)
        self._views.record_measured_pose(y_m, q_m)
        self._hold_contact(feedback, q_m)
        self._ref = JointReference.at_rest(q)
        self._sent = self._ref
        if self.deviation is not None:
            self.deviation.restart()
        self._views.saturated[0] = float(fault)
        self._views.limit_ratio[:] = 0.0
        self._views.limit_bound[0] = 0.0
        self._views.tau_ratio[0] = 0.0
        return self._finish(limited=fault, held=fault)

    def _hold_contact(self, feedback: Feedback | None, q_m: FloatArray) -> None:
        """The contact input of a holding cycle: noted, the sensor tared if due; no wrench."""
        contact = self.contact
        if feedback is not None and contact.estimator is not None:
            sensor = contact.source != "torque"
            contact.hold(
                feedback.torques,
                feedback.force,
                quat.to_matrix(q_m) if sensor else None,
                self._session_time,
            )
        v = self._views
        v.wrench[:] = 0.0
        v.contact[0] = 0.0
        v.disturbance[:] = 0.0

    def _finish(
        self,
        *,
        converged: bool = False,
        diverged: bool = False,
        pose_error: float = 0.0,
        tau_a: float = 0.0,
        limited: bool = False,
        held: bool = False,
    ) -> CycleResult:
        """The result of a cycle that sends :attr:`_sent` (the defaults: not running)."""
        v = self._views
        sent = self._sent
        v.q_ref[:] = sent.q
        v.qd_ref[:] = sent.qd
        return CycleResult(
            q_ref=sent.q,
            qd_ref=sent.qd,
            converged=converged,
            diverged=diverged,
            pose_error=pose_error,
            tau_a=tau_a,
            limited=limited,
            held=held,
        )

    def _run(
        self,
        feedback: Feedback,
        q: FloatArray,
        qd: FloatArray,
        dt: float,
        disturbance: FloatArray | None,
        aligned: FloatArray | None = None,
    ) -> CycleResult:
        fz = self._fz
        if (
            aligned is None
            and fz is not None
            and jit.use_compiled
            and self.fused
            and not self._resume_check
            and (self._obj_stale or self._state_obj is not None)
            and not self._goal.moving
            and self._blend is None
            and fz.ready(dt)
        ):
            fused = self._run_fused(fz, feedback, q, qd, dt, disturbance)
            if fused is not None:
                return fused
            aligned = fz.aligned
        model = self.model
        torques = feedback.torques if self._torque_source else None
        # One kinematics pass per joint state: the measured pose (and J for the torque
        # observer), and at the reference pose, J and J̇q̇ for the PD and the IK.
        jac_m: FloatArray | None = None
        if torques is not None:
            y_m, q_m, jac_m = model.pose_and_jacobian(q)
        else:
            y_m, q_m = model.fk(q)
        task: tuple[FloatArray, FloatArray] | None = None
        if self._reference_pd:
            # The paper's robot model: the loop closes on the reference the joint
            # integrator holds; the robot's servo tracks it (module docstring).
            ref = self._ref
            y_a, q_a, jac_r, drift = model.pose_and_task_terms(ref.q, ref.qd)
            twist = jac_r @ ref.qd
            task = (jac_r, drift)
            if self.deviation is None:
                tracking = max(_dist3(y_m, y_a), quat.so3_angle(q_m, q_a))
            else:  # what the controller's lag does not explain
                tracking = self.deviation.update(ref.q, y_a, q_a, q, y_m, q_m, dt)
            if tracking > self._max_pose_error:
                raise SafetyLimitExceeded("tracking_error", tracking, self._max_pose_error)
        else:
            y_a, q_a = y_m, q_m
            twist = (model.jacobian(q) if jac_m is None else jac_m) @ qd
        if self._state is None:
            self._restart_dmp(y_a, q_a, q)
        elif self._resume_check:
            self._resume_check = False
            st = self._state
            pos_err = float(np.linalg.norm(y_a - st.y_c))
            ori_err = quat.so3_angle(q_a, st.q_c)
            if max(pos_err, ori_err) > self.config.daemon.restart_tolerance:
                self._restart_dmp(y_a, q_a, q)
        params = self._run_params
        state = self._state
        assert params is not None and state is not None
        if self._goal.moving:  # a moved goal: follow the filtered goal, scale kept
            self._goal.step(dt)
            params, state = coupling.retarget(
                params, state, self._goal.position, self._goal.orientation
            )
            self._run_params = params
            self._state = state
        if self._blend is not None:  # a blended hand-over: the virtual goal returning
            params, state = self._blend_step(params, state, dt)
        measured = coupling.Measured(y_a, q_a, twist[:3], twist[3:])

        v = self._views
        contact = self.contact
        if contact.estimator is not None:
            if aligned is None and torques is not None:
                aligned = self.feedback.aligned_torque(torques)
            est = contact.update(
                None if torques is None else aligned,
                feedback.force,
                q,
                qd,
                dt,
                jacobian=jac_m,
                R_base_tool0=None if torques is not None else quat.to_matrix(q_m),
                session_time=self._session_time,
            )
            v.wrench[:] = est.wrench_filtered
            v.contact[0] = float(est.in_contact)
            v.disturbance[:] = est.accel_disturbance
        else:
            v.wrench[:] = 0.0
            v.contact[0] = 0.0
            v.disturbance[:] = 0.0
        if disturbance is not None:
            np.add(v.disturbance, disturbance, out=v.disturbance)

        # Shared τ_a (daemon.shared_tau): the other arm's k_c eᵀe enters this arm's
        # coupling through coupling.step's hook, with its rate for the feedforward.
        extra = self.tau_extra
        extra_rate = (extra - self._extra_prev) / dt
        self._extra_prev = extra
        if self.deviation is not None:  # the measured deviation adds to the shared term
            extra += self.deviation.term
            extra_rate += self.deviation.term_rate
        scale = self.time_scale
        if self._scaling:  # and the limits' time scaling, which bounds the whole rate
            extra += scale.term
            g = self.gains
            coupled = coupling_rate(
                g.k_c, g.k_c_o, g.alpha_e, state.e_p, state.e_o, state.y_c, state.q_c, y_a, q_a
            )
            extra_rate = scale.bound_rate(extra_rate + scale.term_rate, coupled)
        out = coupling.step(
            params,
            self.gains,
            state,
            measured,
            dt,
            substeps=self.substeps,
            tau_extra=extra,
            tau_extra_rate=extra_rate,
        )
        new_state = out.state
        self._state = new_state
        self._trace = (state, measured, out)
        self._trace_fused = False
        ep = new_state.e_p.tolist()
        eo = new_state.e_o.tolist()
        self._errors_fused = False
        self._error_sq = (
            ep[0] * ep[0] + ep[1] * ep[1] + ep[2] * ep[2],
            eo[0] * eo[0] + eo[1] * eo[1] + eo[2] * eo[2],
        )
        # [ÿ_r; ω̇_r] + disturbance, into a buffer ik_step only reads.
        xdd = self._xdd
        xdd[:3] = out.ydd_r
        xdd[3:] = out.wd_r
        xdd += v.disturbance
        ik = ik_step(model, self.ik_config, self._ref, xdd, dt, self._q_pref, task=task)
        ref, limited = self.limiter.limit(ik.ref, self._sent, self._session_time, dt)
        if limited:
            self.safety_events += 1
            self.limiter_clamps += 1
        # The IK's reference before the clamps against the limits, and the time scaling.
        share = dmp_share(twist, out.yd_c, out.w_c)
        accel_share = dmp_share(xdd, out.ydd_c, out.wd_c)
        scale.update(
            ik.ref.qd, self._sent.qd, out.tau_a / params.tau, dt, share, accel_share, extra_rate
        )
        v.limit_ratio[0] = scale.speed_ratio
        v.limit_ratio[1] = scale.accel_ratio
        v.limit_bound[0] = scale.bound
        v.tau_ratio[0] = out.tau_a / params.tau
        self._ref = ref
        self._sent = ref

        # Telemetry and ξ at the incoming state (consistent with the output).
        norms = v.record_step(state, measured, out, params.goal_position, y_m, q_m)
        v.saturated[0] = float(limited or ik.saturated)
        v.near_singular[0] = float(out.near_singular or ik.damping > 0.0)
        self._norms = norms
        self._norms_fused = False
        worst = max(norms)
        tol = self._tol
        return self._finish(
            converged=worst < tol,
            diverged=worst > 10.0 * tol,
            pose_error=norms[0],
            tau_a=out.tau_a,
            limited=limited,
        )

    def _run_fused(
        self,
        fz: _Fused,
        feedback: Feedback,
        q: FloatArray,
        qd: FloatArray,
        dt: float,
        disturbance: FloatArray | None,
    ) -> CycleResult | None:
        """:meth:`_run` as one compiled call after the model terms (``docs/control-cycle.md``);
        None when the per-stage path must take the cycle (the kernel refused it before
        changing anything; :attr:`_Fused.aligned` is then this cycle's torque)."""
        empty, empty2 = fz.empty, fz.empty2
        torques = feedback.torques if self._torque_source else None
        ref = self._ref
        pose_m, jac_m, mass, coriolis, gravity, pose_r, jac_r, drift = self.model.cycle_terms(
            q, qd, ref.q, ref.qd, torques is not None
        )
        history = self.feedback.torque_history
        if torques is None:
            fz.aligned = None
            tau = empty
            jac_m = mass = coriolis = empty2
            gravity = empty
        else:
            tau = fz.aligned = self.feedback.aligned_torque(torques)
        params = self._run_params
        assert params is not None
        if params is not fz.params:
            fz.use_params(params)
        if self._flat_stale:
            state = self._state_obj
            assert state is not None
            fz.pack_state(state)
            self._loop_t = state.t
            self._flat_stale = False
        estimator = fz.estimator
        if estimator is not None:
            estimator.deferred_counters(fz.est)
        ref14 = fz.pack(ref, 0)
        sent = self._sent
        sent14 = ref14 if sent is ref else fz.pack(sent, 1)
        prev_qd = sent.qd.tolist()  # before the kernel (it may reuse the command arrays)
        shared = extra = self.tau_extra
        extra_rate = (extra - self._extra_prev) / dt
        scale = self.time_scale
        work = fz.work
        if self._scaling:  # the limits' time scaling, as in the per-stage path
            extra += scale.term
            extra_rate += scale.term_rate
            # The kernel bounds the added rates, less the paper's coupling's (from the
            # state and the reference's pose the kernel starts from).
            loop = fz.loop
            g = self.gains
            y_r, q_r = pose_of(pose_r)
            e_p, e_o = loop[_L_E_P : _L_E_P + 3], loop[_L_E_O : _L_E_O + 3]
            y_c, q_c = loop[_L_Y_C : _L_Y_C + 3], loop[_L_Q_C : _L_Q_C + 4]
            coupled = coupling_rate(g.k_c, g.k_c_o, g.alpha_e, e_p, e_o, y_c, q_c, y_r, q_r)
            scale.bound_rate(0.0, coupled)  # (the cut comes from the kernel)
            work[compiled.W_RATE_LOW] = scale.rate_low - coupled
            work[compiled.W_RATE_HIGH] = scale.rate_high - coupled
        else:
            work[compiled.W_RATE_LOW] = -math.inf
            work[compiled.W_RATE_HIGH] = math.inf
        new = np.empty(14)
        twist = jac_r @ ref.qd  # NumPy's product, to the bit the per-stage path's
        pushed = empty if disturbance is None else disturbance
        status = compiled.CYCLE.call(
            fz.cfg, fz.joints, fz.ik_settings, fz.dmp, fz.nodes, fz.dev_params, fz.dev_state,
            fz.dev_ring, q, qd, tau, pose_m, jac_m, mass, coriolis, gravity, pose_r, jac_r,
            drift, twist, ref14, sent14, self._q_pref, pushed, fz.momentum, fz.residual,
            fz.lowpass, fz.loop, dt, self._session_time, extra, extra_rate, fz.work,
            self.telemetry, new,
        )  # fmt: skip
        if status is jit.FALLBACK or status == compiled.CYCLE_REJECT:
            return None
        if status == compiled.CYCLE_BAD_SHAPE:
            raise ValueError("a vector of the cycle has the wrong length")
        deviation = self.deviation
        if deviation is not None:
            deviation.take_kernel_state()
        if status == compiled.CYCLE_TRACKING:
            # The per-stage path holds at the tracking check before it reads the torque,
            # so this cycle's reading must not become the one the next is averaged with
            # (FeedbackEstimator.aligned_torque): that shifted the observer's residual after
            # every fault hold.
            self.feedback.torque_history = history
            value = float(fz.work[compiled.W_TRACKING])
            raise SafetyLimitExceeded("tracking_error", value, self._max_pose_error)
        # The contact estimate and the shared-τ rate advanced (as the reference's).
        self._extra_prev = shared
        if estimator is not None:
            if torques is None:
                self.contact.update(None, feedback.force, q, qd, dt)  # notes the missing input
            else:
                self.contact.state = _CONTACT_OK
                estimator.defer(fz.est)
        if status == compiled.CYCLE_SINGULAR:
            raise ModelError("the contact wrench's system is not positive definite")
        # The DMP advanced (kept in the arrays until asked for), with its trace.
        fz.t_in = self._loop_t
        self._loop_t += dt
        fz.t_out = self._loop_t
        fz.pose_r = pose_r
        self._obj_stale = True
        self._trace_fused = self._errors_fused = True
        if status == compiled.CYCLE_IK:
            raise SafetyLimitExceeded("ik.qdd", math.nan, math.inf)
        if status == compiled.CYCLE_LIMIT:
            raise SafetyLimitExceeded("joint_reference", math.nan, math.inf)
        self._norms_fused = True
        unclamped = work[_IK_QD : _IK_QD + 7]  # the IK's reference, before the clamps
        dmp_twist = work[_TICK_V : _TICK_V + 6]
        share = dmp_share(twist, dmp_twist[:3], dmp_twist[3:])
        dmp_accel = work[_TICK_A : _TICK_A + 6]
        accel_share = dmp_share(work[_XDD : _XDD + 6], dmp_accel[:3], dmp_accel[3:])
        tau_ratio = float(work[_TICK_TAU]) / params.tau
        scale.rate_cut = float(work[compiled.W_RATE_CUT])
        applied = float(work[compiled.W_RATE_APPLIED])
        scale.update(unclamped, prev_qd, tau_ratio, dt, share, accel_share, applied)
        views = self._views
        views.limit_ratio[0] = scale.speed_ratio
        views.limit_ratio[1] = scale.accel_ratio
        views.limit_bound[0] = scale.bound
        views.tau_ratio[0] = float(fz.work[_TICK_TAU]) / params.tau
        ref = _new_object(JointReference)
        q_ref = new[:7]
        qd_ref = new[7:]
        set_fields = ref.__dict__
        set_fields["q"] = q_ref
        set_fields["qd"] = qd_ref
        self._ref = self._sent = fz.ref_obj = ref
        fz.ref14 = new
        limited = status & compiled.CYCLE_LIMITED != 0
        if limited:
            self.safety_events += 1
            self.limiter_clamps += 1
        return CycleResult(
            q_ref=q_ref,
            qd_ref=qd_ref,
            converged=status & compiled.CYCLE_CONVERGED != 0,
            diverged=status & compiled.CYCLE_DIVERGED != 0,
            pose_error=float(work[compiled.W_NORMS]),
            tau_a=float(work[_TICK_TAU]),
            limited=limited,
            held=False,
        )


_new_object = object.__new__
_CONTACT_OK = ContactState.OK
_TICK_TAU = compiled.W_TICK + dmp_compiled.TAU_AT
_TICK_V = compiled.W_TICK + 6  # the coupled twist [ẏ_c; ω_c] of the tick's output
_TICK_A = compiled.W_TICK + 12  # the coupled acceleration [ÿ_c; ω̇_c]
_XDD = compiled.W_XDD  # [ÿ_r; ω̇_r] + the disturbance, the IK's input
_IK_QD = compiled.W_IK + 7
_L_E_P, _L_E_O, _L_Y_C, _L_Q_C = compiled.L_E_P, compiled.L_E_O, compiled.L_Y_C, compiled.L_Q_C


class _Fused:
    """The arrays of one arm's fused cycle (:data:`egm_dmp.control.compiled.CYCLE`).

    Made by :meth:`of` for a configuration the kernel covers: ``daemon.pd_state =
    "reference"``, ``wrench.source`` ``"torque"`` (without a friction model, λ > 0) or
    ``"none"``, either ``coupling.limits`` (the limits' term enters the kernel with the
    shared τ_a's, and :class:`~egm_dmp.control.timescale.LimitTimeScale` takes the IK's
    reference from the work array after it). Everything else, and the cycles that start,
    resume or re-goal a DMP, takes the per-stage path (:meth:`ControlCycle._run`).
    """

    __slots__ = (
        "aligned",
        "cfg",
        "dev_params",
        "dev_ring",
        "dev_state",
        "deviation",
        "dmp",
        "empty",
        "empty2",
        "est",
        "estimator",
        "ik_settings",
        "joints",
        "loop",
        "lowpass",
        "max_gap",
        "momentum",
        "nodes",
        "observer",
        "params",
        "pose_r",
        "ref14",
        "ref_obj",
        "residual",
        "scratch",
        "t_in",
        "t_out",
        "work",
    )

    def __init__(self, control: ControlCycle, estimator: ContactEstimator | None) -> None:
        config = control.config
        limits = config.limits
        limiter = control.limiter
        gains = control.gains
        deviation = control.deviation
        wrench = estimator.config if estimator is not None else None
        stages = estimator.stages if estimator is not None else None
        observer = estimator.observer if estimator is not None else None
        self.cfg = compiled.cycle_config(
            gains=(gains.k_c, gains.k_c_o, gains.alpha_e, gains.k_p, gains.k_v, gains.k_p_o,
                   gains.k_v_o),
            substeps=control.substeps,
            tolerance=control._tol,
            max_pose_error=control._max_pose_error,
            accel=limits.joint_accel_limit,
            ramp_time=limits.ramp_in_time,
            vmax=limiter._vmax,
            lower=limiter._lower,
            upper=limiter._upper,
            torque=estimator is not None,
            deviation=deviation is not None,
            damping_sq=0.0 if wrench is None else wrench.damping**2,
            deadzone=None if wrench is None else wrench.joint_deadzone,
            observer_gains=None if observer is None else observer._gains,
            stages=None if stages is None else stages._kernel_config,
        )  # fmt: skip
        self.joints, self.ik_settings = ik_constants(control.model, control.ik_config)
        self.empty = np.zeros(0)
        self.empty.setflags(write=False)
        self.empty2 = np.zeros((0, 0))
        self.empty2.setflags(write=False)
        self.deviation = deviation
        if deviation is not None:
            self.dev_params, self.dev_state, self.dev_ring = deviation.kernel_arrays()
        else:
            self.dev_params, self.dev_state, self.dev_ring = (
                self.empty,
                np.zeros(0),
                np.zeros((0, 0)),
            )
        self.estimator = estimator
        self.observer = observer
        self.max_gap = 0.0 if wrench is None else wrench.max_gap
        self.momentum = np.zeros(0) if observer is None else observer._momentum_prev
        self.residual = np.zeros(0) if observer is None else observer._residual
        self.lowpass = np.zeros(0) if stages is None else stages._wrench_lowpass
        self.work = np.zeros(compiled.WORK_SIZE)
        self.est = self.work[compiled.W_EST : compiled.W_EST + compiled.EST_SIZE]
        self.loop = np.zeros(compiled.LOOP_SIZE)
        self.params: DmpParameters | None = None
        self.dmp = self.empty
        self.nodes = self.empty2
        self.ref_obj: JointReference | None = None
        self.ref14 = np.zeros(14)
        self.scratch = np.zeros((2, 14))
        self.aligned: FloatArray | None = None
        self.t_in = self.t_out = 0.0
        self.pose_r = self.empty

    @staticmethod
    def of(control: ControlCycle) -> _Fused | None:
        """The arrays for ``control``'s configuration, or None if the kernel does not cover
        it (class docstring)."""
        if not control._reference_pd:
            return None
        estimator = control.estimator
        source = control.contact.source
        if source == "torque":
            assert isinstance(estimator, ContactEstimator)
            wrench = estimator.config
            if (
                wrench.damping <= 0.0
                or any(wrench.friction_viscous)
                or any(wrench.friction_coulomb)
            ):
                return None
            return _Fused(control, estimator)
        if source == "none":
            return _Fused(control, None)
        return None

    def ready(self, dt: float) -> bool:
        """Whether this cycle can be fused: the observer anchored and ``dt`` within its
        ``max_gap``, the measured deviation (if any) on its kernel."""
        deviation = self.deviation
        if deviation is not None and not deviation.uses_kernel:
            return False
        observer = self.observer
        return observer is None or (observer.initialised and dt <= self.max_gap)

    def use_params(self, params: DmpParameters) -> None:
        """Take the DMP ``params``' constants (once per DMP)."""
        self.dmp, self.nodes = dmp_compiled.constants_of(params.step_constants)
        self.params = params

    def pack(self, ref: JointReference, which: int) -> FloatArray:
        """``ref``'s (q, q̇) as one array: the array of the latest fused command if ``ref``
        is that command, else a copy into scratch row ``which`` (0 the reference, 1 the
        command sent)."""
        if ref is self.ref_obj:
            return self.ref14
        out: FloatArray = self.scratch[which]
        out[:7] = ref.q
        out[7:] = ref.qd
        return out

    def pack_state(self, state: coupling.LoopState) -> None:
        """``state`` into the flat DMP state."""
        loop = self.loop
        loop[compiled.L_X] = state.x
        for at, values in (
            (compiled.L_Y_C, state.y_c),
            (compiled.L_Z, state.z),
            (compiled.L_Q_C, state.q_c),
            (compiled.L_OMEGA_Z, state.omega_z),
            (compiled.L_E_P, state.e_p),
            (compiled.L_E_O, state.e_o),
            (compiled.L_EPS_C, state.eps_c),
            (compiled.L_ETA, state.eta),
        ):
            loop[at : at + len(values)] = values

    def loop_state(self, t: float) -> coupling.LoopState:
        """The flat DMP state as a LoopState at time ``t`` (read-only copies)."""
        return _loop_state_of(self.loop, t)

    def trace(self) -> tuple[coupling.LoopState, coupling.Measured, coupling.StepOutput]:
        """The latest fused step as (state, measured, output)."""
        work = self.work.copy()
        work.setflags(write=False)
        incoming = work[compiled.W_STATE_IN : compiled.W_STATE_IN + compiled.LOOP_SIZE]
        state = _loop_state_of(incoming, self.t_in)
        twist = work[compiled.W_TWIST : compiled.W_TWIST + 6]
        y_a, q_a = pose_of(self.pose_r)
        measured = coupling.Measured(y_a, q_a, twist[:3], twist[3:])
        tick = work[compiled.W_TICK : compiled.W_TICK + dmp_compiled.OUT_SIZE]
        return state, measured, coupling.step_output_of(tick, state, self.t_out)

    def norms(self) -> tuple[float, ...]:
        """ξ's norms of the latest fused step."""
        at = compiled.W_NORMS
        return tuple(self.work[at : at + 10].tolist())

    def error_sq(self) -> tuple[float, float]:
        """``(e_pᵀe_p, e_oᵀe_o)`` after the latest fused step."""
        work = self.work
        return float(work[compiled.W_ERR_SQ_P]), float(work[compiled.W_ERR_SQ_O])


def _loop_state_of(flat: FloatArray, t: float) -> coupling.LoopState:
    values = flat.copy()
    values.setflags(write=False)
    return jit.assemble(
        coupling.LoopState,
        {
            "t": t,
            "x": float(values[compiled.L_X]),
            "y_c": values[compiled.L_Y_C : compiled.L_Y_C + 3],
            "z": values[compiled.L_Z : compiled.L_Z + 3],
            "q_c": values[compiled.L_Q_C : compiled.L_Q_C + 4],
            "omega_z": values[compiled.L_OMEGA_Z : compiled.L_OMEGA_Z + 3],
            "e_p": values[compiled.L_E_P : compiled.L_E_P + 3],
            "e_o": values[compiled.L_E_O : compiled.L_E_O + 3],
            "eps_c": values[compiled.L_EPS_C : compiled.L_EPS_C + 3],
            "eta": values[compiled.L_ETA : compiled.L_ETA + 3],
        },
    )


def _dist3(a: FloatArray, b: FloatArray) -> float:
    """‖a − b‖ of two 3-vectors, on floats."""
    x, y, z = a.tolist()
    u, v, w = b.tolist()
    return math.sqrt((x - u) ** 2 + (y - v) ** 2 + (z - w) ** 2)
