"""The temporally coupled closed loop of the paper, as pure functions over values.

Implements Eqs. ``cartesian_entire_control_a`` … ``_last`` of Karlsson et al.
(``reference/dmp.md`` §1.5), one control tick at a time:

    τ_a ẋ = −α_x x                    τ_a ẏ_c = z,   τ_a ż = α_z(β_z(g − y_c) − z) + f_p(x)
    ė_p = α_e(y_a − y_c − e_p)         ė_o = α_e(d_ac − e_o)
    τ_a = τ(1 + k_c‖e_p‖² + k_c,o‖e_o‖² + c)    (k_c,o = k_c is the paper exactly;
                                                  c = 0 unless shared, see step())
    ÿ_r = k_p(y_c − y_a) + k_v(ẏ_c − ẏ_a) + ÿ_c            (Eq. our_ddoty)
    ω̇_r = −k_p,o d_ac − k_v,o(ω_a − ω_c) + ω̇_c             (Eq. our_dotomega)

Orientation, two forms (``params.orientation_form``):

* ``"paper"``: ``τ_a ω̇_z = α_z(−β_z d_cg − ω_z) + f_o``, ``ω_c = ω_z/τ_a``,
  ``q̇_c = ½ ω_c ⊗ q_c``.
* ``"log_linear"``: ``τ_a η̇ = α_z(−β_z ε_c − η) + f_o``, ``τ_a ε̇_c = η``,
  ``q_c = exp(ε_c/2) ⊗ q_g``, ``ω_c = J(ε_c) ε̇_c`` (see
  :mod:`egm_dmp.dmp.orientation_forms`); here ``omega_z`` is defined as τ_a ω_c.

Feedforward (dmp.md §1.7). Differentiating ẏ_c = z/τ_a and ω_c = ω_z/τ_a,

    ÿ_c = (ż τ_a − z τ̇_a)/τ_a²,     ω̇_c = (ω̇_z τ_a − ω_z τ̇_a)/τ_a²   (paper form),
    τ̇_a = d/dt τ(1 + k_c e_pᵀe_p + k_c,o e_oᵀe_o) = 2τ(k_c e_pᵀė_p + k_c,o e_oᵀė_o),

with ż, ω̇_z and ė taken from the same right-hand side that integrates the
state, so the feedforward is consistent with the trajectory. In the
log-linear form ε̈_c = (η̇ τ_a − η τ̇_a)/τ_a² and ω̇_c = J ε̈_c + J̇ ε̇_c.

Sign of q_a. Feedback fixes q_a only up to sign. :func:`step` replaces q_a by
−q_a whenever q_a·q_c < 0 before computing d_ac = d(q_a ⊗ q̄_c). Both signs
are the same rotation, so the command is identical for ±q_a, and ‖d_ac‖ ≤ π:
the robot is always steered the short way to q_c. (A push of more than π away
from q_c therefore switches direction; it is a fault, flagged by ``d_ac``.)

Integration. The returned accelerations and feedforward are evaluated at the
incoming state, from the same derivatives as the first integrator stage. The
DMP and filter state is then advanced over dt in ``substeps`` sub-steps of the
explicit midpoint rule (default) or classical RK4 (q_c of the paper form as a
4-vector, renormalised after each sub-step; the log-linear state is
Euclidean). Inside the tick the robot pose seen by the error filter is
predicted with the paper's double-integrator robot model driven by the
returned references (``robot_model``). The forcing terms come from the cubic
table of :class:`egm_dmp.dmp.basis.PhaseTable`.

Measured on the synthetic demo (50 Gaussians, dt = 4 ms, one sub-step): the
midpoint rule reproduces the log-linear DMP to the same 1e-5 rad / 1e-3 mm as
RK4 (the fit dominates), at about 26 µs per call against 36 µs for RK4. The
paper form is more step-sensitive above 1.8π (1e-2 rad with midpoint against
2e-3 rad with RK4 at 1.9π), which is one more symptom of its instability.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, fields
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.orientation_forms import left_jacobian, left_jacobian_rate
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
    "state_vector",
    "step",
    "with_coupled_pose",
]

#: ``near_singular`` is raised when ‖d_cg‖ > 2π − this margin [rad].
NEAR_SINGULAR_MARGIN = 0.25
_TWO_PI = 2.0 * math.pi
_NEAR_MINUS_ONE = quat.NEAR_MINUS_ONE

Integrator = Literal["rk4", "midpoint"]
RobotModel = Literal["double_integrator", "hold"]


@dataclass(frozen=True)
class CouplingGains:
    """Gains of the coupled loop (defaults: the Julia package, dmp.md §3).

    Attributes:
        k_v: Position PD damping gain [1/s].
        k_p: Position PD stiffness gain [1/s²] (k_p = k_v²/4: critically damped).
        k_v_o: Orientation PD damping gain [1/s].
        k_p_o: Orientation PD stiffness gain [1/s²].
        alpha_e: Error filter rate α_e [1/s].
        k_c: Position coupling gain [1/m²].
        k_c_o: Orientation coupling gain [1/rad²] (paper: the same as k_c).
    """

    k_v: float = 10.0
    k_p: float = 25.0
    k_v_o: float = 10.0
    k_p_o: float = 25.0
    alpha_e: float = 5.0
    k_c: float = 1e4
    k_c_o: float = 1e4

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"coupling.{f.name}", value, "must be a number")
            if not math.isfinite(value) or value < 0.0:
                raise ConfigError(f"coupling.{f.name}", value, "must be finite and >= 0")
            if f.name == "alpha_e" and value == 0.0:
                raise ConfigError(f"coupling.{f.name}", value, "must be > 0")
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
        ydd_r: (3,) reference linear acceleration [m/s²] (Eq. our_ddoty).
        wd_r: (3,) reference angular acceleration [rad/s²] (Eq. our_dotomega).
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


# --- scalar quaternion helpers on tuples (hot path) -------------------------------


def _mul_conj(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """a ⊗ b̄ on 4-tuples."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw + ax * bx + ay * by + az * bz,
        -aw * bx + ax * bw - ay * bz + az * by,
        -aw * by + ax * bz + ay * bw - az * bx,
        -aw * bz - ax * by + ay * bx + az * bw,
    )


