"""The coupled loop written for reading: a NumPy reference for egm_dmp.dmp.kernel.

Every quantity is a NumPy vector, every quaternion operation goes through
egm_dmp.dmp.quaternion, and the equations read as in docs/coupled-loop.md. Speed
is no concern here; tests/test_kernel_reference.py compares the fast kernel with
this module.

A state is a dict of named vectors. Both forms have ``x``, ``y_c``, ``z``,
``e_p`` and ``e_o``; the paper form adds ``q_c`` and ``omega_z``, the log-linear
form ``eps_c`` and ``eta``. A derivative is a dict with the same keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.coupling import CouplingGains, LoopState, Measured
from egm_dmp.dmp.primitive import DmpParameters

Vector = NDArray[np.float64]
State = dict[str, Vector]

PAPER_KEYS = ("x", "y_c", "z", "q_c", "omega_z", "e_p", "e_o")
LOG_LINEAR_KEYS = ("x", "y_c", "z", "eps_c", "eta", "e_p", "e_o")

#: Terms of the Jacobian series; for ‖ε‖ < 2π the rest is below 1e-18.
SERIES_TERMS = 45


def is_log_linear(params: DmpParameters) -> bool:
    return params.orientation_form == "log_linear"


def state_of(params: DmpParameters, loop: LoopState) -> State:
    """The independent variables of ``loop`` for the DMP's orientation form."""
    keys = LOG_LINEAR_KEYS if is_log_linear(params) else PAPER_KEYS
    return {k: np.atleast_1d(np.array(getattr(loop, k), dtype=np.float64)) for k in keys}


def coupled_tau(params: DmpParameters, gains: CouplingGains, s: State, extra: float) -> float:
    """τ_a = τ (1 + k_c ‖e_p‖² + k_c,o ‖e_o‖² + c)."""
    e_p, e_o = s["e_p"], s["e_o"]
    return params.tau * (1.0 + gains.k_c * (e_p @ e_p) + gains.k_c_o * (e_o @ e_o) + extra)


def forcing(params: DmpParameters, x: float) -> tuple[Vector, Vector]:
    """f_p(x), f_o(x) = x s A(x), with A(x) from the DMP's phase table (the kernel's
    interpolation of the Gaussian average; tests/test_dmp.py checks it is exact)."""
    averages = np.array(params.phase_table.evaluate(x))
    return x * params.position_scale * averages[:3], x * params.orientation_scale * averages[3:]


def coupled_orientation(params: DmpParameters, s: State) -> Vector:
    """q_c: a state variable in the paper form, exp(ε_c/2) ⊗ q_g in the log-linear form."""
    if is_log_linear(params):
        return quat.multiply(quat.exp_difference(s["eps_c"]), params.goal_orientation)
    return s["q_c"]


def rhs(
    params: DmpParameters,
    gains: CouplingGains,
    s: State,
    y_a: Vector,
    q_a: Vector,
    tau_extra: float,
) -> tuple[State, float, Vector, Vector]:
    """ds/dt with the robot at (y_a, q_a); also τ_a, d_ac and d_cg."""
    tau_a = coupled_tau(params, gains, s, tau_extra)
    x = float(s["x"][0])
    f_p, f_o = forcing(params, x)
    az, bz = params.alpha_z, params.beta_z
    q_c = coupled_orientation(params, s)
    d_ac = quat.difference(q_a, q_c)

    ds: State = {
        "x": np.array([-params.alpha_x * x / tau_a]),
        "y_c": s["z"] / tau_a,
        "z": (az * (bz * (params.goal_position - s["y_c"]) - s["z"]) + f_p) / tau_a,
        "e_p": gains.alpha_e * (y_a - s["y_c"] - s["e_p"]),
        "e_o": gains.alpha_e * (d_ac - s["e_o"]),
    }
    if is_log_linear(params):
        d_cg = s["eps_c"]
        ds["eps_c"] = s["eta"] / tau_a
        ds["eta"] = (az * (-bz * s["eps_c"] - s["eta"]) + f_o) / tau_a
    else:
        d_cg = quat.difference(q_c, params.goal_orientation)
        omega_c = s["omega_z"] / tau_a
        ds["q_c"] = 0.5 * quat.multiply(np.concatenate([[0.0], omega_c]), q_c)
        ds["omega_z"] = (az * (-bz * d_cg - s["omega_z"]) + f_o) / tau_a
    return ds, tau_a, d_ac, d_cg


# --- the log-linear form's angular velocity -------------------------------------


