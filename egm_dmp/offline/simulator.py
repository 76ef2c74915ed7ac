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

With ``arm=JointArm(...)`` the robot is instead the ideal arm egm-sim ``--ideal``
shows the daemon, and the controller is the daemon's own
:class:`~egm_dmp.control.cycle.ControlCycle`: the arm reports exactly the joints it
was last sent, on a robot clock of ``dt`` per tick; the cycle estimates the joint
state from that feedback, runs the coupled DMP, the IK and the command limits
(speed, acceleration with its ramp-in, position), and the scripted disturbances
enter as the cycle's injected load disturbance. As in the daemon, the session
starts by holding the arm for ``daemon.hold_before_start`` (not recorded), and the
DMP is then re-anchored at the arm's pose (or starts converged, per
``daemon.start_converged``). Only this model reproduces a loopback run sample by
sample; the Cartesian double integrator differs from it by the joint-space
integration (sub-millimetre mid-way in Setup 2). It has no joints, so it shares
:func:`~egm_dmp.dmp.coupling.step` with the cycle but not the cycle itself.

Every tick records the state *before* the step (so sample 0 is the initial
condition) into a :class:`TimeSeries`, including the references and
feedforward of that step and the norms of the paper's state vector ξ
(Eq. ``cartesian_states_first_time``). The CLI, the setups, the figures and the
tests all run this one simulator.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from egm_dmp.dmp import coupling
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.errors import EgmDmpError

if TYPE_CHECKING:
    from egm_dmp.config import Config
    from egm_dmp.robot.ik import IkConfig
    from egm_dmp.robot.kinematics import ArmModel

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
    """The ideal robot seen in joint space, driven by the daemon's control cycle.

    Attributes:
        model: The arm's kinematic model (:class:`egm_dmp.robot.kinematics.ArmModel`).
        q0: Start joints (7,) [rad], chain order (also the null-space posture).
        ik: IK settings (the daemon's ``[ik]`` section); default ``config.ik``.
        config: The configuration the cycle runs with (``[daemon]``, ``[limits]``,
            ``[ik]``; ``[coupling]`` unless ``simulate(gains=...)``); default: the
            documented defaults.
    """

    model: ArmModel
    q0: FloatArray
    ik: IkConfig | None = None
    config: Config | None = None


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