def _mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _log(q: tuple[float, ...]) -> tuple[float, float, float]:
    """Difference map d(q) (same rule as :func:`egm_dmp.dmp.quaternion.log_difference`)."""
    w, x, y, z = q
    n = math.sqrt(x * x + y * y + z * z)
    if n < _NEAR_MINUS_ONE:
        if w < 0.0:
            return (2.0 * (math.pi - n), 0.0, 0.0)
        return (0.0, 0.0, 0.0)
    k = 2.0 * math.atan2(n, w) / n
    return (k * x, k * y, k * z)


def _exp_half(e: tuple[float, ...]) -> tuple[float, float, float, float]:
    """exp(e/2) as a unit quaternion."""
    ex, ey, ez = e
    n = 0.5 * math.sqrt(ex * ex + ey * ey + ez * ez)
    if n < 1e-12:
        return (1.0, 0.5 * ex, 0.5 * ey, 0.5 * ez)
    s = 0.5 * math.sin(n) / n
    return (math.cos(n), s * ex, s * ey, s * ez)


# --- the right-hand side -----------------------------------------------------------
#
# The two functions below are the hot path (four calls per RK4 sub-step). They
# take the constants as one flat tuple and inline the quaternion algebra,
# because Python function calls and attribute look-ups dominate at this size.


def _pack(c: StepConstants, gains: CouplingGains, extra: float) -> tuple[Any, ...]:
    """The constants tuple of the right-hand side; the part without ``extra`` is
    memoised on the (frozen) per-DMP constants, per gains object."""
    entry = c.pack_memo.get(id(gains))
    if entry is None or entry[0] is not gains:
        if len(c.pack_memo) >= 4:
            c.pack_memo.clear()
        entry = (gains, _pack_constants(c, gains))
        c.pack_memo[id(gains)] = entry
    return entry[1] + (extra,)


