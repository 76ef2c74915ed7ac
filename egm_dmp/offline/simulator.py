"""Offline closed-loop simulation: the coupled DMP driving the paper's ideal robot.

The paper models the robot (its internal controller included) as a double
integrator, ``ÿ_a = ÿ_r`` and ``ω̇_a = ω̇_r`` (Section "Control Algorithm",
Eq. ``cartesian_entire_control_a``-``b``), and perturbs it by adding a load
disturbance acceleration to the reference. This module runs exactly that loop:

* once per control period ``dt`` (4 ms, the EGM period) the measured robot
  pose and twist go into :func:`egm_dmp.dmp.coupling.step`, the same function the
  daemon calls; it returns ``ÿ_r``, ``ω̇_r`` and the DMP state advanced by ``dt``;
* the references are held over the period (zero-order hold, as EGM does) and
  the robot is integrated with ``robot_substeps`` exact constant-acceleration
  sub-steps, plus any scripted :class:`LoadDisturbance` active at that instant
  and any :data:`Disturbance` callable (both evaluated at the sub-step
  midpoint); the orientation is integrated on S³ with world-frame ω
  (``q̇ = ½ ω ⊗ q``), with the sub-step's mid-point ω, and its sign is never
  re-canonicalised;
* an optional :data:`Perturbation` hook may replace the DMP state before each
  tick (to kick q_c, say), which no real robot could do but a test of the
  DMP's own stability needs.

With ``arm=JointArm(...)`` the ideal robot is instead the one egm-sim ``--ideal``
and the daemon (``daemon.pd_state = "reference"``) see: the references go through
the same acceleration-level IK (:func:`egm_dmp.robot.ik.ik_step`, semi-implicit Euler in
joint space, from the same start joints), and the robot pose and twist are
``FK(q_r)`` and ``J(q_r) q̇_r``. Only this model reproduces a loopback run sample
by sample; the Cartesian double integrator differs from it by the joint-space
integration (≈ 0.6 mm mid-way in Setup 2).

Every tick records the state *before* the step (so sample 0 is the initial
condition) into a :class:`TimeSeries`, including the references and
feedforward of that step and the norms of the paper's state vector ξ
(Eq. ``cartesian_states_first_time``). The CLI, the setups, the figures and the
tests all run this one simulator.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from egm_dmp.dmp import coupling
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.errors import EgmDmpError

FloatArray = NDArray[np.float64]

#: ``disturbance(t) -> (linear (3,) [m/s²], angular (3,) [rad/s²])``: a load
#: disturbance added to the robot's accelerations at simulation time ``t`` [s].
Disturbance = Callable[[float], tuple[ArrayLike, ArrayLike]]
#: ``perturb(t, state) -> state``: called before every tick with the simulation
#: time [s]; returns the DMP state to use (the same one to leave it alone).
Perturbation = Callable[[float, coupling.LoopState], coupling.LoopState]

__all__ = [
    "XI_COMPONENTS",
    "Disturbance",
    "JointArm",
    "LoadDisturbance",
    "Perturbation",
    "RobotState",
    "SimulationDivergedError",
    "TimeSeries",
    "advance_robot",
    "converged",
    "final_norms",
    "robot_at",
    "simulate",
]

#: Names of the ξ components, in the paper's order; the series holds
#: ``norm_<name>`` for each.
XI_COMPONENTS: tuple[str, ...] = (
    "pos_error",  # y_a − y_c [m]
    "vel_error",  # ẏ_a − ẏ_c [m/s]
    "d_ac",  # d(q_a q̄_c) [rad]
    "ang_vel_error",  # ω_a − ω_c [rad/s]
    "e",  # [e_p; e_o] [m, rad]
    "x",  # phase [1]
    "yc_minus_g",  # y_c − g [m]
    "z",  # z [m/s · s]
    "d_cg",  # d(q_c q̄_g) [rad]
    "omega_z",  # ω_z [rad]
)


class SimulationDivergedError(EgmDmpError):
    """The simulated loop produced a non-finite value.

    Attributes:
        time: Simulation time of the offending tick [s].
        quantity: What became non-finite.
    """

    def __init__(self, time: float, quantity: str) -> None:
        self.time = time
        self.quantity = quantity
        super().__init__(f"non-finite {quantity} at t = {time:.4f} s")


@dataclass(frozen=True)
class LoadDisturbance:
    """A scripted push: an acceleration added to the robot over a time window.

    Models the paper's perturbation, "a corresponding acceleration was then
    added to the reference acceleration ÿ_r as a load disturbance".

    Attributes:
        start: Onset [s] (simulation time).
        duration: Length of the window [s].
        linear: Linear acceleration, world frame, shape (3,) [m/s²].
        angular: Angular acceleration, world frame, shape (3,) [rad/s²].
    """

    start: float
    duration: float
    linear: FloatArray = field(default_factory=lambda: np.zeros(3))
    angular: FloatArray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "linear", np.asarray(self.linear, dtype=np.float64).reshape(3))
        object.__setattr__(self, "angular", np.asarray(self.angular, dtype=np.float64).reshape(3))
        if not (math.isfinite(self.start) and self.duration > 0.0):
            raise ValueError(f"bad disturbance window start={self.start} duration={self.duration}")

    def active(self, t: float) -> bool:
        """Whether the push acts at time ``t`` [s] (window ``[start, start + duration)``)."""
        return self.start <= t < self.start + self.duration


@dataclass(frozen=True)
class RobotState:
    """The ideal robot's pose and twist (world frame, SI).

    Attributes:
        y: Position (3,) [m].
        v: Linear velocity (3,) [m/s].
        q: Orientation (4,) (w, x, y, z).
        w: Angular velocity (3,) [rad/s].
    """

    y: FloatArray
    v: FloatArray
    q: FloatArray
    w: FloatArray

    def measured(self) -> coupling.Measured:
        """The robot state as the loop's feedback (ideal, noise-free)."""
        return coupling.Measured(y_a=self.y, q_a=self.q, v_a=self.v, w_a=self.w)

    @classmethod
    def from_measured(cls, measured: coupling.Measured) -> RobotState:
        """The robot at a measured pose and twist (copies the arrays)."""
        return cls(
            y=np.array(measured.y_a, dtype=np.float64).reshape(3),
            v=np.array(measured.v_a, dtype=np.float64).reshape(3),
            q=np.array(measured.q_a, dtype=np.float64).reshape(4),
            w=np.array(measured.w_a, dtype=np.float64).reshape(3),
        )


