"""The compiled twin of :func:`egm_dmp.dmp.kernel.tick` (numba; see :mod:`egm_dmp.dmp.jit`).

The same equations, the same operations in the same order, on scalars and small
float64 arrays instead of Python floats and tuples: one call per control tick runs the
right-hand side 2 (midpoint) or 4 (RK4) times per sub-step, the feedforward, the PD
references and the LoopState's derived fields. :func:`egm_dmp.dmp.coupling.step` calls
it unless ``EGM_DMP_KERNELS=reference``; ``tests/unit/dmp/test_compiled_kernels.py`` holds it
to the Python kernel and to the NumPy reference.

Arrays passed in:

* ``dmp`` (:func:`dmp_constants`, built once per DMP): τ, α_x, α_z, β_z, g (3), s_p (3),
  s_o (3), q_g (4), then the phase table's s_min, s_max, 1/h, its tail A(0) (6), and
  1.0 for the log-linear form (else 0.0);
* ``nodes``: the phase table's nodes (n, 12), the six values then the six h-scaled
  slopes (:meth:`egm_dmp.dmp.basis.PhaseTable.node_array`);
* the state's y_c, z, e_p, e_o, the rate (ω_z or η), the orientation (q_c or ε_c) and
  q_c (for the sign of q_a), and the measured y_a, q_a, v_a, w_a.

``out`` (:data:`OUT_SIZE` values) receives ÿ_r, ω̇_r, ẏ_c, ω_c, ÿ_c, ω̇_c, d_ac, d_cg
(3 each, as :func:`egm_dmp.dmp.kernel.tick`), the advanced LoopState arrays (25 values,
as :func:`egm_dmp.dmp.kernel.loop_state_values`), the advanced phase, τ_a and ‖d_cg‖.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp.basis import PhaseTable
from egm_dmp.dmp.jit import Kernel
from egm_dmp.dmp.orientation_forms import _SMALL_ANGLE
from egm_dmp.dmp.primitive import StepConstants
from egm_dmp.dmp.quaternion import NEAR_MINUS_ONE

__all__ = ["KERNELS", "OUT_SIZE", "TICK", "constants_of", "dmp_constants", "warm_up"]

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Vec6 = tuple[float, float, float, float, float, float]

#: Length of ``out``: 24 outputs, 25 state values, x, τ_a, ‖d_cg‖.
OUT_SIZE = 52
#: Offsets in ``out``.
STATE_AT = 24
X_AT = 49
TAU_AT = 50
NORM_CG_AT = 51

# Offsets in ``dmp``.
_TAU, _ALPHA_X, _ALPHA_Z, _BETA_Z = 0, 1, 2, 3
_G, _SP, _SO, _QG = 4, 7, 10, 13
_S_MIN, _S_MAX, _INV_H, _TAIL, _LL = 17, 18, 19, 20, 26
_DMP_SIZE = 27


def dmp_constants(c: StepConstants) -> FloatArray:
    """The ``dmp`` array of one DMP (layout in the module docstring)."""
    table = c.table
    s_min, s_max, inv_h = table.grid
    out = np.array(
        (
            c.tau,
            c.alpha_x,
            c.alpha_z,
            c.beta_z,
            *c.goal_position,
            *c.position_scale,
            *c.orientation_scale,
            *c.goal_orientation,
            s_min,
            s_max,
            inv_h,
            *table.evaluate(0.0),
            1.0 if c.log_linear else 0.0,
        ),
        dtype=np.float64,
    )
    assert out.shape == (_DMP_SIZE,)
    out.setflags(write=False)
    return out


#: id(StepConstants) -> (the constants, dmp array, nodes); id(PhaseTable) -> (table, nodes).
_DMP_CACHE: dict[int, tuple[StepConstants, FloatArray, FloatArray]] = {}
_NODE_CACHE: dict[int, tuple[PhaseTable, FloatArray]] = {}
#: Entries kept before a cache starts over (a run uses one or two DMPs at a time; a DMP
#: re-goaled every tick makes a new StepConstants every tick).
_CACHE_SIZE = 16


def constants_of(c: StepConstants) -> tuple[FloatArray, FloatArray]:
    """``(dmp, nodes)`` of one DMP, built on its first use and then kept."""
    hit = _DMP_CACHE.get(id(c))
    if hit is not None and hit[0] is c:
        return hit[1], hit[2]
    table = c.table
    node_hit = _NODE_CACHE.get(id(table))
    if node_hit is not None and node_hit[0] is table:
        nodes = node_hit[1]
    else:
        nodes = table.node_array()
        if len(_NODE_CACHE) >= _CACHE_SIZE:
            _NODE_CACHE.clear()
        _NODE_CACHE[id(table)] = (table, nodes)
    dmp = dmp_constants(c)
    if len(_DMP_CACHE) >= _CACHE_SIZE:
        _DMP_CACHE.clear()
    _DMP_CACHE[id(c)] = (c, dmp, nodes)
    return dmp, nodes


# --- helpers (compiled with the kernel) ------------------------------------------------


def _table(dmp: FloatArray, nodes: FloatArray, x: float) -> Vec6:
    """A(x) of :meth:`egm_dmp.dmp.basis.PhaseTable.evaluate`."""
    t0 = _TAIL
    if x <= 0.0:
        return (dmp[t0], dmp[t0 + 1], dmp[t0 + 2], dmp[t0 + 3], dmp[t0 + 4], dmp[t0 + 5])
    s = -math.log(x)
    if s >= dmp[_S_MAX]:
        return (dmp[t0], dmp[t0 + 1], dmp[t0 + 2], dmp[t0 + 3], dmp[t0 + 4], dmp[t0 + 5])
    u = (s - dmp[_S_MIN]) * dmp[_INV_H]
    if u <= 0.0:
        a = nodes[0]
        return (a[0], a[1], a[2], a[3], a[4], a[5])
    i = int(u)
    t = u - i
    a = nodes[i]
    b = nodes[i + 1]
    t2 = t * t
    omt = 1.0 - t
    h10 = t * omt * omt
    h01 = t2 * (3.0 - 2.0 * t)
    h00 = 1.0 - h01
    h11 = t2 * (t - 1.0)
    return (
        h00 * a[0] + h10 * a[6] + h01 * b[0] + h11 * b[6],
        h00 * a[1] + h10 * a[7] + h01 * b[1] + h11 * b[7],
        h00 * a[2] + h10 * a[8] + h01 * b[2] + h11 * b[8],
        h00 * a[3] + h10 * a[9] + h01 * b[3] + h11 * b[9],
        h00 * a[4] + h10 * a[10] + h01 * b[4] + h11 * b[10],
        h00 * a[5] + h10 * a[11] + h01 * b[5] + h11 * b[11],
    )


def _log_of_product(
    aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float
) -> Vec3:
    """d(a ⊗ b̄) of :func:`egm_dmp.dmp.kernel.log_of_product`."""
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


def _exp_times(ex: float, ey: float, ez: float, qw: float, qx: float, qy: float, qz: float) -> Quat:
    """exp(e/2) ⊗ q of :func:`egm_dmp.dmp.kernel.exp_times`."""
    half = 0.5 * math.sqrt(ex * ex + ey * ey + ez * ez)
    if half < 1e-12:
        rw, f = 1.0, 0.5
    else:
        rw, f = math.cos(half), 0.5 * math.sin(half) / half
    rx, ry, rz = f * ex, f * ey, f * ez
    return (
        rw * qw - rx * qx - ry * qy - rz * qz,
        rw * qx + rx * qw + ry * qz - rz * qy,
        rw * qy - rx * qz + ry * qw + rz * qx,
        rw * qz + rx * qy - ry * qx + rz * qw,
    )


def _jacobian_terms(theta: float) -> Quat:
    """(a, b, a′/θ, b′/θ) of :func:`egm_dmp.dmp.orientation_forms.jacobian_terms`."""
    if theta < _SMALL_ANGLE:
        t2 = theta * theta
        return (
            0.5 - t2 / 24.0 + t2 * t2 / 720.0,
            1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0,
            -1.0 / 12.0 + t2 / 180.0,
            -1.0 / 60.0 + t2 / 1260.0,
        )
    s = math.sin(theta)
    c = math.cos(theta)
    t2 = theta * theta
    a = (1.0 - c) / t2
    b = (theta - s) / (t2 * theta)
    da = (theta * s - 2.0 * (1.0 - c)) / (t2 * t2)
    db = ((1.0 - c) * theta - 3.0 * (theta - s)) / (t2 * t2 * theta)
    return a, b, da, db


def _cross(u0: float, u1: float, u2: float, v0: float, v1: float, v2: float) -> Vec3:
    return (u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0)


def _left_jacobian(e0: float, e1: float, e2: float, r0: float, r1: float, r2: float) -> Vec3:
    """J(ε) ε̇ of :func:`egm_dmp.dmp.orientation_forms.left_jacobian`."""
    theta = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    a, b, _, _ = _jacobian_terms(theta)
    c10, c11, c12 = _cross(e0, e1, e2, r0, r1, r2)
    c20, c21, c22 = _cross(e0, e1, e2, c10, c11, c12)
    return (r0 + a * c10 + b * c20, r1 + a * c11 + b * c21, r2 + a * c12 + b * c22)


def _rhs(
    dmp: FloatArray, nodes: FloatArray, s: FloatArray,
    ya0: float, ya1: float, ya2: float, qa0: float, qa1: float, qa2: float, qa3: float,
    k_c: float, k_c_o: float, alpha_e: float, extra: float, out: FloatArray,
) -> tuple[float, float, float, float, float, float, float]:  # fmt: skip
    """:func:`egm_dmp.dmp.kernel.rhs` into ``out``; returns (τ_a, d_ac, d_cg)."""
    tau = dmp[_TAU]
    alpha_x = dmp[_ALPHA_X]
    alpha_z = dmp[_ALPHA_Z]
    beta_z = dmp[_BETA_Z]
    ll = dmp[_LL] != 0.0
    x = s[0]
    yc0, yc1, yc2 = s[1], s[2], s[3]
    z0, z1, z2 = s[4], s[5], s[6]
    ep0, ep1, ep2 = s[7], s[8], s[9]
    eo0, eo1, eo2 = s[10], s[11], s[12]
    rate0, rate1, rate2 = s[13], s[14], s[15]
    tau_a = tau * (
        1.0
        + k_c * (ep0 * ep0 + ep1 * ep1 + ep2 * ep2)
        + k_c_o * (eo0 * eo0 + eo1 * eo1 + eo2 * eo2)
        + extra
    )
    inv = 1.0 / tau_a
    gw, gx, gy, gz = dmp[_QG], dmp[_QG + 1], dmp[_QG + 2], dmp[_QG + 3]
    if ll:
        eps0, eps1, eps2 = s[16], s[17], s[18]
        qw, qx, qy, qz = _exp_times(eps0, eps1, eps2, gw, gx, gy, gz)
        dcg0, dcg1, dcg2 = eps0, eps1, eps2
        out[16] = rate0 * inv
        out[17] = rate1 * inv
        out[18] = rate2 * inv
    else:
        qw, qx, qy, qz = s[16], s[17], s[18], s[19]
        dcg0, dcg1, dcg2 = _log_of_product(qw, qx, qy, qz, gw, gx, gy, gz)
        hw0, hw1, hw2 = 0.5 * rate0 * inv, 0.5 * rate1 * inv, 0.5 * rate2 * inv
        out[16] = -hw0 * qx - hw1 * qy - hw2 * qz
        out[17] = hw0 * qw + hw1 * qz - hw2 * qy
        out[18] = -hw0 * qz + hw1 * qw + hw2 * qx
        out[19] = hw0 * qy - hw1 * qx + hw2 * qw
    dac0, dac1, dac2 = _log_of_product(qa0, qa1, qa2, qa3, qw, qx, qy, qz)
    g0, g1, g2 = dmp[_G], dmp[_G + 1], dmp[_G + 2]
    sp0, sp1, sp2 = dmp[_SP], dmp[_SP + 1], dmp[_SP + 2]
    so0, so1, so2 = dmp[_SO], dmp[_SO + 1], dmp[_SO + 2]
    a0, a1, a2, a3, a4, a5 = _table(dmp, nodes, x)
    out[0] = -alpha_x * x * inv
    out[1] = z0 * inv
    out[2] = z1 * inv
    out[3] = z2 * inv
    out[4] = (alpha_z * (beta_z * (g0 - yc0) - z0) + x * sp0 * a0) * inv
    out[5] = (alpha_z * (beta_z * (g1 - yc1) - z1) + x * sp1 * a1) * inv
    out[6] = (alpha_z * (beta_z * (g2 - yc2) - z2) + x * sp2 * a2) * inv
    out[7] = alpha_e * (ya0 - yc0 - ep0)
    out[8] = alpha_e * (ya1 - yc1 - ep1)
    out[9] = alpha_e * (ya2 - yc2 - ep2)
    out[10] = alpha_e * (dac0 - eo0)
    out[11] = alpha_e * (dac1 - eo1)
    out[12] = alpha_e * (dac2 - eo2)
    out[13] = (alpha_z * (-beta_z * dcg0 - rate0) + x * so0 * a3) * inv
    out[14] = (alpha_z * (-beta_z * dcg1 - rate1) + x * so1 * a4) * inv
    out[15] = (alpha_z * (-beta_z * dcg2 - rate2) + x * so2 * a5) * inv
    return tau_a, dac0, dac1, dac2, dcg0, dcg1, dcg2


def _robot_at(
    hold: bool, t: float, y: FloatArray, q: FloatArray, v: FloatArray, w: FloatArray,
    acc: FloatArray, wacc: FloatArray,
) -> tuple[float, float, float, float, float, float, float]:  # fmt: skip
    """Robot pose ``t`` [s] into the tick, as :func:`egm_dmp.dmp.kernel._robot_at`."""
    if hold or t == 0.0:
        return y[0], y[1], y[2], q[0], q[1], q[2], q[3]
    half_t2 = 0.5 * t * t
    q0, q1, q2, q3 = _exp_times(
        w[0] * t + wacc[0] * half_t2,
        w[1] * t + wacc[1] * half_t2,
        w[2] * t + wacc[2] * half_t2,
        q[0],
        q[1],
        q[2],
        q[3],
    )
    return (
        y[0] + v[0] * t + acc[0] * half_t2,
        y[1] + v[1] * t + acc[1] * half_t2,
        y[2] + v[2] * t + acc[2] * half_t2,
        q0,
        q1,
        q2,
        q3,
    )


# --- the kernel ---------------------------------------------------------------------


def _tick(
    dmp: FloatArray, nodes: FloatArray, x: float, y_c: FloatArray, z: FloatArray,
    e_p: FloatArray, e_o: FloatArray, rate: FloatArray, ori: FloatArray, q_c: FloatArray,
    y_a: FloatArray, q_a_in: FloatArray, v_a: FloatArray, w_a: FloatArray,
    k_c: float, k_c_o: float, alpha_e: float, extra: float, extra_rate: float,
    k_p: float, k_v: float, k_p_o: float, k_v_o: float,
    dt: float, substeps: int, rk4: bool, hold: bool, out: FloatArray,
) -> bool:  # fmt: skip
    """One tick of :func:`egm_dmp.dmp.kernel.tick` (q_a sign-aligned here) into ``out``.

    Returns False (and does nothing) if a vector has the wrong length.
    """
    if dmp.size != _DMP_SIZE:
        return False
    ll = dmp[_LL] != 0.0
    n = 19 if ll else 20
    if (
        y_c.size != 3
        or z.size != 3
        or e_p.size != 3
        or e_o.size != 3
        or rate.size != 3
        or ori.size != n - 16
        or q_c.size != 4
        or y_a.size != 3
        or q_a_in.size != 4
        or v_a.size != 3
        or w_a.size != 3
        or out.size != OUT_SIZE
        or dmp.size != _DMP_SIZE
        or nodes.shape[1] != 12
        or substeps < 1
    ):
        return False
    s0 = np.empty(n)
    s0[0] = x
    for i in range(3):
        s0[1 + i] = y_c[i]
        s0[4 + i] = z[i]
        s0[7 + i] = e_p[i]
        s0[10 + i] = e_o[i]
        s0[13 + i] = rate[i]
    for i in range(n - 16):
        s0[16 + i] = ori[i]
    q_a = np.empty(4)
    if q_a_in[0] * q_c[0] + q_a_in[1] * q_c[1] + q_a_in[2] * q_c[2] + q_a_in[3] * q_c[3] < 0.0:
        for i in range(4):
            q_a[i] = -q_a_in[i]
    else:
        for i in range(4):
            q_a[i] = q_a_in[i]

    k1 = np.empty(n)
    tau_a, dac0, dac1, dac2, dcg0, dcg1, dcg2 = _rhs(
        dmp, nodes, s0, y_a[0], y_a[1], y_a[2], q_a[0], q_a[1], q_a[2], q_a[3],
        k_c, k_c_o, alpha_e, extra, k1,
    )  # fmt: skip
    first = k1.copy()

    # Outputs at s0, from the first-stage derivatives.
    ep0, ep1, ep2 = s0[7], s0[8], s0[9]
    eo0, eo1, eo2 = s0[10], s0[11], s0[12]
    tau_dot = dmp[_TAU] * (
        2.0
        * (
            k_c * (ep0 * first[7] + ep1 * first[8] + ep2 * first[9])
            + k_c_o * (eo0 * first[10] + eo1 * first[11] + eo2 * first[12])
        )
        + extra_rate
    )
    inv = 1.0 / tau_a
    dinv = -tau_dot * inv * inv
    z0, z1, z2 = s0[4], s0[5], s0[6]
    r0, r1, r2 = s0[13], s0[14], s0[15]
    yd0, yd1, yd2 = z0 * inv, z1 * inv, z2 * inv
    ydd0 = first[4] * inv + z0 * dinv
    ydd1 = first[5] * inv + z1 * dinv
    ydd2 = first[6] * inv + z2 * dinv
    rt0, rt1, rt2 = r0 * inv, r1 * inv, r2 * inv
    rd0 = first[13] * inv + r0 * dinv
    rd1 = first[14] * inv + r1 * dinv
    rd2 = first[15] * inv + r2 * dinv
    if ll:  # ω_c = J(ε_c) ε̇_c and its rate (orientation_forms.left_jacobian_rate)
        e0, e1, e2 = s0[16], s0[17], s0[18]
        theta = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        a, b, da, db = _jacobian_terms(theta)
        c10, c11, c12 = _cross(e0, e1, e2, rt0, rt1, rt2)
        c20, c21, c22 = _cross(e0, e1, e2, c10, c11, c12)
        wc0 = rt0 + a * c10 + b * c20
        wc1 = rt1 + a * c11 + b * c21
        wc2 = rt2 + a * c12 + b * c22
        d10, d11, d12 = _cross(e0, e1, e2, rd0, rd1, rd2)
        d20, d21, d22 = _cross(e0, e1, e2, d10, d11, d12)
        c30, c31, c32 = _cross(rt0, rt1, rt2, c10, c11, c12)
        proj = e0 * rt0 + e1 * rt1 + e2 * rt2
        ka = da * proj
        kb = db * proj
        wd0 = rd0 + a * d10 + b * d20 + ka * c10 + kb * c20 + b * c30
        wd1 = rd1 + a * d11 + b * d21 + ka * c11 + kb * c21 + b * c31
        wd2 = rd2 + a * d12 + b * d22 + ka * c12 + kb * c22 + b * c32
    else:
        wc0, wc1, wc2 = rt0, rt1, rt2
        wd0, wd1, wd2 = rd0, rd1, rd2
    acc = np.empty(3)
    wacc = np.empty(3)
    acc[0] = k_p * (s0[1] - y_a[0]) + k_v * (yd0 - v_a[0]) + ydd0
    acc[1] = k_p * (s0[2] - y_a[1]) + k_v * (yd1 - v_a[1]) + ydd1
    acc[2] = k_p * (s0[3] - y_a[2]) + k_v * (yd2 - v_a[2]) + ydd2
    wacc[0] = -k_p_o * dac0 - k_v_o * (w_a[0] - wc0) + wd0
    wacc[1] = -k_p_o * dac1 - k_v_o * (w_a[1] - wc1) + wd1
    wacc[2] = -k_p_o * dac2 - k_v_o * (w_a[2] - wc2) + wd2
    values = (
        acc[0], acc[1], acc[2], wacc[0], wacc[1], wacc[2], yd0, yd1, yd2, wc0, wc1, wc2,
        ydd0, ydd1, ydd2, wd0, wd1, wd2, dac0, dac1, dac2, dcg0, dcg1, dcg2,
    )  # fmt: skip
    for i in range(24):
        out[i] = values[i]

    # Advance the state (the robot predicted by the double integrator unless ``hold``).
    s = s0.copy()
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    h = dt / substeps
    hh = 0.5 * h
    h6 = h / 6.0
    for i in range(substeps):
        t0 = i * h
        if i:
            p0, p1, p2, o0, o1, o2, o3 = _robot_at(hold, t0, y_a, q_a, v_a, w_a, acc, wacc)
            _rhs(dmp, nodes, s, p0, p1, p2, o0, o1, o2, o3, k_c, k_c_o, alpha_e, extra, k1)
        p0, p1, p2, o0, o1, o2, o3 = _robot_at(hold, t0 + hh, y_a, q_a, v_a, w_a, acc, wacc)
        for j in range(n):
            tmp[j] = s[j] + hh * k1[j]
        _rhs(dmp, nodes, tmp, p0, p1, p2, o0, o1, o2, o3, k_c, k_c_o, alpha_e, extra, k2)
        if rk4:
            for j in range(n):
                tmp[j] = s[j] + hh * k2[j]
            _rhs(dmp, nodes, tmp, p0, p1, p2, o0, o1, o2, o3, k_c, k_c_o, alpha_e, extra, k3)
            p0, p1, p2, o0, o1, o2, o3 = _robot_at(hold, t0 + h, y_a, q_a, v_a, w_a, acc, wacc)
            for j in range(n):
                tmp[j] = s[j] + h * k3[j]
            _rhs(dmp, nodes, tmp, p0, p1, p2, o0, o1, o2, o3, k_c, k_c_o, alpha_e, extra, k4)
            for j in range(n):
                s[j] = s[j] + h6 * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j])
        else:
            for j in range(n):
                s[j] = s[j] + h * k2[j]
        if not ll:  # paper form: q_c integrated as a 4-vector, back onto S³
            qw, qx, qy, qz = s[16], s[17], s[18], s[19]
            m = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            s[16], s[17], s[18], s[19] = qw * m, qx * m, qy * m, qz * m

    # The LoopState arrays (kernel.loop_state_values): y_c, z, q_c, ω_z, e_p, e_o, ε_c, η.
    o = STATE_AT
    for i in range(6):
        out[o + i] = s[1 + i]  # y_c, z
    r0, r1, r2 = s[13], s[14], s[15]
    if ll:
        e0, e1, e2 = s[16], s[17], s[18]
        qw, qx, qy, qz = _exp_times(e0, e1, e2, dmp[_QG], dmp[_QG + 1], dmp[_QG + 2], dmp[_QG + 3])
        w0, w1, w2 = _left_jacobian(e0, e1, e2, r0, r1, r2)
    else:
        qw, qx, qy, qz = s[16], s[17], s[18], s[19]
        w0, w1, w2 = r0, r1, r2
        e0, e1, e2 = _log_of_product(
            qw, qx, qy, qz, dmp[_QG], dmp[_QG + 1], dmp[_QG + 2], dmp[_QG + 3]
        )
    out[o + 6], out[o + 7], out[o + 8], out[o + 9] = qw, qx, qy, qz
    out[o + 10], out[o + 11], out[o + 12] = w0, w1, w2
    for i in range(6):
        out[o + 13 + i] = s[7 + i]  # e_p, e_o
    out[o + 19], out[o + 20], out[o + 21] = e0, e1, e2
    out[o + 22], out[o + 23], out[o + 24] = r0, r1, r2
    out[X_AT] = s[0]
    out[TAU_AT] = tau_a
    out[NORM_CG_AT] = math.sqrt(dcg0 * dcg0 + dcg1 * dcg1 + dcg2 * dcg2)
    return True


#: :func:`egm_dmp.dmp.kernel.tick`, compiled.
TICK = Kernel(
    _tick,
    "b1(ro1, ro2, f8, ro1, ro1, ro1, ro1, ro1, ro1, ro1, ro1, ro1, ro1, ro1,"
    " f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, i8, b1, b1, w1)",
    helpers=(
        _table,
        _log_of_product,
        _exp_times,
        _jacobian_terms,
        _cross,
        _left_jacobian,
        _rhs,
        _robot_at,
    ),
)

#: Every kernel of this layer.
KERNELS: tuple[Kernel, ...] = (TICK,)


def warm_up() -> None:
    """Compile or load from the cache every kernel of ``egm_dmp.dmp`` (idempotent)."""
    for kernel in KERNELS:
        kernel.compile()
        kernel.prime()