def _pack_constants(c: StepConstants, gains: CouplingGains) -> tuple[Any, ...]:
    g = c.goal_position
    sp = c.position_scale
    so = c.orientation_scale
    return (
        c.tau,
        gains.k_c,
        gains.k_c_o,
        c.alpha_x,
        c.alpha_z,
        c.beta_z,
        gains.alpha_e,
        g[0],
        g[1],
        g[2],
        sp[0],
        sp[1],
        sp[2],
        so[0],
        so[1],
        so[2],
        *c.goal_orientation,
        c.table.evaluate,
    )


def _rhs_log_linear(
    k: tuple[Any, ...], s: list[float], ya: tuple[float, ...], qa: tuple[float, ...]
) -> tuple[list[float], float, tuple[float, float, float], tuple[float, float, float]]:
    """Time derivative of the flat log-linear state with the measured pose held.

    Flat layout: x, y_c(3), z(3), ε_c(3), η(3), e_p(3), e_o(3).
    Returns (derivative, τ_a, d_ac, d_cg).
    """
    (
        tau,
        kc,
        kco,
        ax,
        az,
        bz,
        ae,
        g0,
        g1,
        g2,
        sp0,
        sp1,
        sp2,
        so0,
        so1,
        so2,
        gw,
        gx,
        gy,
        gz,
        table,
        extra,
    ) = k
    x, y0, y1, y2, z0, z1, z2, c0, c1, c2, n0, n1, n2, p0, p1, p2, e0, e1, e2 = s
    tau_a = tau * (
        1.0 + extra + kc * (p0 * p0 + p1 * p1 + p2 * p2) + kco * (e0 * e0 + e1 * e1 + e2 * e2)
    )
    inv = 1.0 / tau_a
    a0, a1, a2, a3, a4, a5 = table(x)
    # q_c = exp(ε_c/2) ⊗ q_g
    half = 0.5 * math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    if half < 1e-12:
        rw, f = 1.0, 0.5
    else:
        rw, f = math.cos(half), 0.5 * math.sin(half) / half
    rx, ry, rz = f * c0, f * c1, f * c2
    qw = rw * gw - rx * gx - ry * gy - rz * gz
    qx = rw * gx + rx * gw + ry * gz - rz * gy
    qy = rw * gy - rx * gz + ry * gw + rz * gx
    qz = rw * gz + rx * gy - ry * gx + rz * gw
    d_ac = _d_ac(qa, qw, qx, qy, qz)
    out = [
        -ax * x * inv,
        z0 * inv,
        z1 * inv,
        z2 * inv,
        (az * (bz * (g0 - y0) - z0) + x * sp0 * a0) * inv,
        (az * (bz * (g1 - y1) - z1) + x * sp1 * a1) * inv,
        (az * (bz * (g2 - y2) - z2) + x * sp2 * a2) * inv,
        n0 * inv,
        n1 * inv,
        n2 * inv,
        (az * (-bz * c0 - n0) + x * so0 * a3) * inv,
        (az * (-bz * c1 - n1) + x * so1 * a4) * inv,
        (az * (-bz * c2 - n2) + x * so2 * a5) * inv,
        ae * (ya[0] - y0 - p0),
        ae * (ya[1] - y1 - p1),
        ae * (ya[2] - y2 - p2),
        ae * (d_ac[0] - e0),
        ae * (d_ac[1] - e1),
        ae * (d_ac[2] - e2),
    ]
    return out, tau_a, d_ac, (c0, c1, c2)


