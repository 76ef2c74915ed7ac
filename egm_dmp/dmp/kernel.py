"""The arithmetic of one coupled-loop tick on flat lists of Python floats.

This is the hot path behind :func:`egm_dmp.dmp.coupling.step`, which owns the
public types and converts to and from them. The equations are those of
``docs/coupled-loop.md``; here they are written with scalar floats and inlined
quaternion products, because for 3-vectors a NumPy call or an extra Python call
costs more than the arithmetic. ``tests/support/coupling_reference.py`` states the
same equations plainly with NumPy, and ``tests/unit/dmp/test_kernel_reference.py`` holds
the two together. :mod:`egm_dmp.dmp.compiled` is this module's compiled twin (the
same operations in the same order, the same results); ``coupling.step`` runs it unless
``EGM_DMP_KERNELS=reference``, and ``tests/unit/dmp/test_compiled_kernels.py`` compares them.

Flat state. Both orientation forms share one layout; only the length of the
last block differs:

=========  ==========================================================
index      content
=========  ==========================================================
``X``      phase x
``Y_C``    coupled position y_c (3)
``Z``      scaled velocity z, ẏ_c = z/τ_a (3)
``E_P``    filtered position error e_p (3)
``E_O``    filtered orientation error e_o (3)
``RATE``   ω_z (paper form) or η = τ_a ε̇_c (log-linear form) (3)
``ORI``    q_c, wxyz (paper form, 4) or ε_c = d(q_c ⊗ q̄_g) (log-linear, 3)
=========  ==========================================================

The constants of the right-hand side travel as one flat tuple (:data:`Constants`,
built by :func:`constants`) because unpacking a tuple is the cheapest way to
bring a dozen values into local variables.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Final

from egm_dmp.dmp.orientation_forms import left_jacobian, left_jacobian_rate
from egm_dmp.dmp.primitive import StepConstants
from egm_dmp.dmp.quaternion import NEAR_MINUS_ONE

__all__ = [
    "COMMON",
    "E_O",
    "E_P",
    "ORI",
    "RATE",
    "Y_C",
    "Constants",
    "X",
    "Z",
    "constants",
    "coupled_tau",
    "log_of_product",
    "loop_state_values",
    "rhs",
    "tick",
]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# --- flat state layout ------------------------------------------------------------

X = 0
Y_C = slice(1, 4)
Z = slice(4, 7)
E_P = slice(7, 10)
E_O = slice(10, 13)
RATE = slice(13, 16)
ORI = slice(16, None)
#: Everything before ORI: the entries that mean the same in both forms.
COMMON = slice(0, 16)

#: Right-hand-side constants, in this order: τ, k_c, k_c,o, α_x, α_z, β_z, α_e,
#: g (3-tuple), s_p (3-tuple), s_o (3-tuple), q_g (4-tuple), the phase table's
#: ``evaluate``, log-linear form (bool), and the external coupling term c.
Constants = tuple[
    float,
    float,
    float,
    float,
    float,
    float,
    float,
    Sequence[float],
    Sequence[float],
    Sequence[float],
    Sequence[float],
    Callable[[float], tuple[float, ...]],
    bool,
    float,
]


def constants(
    c: StepConstants, k_c: float, k_c_o: float, alpha_e: float, tau_extra: float
) -> Constants:
    """The :data:`Constants` tuple of one DMP, its coupling gains and the term c."""
    return (
        c.tau,
        k_c,
        k_c_o,
        c.alpha_x,
        c.alpha_z,
        c.beta_z,
        alpha_e,
        c.goal_position,
        c.position_scale,
        c.orientation_scale,
        c.goal_orientation,
        c.table.evaluate,
        c.log_linear,
        tau_extra,
    )


# Positions in Constants read outside rhs().
_TAU: Final = 0
_K_C: Final = 1
_K_C_O: Final = 2
_LOG_LINEAR: Final = 12


# --- the adaptive time constant -----------------------------------------------------


def coupled_tau(
    tau: float, k_c: float, k_c_o: float, e_p_sq: float, e_o_sq: float, extra: float = 0.0
) -> float:
    """τ_a = τ(1 + k_c e_pᵀe_p + k_c,o e_oᵀe_o + c), from the squared norms of e_p, e_o."""
    return tau * (1.0 + k_c * e_p_sq + k_c_o * e_o_sq + extra)


# --- quaternion helpers on tuples ---------------------------------------------------


def log_of_product(a: Sequence[float], b: Sequence[float]) -> Vec3:
    """d(a ⊗ b̄) [rad], with the rule of :func:`egm_dmp.dmp.quaternion.log_difference`:
    within NEAR_MINUS_ONE of −1 the x axis, with norm 2(π − ‖u‖)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    w = aw * bw + ax * bx + ay * by + az * bz
    x = -aw * bx + ax * bw - ay * bz + az * by
    y = -aw * by + ax * bz + ay * bw - az * bx
    z = -aw * bz - ax * by + ay * bx + az * bw
    n = math.sqrt(x * x + y * y + z * z)
    if n < NEAR_MINUS_ONE and w < 0.0:
        return (2.0 * (math.pi - n), 0.0, 0.0)
    if n == 0.0:
        return (0.0, 0.0, 0.0)
    k = 2.0 * math.atan2(n, w) / n
    return (k * x, k * y, k * z)