@dataclass(frozen=True)
class JointArm:
    """The ideal robot seen in joint space: IK-integrated joint references.

    Attributes:
        model: The arm's kinematic model.
        q0: Start joints (7,) [rad], chain order (also the null-space posture).
        ik: IK settings (the daemon's ``[ik]`` section).
    """

    model: Any
    q0: FloatArray
    ik: Any = None


def _arm_state(arm: JointArm, q: FloatArray, qd: FloatArray) -> RobotState:
    y, qa = arm.model.fk(q)
    twist = arm.model.jacobian(q) @ qd
    return RobotState(y=y, v=twist[:3].copy(), q=qa, w=twist[3:].copy())


def robot_at(position: ArrayLike, orientation: ArrayLike) -> RobotState:
    """A robot at rest at the given pose [m], (w, x, y, z)."""
    return RobotState(
        y=np.asarray(position, dtype=np.float64).reshape(3).copy(),
        v=np.zeros(3),
        q=quat.as_quaternion(orientation),
        w=np.zeros(3),
    )


@dataclass(frozen=True)
class TimeSeries:
    """A recorded closed-loop run, one row per control tick.

    Keys of :meth:`as_mapping` (all arrays, first axis = samples n):

    ``t`` (n,) [s]; ``y_c``, ``y_a``, ``yd_c``, ``v_a`` (n, 3) [m], [m/s];
    ``q_c``, ``q_a`` (n, 4) wxyz; ``w_c``, ``w_a`` (n, 3) [rad/s];
    ``tau_a`` (n,) [s]; ``tau`` (n,) [s] (nominal, constant); ``x`` (n,);
    ``d_cg``, ``d_ac`` (n, 3) [rad]; ``ydd_r``, ``wd_r`` (n, 3) the step's
    references [m/s²], [rad/s²] (before any disturbance); ``ydd_c``, ``wd_c``
    (n, 3) its feedforward [m/s²], [rad/s²]; ``e_p``, ``e_o`` (n, 3) the
    low-pass-filtered errors [m], [rad]; ``pushed`` (n,) 1.0 while a
    disturbance acts; ``norm_<c>`` (n,) for every ``c`` in
    :data:`XI_COMPONENTS`; ``goal_position`` (3,) [m] and ``goal_orientation``
    (4,) (not per-sample).

    ``final_state`` and ``final_robot`` are the loop and robot state at the last
    sample (the start of the next run, were it continued); they are not in
    :meth:`as_mapping`.
    """

    t: FloatArray
    y_c: FloatArray
    q_c: FloatArray
    yd_c: FloatArray
    w_c: FloatArray
    y_a: FloatArray
    q_a: FloatArray
    v_a: FloatArray
    w_a: FloatArray
    tau_a: FloatArray
    tau: float
    x: FloatArray
    d_cg: FloatArray
    d_ac: FloatArray
    ydd_r: FloatArray
    wd_r: FloatArray
    ydd_c: FloatArray
    wd_c: FloatArray
    e_p: FloatArray
    e_o: FloatArray
    pushed: FloatArray
    norms: Mapping[str, FloatArray]
    goal_position: FloatArray
    goal_orientation: FloatArray
    final_state: coupling.LoopState
    final_robot: RobotState

    def as_mapping(self) -> dict[str, FloatArray]:
        """All recorded arrays by name (see the class docstring)."""
        out: dict[str, FloatArray] = {
            "t": self.t,
            "y_c": self.y_c,
            "q_c": self.q_c,
            "yd_c": self.yd_c,
            "w_c": self.w_c,
            "y_a": self.y_a,
            "q_a": self.q_a,
            "v_a": self.v_a,
            "w_a": self.w_a,
            "tau_a": self.tau_a,
            "tau": np.full_like(self.t, self.tau),
            "x": self.x,
            "d_cg": self.d_cg,
            "d_ac": self.d_ac,
            "ydd_r": self.ydd_r,
            "wd_r": self.wd_r,
            "ydd_c": self.ydd_c,
            "wd_c": self.wd_c,
            "e_p": self.e_p,
            "e_o": self.e_o,
            "pushed": self.pushed,
            "goal_position": self.goal_position,
            "goal_orientation": self.goal_orientation,
        }
        for name, values in self.norms.items():
            out[f"norm_{name}"] = values
        return out

    def columns(self) -> dict[str, FloatArray]:
        """Flat 1-D columns for a CSV: ``t, yc_x.., qc_w.., ya_x.., qa_w.., tau_a, ...``."""
        cols: dict[str, FloatArray] = {"t": self.t}
        for prefix, arr, comps in (
            ("yc", self.y_c, "xyz"),
            ("qc", self.q_c, "wxyz"),
            ("ya", self.y_a, "xyz"),
            ("qa", self.q_a, "wxyz"),
            ("ydc", self.yd_c, "xyz"),
            ("wc", self.w_c, "xyz"),
            ("va", self.v_a, "xyz"),
            ("wa", self.w_a, "xyz"),
            ("dcg", self.d_cg, "xyz"),
            ("dac", self.d_ac, "xyz"),
        ):
            for j, c in enumerate(comps):
                cols[f"{prefix}_{c}"] = arr[:, j]
        cols["tau_a"] = self.tau_a
        cols["tau"] = np.full_like(self.t, self.tau)
        cols["x"] = self.x
        cols["pushed"] = self.pushed
        for name, values in self.norms.items():
            cols[f"norm_{name}"] = values
        return cols

    def max_qc_step(self) -> float:
        """Largest tick-to-tick change ``‖q_c[k+1] − q_c[k]‖`` (4-vector norm).

        A sign flip of q_c would show as ≈ 2, any jump as a value far above
        ``‖ω_c‖ dt / 2``.
        """
        if len(self.t) < 2:
            return 0.0
        return float(np.max(np.linalg.norm(np.diff(self.q_c, axis=0), axis=1)))