def _rhs_paper(
    k: tuple[Any, ...], s: list[float], ya: tuple[float, ...], qa: tuple[float, ...]
) -> tuple[list[float], float, tuple[float, float, float], tuple[float, float, float]]:
    """Time derivative of the flat paper-form state with the measured pose held.

    Flat layout: x, y_c(3), z(3), q_c(4), ω_z(3), e_p(3), e_o(3).
    Returns (derivative, τ_a, d_ac, d_cg).
    """
    (
        tau,
        kc,
        kco,
        ax,
        az,
        bz,
        ae,
        g0,
        g1,
        g2,
        sp0,
        sp1,
        sp2,
        so0,
        so1,
        so2,
        gw,
        gx,
        gy,
        gz,
        table,
        extra,
    ) = k
    x, y0, y1, y2, z0, z1, z2, qw, qx, qy, qz, o0, o1, o2, p0, p1, p2, e0, e1, e2 = s
    tau_a = tau * (
        1.0 + extra + kc * (p0 * p0 + p1 * p1 + p2 * p2) + kco * (e0 * e0 + e1 * e1 + e2 * e2)
    )
    inv = 1.0 / tau_a
    a0, a1, a2, a3, a4, a5 = table(x)
    d_cg = _log(_mul_conj((qw, qx, qy, qz), (gw, gx, gy, gz)))
    d_ac = _d_ac(qa, qw, qx, qy, qz)
    w0, w1, w2 = 0.5 * o0 * inv, 0.5 * o1 * inv, 0.5 * o2 * inv
    out = [
        -ax * x * inv,
        z0 * inv,
        z1 * inv,
        z2 * inv,
        (az * (bz * (g0 - y0) - z0) + x * sp0 * a0) * inv,
        (az * (bz * (g1 - y1) - z1) + x * sp1 * a1) * inv,
        (az * (bz * (g2 - y2) - z2) + x * sp2 * a2) * inv,
        # q̇_c = ½ ω_c ⊗ q_c
        -w0 * qx - w1 * qy - w2 * qz,
        w0 * qw + w1 * qz - w2 * qy,
        -w0 * qz + w1 * qw + w2 * qx,
        w0 * qy - w1 * qx + w2 * qw,
        (az * (-bz * d_cg[0] - o0) + x * so0 * a3) * inv,
        (az * (-bz * d_cg[1] - o1) + x * so1 * a4) * inv,
        (az * (-bz * d_cg[2] - o2) + x * so2 * a5) * inv,
        ae * (ya[0] - y0 - p0),
        ae * (ya[1] - y1 - p1),
        ae * (ya[2] - y2 - p2),
        ae * (d_ac[0] - e0),
        ae * (d_ac[1] - e1),
        ae * (d_ac[2] - e2),
    ]
    return out, tau_a, d_ac, d_cg


def _d_ac(
    qa: tuple[float, ...], qw: float, qx: float, qy: float, qz: float
) -> tuple[float, float, float]:
    """d(q_a ⊗ q̄_c), same near −1 rule as :func:`egm_dmp.dmp.quaternion.log_difference`."""
    aw, ax, ay, az = qa
    dw = aw * qw + ax * qx + ay * qy + az * qz
    dx = -aw * qx + ax * qw - ay * qz + az * qy
    dy = -aw * qy + ax * qz + ay * qw - az * qx
    dz = -aw * qz - ax * qy + ay * qx + az * qw
    nd = math.sqrt(dx * dx + dy * dy + dz * dz)
    if nd < _NEAR_MINUS_ONE:
        return (2.0 * (math.pi - nd), 0.0, 0.0) if dw < 0.0 else (0.0, 0.0, 0.0)
    kd = 2.0 * math.atan2(nd, dw) / nd
    return (kd * dx, kd * dy, kd * dz)