def exp_times(e: Sequence[float], q: Sequence[float]) -> Quat:
    """exp(e/2) ⊗ q: q turned by the rotation vector e [rad] (world frame)."""
    ex, ey, ez = e
    half = 0.5 * math.sqrt(ex * ex + ey * ey + ez * ez)
    if half < 1e-12:
        rw, f = 1.0, 0.5
    else:
        rw, f = math.cos(half), 0.5 * math.sin(half) / half
    rx, ry, rz = f * ex, f * ey, f * ez
    qw, qx, qy, qz = q
    return (
        rw * qw - rx * qx - ry * qy - rz * qz,
        rw * qx + rx * qw + ry * qz - rz * qy,
        rw * qy - rx * qz + ry * qw + rz * qx,
        rw * qz + rx * qy - ry * qx + rz * qw,
    )


# --- the right-hand side -------------------------------------------------------------


def rhs(
    consts: Constants, s: Sequence[float], y_a: Sequence[float], q_a: Sequence[float]
) -> tuple[list[float], float, Vec3, Vec3]:
    """Time derivative of the flat state ``s`` with the robot held at (y_a, q_a).

    Returns:
        (ds/dt in the flat layout, τ_a, d_ac = d(q_a ⊗ q̄_c), d_cg = d(q_c ⊗ q̄_g)).
    """
    (tau, k_c, k_c_o, alpha_x, alpha_z, beta_z, alpha_e,
     goal, s_p, s_o, q_g, table, ll, extra) = consts  # fmt: skip
    # One unpacking per form (a starred target would cost a list per call).
    if ll:
        (x, yc0, yc1, yc2, z0, z1, z2, ep0, ep1, ep2, eo0, eo1, eo2, rate0, rate1, rate2,
         eps0, eps1, eps2) = s  # fmt: skip
    else:
        (x, yc0, yc1, yc2, z0, z1, z2, ep0, ep1, ep2, eo0, eo1, eo2, rate0, rate1, rate2,
         qw, qx, qy, qz) = s  # fmt: skip
    tau_a = coupled_tau(
        tau, k_c, k_c_o, ep0 * ep0 + ep1 * ep1 + ep2 * ep2, eo0 * eo0 + eo1 * eo1 + eo2 * eo2, extra
    )
    inv = 1.0 / tau_a
    # The orientation block: q_c, d_cg and the derivative of the ORI entries.
    q_c: Sequence[float]
    if ll:
        # q_c = exp(ε_c/2) ⊗ q_g (exp_times, inlined: this runs 2-4 times a sub-step),
        # d_cg = ε_c, τ_a ε̇_c = η.
        half = 0.5 * math.sqrt(eps0 * eps0 + eps1 * eps1 + eps2 * eps2)
        if half < 1e-12:
            rw, f = 1.0, 0.5
        else:
            rw, f = math.cos(half), 0.5 * math.sin(half) / half
        rx, ry, rz = f * eps0, f * eps1, f * eps2
        gw, gx, gy, gz = q_g
        q_c = (
            rw * gw - rx * gx - ry * gy - rz * gz,
            rw * gx + rx * gw + ry * gz - rz * gy,
            rw * gy - rx * gz + ry * gw + rz * gx,
            rw * gz + rx * gy - ry * gx + rz * gw,
        )
        dcg0, dcg1, dcg2 = d_cg = (eps0, eps1, eps2)
        ori_dot = [rate0 * inv, rate1 * inv, rate2 * inv]
    else:
        # q̇_c = ½ ω_c ⊗ q_c with ω_c = ω_z/τ_a.
        q_c = (qw, qx, qy, qz)
        dcg0, dcg1, dcg2 = d_cg = log_of_product(q_c, q_g)
        hw0, hw1, hw2 = 0.5 * rate0 * inv, 0.5 * rate1 * inv, 0.5 * rate2 * inv
        ori_dot = [
            -hw0 * qx - hw1 * qy - hw2 * qz,
            hw0 * qw + hw1 * qz - hw2 * qy,
            -hw0 * qz + hw1 * qw + hw2 * qx,
            hw0 * qy - hw1 * qx + hw2 * qw,
        ]
    dac0, dac1, dac2 = d_ac = log_of_product(q_a, q_c)
    g0, g1, g2 = goal
    sp0, sp1, sp2 = s_p
    so0, so1, so2 = s_o
    a0, a1, a2, a3, a4, a5 = table(x)  # weighted basis averages; f = x·s·A(x)
    ya0, ya1, ya2 = y_a
    out = [
        -alpha_x * x * inv,
        z0 * inv,
        z1 * inv,
        z2 * inv,
        (alpha_z * (beta_z * (g0 - yc0) - z0) + x * sp0 * a0) * inv,
        (alpha_z * (beta_z * (g1 - yc1) - z1) + x * sp1 * a1) * inv,
        (alpha_z * (beta_z * (g2 - yc2) - z2) + x * sp2 * a2) * inv,
        alpha_e * (ya0 - yc0 - ep0),
        alpha_e * (ya1 - yc1 - ep1),
        alpha_e * (ya2 - yc2 - ep2),
        alpha_e * (dac0 - eo0),
        alpha_e * (dac1 - eo1),
        alpha_e * (dac2 - eo2),
        # The orientation spring on d_cg (= ε_c in the log-linear form).
        (alpha_z * (-beta_z * dcg0 - rate0) + x * so0 * a3) * inv,
        (alpha_z * (-beta_z * dcg1 - rate1) + x * so1 * a4) * inv,
        (alpha_z * (-beta_z * dcg2 - rate2) + x * so2 * a5) * inv,
    ]
    out += ori_dot
    return out, tau_a, d_ac, d_cg