def final_norms(series: TimeSeries) -> dict[str, float]:
    """Norm of every ξ component at the last sample."""
    return {name: float(values[-1]) for name, values in series.norms.items()}


def converged(series: TimeSeries, threshold: float = 1e-3) -> bool:
    """Whether every ξ component has a norm below ``threshold`` at the end.

    Components mix units (m, m/s, rad, rad/s, 1); ``1e-3`` means 1 mm, 1 mrad
    and so on, finer than the YuMi's repeatability for the position terms.
    """
    return all(v < threshold for v in final_norms(series).values())


def _xi_norms(sv: coupling.StateVector) -> tuple[float, ...]:
    return tuple(float(np.linalg.norm(np.asarray(getattr(sv, c)))) for c in XI_COMPONENTS)


def _disturbed(
    ydd_r: FloatArray,
    wd_r: FloatArray,
    t: float,
    disturbances: Sequence[LoadDisturbance],
    disturbance: Disturbance | None,
) -> tuple[FloatArray, FloatArray]:
    """The reference accelerations plus every disturbance acting at ``t`` [s]."""
    a_lin = ydd_r
    a_ang = wd_r
    for dist in disturbances:
        if dist.active(t):
            a_lin = a_lin + dist.linear
            a_ang = a_ang + dist.angular
    if disturbance is not None:
        lin, ang = disturbance(t)
        a_lin = a_lin + np.asarray(lin, dtype=np.float64)
        a_ang = a_ang + np.asarray(ang, dtype=np.float64)
    return a_lin, a_ang