def _robot_at(
    predict: tuple[Any, ...] | None, t: float, ya: tuple[float, ...], qa: tuple[float, ...]
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Predicted robot position and orientation ``t`` [s] into the tick."""
    if predict is None or t == 0.0:
        return ya, qa
    y, q, v, w, acc, wacc = predict
    ht = 0.5 * t * t
    pos = (
        y[0] + v[0] * t + acc[0] * ht,
        y[1] + v[1] * t + acc[1] * ht,
        y[2] + v[2] * t + acc[2] * ht,
    )
    rot = (w[0] * t + wacc[0] * ht, w[1] * t + wacc[1] * ht, w[2] * t + wacc[2] * ht)
    return pos, _mul(_exp_half(rot), q)


def _flat(state: LoopState, log_linear: bool) -> list[float]:
    s = [state.x]
    s += state.y_c.tolist()
    s += state.z.tolist()
    if log_linear:
        s += state.eps_c.tolist()
        s += state.eta.tolist()
    else:
        s += state.q_c.tolist()
        s += state.omega_z.tolist()
    s += state.e_p.tolist()
    s += state.e_o.tolist()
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
    """One control tick of the coupled loop (pure; see the module docstring).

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
        tau_extra_rate: ``ċ`` [1/s], so that the feedforward's τ̇_a includes
            ``τ ċ`` (Eqs. our_ddoty, our_dotomega stay consistent).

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
    ll = c.log_linear
    k = _pack(c, gains, tau_extra)
    ya = tuple(measured.y_a.tolist())
    qa = tuple(measured.q_a.tolist())
    qc0 = state.q_c.tolist()
    if qa[0] * qc0[0] + qa[1] * qc0[1] + qa[2] * qc0[2] + qa[3] * qc0[3] < 0.0:
        qa = (-qa[0], -qa[1], -qa[2], -qa[3])
    s0 = _flat(state, ll)
    rhs = _rhs_log_linear if ll else _rhs_paper
    first, tau_a, d_ac, d_cg = rhs(k, s0, ya, qa)

    # Outputs at the incoming state, from the first-stage derivatives.
    inv = 1.0 / tau_a
    p0, p1, p2, e0, e1, e2 = s0[-6:]
    q0, q1, q2, q3, q4, q5 = first[-6:]
    tau_dot = c.tau * (
        2.0
        * (gains.k_c * (p0 * q0 + p1 * q1 + p2 * q2) + gains.k_c_o * (e0 * q3 + e1 * q4 + e2 * q5))
        + tau_extra_rate
    )
    r = tau_dot * inv * inv
    z0, z1, z2 = s0[4], s0[5], s0[6]
    yd_c = (z0 * inv, z1 * inv, z2 * inv)
    ydd_c = (first[4] * inv - z0 * r, first[5] * inv - z1 * r, first[6] * inv - z2 * r)
    if ll:
        eps = (s0[7], s0[8], s0[9])
        n0, n1, n2 = s0[10], s0[11], s0[12]
        eps_dot = (n0 * inv, n1 * inv, n2 * inv)
        eps_ddot = (first[10] * inv - n0 * r, first[11] * inv - n1 * r, first[12] * inv - n2 * r)
        w_c, wd_c = left_jacobian_rate(eps, eps_dot, eps_ddot)
    else:
        o0, o1, o2 = s0[11], s0[12], s0[13]
        w_c = (o0 * inv, o1 * inv, o2 * inv)
        wd_c = (first[11] * inv - o0 * r, first[12] * inv - o1 * r, first[13] * inv - o2 * r)
    y0, y1, y2 = s0[1], s0[2], s0[3]
    v = measured.v_a.tolist()
    w = measured.w_a.tolist()
    kp, kv, kpo, kvo = gains.k_p, gains.k_v, gains.k_p_o, gains.k_v_o
    values = [
        kp * (y0 - ya[0]) + kv * (yd_c[0] - v[0]) + ydd_c[0],
        kp * (y1 - ya[1]) + kv * (yd_c[1] - v[1]) + ydd_c[1],
        kp * (y2 - ya[2]) + kv * (yd_c[2] - v[2]) + ydd_c[2],
        -kpo * d_ac[0] - kvo * (w[0] - w_c[0]) + wd_c[0],
        -kpo * d_ac[1] - kvo * (w[1] - w_c[1]) + wd_c[1],
        -kpo * d_ac[2] - kvo * (w[2] - w_c[2]) + wd_c[2],
        *yd_c,
        *w_c,
        *ydd_c,
        *wd_c,
        *d_ac,
        *d_cg,
    ]

    # Advance the state. The robot is predicted over the tick by the paper's
    # double-integrator model driven by the references just computed; holding
    # it instead would bias e by half a tick of motion (ẏ·dt/2, ω·dt/2).
    predict = None if robot_model == "hold" else (ya, qa, v, w, values[0:3], values[3:6])
    s = s0
    h = dt / substeps
    hh = 0.5 * h
    h6 = h / 6.0
    k1 = first
    for i in range(substeps):
        t0 = i * h
        if i:
            k1 = rhs(k, s, *_robot_at(predict, t0, ya, qa))[0]
        mid = _robot_at(predict, t0 + hh, ya, qa)
        k2 = rhs(k, [a + hh * b for a, b in zip(s, k1, strict=True)], *mid)[0]
        if integrator == "midpoint":
            s = [a + h * b for a, b in zip(s, k2, strict=True)]
        else:
            k3 = rhs(k, [a + hh * b for a, b in zip(s, k2, strict=True)], *mid)[0]
            end = _robot_at(predict, t0 + h, ya, qa)
            k4 = rhs(k, [a + h * b for a, b in zip(s, k3, strict=True)], *end)[0]
            s = [
                a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
                for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)
            ]
        if not ll:
            qn = 1.0 / math.sqrt(s[7] * s[7] + s[8] * s[8] + s[9] * s[9] + s[10] * s[10])
            s[7] *= qn
            s[8] *= qn
            s[9] *= qn
            s[10] *= qn

    ydd_r, wd_r, yd_c_a, w_c_a, ydd_c_a, wd_c_a, d_ac_a, d_cg_a = _frozen_views(values, _SIZES_OUT)
    ncg = math.sqrt(d_cg[0] * d_cg[0] + d_cg[1] * d_cg[1] + d_cg[2] * d_cg[2])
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