class _Recording:
    """The arrays of a :class:`TimeSeries`, filled one tick at a time."""

    _VEC3 = (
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

    def __init__(self, n: int) -> None:
        self.t = np.empty(n)
        self.vec3 = {k: np.empty((n, 3)) for k in self._VEC3}
        self.vec4 = {k: np.empty((n, 4)) for k in ("q_c", "q_a")}
        self.tau_a = np.empty(n)
        self.x = np.empty(n)
        self.pushed = np.zeros(n)
        self.norms = np.empty((n, len(XI_COMPONENTS)))

    def add(
        self,
        k: int,
        t: float,
        state: coupling.LoopState,
        robot: RobotState | coupling.Measured,
        out: coupling.StepOutput,
        norms: Sequence[float],
        pushed: bool,
    ) -> None:
        """Sample ``k`` at time ``t`` [s]: the state before the step, the robot, the
        step's output and the ξ norms.

        Raises:
            SimulationDivergedError: if ``τ_a``, ξ or the references are not finite.
        """
        if not (math.isfinite(out.tau_a) and all(math.isfinite(v) for v in norms)):
            raise SimulationDivergedError(t, "state vector or tau_a")
        if not (np.all(np.isfinite(out.ydd_r)) and np.all(np.isfinite(out.wd_r))):
            raise SimulationDivergedError(t, "reference acceleration")
        if isinstance(robot, RobotState):
            y_a, q_a, v_a, w_a = robot.y, robot.q, robot.v, robot.w
        else:
            y_a, q_a, v_a, w_a = robot.y_a, robot.q_a, robot.v_a, robot.w_a
        vec3, vec4 = self.vec3, self.vec4
        self.t[k] = t
        vec3["y_c"][k] = state.y_c
        vec4["q_c"][k] = state.q_c
        vec3["yd_c"][k] = out.yd_c
        vec3["w_c"][k] = out.w_c
        vec3["y_a"][k] = y_a
        vec4["q_a"][k] = q_a
        vec3["v_a"][k] = v_a
        vec3["w_a"][k] = w_a
        vec3["d_cg"][k] = out.d_cg
        vec3["d_ac"][k] = out.d_ac
        vec3["ydd_r"][k] = out.ydd_r
        vec3["wd_r"][k] = out.wd_r
        vec3["ydd_c"][k] = out.ydd_c
        vec3["wd_c"][k] = out.wd_c
        vec3["e_p"][k] = state.e_p
        vec3["e_o"][k] = state.e_o
        self.tau_a[k] = out.tau_a
        self.x[k] = state.x
        self.norms[k] = norms
        self.pushed[k] = float(pushed)

    def series(
        self, params: DmpParameters, final_state: coupling.LoopState, final_robot: RobotState
    ) -> TimeSeries:
        vec3, vec4 = self.vec3, self.vec4
        return TimeSeries(
            t=self.t,
            y_c=vec3["y_c"],
            q_c=vec4["q_c"],
            yd_c=vec3["yd_c"],
            w_c=vec3["w_c"],
            y_a=vec3["y_a"],
            q_a=vec4["q_a"],
            v_a=vec3["v_a"],
            w_a=vec3["w_a"],
            tau_a=self.tau_a,
            tau=float(params.tau),
            x=self.x,
            d_cg=vec3["d_cg"],
            d_ac=vec3["d_ac"],
            ydd_r=vec3["ydd_r"],
            wd_r=vec3["wd_r"],
            ydd_c=vec3["ydd_c"],
            wd_c=vec3["wd_c"],
            e_p=vec3["e_p"],
            e_o=vec3["e_o"],
            pushed=self.pushed,
            norms={name: self.norms[:, j].copy() for j, name in enumerate(XI_COMPONENTS)},
            goal_position=np.asarray(params.goal_position, dtype=np.float64).copy(),
            goal_orientation=np.asarray(params.goal_orientation, dtype=np.float64).copy(),
            final_state=final_state,
            final_robot=final_robot,
        )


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
    """Run the temporally coupled loop against the ideal robot.

    Times seen by ``disturbances``, ``disturbance`` and ``perturb`` are simulation
    times, ``t = k dt`` from the start of the run (not ``state.t``).

    Args:
        params: The DMP.
        duration: Simulated time [s]; ``round(duration/dt)`` ticks are run.
        robot: Initial robot state (a :class:`RobotState` or the loop's
            :class:`~egm_dmp.dmp.coupling.Measured`); default: at rest at the DMP's
            start pose.
        state: Initial loop state; default :func:`egm_dmp.dmp.coupling.initial_state`.
        gains: Coupling and PD gains; default :class:`~egm_dmp.dmp.coupling.CouplingGains`
            (with ``arm``: ``arm.config``'s ``[coupling]``).
        disturbances: Scripted pushes (simulation time windows).
        disturbance: A further load disturbance as a function of time, added to
            the pushes.
        perturb: Hook that may replace the DMP state before each tick
            (including the last, recorded sample).
        dt: Control period [s] (EGM: 0.004).
        substeps: DMP integration sub-steps per tick (passed to ``coupling.step``).
        integrator: DMP integrator (passed to ``coupling.step``).
        robot_substeps: Robot integration sub-steps per tick.
        arm: Run the daemon's control cycle against the ideal arm in joint space
            instead of the Cartesian double integrator (module docstring). ``robot``
            is then ignored (the arm starts at rest at ``arm.q0``), the DMP starts
            as in the daemon (``state`` and ``perturb`` must be None), the
            integrator is the cycle's midpoint rule, ``dt`` a whole number of
            microseconds within the cycle's period range (2 to 8 ms), and the
            disturbances are evaluated once per tick, at its start.

    Returns:
        The recorded :class:`TimeSeries`, ``round(duration/dt) + 1`` samples.

    Raises:
        SimulationDivergedError: if any recorded value becomes non-finite (with
            ``arm``: also if the cycle holds the arm on a fault).
        ValueError: for a non-positive duration or dt, substeps < 1, or settings the
            joint-space arm does not support.
    """
    if not (duration > 0.0 and dt > 0.0) or substeps < 1 or robot_substeps < 1:
        raise ValueError(
            f"bad simulation settings: duration={duration}, dt={dt}, "
            f"substeps={substeps}, robot_substeps={robot_substeps}"
        )
    if arm is not None:
        return _simulate_arm(
            params,
            duration,
            arm,
            gains,
            disturbances,
            disturbance,
            dt,
            substeps,
            integrator,
            state=state,
            perturb=perturb,
        )
    gains = coupling.CouplingGains() if gains is None else gains
    loop = coupling.initial_state(params) if state is None else state
    if robot is None:
        rob = robot_at(params.start_position, params.start_orientation)
    elif isinstance(robot, coupling.Measured):
        rob = RobotState.from_measured(robot)
    else:
        rob = robot
    n_ticks = round(duration / dt)
    rec = _Recording(n_ticks + 1)
    t0 = loop.t
    for k in range(n_ticks + 1):
        t_rel = (t0 + k * dt) - t0
        if perturb is not None:
            loop = perturb(t_rel, loop)
        measured = rob.measured()
        out = coupling.step(
            params, gains, loop, measured, dt, substeps=substeps, integrator=integrator
        )
        norms = _xi_norms(coupling.state_vector(params, loop, measured, gains))
        rec.add(k, t_rel, loop, rob, out, norms, _pushed(t_rel, disturbances, disturbance))
        if k == n_ticks:
            break
        rob = advance_robot(
            rob, out.ydd_r, out.wd_r, t_rel, dt, robot_substeps, disturbances, disturbance
        )
        loop = out.state
    return rec.series(params, loop, rob)


def _simulate_arm(
    params: DmpParameters,
    duration: float,
    arm: JointArm,
    gains: coupling.CouplingGains | None,
    disturbances: Sequence[LoadDisturbance],
    disturbance: Disturbance | None,
    dt: float,
    substeps: int,
    integrator: coupling.Integrator,
    *,
    state: coupling.LoopState | None,
    perturb: Perturbation | None,
) -> TimeSeries:
    """:func:`simulate` with the joint-space arm and the daemon's control cycle."""
    from egm_dmp.config import load_config
    from egm_dmp.control.cycle import NOMINAL_PERIOD, ControlCycle, CycleResult, Feedback
    from egm_dmp.control.modes import ModeInputs, next_mode
    from egm_dmp.control.telemetry import Mode

    micros = dt * 1e6
    if not (
        0.5 * NOMINAL_PERIOD <= dt <= 2.0 * NOMINAL_PERIOD and abs(micros - round(micros)) < 1e-6
    ):
        raise ValueError(
            f"dt={dt}: the control cycle needs a whole number of microseconds in "
            f"[{0.5 * NOMINAL_PERIOD}, {2.0 * NOMINAL_PERIOD}] s"
        )
    if state is not None or perturb is not None or integrator != "midpoint":
        raise ValueError(
            "with arm=..., the control cycle starts the DMP itself and integrates it with "
            "the midpoint rule: state, perturb and integrator cannot be set"
        )
    config = load_config(data={}) if arm.config is None else arm.config
    config = dataclasses.replace(
        config,
        coupling=config.coupling if gains is None else gains,
        ik=config.ik if arm.ik is None else arm.ik,
    )
    control = ControlCycle(arm.model, config, params, substeps=substeps)
    hold_time = config.daemon.hold_before_start
    q = np.array(arm.q0, dtype=np.float64)
    n_ticks = round(duration / dt)
    rec = _Recording(n_ticks + 1)
    zero3 = np.zeros(3)
    mode = Mode.WAITING
    last: CycleResult | None = None
    tick = 0  # robot clock ticks, the initial hold included
    k = 0  # recorded samples
    while True:
        feedback = Feedback(q, tick * dt, tick)
        started = tick == 0
        if started:
            control.start_session(feedback)
        inputs = ModeInputs(
            message=True,
            session_started=started,
            hold_elapsed=control.session_time >= hold_time,
            converged=last is not None and last.converged,
            diverged=last is not None and last.diverged,
        )
        mode = next_mode(mode, inputs)
        tick += 1
        if mode is Mode.HOLDING:
            last = control.cycle(feedback, mode)
            continue
        t_rel = k * dt
        pushed = _pushed(t_rel, disturbances, disturbance)
        injected = None
        if pushed:
            lin, ang = _disturbed(zero3, zero3, t_rel, disturbances, disturbance)
            injected = np.concatenate((lin, ang))
        last = control.cycle(feedback, mode, disturbance=injected)
        trace = control.last_step
        if last.held or trace is None:
            raise SimulationDivergedError(t_rel, "joint reference (the control cycle held)")
        rec.add(k, t_rel, trace.state, trace.measured, trace.output, control.xi_norms, pushed)
        if k == n_ticks:
            return rec.series(params, trace.state, RobotState.from_measured(trace.measured))
        q = last.q_ref
        k += 1