def _pushed(
    t: float, disturbances: Sequence[LoadDisturbance], disturbance: Disturbance | None
) -> bool:
    if any(d.active(t) for d in disturbances):
        return True
    if disturbance is None:
        return False
    lin, ang = disturbance(t)
    return bool(np.any(np.asarray(lin) != 0.0) or np.any(np.asarray(ang) != 0.0))


def advance_robot(
    robot: RobotState,
    ydd_r: FloatArray,
    wd_r: FloatArray,
    t0: float,
    dt: float,
    substeps: int,
    disturbances: Sequence[LoadDisturbance] = (),
    disturbance: Disturbance | None = None,
) -> RobotState:
    """Integrate the ideal robot (double integrator) over one control period.

    The references are held constant over the period (zero-order hold); each
    sub-step is exact for constant acceleration, with the disturbances
    evaluated at the sub-step midpoint.

    Args:
        robot: State at the start of the period.
        ydd_r: Reference linear acceleration (3,) [m/s²].
        wd_r: Reference angular acceleration (3,) [rad/s²].
        t0: Time at the start of the period [s] (for the disturbance windows).
        dt: Period [s].
        substeps: Number of sub-steps.
        disturbances: Pushes to add while active.
        disturbance: A further load disturbance, as a function of time.

    Returns:
        The state at ``t0 + dt``.
    """
    y, v, q, w = robot.y.copy(), robot.v.copy(), robot.q, robot.w.copy()
    h = dt / substeps
    for i in range(substeps):
        a_lin, a_ang = _disturbed(ydd_r, wd_r, t0 + (i + 0.5) * h, disturbances, disturbance)
        # Exact for constant acceleration over the sub-step.
        y = y + h * v + (0.5 * h * h) * a_lin
        v = v + h * a_lin
        w_mid = w + (0.5 * h) * a_ang
        q = quat.integrate_angular_velocity(q, w_mid, h)
        w = w + h * a_ang
    return RobotState(y=y, v=v, q=q, w=w)


