"""The temporally coupled closed loop of Karlsson et al., as pure functions over values.

One control tick at a time (:func:`step`): the DMP with the adaptive time
constant τ_a, the filtered tracking errors e_p, e_o that drive τ_a, and the PD
references ÿ_r, ω̇_r with the feedforward of the coupled trajectory. The
orientation has two forms (``params.orientation_form``): the paper's spring on
q_c and a log-linear spring on ε_c = d(q_c ⊗ q̄_g). The equations, the
feedforward with its τ̇_a term, why the log-linear form exists, the sign of q_a
and the handling near −1 are in ``docs/coupled-loop.md``.

This module holds the public types and the conversions; the arithmetic of a
tick is in :mod:`egm_dmp.dmp.kernel`, and by default runs as its compiled twin
:data:`egm_dmp.dmp.compiled.TICK` (``EGM_DMP_KERNELS=reference`` runs the Python one).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import compiled, jit, kernel
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.primitive import DmpParameters, StepConstants
from egm_dmp.errors import ConfigError

FloatArray = NDArray[np.float64]

__all__ = [
    "NEAR_SINGULAR_MARGIN",
    "CouplingGains",
    "LoopState",
    "Measured",
    "StateVector",
    "StepOutput",
    "converged_state",
    "initial_state",
    "measured_at",
    "retarget",
    "state_vector",
    "step",
    "step_output_of",
    "with_coupled_pose",
]

#: ``near_singular`` is raised when ‖d_cg‖ > 2π − this margin [rad].
NEAR_SINGULAR_MARGIN = 0.25
_TWO_PI = 2.0 * math.pi

Integrator = Literal["rk4", "midpoint"]
RobotModel = Literal["double_integrator", "hold"]


@dataclass(frozen=True)
class CouplingGains:
    """Gains of the coupled loop (defaults: those of the Julia package).

    Attributes:
        k_v: Position PD damping gain [1/s].
        k_p: Position PD stiffness gain [1/s²] (k_p = k_v²/4: critically damped).
        k_v_o: Orientation PD damping gain [1/s].
        k_p_o: Orientation PD stiffness gain [1/s²].
        alpha_e: Error filter rate α_e [1/s].
        k_c: Position coupling gain [1/m²].
        k_c_o: Orientation coupling gain [1/rad²] (paper: the same as k_c).
        measured_deviation: With ``daemon.pd_state = "reference"``, also slow the
            DMP down by the measured deviation: the measured tool pose against the
            reference pose delayed by the controller's lag, estimated online
            (``egm_dmp.control.deviation``), so that a blocked or held arm makes the
            movement wait. Also the pose the ``limits.max_pose_error`` check uses.
        k_dev: Gain of the measured position deviation in τ_a [1/m²].
        k_dev_o: Gain of the measured orientation deviation in τ_a [1/rad²].
        deviation_deadband: Dead band ``[m, rad]`` of the measured deviation:
            the servo's tracking error that is not a blocked arm.
        max_lag: Largest controller lag the estimate considers [s], 0.01-0.2.
        limits: How the joint speed and acceleration limits are kept: ``"time_scale"``
            slows the DMP (τ_a) so that its reference stays within them, the path kept
            (``egm_dmp.control.timescale``), with the joint-space clamps as the last net;
            ``"clip"``: the clamps alone.
    """

    k_v: float = 10.0
    k_p: float = 25.0
    k_v_o: float = 10.0
    k_p_o: float = 25.0
    alpha_e: float = 5.0
    k_c: float = 1e4
    k_c_o: float = 1e4
    measured_deviation: bool = True
    k_dev: float = 1e5
    k_dev_o: float = 1e5
    deviation_deadband: tuple[float, float] = (0.002, 0.01)
    max_lag: float = 0.05
    limits: Literal["time_scale", "clip"] = "time_scale"

    def __post_init__(self) -> None:
        if self.limits not in ("time_scale", "clip"):
            raise ConfigError("coupling.limits", self.limits, 'must be "time_scale" or "clip"')
        if not isinstance(self.measured_deviation, bool):
            raise ConfigError(
                "coupling.measured_deviation", self.measured_deviation, "must be true or false"
            )
        band = self.deviation_deadband
        if (
            not isinstance(band, tuple | list)
            or len(band) != 2
            or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in band
            )
            or min(band) < 0.0
        ):
            raise ConfigError(
                "coupling.deviation_deadband", band, "must be two finite numbers >= 0 [m, rad]"
            )
        object.__setattr__(self, "deviation_deadband", (float(band[0]), float(band[1])))
        for f in fields(self):
            if f.name in ("measured_deviation", "deviation_deadband", "limits"):
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"coupling.{f.name}", value, "must be a number")
            if not math.isfinite(value) or value < 0.0:
                raise ConfigError(f"coupling.{f.name}", value, "must be finite and >= 0")
            if f.name == "alpha_e" and value == 0.0:
                raise ConfigError(f"coupling.{f.name}", value, "must be > 0")
            if f.name == "max_lag" and not 0.01 <= value <= 0.2:
                raise ConfigError(f"coupling.{f.name}", value, "must be in 0.01..0.2 s")
            object.__setattr__(self, f.name, float(value))


@dataclass(frozen=True, eq=False)
class LoopState:
    """DMP and filter state (paper's notation); no robot state in here.

    Attributes:
        t: Time since start [s].
        x: Phase [1].
        y_c: (3,) coupled position [m].
        z: (3,) [m/s · s]; ẏ_c = z/τ_a.
        q_c: (4,) coupled orientation, wxyz, sign-continuous.
        omega_z: (3,) [rad]; ω_c = omega_z/τ_a (both forms).
        e_p: (3,) filtered position error [m].
        e_o: (3,) filtered orientation error [rad].
        eps_c: (3,) d(q_c ⊗ q̄_g) [rad] (the log-linear state; kept in both forms).
        eta: (3,) log-linear velocity state τ_a ε̇_c [rad] (paper form: equals omega_z).
    """

    t: float
    x: float
    y_c: FloatArray
    z: FloatArray
    q_c: FloatArray
    omega_z: FloatArray
    e_p: FloatArray
    e_o: FloatArray
    eps_c: FloatArray
    eta: FloatArray


@dataclass(frozen=True, eq=False)
class Measured:
    """The robot's measured pose and twist, world frame, SI.

    Attributes:
        y_a: (3,) position [m]; q_a: (4,) wxyz (any sign);
        v_a: (3,) linear velocity [m/s]; w_a: (3,) angular velocity [rad/s].
    """

    y_a: FloatArray
    q_a: FloatArray
    v_a: FloatArray
    w_a: FloatArray


@dataclass(frozen=True, eq=False)
class StepOutput:
    """Result of one :func:`step`; everything but ``state`` is at the incoming state.

    Attributes:
        state: The state advanced by dt.
        ydd_r: (3,) reference linear acceleration [m/s²] (PD plus feedforward).
        wd_r: (3,) reference angular acceleration [rad/s²] (PD plus feedforward).
        y_c, q_c, yd_c, w_c: Coupled pose and twist [m], wxyz, [m/s], [rad/s].
        ydd_c, wd_c: Feedforward accelerations incl. the τ̇_a term [m/s²], [rad/s²].
        tau_a: Adaptive time constant [s].
        d_ac: (3,) d(q_a ⊗ q̄_c) after sign alignment [rad], norm ≤ π.
        d_cg: (3,) d(q_c ⊗ q̄_g) [rad].
        near_singular: ‖d_cg‖ within NEAR_SINGULAR_MARGIN of 2π.
    """

    state: LoopState
    ydd_r: FloatArray
    wd_r: FloatArray
    y_c: FloatArray
    q_c: FloatArray
    yd_c: FloatArray
    w_c: FloatArray
    ydd_c: FloatArray
    wd_c: FloatArray
    tau_a: float
    d_ac: FloatArray
    d_cg: FloatArray
    near_singular: bool


def _flat(state: LoopState, log_linear: bool) -> list[float]:
    """The kernel's flat state: x, y_c, z, e_p, e_o, then ω_z, q_c (paper) or η, ε_c
    (log-linear), the order of :mod:`egm_dmp.dmp.kernel`'s X … ORI."""
    s = [state.x]
    s += state.y_c.tolist()
    s += state.z.tolist()
    s += state.e_p.tolist()
    s += state.e_o.tolist()
    if log_linear:
        s += state.eta.tolist()
        s += state.eps_c.tolist()
    else:
        s += state.omega_z.tolist()
        s += state.q_c.tolist()
    return s


def _frozen_views(values: list[float], slices: tuple[slice, ...]) -> list[FloatArray]:
    """Split one read-only buffer into consecutive views (one allocation, not many).

    ``np.frombuffer`` over immutable ``bytes`` is read-only by construction and costs
    less than ``np.array`` plus clearing the writeable flag.
    """
    buf = np.frombuffer(_PACK_DOUBLES[len(values)](*values))
    return [buf[sl] for sl in slices]


def _consecutive(sizes: tuple[int, ...]) -> tuple[slice, ...]:
    out = []
    i = 0
    for n in sizes:
        out.append(slice(i, i + n))
        i += n
    return tuple(out)


#: ``struct`` packers of n native doubles (a step packs 24 or 25).
_PACK_DOUBLES = {n: struct.Struct(f"{n}d").pack for n in (24, 25)}


#: The kernel's outputs: ÿ_r, ω̇_r, ẏ_c, ω_c, ÿ_c, ω̇_c, d_ac, d_cg.
_SIZES_OUT = _consecutive((3, 3, 3, 3, 3, 3, 3, 3))
_D_CG_OUT = _SIZES_OUT[-1]
#: LoopState's arrays: y_c, z, q_c, omega_z, e_p, e_o, eps_c, eta.
_SIZES_STATE = _consecutive((3, 3, 4, 3, 3, 3, 3, 3))

_INTEGRATORS = ("midpoint", "rk4")
_ROBOT_MODELS = ("double_integrator", "hold")


def step(
    params: DmpParameters,
    gains: CouplingGains,
    state: LoopState,
    measured: Measured,
    dt: float,
    *,
    substeps: int = 1,
    integrator: Integrator = "midpoint",
    robot_model: RobotModel = "double_integrator",
    tau_extra: float = 0.0,
    tau_extra_rate: float = 0.0,
) -> StepOutput:
    """One control tick of the coupled loop (pure; equations in ``docs/coupled-loop.md``).

    Args:
        params: The DMP.
        gains: Coupling and PD gains.
        state: DMP and filter state at the start of the tick.
        measured: Robot pose and twist at the start of the tick (world frame, SI).
        dt: Tick length [s] (> 0).
        substeps: Number of integrator sub-steps over dt (>= 1).
        integrator: ``"midpoint"`` (2 evaluations, default) or ``"rk4"`` (4).
        robot_model: How the robot pose is extrapolated inside the tick for the
            error filter: ``"double_integrator"`` (default; y_a + v_a s + ½ÿ_r s²
            and the same for q_a with ω_a, ω̇_r) or ``"hold"`` (constant pose).
        tau_extra: An external, dimensionless term ``c`` added inside the
            coupling, ``τ_a = τ(1 + k_c e_pᵀe_p + k_c,o e_oᵀe_o + c)``, held over
            the tick; the shared τ_a of two arms passes the other arm's
            ``k_c eᵀe`` here (>= 0).
        tau_extra_rate: ``ċ`` [1/s], so that the feedforward's τ̇_a includes ``τ ċ``
            (``docs/coupled-loop.md``).

    Returns:
        The reference accelerations and coupled quantities at ``state``, and the
        state advanced by dt. Arrays in the result are read-only views.

    Raises:
        ValueError: for ``substeps < 1`` or an unknown integrator or robot model.
    """
    if substeps < 1 or integrator not in _INTEGRATORS or robot_model not in _ROBOT_MODELS:
        raise ValueError(
            f"bad step settings: substeps={substeps!r}, integrator={integrator!r}, "
            f"robot_model={robot_model!r}"
        )
    c = params.step_constants
    if jit.use_compiled:
        fast = _compiled_step(
            c, gains, state, measured, dt, substeps, integrator, robot_model, tau_extra,
            tau_extra_rate,
        )  # fmt: skip
        if fast is not None:
            return fast
    k = kernel.constants(c, gains.k_c, gains.k_c_o, gains.alpha_e, tau_extra)
    y_a = measured.y_a.tolist()
    q_a = measured.q_a.tolist()
    qc0 = state.q_c.tolist()
    if q_a[0] * qc0[0] + q_a[1] * qc0[1] + q_a[2] * qc0[2] + q_a[3] * qc0[3] < 0.0:
        q_a = [-q_a[0], -q_a[1], -q_a[2], -q_a[3]]
    values, s, tau_a = kernel.tick(
        k,
        (gains.k_p, gains.k_v, gains.k_p_o, gains.k_v_o),
        _flat(state, c.log_linear),
        y_a,
        q_a,
        measured.v_a.tolist(),
        measured.w_a.tolist(),
        tau_extra_rate,
        dt,
        substeps,
        integrator == "rk4",
        robot_model == "hold",
    )
    ydd_r, wd_r, yd_c_a, w_c_a, ydd_c_a, wd_c_a, d_ac_a, d_cg_a = _frozen_views(values, _SIZES_OUT)
    d_cg0, d_cg1, d_cg2 = values[_D_CG_OUT]
    ncg = math.sqrt(d_cg0 * d_cg0 + d_cg1 * d_cg1 + d_cg2 * d_cg2)
    return StepOutput(
        state=_unflat(c, s, state.t + dt),
        ydd_r=ydd_r,
        wd_r=wd_r,
        y_c=state.y_c,
        q_c=state.q_c,
        yd_c=yd_c_a,
        w_c=w_c_a,
        ydd_c=ydd_c_a,
        wd_c=wd_c_a,
        tau_a=tau_a,
        d_ac=d_ac_a,
        d_cg=d_cg_a,
        near_singular=ncg > _TWO_PI - NEAR_SINGULAR_MARGIN,
    )


def _compiled_step(
    c: StepConstants,
    gains: CouplingGains,
    state: LoopState,
    measured: Measured,
    dt: float,
    substeps: int,
    integrator: Integrator,
    robot_model: RobotModel,
    tau_extra: float,
    tau_extra_rate: float,
) -> StepOutput | None:
    """:func:`step` through :data:`egm_dmp.dmp.compiled.TICK` (same numbers, one call);
    None for vectors that are not float64 arrays (the Python kernel takes those)."""
    dmp, nodes = compiled.constants_of(c)
    ll = c.log_linear
    buf = np.empty(compiled.OUT_SIZE)
    ok = compiled.TICK.call(
        dmp, nodes, state.x, state.y_c, state.z, state.e_p, state.e_o,
        state.eta if ll else state.omega_z, state.eps_c if ll else state.q_c, state.q_c,
        measured.y_a, measured.q_a, measured.v_a, measured.w_a,
        gains.k_c, gains.k_c_o, gains.alpha_e, tau_extra, tau_extra_rate,
        gains.k_p, gains.k_v, gains.k_p_o, gains.k_v_o,
        dt, substeps, integrator == "rk4", robot_model == "hold", buf,
    )  # fmt: skip
    if ok is jit.FALLBACK:
        return None
    if not ok:
        raise ValueError("a state or measured vector has the wrong length")
    buf.setflags(write=False)
    return step_output_of(buf, state, state.t + dt)


def step_output_of(buf: FloatArray, state: LoopState, t: float) -> StepOutput:
    """The :class:`StepOutput` of a compiled tick (``buf``: the ``out`` of
    :data:`egm_dmp.dmp.compiled.TICK`, read only; its arrays are views of it) from
    ``state``, the advanced state at time ``t``."""
    o = compiled.STATE_AT
    # Assembled without the frozen dataclasses' __init__ (egm_dmp.dmp.jit.assemble).
    new_state = jit.assemble(
        LoopState,
        {
            "t": t,
            "x": float(buf[compiled.X_AT]),
            "y_c": buf[o : o + 3],
            "z": buf[o + 3 : o + 6],
            "q_c": buf[o + 6 : o + 10],
            "omega_z": buf[o + 10 : o + 13],
            "e_p": buf[o + 13 : o + 16],
            "e_o": buf[o + 16 : o + 19],
            "eps_c": buf[o + 19 : o + 22],
            "eta": buf[o + 22 : o + 25],
        },
    )
    return jit.assemble(
        StepOutput,
        {
            "state": new_state,
            "ydd_r": buf[0:3],
            "wd_r": buf[3:6],
            "y_c": state.y_c,
            "q_c": state.q_c,
            "yd_c": buf[6:9],
            "w_c": buf[9:12],
            "ydd_c": buf[12:15],
            "wd_c": buf[15:18],
            "tau_a": float(buf[compiled.TAU_AT]),
            "d_ac": buf[18:21],
            "d_cg": buf[21:24],
            "near_singular": float(buf[compiled.NORM_CG_AT]) > _TWO_PI - NEAR_SINGULAR_MARGIN,
        },
    )


def _unflat(c: StepConstants, s: list[float], t: float) -> LoopState:
    """Build a LoopState from the flat layout, filling the derived fields of each form."""
    values = kernel.loop_state_values(s, c.log_linear, c.goal_orientation)
    y_c, z, q_c, omega_z, e_p, e_o, eps_c, eta = _frozen_views(values, _SIZES_STATE)
    return LoopState(t, s[kernel.X], y_c, z, q_c, omega_z, e_p, e_o, eps_c, eta)


def initial_state(params: DmpParameters) -> LoopState:
    """State at the DMP start: x = 1, at rest, y_c = y_0, q_c = q_0, e = 0."""
    z3 = np.zeros(3)
    q0 = params.start_orientation
    return LoopState(
        t=0.0,
        x=1.0,
        y_c=params.start_position.copy(),
        z=z3.copy(),
        q_c=q0.copy(),
        omega_z=z3.copy(),
        e_p=z3.copy(),
        e_o=z3.copy(),
        eps_c=quat.difference(q0, params.goal_orientation),
        eta=z3.copy(),
    )


def converged_state(params: DmpParameters, t: float = 0.0) -> LoopState:
    """State at convergence: x = 0, at the goal (q_g itself, not −q_g), at rest, e = 0."""
    z3 = np.zeros(3)
    return LoopState(
        t=t,
        x=0.0,
        y_c=params.goal_position.copy(),
        z=z3.copy(),
        q_c=params.goal_orientation.copy(),
        omega_z=z3.copy(),
        e_p=z3.copy(),
        e_o=z3.copy(),
        eps_c=z3.copy(),
        eta=z3.copy(),
    )


def with_coupled_pose(
    params: DmpParameters,
    state: LoopState,
    y_c: FloatArray | None = None,
    q_c: FloatArray | None = None,
) -> LoopState:
    """A copy of ``state`` with the coupled pose moved (velocities kept), consistently
    for both orientation forms. Used to perturb the DMP itself in experiments.

    ``q_c`` is sign-aligned with the current q_c, so the S³ path stays continuous.
    """
    c = params.step_constants
    s = _flat(state, c.log_linear)
    if y_c is not None:
        s[kernel.Y_C] = np.asarray(y_c, dtype=np.float64).tolist()
    if q_c is not None:
        q = quat.as_quaternion(q_c)
        if float(q @ state.q_c) < 0.0:
            q = -q
        if c.log_linear:
            s[kernel.ORI] = quat.difference(q, params.goal_orientation).tolist()
        else:
            s[kernel.ORI] = q.tolist()
    return _unflat(c, s, state.t)


def measured_at(
    params: DmpParameters, state: LoopState, gains: CouplingGains | None = None
) -> Measured:
    """An ideal robot exactly at the coupled pose and twist of ``state``.

    ``gains`` sets the coupling in τ_a (ẏ_c = z/τ_a, ω_c = ω_z/τ_a); default CouplingGains().
    """
    g = CouplingGains() if gains is None else gains
    tau_a = kernel.coupled_tau(
        params.tau, g.k_c, g.k_c_o, float(state.e_p @ state.e_p), float(state.e_o @ state.e_o)
    )
    return Measured(
        y_a=state.y_c.copy(),
        q_a=state.q_c.copy(),
        v_a=state.z / tau_a,
        w_a=state.omega_z / tau_a,
    )


@dataclass(frozen=True, eq=False)
class StateVector:
    """The paper's ξ (Eq. ``cartesian_states_first_time``), component by component.

    All components are 0 at convergence; shapes (3,) except e (6,) and x (scalar).
    """

    pos_error: FloatArray
    vel_error: FloatArray
    d_ac: FloatArray
    ang_vel_error: FloatArray
    e: FloatArray
    x: float
    yc_minus_g: FloatArray
    z: FloatArray
    d_cg: FloatArray
    omega_z: FloatArray

    def norms(self) -> dict[str, float]:
        """Euclidean norm of every component (|x| for the phase)."""
        out: dict[str, float] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = abs(value) if f.name == "x" else float(np.linalg.norm(value))
        return out


def state_vector(
    params: DmpParameters, state: LoopState, measured: Measured, gains: CouplingGains | None = None
) -> StateVector:
    """ξ at ``state`` for the robot at ``measured`` (q_a sign-aligned as in :func:`step`).

    ``gains`` sets the coupling in τ_a (for ẏ_c = z/τ_a and ω_c); default CouplingGains().
    """
    g = CouplingGains() if gains is None else gains
    tau_a = kernel.coupled_tau(
        params.tau, g.k_c, g.k_c_o, float(state.e_p @ state.e_p), float(state.e_o @ state.e_o)
    )
    q_a = measured.q_a if float(measured.q_a @ state.q_c) >= 0.0 else -measured.q_a
    return StateVector(
        pos_error=measured.y_a - state.y_c,
        vel_error=measured.v_a - state.z / tau_a,
        d_ac=quat.difference(q_a, state.q_c),
        ang_vel_error=measured.w_a - state.omega_z / tau_a,
        e=np.concatenate([state.e_p, state.e_o]),
        x=state.x,
        yc_minus_g=state.y_c - params.goal_position,
        z=state.z.copy(),
        d_cg=quat.difference(state.q_c, params.goal_orientation),
        omega_z=state.omega_z.copy(),
    )


def retarget(
    params: DmpParameters,
    state: LoopState,
    goal_position: FloatArray | None,
    goal_orientation: FloatArray | None,
) -> tuple[DmpParameters, LoopState]:
    """Move the goal of a running DMP: the re-goaled parameters and the same state
    expressed against the new goal.

    The parameters come from :meth:`DmpParameters.with_moved_goal` (the forcing term's
    scale of ``params`` kept; q_g sign-aligned with the old goal; ``None`` keeps that
    part of the goal). The coupled pose y_c, q_c, its velocities ẏ_c = z/τ_a and
    ω_c = ω_z/τ_a, the phase x, the error filter e_p, e_o (and with them τ_a) and t
    are unchanged; only the goal-relative representation of the orientation is
    recomputed: ε_c = d(q_c ⊗ q̄_g) and, in the log-linear form, its velocity state
    η = J(ε_c)⁻¹ ω_z (the paper form integrates q_c and ω_z themselves, so only the
    derived ε_c changes). The DMP's acceleration does change: the spring pulls
    toward the new goal from the next :func:`step` on, which is why a commanded goal
    should reach here through a filter (:class:`egm_dmp.control.goal.GoalFilter`).

    Near the removed point (‖d(q_c ⊗ q̄_g)‖ close to 2π, ``StepOutput.near_singular``)
    J(ε_c) is nearly singular and η becomes large: retarget away from it.
    """
    moved = params.with_moved_goal(goal_position, goal_orientation)
    c = moved.step_constants
    s = _flat(state, c.log_linear)
    if c.log_linear:
        eps = kernel.log_of_product(state.q_c.tolist(), c.goal_orientation)
        wz = state.omega_z.tolist()
        s[kernel.RATE] = _left_jacobian_inverse(eps, (wz[0], wz[1], wz[2]))
        s[kernel.ORI] = list(eps)
    return moved, _unflat(c, s, state.t)


def _left_jacobian_inverse(
    eps: tuple[float, float, float], v: tuple[float, float, float]
) -> list[float]:
    """``J(ε)⁻¹ v`` for the left Jacobian of :mod:`egm_dmp.dmp.orientation_forms`:

    J(ε)⁻¹ = I − ½ [ε]× + c(θ) [ε]×²,   c(θ) = (1 − (θ/2) cot(θ/2))/θ²,   θ = ‖ε‖,

    with c's Taylor series 1/12 + θ²/720 + θ⁴/30240 below θ = 1e-2; singular at θ = 2π.
    """
    e0, e1, e2 = eps
    v0, v1, v2 = v
    t2 = e0 * e0 + e1 * e1 + e2 * e2
    if t2 < 1e-4:
        k = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    else:
        half = 0.5 * math.sqrt(t2)
        k = (1.0 - half * math.cos(half) / math.sin(half)) / t2
    c0, c1, c2 = e1 * v2 - e2 * v1, e2 * v0 - e0 * v2, e0 * v1 - e1 * v0  # ε × v
    d0, d1, d2 = e1 * c2 - e2 * c1, e2 * c0 - e0 * c2, e0 * c1 - e1 * c0  # ε × (ε × v)
    return [v0 - 0.5 * c0 + k * d0, v1 - 0.5 * c1 + k * d1, v2 - 0.5 * c2 + k * d2]
