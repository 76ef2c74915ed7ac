"""One control cycle of one arm: decoded feedback in, checked joint references out.

This is the paper's block diagram for one EGM tick, shared by the daemon, the
tests and any other driver (STYLE.md habit 2); it does no I/O:

1. measured state: ``q`` from the feedback, ``q̇`` by a (optionally low-passed)
   finite difference over the robot's own clock (``feedBack.time``, else the
   header ``tm``), the TCP pose by our model's FK and the twist ``J q̇``;
2. contact wrench from ``torqueRef`` (:class:`egm_dmp.wrench.ContactEstimator`)
   → load-disturbance acceleration;
3. the temporally coupled DMP with PD and feedforward
   (:func:`egm_dmp.coupling.step`) → ``ÿ_r``, ``ω̇_r`` (Eqs. our_ddoty,
   our_dotomega), plus the disturbance;
4. acceleration-level IK (:func:`egm_dmp.ik.ik_step`) → ``(q_r, q̇_r)``;
5. safety: the command is finite, within the position limits minus a margin,
   its speed within ``joint_speed_scale`` × the URDF limits and its
   acceleration within ``joint_accel_limit`` (ramped in over ``ramp_in_time``
   after a session start). A violation is clamped, or the cycle holds; it is
   counted, and never reaches the robot.

Modes (chosen by the caller, see :mod:`egm_dmp.egm.session`): HOLDING sends
the measured joints at zero speed and re-anchors the joint-reference
integrator on them; RUNNING and CONVERGED run the loop above; STOPPING holds
the last reference at zero speed.

Lifecycle of the DMP: on the first running cycle the DMP start is re-anchored
at the measured pose (``params.with_start``). When a session resumes, the DMP
state is kept if the measured pose is within ``daemon.restart_tolerance`` of
the coupled pose (the temporal coupling absorbs the gap); otherwise the DMP
restarts from the measured pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from egm_dmp import coupling
from egm_dmp import quaternion as quat
from egm_dmp.config import DaemonConfig
from egm_dmp.dmp import DmpParameters
from egm_dmp.egm.codec import MciState, MotorState, RapidState, RobotMessage
from egm_dmp.errors import EgmDmpError, SafetyLimitExceeded
from egm_dmp.ik import IkConfig, JointReference, ik_step
from egm_dmp.kinematics import ArmModel
from egm_dmp.telemetry import LAYOUT, Mode, TelemetryLayout
from egm_dmp.wrench import ContactEstimator

__all__ = ["NOMINAL_PERIOD", "ControlCycle", "CycleResult", "robot_ready"]

FloatArray = NDArray[np.float64]

#: EGM's cycle at \SampleRate 4 [s].
NOMINAL_PERIOD = 0.004


def robot_ready(msg: RobotMessage) -> bool:
    """True if the robot follows references: motors on, EGM running, RAPID not stopped.

    Absent states decode as UNDEFINED and count as ready (a minimal robot, or
    RAPID reporting UNDEFINED after a controller restart, LIBEGM PR #96).
    """
    return (
        msg.motor_state is not MotorState.OFF
        and msg.mci_state not in (MciState.STOPPED, MciState.ERROR)
        and msg.rapid_state is not RapidState.STOPPED
    )


@dataclass(frozen=True, slots=True)
class CycleResult:
    """The outcome of one cycle.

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


class ControlCycle:
    """The per-arm controller state and its cycle function.

    Args:
        model: Kinematic model of the arm.
        config: The validated daemon configuration.
        params: The DMP to execute, or None for hold-only (recording).
        arm_index: Telemetry ``arm`` slot (0 right, 1 left).
        layout: Telemetry layout of :attr:`telemetry`.
        velocity_cutoff: Low-pass cut-off of the finite-difference joint speed
            [Hz]; 0 uses the raw difference.
        substeps: RK4 sub-steps of the coupled DMP per cycle.

    Attributes:
        telemetry: The telemetry vector, refilled in place by every cycle.
        safety_events: Commands clamped or replaced by a hold so far.
        fault_holds: Cycles held because the loop produced no valid command.
    """

    def __init__(
        self,
        model: ArmModel,
        config: DaemonConfig,
        params: DmpParameters | None,
        *,
        arm_index: int = 0,
        layout: TelemetryLayout = LAYOUT,
        velocity_cutoff: float = 0.0,
        substeps: int = 1,
    ) -> None:
        self.model = model
        self.config = config
        self.params = params
        if params is not None:
            _ = params.step_constants  # build the cached tables now, not in the loop
        self.gains: coupling.CouplingGains = config.coupling or coupling.CouplingGains()
        self.ik_config: IkConfig = config.ik or IkConfig()
        self.estimator = ContactEstimator(model, config.wrench) if config.wrench else None
        self.substeps = substeps
        self.velocity_cutoff = velocity_cutoff
        self.layout = layout
        self.telemetry = layout.new_buffer()
        self.telemetry[layout.index("arm")] = arm_index
        self._s = {name: layout.slice(name) for name in layout.names}
        limits = config.limits
        self._vmax = limits.joint_speed_scale * np.asarray(model.velocity_limit)
        self._lower = np.asarray(model.lower) + limits.position_margin
        self._upper = np.asarray(model.upper) - limits.position_margin
        self._tol = config.daemon.convergence_tolerance
        self.safety_events = 0
        self.fault_holds = 0
        # Measured-state estimator.
        self._q_prev: FloatArray | None = None
        self._t_prev: float | None = None
        self._qd = np.zeros(7)
        # Joint-reference integrator, DMP and session.
        self._ref = JointReference.at_rest(np.zeros(7))
        self._sent = JointReference.at_rest(np.zeros(7))
        self._q_pref = np.zeros(7)
        self._run_params: DmpParameters | None = None
        self._state: coupling.LoopState | None = None
        self._session_time = 0.0
        self._resume_check = False
        self.dmp_restarts = 0
        self._zero7 = np.zeros(7)
        self._zero6 = np.zeros(6)
        self.tau_extra = 0.0
        self.last_error_sq = (0.0, 0.0)

    # -- lifecycle -------------------------------------------------------------------------

    @property
    def run_params(self) -> DmpParameters | None:
        """The DMP as re-anchored at the start pose (None before the first run)."""
        return self._run_params

    @property
    def loop_state(self) -> coupling.LoopState | None:
        """Current DMP and filter state (None before the first run)."""
        return self._state

    @property
    def session_time(self) -> float:
        """Robot time since the session started [s]."""
        return self._session_time

    @property
    def last_reference(self) -> JointReference:
        """The last reference produced."""
        return self._sent

    def start_session(self, msg: RobotMessage) -> None:
        """Re-anchor on a new session: estimator, velocity filter, joint integrator."""
        q = np.array(msg.q, dtype=np.float64)
        self._q_prev = q
        self._t_prev = _robot_time(msg)
        self._qd = np.zeros(7)
        self._ref = JointReference.at_rest(q)
        self._sent = JointReference.at_rest(q)
        self._session_time = 0.0
        self._resume_check = self._state is not None
        if self.estimator is not None:
            self.estimator.reset(q, self._zero7)

    def _restart_dmp(self, y_a: FloatArray, q_a: FloatArray, q: FloatArray) -> None:
        assert self.params is not None
        if self.config.daemon.start_converged:
            self._run_params = self.params
            self._state = coupling.converged_state(self.params)
        else:
            self._run_params = _sharing_table(self.params, self.params.with_start(y_a, q_a))
            self._state = coupling.initial_state(self._run_params)
        self._q_pref = q.copy()
        self.dmp_restarts += 1

    # -- the cycle -------------------------------------------------------------------------

    def _measure(self, msg: RobotMessage) -> tuple[FloatArray, FloatArray, float]:
        """q, q̇ (filtered finite difference over the robot clock) and dt [s]."""
        q = np.array(msg.q, dtype=np.float64)
        t = _robot_time(msg)
        dt = NOMINAL_PERIOD
        if t is not None and self._t_prev is not None:
            measured_dt = t - self._t_prev
            if 0.0 < measured_dt < 0.1:
                dt = measured_dt
        if self._q_prev is not None:
            raw = (q - self._q_prev) / dt
            if self.velocity_cutoff > 0.0:
                alpha = 1.0 - math.exp(-2.0 * math.pi * self.velocity_cutoff * dt)
                self._qd += alpha * (raw - self._qd)
            else:
                self._qd = raw
        self._q_prev = q
        self._t_prev = t
        # The DMP and IK integrate over one robot period; clamp odd spacing (loss, jitter).
        dt_control = min(max(dt, 0.5 * NOMINAL_PERIOD), 2.0 * NOMINAL_PERIOD)
        return q, self._qd, dt_control

    def cycle(self, msg: RobotMessage, mode: Mode) -> CycleResult:
        """Compute the reference answering ``msg`` in ``mode``; fills :attr:`telemetry`.

        Args:
            msg: The newest valid robot message (never a rejected one).
            mode: The mode decided for this cycle.
        """
        q, qd, dt = self._measure(msg)
        self._session_time += dt
        buf, s = self.telemetry, self._s
        buf[s["t_robot"]] = _robot_time(msg) or 0.0
        buf[s["seqno"]] = msg.seqno
        buf[s["mode"]] = int(mode)
        buf[s["q_meas"]] = q
        if mode is Mode.STOPPING:
            self._sent = JointReference(self._sent.q, self._zero7)
            return self._finish(False, False, 0.0, 0.0, False, False)
        running = mode in (Mode.RUNNING, Mode.CONVERGED) and self.params is not None
        if not running:
            return self._hold(q)
        try:
            return self._run(msg, q, qd, dt)
        except EgmDmpError:
            # SafetyLimitExceeded (non-finite IK), ModelError: never send, hold instead.
            self.fault_holds += 1
            self.safety_events += 1
            return self._hold(q, fault=True)

    def _hold(self, q: FloatArray, fault: bool = False) -> CycleResult:
        self._ref = JointReference.at_rest(q)
        self._sent = self._ref
        self.telemetry[self._s["saturated"]] = float(fault)
        return self._finish(False, False, 0.0, 0.0, fault, fault)

    def _finish(
        self,
        converged: bool,
        diverged: bool,
        pose_error: float,
        tau_a: float,
        limited: bool,
        held: bool,
    ) -> CycleResult:
        buf, s = self.telemetry, self._s
        buf[s["q_ref"]] = self._sent.q
        buf[s["qd_ref"]] = self._sent.qd
        return CycleResult(
            self._sent.q, self._sent.qd, converged, diverged, pose_error, tau_a, limited, held
        )

    def _run(self, msg: RobotMessage, q: FloatArray, qd: FloatArray, dt: float) -> CycleResult:
        model = self.model
        y_a, q_a = model.fk(q)
        jac = model.jacobian(q)
        twist = jac @ qd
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
        measured = coupling.Measured(y_a=y_a, q_a=q_a, v_a=twist[:3], w_a=twist[3:])

        disturbance = self._zero6
        buf, s = self.telemetry, self._s
        if self.estimator is not None and msg.torques is not None:
            est = self.estimator.update(q, qd, msg.torques, dt)
            disturbance = est.accel_disturbance
            buf[s["wrench"]] = est.wrench_filtered
            buf[s["contact"]] = float(est.in_contact)
        buf[s["disturbance"]] = disturbance

        step_params = params
        if self.tau_extra > 0.0:
            # Shared τ_a: the other arm's k_c eᵀe enters this arm's τ_a. coupling.step has no
            # hook for it, so the nominal τ is scaled such that τ_a takes the summed value.
            own = self.gains.k_c * float(state.e_p @ state.e_p) + self.gains.k_c_o * float(
                state.e_o @ state.e_o
            )
            scaled = params.with_tau(params.tau * (1.0 + (self.tau_extra / (1.0 + own))))
            step_params = _sharing_table(params, scaled)
        out = coupling.step(step_params, self.gains, state, measured, dt, substeps=self.substeps)
        self._state = out.state
        self.last_error_sq = (
            float(out.state.e_p @ out.state.e_p),
            float(out.state.e_o @ out.state.e_o),
        )
        xdd = np.concatenate((out.ydd_r, out.wd_r))
        xdd += disturbance
        ik = ik_step(model, self.ik_config, self._ref, xdd, dt, self._q_pref)
        ref, limited = self._limit(ik.ref, dt)
        self._ref = ref
        self._sent = ref

        # Telemetry and ξ at the incoming state (consistent with the output).
        pos_error = y_a - state.y_c
        vel_error = measured.v_a - out.yd_c
        ang_vel_error = measured.w_a - out.w_c
        yc_minus_g = state.y_c - params.goal_position
        buf[s["pos_error"]] = pos_error
        buf[s["vel_error"]] = vel_error
        buf[s["d_ac"]] = out.d_ac
        buf[s["ang_vel_error"]] = ang_vel_error
        e = buf[s["e"]]
        e[:3] = state.e_p
        e[3:] = state.e_o
        buf[s["x"]] = state.x
        buf[s["yc_minus_g"]] = yc_minus_g
        buf[s["z"]] = state.z
        buf[s["d_cg"]] = out.d_cg
        buf[s["omega_z"]] = state.omega_z
        buf[s["tau_a"]] = out.tau_a
        buf[s["ydd_r"]] = out.ydd_r
        buf[s["wd_r"]] = out.wd_r
        buf[s["y_a"]] = y_a
        buf[s["q_a"]] = q_a if float(q_a @ state.q_c) >= 0.0 else -q_a
        buf[s["y_c"]] = state.y_c
        buf[s["q_c"]] = state.q_c
        buf[s["saturated"]] = float(limited or ik.saturated)
        buf[s["near_singular"]] = float(out.near_singular or ik.damping > 0.0)
        norms = (
            _norm3(pos_error),
            _norm3(vel_error),
            _norm3(out.d_ac),
            _norm3(ang_vel_error),
            math.sqrt(float(e @ e)),
            abs(state.x),
            _norm3(yc_minus_g),
            _norm3(state.z),
            _norm3(out.d_cg),
            _norm3(state.omega_z),
        )
        worst = max(norms)
        tol = self._tol
        return self._finish(worst < tol, worst > 10.0 * tol, norms[0], out.tau_a, limited, False)

    def _limit(self, ref: JointReference, dt: float) -> tuple[JointReference, bool]:
        """Clamp the IK output to the daemon's limits (speed, acceleration, position)."""
        qd = ref.qd
        q = ref.q
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            raise SafetyLimitExceeded("joint_reference", math.nan, math.inf)
        limits = self.config.limits
        limited = False
        prev = self._sent
        ramp = 1.0
        if limits.ramp_in_time > 0.0:
            ramp = min(1.0, max(self._session_time / limits.ramp_in_time, 0.05))
        dv_max = limits.joint_accel_limit * ramp * dt
        dv = qd - prev.qd
        worst_dv = float(np.max(np.abs(dv)))
        if worst_dv > dv_max:
            qd = prev.qd + dv * (dv_max / worst_dv)
            limited = True
        ratio = float(np.max(np.abs(qd) / self._vmax))
        if ratio > 1.0:
            qd = qd / ratio
            limited = True
        if limited:
            q = prev.q + qd * dt
        if (q < self._lower).any() or (q > self._upper).any():
            outside = (q < self._lower) | (q > self._upper)
            q = np.clip(q, np.minimum(self._lower, prev.q), np.maximum(self._upper, prev.q))
            qd = np.where(outside, 0.0, qd)
            limited = True
        if limited:
            self.safety_events += 1
            return JointReference(q, qd), True
        return ref, False


def _sharing_table(source: DmpParameters, derived: DmpParameters) -> DmpParameters:
    """``derived`` reusing the phase table of ``source`` (same basis and weights).

    ``with_start``/``with_tau`` return a new frozen instance whose cached phase
    table would be rebuilt on first use, a 20 ms stall inside a 4 ms cycle; the
    table depends only on the basis and the weights, which are unchanged.
    """
    if derived.basis is source.basis and derived.weights_position is source.weights_position:
        vars(derived).setdefault("phase_table", source.phase_table)
    return derived


def _norm3(v: FloatArray) -> float:
    return math.sqrt(float(v @ v))


def _robot_time(msg: RobotMessage) -> float | None:
    """The robot's clock of a message [s]: feedBack.time, else the header tm."""
    if msg.time_s is not None:
        return msg.time_s
    if msg.tm_ms is not None:
        return msg.tm_ms * 1e-3
    return None