# --- one tick ------------------------------------------------------------------------


#: The robot pose inside the tick: y_a, q_a, v_a, w_a, ÿ_r, ω̇_r; ``None`` holds it.
Prediction = tuple[
    Sequence[float], Sequence[float], Sequence[float], Sequence[float], list[float], list[float]
]


def _robot_at(
    predict: Prediction | None, t: float, y_a: Sequence[float], q_a: Sequence[float]
) -> tuple[Sequence[float], Sequence[float]]:
    """Robot position and orientation ``t`` [s] into the tick (double integrator)."""
    if predict is None or t == 0.0:
        return y_a, q_a
    y, q, v, w, acc, wacc = predict
    half_t2 = 0.5 * t * t
    pos = (
        y[0] + v[0] * t + acc[0] * half_t2,
        y[1] + v[1] * t + acc[1] * half_t2,
        y[2] + v[2] * t + acc[2] * half_t2,
    )
    rot = (w[0] * t + wacc[0] * half_t2, w[1] * t + wacc[1] * half_t2, w[2] * t + wacc[2] * half_t2)
    return pos, exp_times(rot, q)


def tick(
    consts: Constants,
    pd: tuple[float, float, float, float],
    s0: list[float],
    y_a: Sequence[float],
    q_a: Sequence[float],
    v_a: Sequence[float],
    w_a: Sequence[float],
    extra_rate: float,
    dt: float,
    substeps: int,
    rk4: bool,
    hold: bool,
) -> tuple[list[float], list[float], float]:
    """One tick: the outputs at ``s0`` and ``s0`` advanced by dt.

    Args:
        consts: The right-hand-side constants.
        pd: (k_p, k_v, k_p,o, k_v,o).
        s0: Flat state at the start of the tick.
        y_a, q_a, v_a, w_a: Measured robot pose and twist; q_a already sign-aligned with q_c.
        extra_rate: ċ [1/s].
        dt: Tick [s]; substeps: sub-steps over it; rk4: RK4 instead of the midpoint rule;
        hold: hold the robot pose over the tick instead of predicting it.

    Returns:
        (ÿ_r, ω̇_r, ẏ_c, ω_c, ÿ_c, ω̇_c, d_ac, d_cg at ``s0``, 3 values each;
        the advanced flat state; τ_a at ``s0``).
    """
    rhs_ = rhs
    log_linear = consts[_LOG_LINEAR]
    first, tau_a, d_ac, d_cg = rhs_(consts, s0, y_a, q_a)

    # Outputs at s0, from the first-stage derivatives.
    _, yc0, yc1, yc2, z0, z1, z2, ep0, ep1, ep2, eo0, eo1, eo2, rate0, rate1, rate2 = s0[COMMON]
    (_, _, _, _, dz0, dz1, dz2, dep0, dep1, dep2, deo0, deo1, deo2,
     drate0, drate1, drate2) = first[COMMON]  # fmt: skip
    # τ̇_a = τ(2 k_c e_pᵀė_p + 2 k_c,o e_oᵀė_o + ċ)
    tau_dot = consts[_TAU] * (
        2.0
        * (
            consts[_K_C] * (ep0 * dep0 + ep1 * dep1 + ep2 * dep2)
            + consts[_K_C_O] * (eo0 * deo0 + eo1 * deo1 + eo2 * deo2)
        )
        + extra_rate
    )
    inv = 1.0 / tau_a
    dinv = -tau_dot * inv * inv  # d(1/τ_a)/dt
    # d/dt (u/τ_a) = u̇/τ_a − u τ̇_a/τ_a², for u = z and for u = ω_z or η.
    yd_c = (z0 * inv, z1 * inv, z2 * inv)
    ydd_c = (dz0 * inv + z0 * dinv, dz1 * inv + z1 * dinv, dz2 * inv + z2 * dinv)
    rate = (rate0 * inv, rate1 * inv, rate2 * inv)
    rate_dot = (
        drate0 * inv + rate0 * dinv,
        drate1 * inv + rate1 * dinv,
        drate2 * inv + rate2 * dinv,
    )
    if log_linear:  # rate = ε̇_c and ω_c = J(ε_c) ε̇_c
        eps0, eps1, eps2 = s0[ORI]
        w_c, wd_c = left_jacobian_rate((eps0, eps1, eps2), rate, rate_dot)
    else:  # rate = ω_c
        w_c, wd_c = rate, rate_dot
    k_p, k_v, k_p_o, k_v_o = pd
    ya0, ya1, ya2 = y_a
    va0, va1, va2 = v_a
    wa0, wa1, wa2 = w_a
    ydd_r = [
        k_p * (yc0 - ya0) + k_v * (yd_c[0] - va0) + ydd_c[0],
        k_p * (yc1 - ya1) + k_v * (yd_c[1] - va1) + ydd_c[1],
        k_p * (yc2 - ya2) + k_v * (yd_c[2] - va2) + ydd_c[2],
    ]
    wd_r = [
        -k_p_o * d_ac[0] - k_v_o * (wa0 - w_c[0]) + wd_c[0],
        -k_p_o * d_ac[1] - k_v_o * (wa1 - w_c[1]) + wd_c[1],
        -k_p_o * d_ac[2] - k_v_o * (wa2 - w_c[2]) + wd_c[2],
    ]
    values = [*ydd_r, *wd_r, *yd_c, *w_c, *ydd_c, *wd_c, *d_ac, *d_cg]

    # Advance the state. The robot is predicted over the tick by the double-integrator
    # model driven by the references just computed; holding it instead biases e by
    # half a tick of motion (ẏ·dt/2, ω·dt/2).
    predict = None if hold else (y_a, q_a, v_a, w_a, ydd_r, wd_r)
    s = s0
    h = dt / substeps
    hh = 0.5 * h
    h6 = h / 6.0
    k1 = first
    for i in range(substeps):
        t0 = i * h
        if i:
            k1 = rhs_(consts, s, *_robot_at(predict, t0, y_a, q_a))[0]
        mid = _robot_at(predict, t0 + hh, y_a, q_a)
        k2 = rhs_(consts, [a + hh * b for a, b in zip(s, k1, strict=True)], *mid)[0]
        if rk4:
            k3 = rhs_(consts, [a + hh * b for a, b in zip(s, k2, strict=True)], *mid)[0]
            end = _robot_at(predict, t0 + h, y_a, q_a)
            k4 = rhs_(consts, [a + h * b for a, b in zip(s, k3, strict=True)], *end)[0]
            s = [
                a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
                for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=True)
            ]
        else:
            s = [a + h * b for a, b in zip(s, k2, strict=True)]
        if not log_linear:  # paper form: q_c integrated as a 4-vector, back onto S³
            qw, qx, qy, qz = s[ORI]
            n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            s[ORI] = [qw * n, qx * n, qy * n, qz * n]
    return values, s, tau_a