def simulate(
    params: DmpParameters,
    duration: float,
    *,
    robot: RobotState | coupling.Measured | None = None,
    state: coupling.LoopState | None = None,
    gains: coupling.CouplingGains | None = None,
    disturbances: Sequence[LoadDisturbance] = (),
    disturbance: Disturbance | None = None,
    perturb: Perturbation | None = None,
    dt: float = 0.004,
    substeps: int = 4,
    integrator: coupling.Integrator = "midpoint",
    robot_substeps: int = 4,
    arm: JointArm | None = None,
) -> TimeSeries:
    """Run the temporally coupled loop against the ideal double-integrator robot.

    Times seen by ``disturbances``, ``disturbance`` and ``perturb`` are simulation
    times, ``t = k dt`` from the start of the run (not ``state.t``).

    Args:
        params: The DMP.
        duration: Simulated time [s]; ``round(duration/dt)`` ticks are run.
        robot: Initial robot state (a :class:`RobotState` or the loop's
            :class:`~egm_dmp.dmp.coupling.Measured`); default: at rest at the DMP's
            start pose.
        state: Initial loop state; default :func:`egm_dmp.dmp.coupling.initial_state`.
        gains: Coupling and PD gains; default :class:`~egm_dmp.dmp.coupling.CouplingGains`.
        disturbances: Scripted pushes (simulation time windows).
        disturbance: A further load disturbance as a function of time, added to
            the pushes.
        perturb: Hook that may replace the DMP state before each tick
            (including the last, recorded sample).
        dt: Control period [s] (EGM: 0.004).
        substeps: DMP integration sub-steps per tick (passed to ``coupling.step``).
        integrator: DMP integrator (passed to ``coupling.step``).
        robot_substeps: Robot integration sub-steps per tick.
        arm: Integrate the robot in joint space through the IK instead of as a
            Cartesian double integrator (module docstring); ``robot`` is then
            ignored and the robot starts at rest at ``arm.q0``. The
            disturbances are then evaluated once per tick, at its start.

    Returns:
        The recorded :class:`TimeSeries`, ``round(duration/dt) + 1`` samples.

    Raises:
        SimulationDivergedError: if any recorded value becomes non-finite.
        ValueError: for a non-positive duration or dt, or substeps < 1.
    """
    if not (duration > 0.0 and dt > 0.0) or substeps < 1 or robot_substeps < 1:
        raise ValueError(
            f"bad simulation settings: duration={duration}, dt={dt}, "
            f"substeps={substeps}, robot_substeps={robot_substeps}"
        )
    gains = coupling.CouplingGains() if gains is None else gains
    loop = coupling.initial_state(params) if state is None else state
    if robot is None:
        rob = robot_at(params.start_position, params.start_orientation)
    elif isinstance(robot, coupling.Measured):
        rob = RobotState.from_measured(robot)
    else:
        rob = robot
    joint_ref = None
    if arm is not None:
        from egm_dmp.robot.ik import IkConfig, JointReference, ik_step

        ik_config = arm.ik if arm.ik is not None else IkConfig()
        joint_ref = JointReference.at_rest(np.asarray(arm.q0, dtype=np.float64))
        rob = _arm_state(arm, joint_ref.q, joint_ref.qd)
    n_ticks = round(duration / dt)
    n = n_ticks + 1

    t_rec = np.empty(n)
    vec3 = {
        k: np.empty((n, 3))
        for k in (
            "y_c",
            "yd_c",
            "w_c",
            "y_a",
            "v_a",
            "w_a",
            "d_cg",
            "d_ac",
            "ydd_r",
            "wd_r",
            "ydd_c",
            "wd_c",
            "e_p",
            "e_o",
        )
    }
    vec4 = {k: np.empty((n, 4)) for k in ("q_c", "q_a")}
    tau_a = np.empty(n)
    x_rec = np.empty(n)
    pushed = np.zeros(n)
    norms = np.empty((n, len(XI_COMPONENTS)))

    t0 = loop.t
    for k in range(n):
        t_sim = t0 + k * dt
        t_rel = t_sim - t0
        if perturb is not None:
            loop = perturb(t_rel, loop)
        measured = rob.measured()
        out = coupling.step(
            params, gains, loop, measured, dt, substeps=substeps, integrator=integrator
        )
        sv = coupling.state_vector(params, loop, measured, gains)
        row = _xi_norms(sv)
        if not (math.isfinite(out.tau_a) and all(math.isfinite(v) for v in row)):
            raise SimulationDivergedError(t_rel, "state vector or tau_a")
        if not (np.all(np.isfinite(out.ydd_r)) and np.all(np.isfinite(out.wd_r))):
            raise SimulationDivergedError(t_rel, "reference acceleration")
        t_rec[k] = t_rel
        vec3["y_c"][k] = loop.y_c
        vec4["q_c"][k] = loop.q_c
        vec3["yd_c"][k] = out.yd_c
        vec3["w_c"][k] = out.w_c
        vec3["y_a"][k] = rob.y
        vec4["q_a"][k] = rob.q
        vec3["v_a"][k] = rob.v
        vec3["w_a"][k] = rob.w
        vec3["d_cg"][k] = out.d_cg
        vec3["d_ac"][k] = out.d_ac
        vec3["ydd_r"][k] = out.ydd_r
        vec3["wd_r"][k] = out.wd_r
        vec3["ydd_c"][k] = out.ydd_c
        vec3["wd_c"][k] = out.wd_c
        vec3["e_p"][k] = loop.e_p
        vec3["e_o"][k] = loop.e_o
        tau_a[k] = out.tau_a
        x_rec[k] = loop.x
        norms[k] = row
        pushed[k] = float(_pushed(t_rel, disturbances, disturbance))
        if k == n_ticks:
            break
        if arm is not None and joint_ref is not None:
            a_lin, a_ang = _disturbed(out.ydd_r, out.wd_r, t_rel, disturbances, disturbance)
            xdd = np.concatenate((a_lin, a_ang))
            joint_ref = ik_step(arm.model, ik_config, joint_ref, xdd, dt, arm.q0).ref
            rob = _arm_state(arm, joint_ref.q, joint_ref.qd)
        else:
            rob = advance_robot(
                rob, out.ydd_r, out.wd_r, t_rel, dt, robot_substeps, disturbances, disturbance
            )
        loop = out.state

    return TimeSeries(
        t=t_rec,
        y_c=vec3["y_c"],
        q_c=vec4["q_c"],
        yd_c=vec3["yd_c"],
        w_c=vec3["w_c"],
        y_a=vec3["y_a"],
        q_a=vec4["q_a"],
        v_a=vec3["v_a"],
        w_a=vec3["w_a"],
        tau_a=tau_a,
        tau=float(params.tau),
        x=x_rec,
        d_cg=vec3["d_cg"],
        d_ac=vec3["d_ac"],
        ydd_r=vec3["ydd_r"],
        wd_r=vec3["wd_r"],
        ydd_c=vec3["ydd_c"],
        wd_c=vec3["wd_c"],
        e_p=vec3["e_p"],
        e_o=vec3["e_o"],
        pushed=pushed,
        norms={name: norms[:, j].copy() for j, name in enumerate(XI_COMPONENTS)},
        goal_position=np.asarray(params.goal_position, dtype=np.float64).copy(),
        goal_orientation=np.asarray(params.goal_orientation, dtype=np.float64).copy(),
        final_state=loop,
        final_robot=rob,
    )