def skew(v: Vector) -> Vector:
    """[v]×, so that [v]× u = v × u."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def left_jacobian(eps: Vector) -> Vector:
    """J(ε) = Σ_n [ε]×ⁿ/(n+1)!: ω = J(ε) ε̇ for q(t) = exp(ε(t)/2) ⊗ q_g."""
    k = skew(eps)
    power = np.eye(3)  # [ε]×ⁿ
    total = np.eye(3)
    factorial = 1.0  # (n+1)!
    for n in range(1, SERIES_TERMS):
        power = power @ k
        factorial *= n + 1
        total = total + power / factorial
    return total


def left_jacobian_rate(eps: Vector, eps_dot: Vector) -> Vector:
    """dJ/dt, term by term: d([ε]×ⁿ)/dt = d([ε]×ⁿ⁻¹)/dt [ε]× + [ε]×ⁿ⁻¹ [ε̇]×."""
    k = skew(eps)
    k_dot = skew(eps_dot)
    power = np.eye(3)  # [ε]×ⁿ⁻¹
    power_dot = np.zeros((3, 3))  # d([ε]×ⁿ⁻¹)/dt
    total = np.zeros((3, 3))
    factorial = 1.0
    for n in range(1, SERIES_TERMS):
        power_dot = power_dot @ k + power @ k_dot
        power = power @ k
        factorial *= n + 1
        total = total + power_dot / factorial
    return total


# --- one tick ----------------------------------------------------------------------


@dataclass
class Output:
    """What coupling.step returns at the incoming state, plus the advanced state."""

    ydd_r: Vector
    wd_r: Vector
    yd_c: Vector
    w_c: Vector
    ydd_c: Vector
    wd_c: Vector
    tau_a: float
    d_ac: Vector
    d_cg: Vector
    state: State


def feedback(
    params: DmpParameters,
    gains: CouplingGains,
    s: State,
    measured: Measured,
    q_a: Vector,
    tau_extra: float,
    tau_extra_rate: float,
) -> Output:
    """The references and the coupled twist and feedforward at ``s`` (state left as ``s``)."""
    ds, tau_a, d_ac, d_cg = rhs(params, gains, s, measured.y_a, q_a, tau_extra)
    tau_a_dot = params.tau * (
        2.0 * gains.k_c * (s["e_p"] @ ds["e_p"])
        + 2.0 * gains.k_c_o * (s["e_o"] @ ds["e_o"])
        + tau_extra_rate
    )

    def rate_of(u: Vector, u_dot: Vector) -> Vector:
        """d/dt (u/τ_a)."""
        return (u_dot * tau_a - u * tau_a_dot) / tau_a**2

    yd_c = s["z"] / tau_a
    ydd_c = rate_of(s["z"], ds["z"])
    if is_log_linear(params):
        eps, eps_dot, eps_ddot = s["eps_c"], s["eta"] / tau_a, rate_of(s["eta"], ds["eta"])
        w_c = left_jacobian(eps) @ eps_dot
        wd_c = left_jacobian(eps) @ eps_ddot + left_jacobian_rate(eps, eps_dot) @ eps_dot
    else:
        w_c = s["omega_z"] / tau_a
        wd_c = rate_of(s["omega_z"], ds["omega_z"])
    ydd_r = gains.k_p * (s["y_c"] - measured.y_a) + gains.k_v * (yd_c - measured.v_a) + ydd_c
    wd_r = -gains.k_p_o * d_ac - gains.k_v_o * (measured.w_a - w_c) + wd_c
    return Output(ydd_r, wd_r, yd_c, w_c, ydd_c, wd_c, tau_a, d_ac, d_cg, s)


def step(
    params: DmpParameters,
    gains: CouplingGains,
    loop: LoopState,
    measured: Measured,
    dt: float,
    *,
    substeps: int = 1,
    integrator: str = "midpoint",
    robot_model: str = "double_integrator",
    tau_extra: float = 0.0,
    tau_extra_rate: float = 0.0,
) -> Output:
    """coupling.step, with the state as named vectors."""
    q_a = measured.q_a if measured.q_a @ loop.q_c >= 0.0 else -measured.q_a
    s = state_of(params, loop)
    out = feedback(params, gains, s, measured, q_a, tau_extra, tau_extra_rate)

    def robot(t: float) -> tuple[Vector, Vector]:
        """The robot pose t into the tick: a double integrator driven by ÿ_r, ω̇_r."""
        if robot_model == "hold":
            return measured.y_a, q_a
        y = measured.y_a + measured.v_a * t + 0.5 * out.ydd_r * t * t
        turn = measured.w_a * t + 0.5 * out.wd_r * t * t
        return y, quat.multiply(quat.exp_difference(turn), q_a)

    def f(state: State, t: float) -> State:
        return rhs(params, gains, state, *robot(t), tau_extra)[0]

    def plus(state: State, h: float, ds: State) -> State:
        return {k: state[k] + h * ds[k] for k in state}

    h = dt / substeps
    for i in range(substeps):
        t0 = i * h
        k1 = f(s, t0)
        k2 = f(plus(s, h / 2, k1), t0 + h / 2)
        if integrator == "midpoint":
            s = plus(s, h, k2)
        else:
            k3 = f(plus(s, h / 2, k2), t0 + h / 2)
            k4 = f(plus(s, h, k3), t0 + h)
            s = {k: s[k] + h / 6 * (k1[k] + 2 * k2[k] + 2 * k3[k] + k4[k]) for k in s}
        if not is_log_linear(params):
            s["q_c"] = s["q_c"] / math.sqrt(s["q_c"] @ s["q_c"])
    out.state = s
    return out


def derived_fields(params: DmpParameters, s: State) -> State:
    """All four orientation fields of a LoopState (q_c, omega_z, eps_c, eta) from ``s``."""
    if is_log_linear(params):
        return {
            "q_c": coupled_orientation(params, s),
            "omega_z": left_jacobian(s["eps_c"]) @ s["eta"],
            "eps_c": s["eps_c"],
            "eta": s["eta"],
        }
    return {
        "q_c": s["q_c"],
        "omega_z": s["omega_z"],
        "eps_c": quat.difference(s["q_c"], params.goal_orientation),
        "eta": s["omega_z"],
    }