_SIZES_OUT = _consecutive((3, 3, 3, 3, 3, 3, 3, 3))
# y_c, z, q_c, omega_z, e_p, e_o, eps_c, eta
_SIZES_STATE = _consecutive((3, 3, 4, 3, 3, 3, 3, 3))


def _unflat(c: StepConstants, s: list[float], t: float) -> LoopState:
    """Build a LoopState from the flat layout, filling the derived fields of each form."""
    if c.log_linear:
        eps = (s[7], s[8], s[9])
        eta = (s[10], s[11], s[12])
        q_c = _mul(_exp_half(eps), c.goal_orientation)
        values = [*s[1:7], *q_c, *left_jacobian(eps, eta), *s[-6:], *eps, *eta]
    else:
        q_c = (s[7], s[8], s[9], s[10])
        omega = s[11:14]
        values = [*s[1:7], *q_c, *omega, *s[-6:], *_log(_mul_conj(q_c, c.goal_orientation)), *omega]
    y_c, z, q, omega_z, e_p, e_o, eps_c, eta_ = _frozen_views(values, _SIZES_STATE)
    return LoopState(t, s[0], y_c, z, q, omega_z, e_p, e_o, eps_c, eta_)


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
        s[1:4] = np.asarray(y_c, dtype=np.float64).tolist()
    if q_c is not None:
        q = quat.as_quaternion(q_c)
        if float(q @ state.q_c) < 0.0:
            q = -q
        if c.log_linear:
            s[7:10] = quat.difference(q, params.goal_orientation).tolist()
        else:
            s[7:11] = q.tolist()
    return _unflat(c, s, state.t)


def measured_at(
    params: DmpParameters, state: LoopState, gains: CouplingGains | None = None
) -> Measured:
    """An ideal robot exactly at the coupled pose and twist of ``state``.

    ``gains`` sets the coupling in τ_a (ẏ_c = z/τ_a, ω_c = ω_z/τ_a); default CouplingGains().
    """
    g = CouplingGains() if gains is None else gains
    tau_a = params.tau * (
        1.0 + g.k_c * float(state.e_p @ state.e_p) + g.k_c_o * float(state.e_o @ state.e_o)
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
    tau_a = params.tau * (
        1.0 + g.k_c * float(state.e_p @ state.e_p) + g.k_c_o * float(state.e_o @ state.e_o)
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
