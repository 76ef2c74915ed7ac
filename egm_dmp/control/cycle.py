"""One control cycle of one arm: decoded feedback in, checked joint references out.

This is the paper's block diagram for one EGM tick, shared by the daemon, the
tests and any other driver (STYLE.md habit 2); it does no I/O:

1. measured state: ``q`` from the feedback, ``q̇`` by a (optionally low-passed)
   finite difference over the robot's own clock (``feedBack.time``, else the
   header ``tm``; snapped to the EgmClock's microseconds), the TCP pose by our
   model's FK;
2. contact wrench from ``torqueRef`` (:class:`egm_dmp.robot.wrench.ContactEstimator`)
   → load-disturbance acceleration. The finite-difference ``q̇`` is the speed
   at the middle of the last tick, so the observer's momentum difference spans
   midpoint to midpoint; a tick-mean torque reading is averaged with the
   previous one to cover the same interval (``daemon.torque_alignment``);
3. the temporally coupled DMP with PD and feedforward
   (:func:`egm_dmp.dmp.coupling.step`) → ``ÿ_r``, ``ω̇_r`` (Eqs. our_ddoty,
   our_dotomega), plus the disturbance. The PD's "actual" state is chosen by
   ``daemon.pd_state`` (below);
4. acceleration-level IK (:func:`egm_dmp.robot.ik.ik_step`) → ``(q_r, q̇_r)``;
5. safety: the command is finite, within the position limits minus a margin,
   its speed within ``joint_speed_scale`` × the URDF limits and its
   acceleration within ``joint_accel_limit`` (ramped in over ``ramp_in_time``
   after a session start). A violation is clamped, or the cycle holds; it is
   counted, and never reaches the robot.

The PD's actual state (``daemon.pd_state``):

* ``"reference"`` (default): ``y_a, q_a = FK(q_r)`` and ``[ẏ_a; ω_a] = J(q_r) q̇_r``
  of the joint reference this cycle integrates. This is the paper's model (the
  robot with its internal controller is a double integrator, ÿ_a = ÿ_r) and its
  experiment (contact enters only as the estimated load disturbance). The
  measured pose is supervised: a tracking error above ``limits.max_pose_error``
  holds the arm. Against egm-sim's dynamic plant (ABB reference handling k = 5,
  20 Hz low-pass, 20 Hz joint servo) Setups 1–3 converge to ξ < 1e-3 and a
  measured final error of a few µm; against ``--ideal`` the loop equals
  :func:`egm_dmp.offline.simulator.simulate` with the joint-space arm to 1e-9.
* ``"measured"``: FK of the measured joints and ``J q̇`` of their finite
  difference. The loop then closes through the servo's lag: on egm-sim a 9.6 Hz
  mode grows by ~35 % per second once the motion has converged (0.4 mm and
  0.025 m/s after 30 s in Setup 2), although the linear phase margin of the PD
  at its 10 rad/s crossover is ~60°. Offered for robots whose servo lag is
  negligible or for experiments; not the default.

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

from egm_dmp.config import Config
from egm_dmp.control.telemetry import LAYOUT, XI_COMPONENTS, Mode, TelemetryLayout
from egm_dmp.dmp import coupling
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.egm.codec import MciState, MotorState, RapidState, RobotMessage
from egm_dmp.errors import EgmDmpError, ProtocolError, SafetyLimitExceeded
from egm_dmp.robot.ik import IkConfig, JointReference, ik_step
from egm_dmp.robot.kinematics import ArmModel
from egm_dmp.robot.wrench import ContactEstimator

__all__ = ["NOMINAL_PERIOD", "ControlCycle", "CycleResult", "robot_ready"]

FloatArray = NDArray[np.float64]

#: EGM's cycle at \SampleRate 4 [s].
NOMINAL_PERIOD = 0.004
#: Measured joints beyond the URDF range by more than this are refused [rad].
_RANGE_SLACK = 0.05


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
        tau_extra: External term ``c`` of the shared τ_a (set by the daemon to the
            other arm's latest ``k_c e_pᵀe_p + k_c,o e_oᵀe_o``; 0 = not shared).
        last_error_sq: ``(e_pᵀe_p, e_oᵀe_o)`` after the latest cycle [m², rad²].
    """

    def __init__(
        self,
        model: ArmModel,
        config: Config,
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
        self._views = _TelemetryViews(self.telemetry, layout)
        self._reference_pd = config.daemon.pd_state == "reference"
        self._max_pose_error = config.limits.max_pose_error
        limits = config.limits
        self._vmax = limits.joint_speed_scale * np.asarray(model.velocity_limit)
        self._lower = np.asarray(model.lower) + limits.position_margin
        self._upper = np.asarray(model.upper) - limits.position_margin
        # Joints the arm can physically report (URDF range plus calibration slack).
        self._possible_lo = np.asarray(model.lower) - _RANGE_SLACK
        self._possible_hi = np.asarray(model.upper) + _RANGE_SLACK
        self._tol = config.daemon.convergence_tolerance
        self.safety_events = 0
        self.fault_holds = 0
        # Measured-state estimator.
        self._q_prev: FloatArray | None = None
        self._t_prev: float | None = None
        self._qd = np.zeros(7)
        self._tau_prev: FloatArray | None = None
        self._tau_mid = np.zeros(7)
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
        self._xdd = np.zeros(6)
        self._vmax_list: list[float] = self._vmax.tolist()
        self._lower_list: list[float] = self._lower.tolist()
        self._upper_list: list[float] = self._upper.tolist()
        self._possible_lo_list: list[float] = self._possible_lo.tolist()
        self._possible_hi_list: list[float] = self._possible_hi.tolist()
        self.tau_extra = 0.0
        self._extra_prev = 0.0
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

    def check_plausible(self, msg: RobotMessage) -> None:
        """Refuse a message whose measured joints the arm cannot have.

        The codec only knows the wire format; a finite joint far outside the range
        (corrupted or forged) would otherwise be held, i.e. sent back as a reference.

        Raises:
            ProtocolError: reason ``out_of_range``.
        """
        q = np.asarray(msg.q, dtype=np.float64)
        # Comparisons on floats: cheaper than numpy on seven values, and run per datagram.
        lows, highs = self._possible_lo_list, self._possible_hi_list
        for i, x in enumerate(q.tolist()):
            if x < lows[i] or x > highs[i]:
                raise ProtocolError(
                    "out_of_range", f"feedBack joint {i} at {math.degrees(x):.6g} deg"
                )

    def start_session(self, msg: RobotMessage) -> None:
        """Re-anchor on a new session: estimator, velocity filter, joint integrator."""
        q = np.array(msg.q, dtype=np.float64)
        # The shared-τ rate restarts too: a pause's change is not a one-tick rate.
        self._extra_prev = self.tau_extra
        self._q_prev = q
        self._t_prev = _robot_time(msg)
        self._qd = np.zeros(7)
        self._tau_prev = None
        self._ref = JointReference.at_rest(q)
        self._sent = JointReference.at_rest(q)
        self._session_time = 0.0
        self._resume_check = self._state is not None
        if self.estimator is not None:
            self.estimator.reset(q, self._zero7)

    def _restart_dmp(self, y_a: FloatArray, q_a: FloatArray, q: FloatArray) -> None:
        assert self.params is not None
        self._extra_prev = self.tau_extra
        if self.config.daemon.start_converged:
            self._run_params = self.params
            self._state = coupling.converged_state(self.params)
        else:
            self._run_params = self.params.with_start(y_a, q_a)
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
            # EgmClock counts microseconds; as seconds since 1970 in a double its
            # difference carries 2.4e-7 s of rounding, so snap it back to the µs grid.
            measured_dt = round((t - self._t_prev) * 1e6) * 1e-6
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
        v = self._views
        v.t_robot[0] = _robot_time(msg) or 0.0
        v.seqno[0] = msg.seqno
        v.mode[0] = int(mode)
        v.q_meas[:] = q
        if mode is Mode.STOPPING:
            self._record_measured_pose(q)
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

    def _record_measured_pose(self, q: FloatArray) -> None:
        """Log the measured TCP pose while no DMP runs (lead-through recording, Foxglove)."""
        v = self._views
        y_m, q_m = self.model.fk(q)
        v.y_a[:] = y_m
        # Keep the logged quaternion sign-continuous from cycle to cycle.
        if float(q_m @ v.q_a) >= 0.0:
            v.q_a[:] = q_m
        else:
            np.negative(q_m, out=v.q_a)

    def _hold(self, q: FloatArray, fault: bool = False) -> CycleResult:
        self._record_measured_pose(q)
        self._ref = JointReference.at_rest(q)
        self._sent = self._ref
        self._views.saturated[0] = float(fault)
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
        v = self._views
        sent = self._sent
        v.q_ref[:] = sent.q
        v.qd_ref[:] = sent.qd
        return CycleResult(sent.q, sent.qd, converged, diverged, pose_error, tau_a, limited, held)

    def _run(self, msg: RobotMessage, q: FloatArray, qd: FloatArray, dt: float) -> CycleResult:
        model = self.model
        estimate = self.estimator is not None and msg.torques is not None
        # One kinematics pass per joint state: the measured pose (and J for the contact
        # estimator), and at the reference pose, J and J̇q̇ for the PD and the IK.
        jac_m: FloatArray | None = None
        if estimate:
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
            tracking = max(_dist3(y_m, y_a), quat.so3_angle(q_m, q_a))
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
        measured = coupling.Measured(y_a=y_a, q_a=q_a, v_a=twist[:3], w_a=twist[3:])

        v = self._views
        xdd = self._xdd
        if estimate:
            assert self.estimator is not None and msg.torques is not None
            est = self.estimator.update(
                q, qd, self._aligned_torque(msg.torques), dt, jacobian=jac_m
            )
            v.wrench[:] = est.wrench_filtered
            v.contact[0] = float(est.in_contact)
            v.disturbance[:] = est.accel_disturbance
        else:
            v.disturbance[:] = 0.0

        # Shared τ_a (daemon.shared_tau): the other arm's k_c eᵀe enters this arm's
        # coupling through coupling.step's hook, with its rate for the feedforward.
        extra = self.tau_extra
        extra_rate = (extra - self._extra_prev) / dt
        self._extra_prev = extra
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
        ep = new_state.e_p.tolist()
        eo = new_state.e_o.tolist()
        self.last_error_sq = (
            ep[0] * ep[0] + ep[1] * ep[1] + ep[2] * ep[2],
            eo[0] * eo[0] + eo[1] * eo[1] + eo[2] * eo[2],
        )
        # [ÿ_r; ω̇_r] + disturbance, into a buffer ik_step only reads.
        xdd[:3] = out.ydd_r
        xdd[3:] = out.wd_r
        xdd += v.disturbance
        ik = ik_step(model, self.ik_config, self._ref, xdd, dt, self._q_pref, task=task)
        ref, limited = self._limit(ik.ref, dt)
        self._ref = ref
        self._sent = ref

        # Telemetry and ξ at the incoming state (consistent with the output), written
        # straight into the telemetry views.
        np.subtract(y_a, state.y_c, out=v.pos_error)
        np.subtract(measured.v_a, out.yd_c, out=v.vel_error)
        v.d_ac[:] = out.d_ac
        np.subtract(measured.w_a, out.w_c, out=v.ang_vel_error)
        v.e_p[:] = state.e_p
        v.e_o[:] = state.e_o
        v.x[0] = state.x
        np.subtract(state.y_c, params.goal_position, out=v.yc_minus_g)
        v.z[:] = state.z
        v.d_cg[:] = out.d_cg
        v.omega_z[:] = state.omega_z
        v.tau_a[0] = out.tau_a
        v.ydd_r[:] = out.ydd_r
        v.wd_r[:] = out.wd_r
        v.y_a[:] = y_m
        if float(q_m @ state.q_c) >= 0.0:
            v.q_a[:] = q_m
        else:
            np.negative(q_m, out=v.q_a)
        v.y_c[:] = state.y_c
        v.q_c[:] = state.q_c
        v.saturated[0] = float(limited or ik.saturated)
        v.near_singular[0] = float(out.near_singular or ik.damping > 0.0)
        norms = self._xi_norms()
        worst = max(norms)
        tol = self._tol
        return self._finish(worst < tol, worst > 10.0 * tol, norms[0], out.tau_a, limited, False)

    def _xi_norms(self) -> list[float]:
        """Euclidean norm of every ξ component as just written to the telemetry [SI]."""
        values: list[float] = self._views.xi_block.tolist()
        if self._views.xi_default:
            # The default layout, unrolled: 3-vectors, e (6), x, then 3-vectors.
            (a0, a1, a2, b0, b1, b2, c0, c1, c2, d0, d1, d2) = values[:12]
            (e0, e1, e2, e3, e4, e5, x) = values[12:19]
            (f0, f1, f2, g0, g1, g2, h0, h1, h2, i0, i1, i2) = values[19:]
            sqrt = math.sqrt
            return [
                sqrt(a0 * a0 + a1 * a1 + a2 * a2),
                sqrt(b0 * b0 + b1 * b1 + b2 * b2),
                sqrt(c0 * c0 + c1 * c1 + c2 * c2),
                sqrt(d0 * d0 + d1 * d1 + d2 * d2),
                sqrt(e0 * e0 + e1 * e1 + e2 * e2 + e3 * e3 + e4 * e4 + e5 * e5),
                abs(x),
                sqrt(f0 * f0 + f1 * f1 + f2 * f2),
                sqrt(g0 * g0 + g1 * g1 + g2 * g2),
                sqrt(h0 * h0 + h1 * h1 + h2 * h2),
                sqrt(i0 * i0 + i1 * i1 + i2 * i2),
            ]
        out = []
        for i, n in self._views.xi_offsets:
            if n == 3:
                a, b, c = values[i], values[i + 1], values[i + 2]
                out.append(math.sqrt(a * a + b * b + c * c))
            elif n == 1:
                out.append(abs(values[i]))
            else:
                out.append(math.sqrt(sum([x * x for x in values[i : i + n]])))
        return out

    def _aligned_torque(self, torques: FloatArray) -> FloatArray:
        """The torque reading paired with the finite-difference q̇ in the observer.

        The observer differences the momentum ``M q̇`` of consecutive cycles. With
        ``q̇`` the finite difference over the last tick (the speed at the tick's
        midpoint), that difference spans midpoint to midpoint, i.e. half of the
        previous tick and half of the current one. A torque reading that is the mean
        over its tick (``torque_alignment = "tick_mean"``: egm-sim's dynamic plant,
        a filtered drive reading) is therefore averaged with the previous one; a
        reading consistent with the end of the tick (``"sample"``: egm-sim
        ``--ideal``) is used as it is.
        """
        tau = np.asarray(torques, dtype=np.float64)
        if self.config.daemon.torque_alignment == "sample":
            return tau
        prev = self._tau_prev
        self._tau_prev = tau
        if prev is None:
            return tau
        mid = self._tau_mid
        np.add(tau, prev, out=mid)
        mid *= 0.5
        return mid

    def _limit(self, ref: JointReference, dt: float) -> tuple[JointReference, bool]:
        """Clamp the IK output to the daemon's limits (speed, acceleration, position).

        The checks run on Python floats (cheaper than numpy on seven values); the rare
        clamp itself uses the vector form.
        """
        qd = ref.qd
        q = ref.q
        q_list: list[float] = q.tolist()
        qd_list: list[float] = qd.tolist()
        total = sum(q_list) + sum(qd_list)
        if total - total != 0.0 and not (np.isfinite(q).all() and np.isfinite(qd).all()):
            raise SafetyLimitExceeded("joint_reference", math.nan, math.inf)
        limits = self.config.limits
        limited = False
        prev = self._sent
        ramp = 1.0
        if limits.ramp_in_time > 0.0:
            ramp = min(1.0, max(self._session_time / limits.ramp_in_time, 0.05))
        dv_max = limits.joint_accel_limit * ramp * dt
        worst_dv = max([abs(a - b) for a, b in zip(qd_list, prev.qd.tolist(), strict=True)])
        if worst_dv > dv_max:
            dv = qd - prev.qd
            qd = prev.qd + dv * (dv_max / worst_dv)
            qd_list = qd.tolist()
            limited = True
        ratio = max([abs(a) / b for a, b in zip(qd_list, self._vmax_list, strict=True)])
        if ratio > 1.0:
            qd = qd / ratio
            limited = True
        if limited:
            q = prev.q + qd * dt
            q_list = q.tolist()
        lower, upper = self._lower_list, self._upper_list
        if (
            min([x - lo for x, lo in zip(q_list, lower, strict=True)]) < 0.0
            or min([hi - x for x, hi in zip(q_list, upper, strict=True)]) < 0.0
        ):
            outside = (q < self._lower) | (q > self._upper)
            q = np.clip(q, np.minimum(self._lower, prev.q), np.maximum(self._upper, prev.q))
            qd = np.where(outside, 0.0, qd)
            limited = True
        if limited:
            self.safety_events += 1
            return JointReference(q, qd), True
        return ref, False


#: (offset, size) of the ξ components in the default layout's ξ span.
_XI_DEFAULT_OFFSETS = (
    (0, 3),
    (3, 3),
    (6, 3),
    (9, 3),
    (12, 6),
    (18, 1),
    (19, 3),
    (22, 3),
    (25, 3),
    (28, 3),
)


class _TelemetryViews:
    """Writable views of the telemetry vector, one per field, made once (no per-cycle
    dictionary look-ups or slice objects)."""

    def __init__(self, buf: FloatArray, layout: TelemetryLayout) -> None:
        for name in layout.names:
            setattr(self, name, buf[layout.slice(name)])
        e = buf[layout.slice("e")]
        self.e_p: FloatArray = e[:3]
        self.e_o: FloatArray = e[3:]
        # ξ's slices, read back with one tolist(): the span from the first to the last
        # component (contiguous in the default layout) and each component's offset in it.
        slices = [layout.slice(n) for n in XI_COMPONENTS]
        first = min(sl.start for sl in slices)
        self.xi_block: FloatArray = buf[first : max(sl.stop for sl in slices)]
        self.xi_offsets: tuple[tuple[int, int], ...] = tuple(
            (sl.start - first, sl.stop - sl.start) for sl in slices
        )
        self.xi_default = self.xi_offsets == _XI_DEFAULT_OFFSETS

    def __getattr__(self, name: str) -> FloatArray:
        # Only reached for a field the layout lacks.
        raise AttributeError(f"telemetry layout has no field {name!r}")


def _dist3(a: FloatArray, b: FloatArray) -> float:
    """‖a − b‖ of two 3-vectors, on floats."""
    x, y, z = a.tolist()
    u, v, w = b.tolist()
    return math.sqrt((x - u) ** 2 + (y - v) ** 2 + (z - w) ** 2)


def _robot_time(msg: RobotMessage) -> float | None:
    """The robot's clock of a message [s]: feedBack.time, else the header tm."""
    if msg.time_s is not None:
        return msg.time_s
    if msg.tm_ms is not None:
        return msg.tm_ms * 1e-3
    return None