def loop_state_values(s: Sequence[float], log_linear: bool, q_g: Sequence[float]) -> list[float]:
    """The arrays of a LoopState from the flat state, concatenated in its field order:
    y_c, z, q_c, ω_z, e_p, e_o, ε_c, η (25 values).

    The two fields the form does not integrate are derived. Log-linear: q_c =
    exp(ε_c/2) ⊗ q_g and ω_z = τ_a ω_c = J(ε_c) η. Paper: ε_c = d(q_c ⊗ q̄_g), η = ω_z.
    """
    if log_linear:
        (_, yc0, yc1, yc2, z0, z1, z2, ep0, ep1, ep2, eo0, eo1, eo2, rate0, rate1, rate2,
         eps0, eps1, eps2) = s  # fmt: skip
        eps = (eps0, eps1, eps2)
        rate = (rate0, rate1, rate2)
        return [
            yc0, yc1, yc2, z0, z1, z2, *exp_times(eps, q_g), *left_jacobian(eps, rate),
            ep0, ep1, ep2, eo0, eo1, eo2, eps0, eps1, eps2, rate0, rate1, rate2,
        ]  # fmt: skip
    (_, yc0, yc1, yc2, z0, z1, z2, ep0, ep1, ep2, eo0, eo1, eo2, rate0, rate1, rate2,
     qw, qx, qy, qz) = s  # fmt: skip
    return [
        yc0, yc1, yc2, z0, z1, z2, qw, qx, qy, qz, rate0, rate1, rate2,
        ep0, ep1, ep2, eo0, eo1, eo2, *log_of_product((qw, qx, qy, qz), q_g), rate0, rate1, rate2,
    ]  # fmt: skip
