"""Compiled twins of the robot layer's per-cycle arithmetic (numba; :mod:`egm_dmp.dmp.jit`).

* :data:`IK`: :func:`egm_dmp.robot.ik.ik_step` after the task terms (scaled task, σ_min,
  variable damping, posture, one Cholesky solve, integration and clamps);
* :data:`OBSERVER`: :meth:`egm_dmp.robot.momentum_observer.MomentumObserver.update` after
  the model's ``M``, ``C``, ``g``;
* :data:`STAGES`: :meth:`egm_dmp.robot.wrench.WrenchStages.update`'s arithmetic;
* :data:`CONTACT`: the rest of :meth:`egm_dmp.robot.wrench.ContactEstimator.update`: the
  joint dead zone, ``F̂ = (J Jᵀ + λ² I)⁻¹ J τ̂_ext``, the fit residual, then the stages.

Each states the reference's operations in the reference's order, with exceptions that
change only the last bits: matrix products are plain loops (NumPy hands them to BLAS),
σ_min² comes from a Householder tridiagonalisation and the QL iteration, and the solves
from a Cholesky factorisation written here (the reference uses Eigen's for both).
``tests/unit/dmp/test_compiled_kernels.py`` holds each to its reference. Pinocchio still
computes J, J̇q̇, M, C and g; the kernels start from them.

:func:`warm_up` compiles (or loads from the cache) every kernel of the package, this
layer's and :func:`egm_dmp.dmp.compiled.warm_up`'s, and primes them; the daemon calls it
through ``egm_dmp.control.compiled.warm_up`` (which adds the control layer's) before its
first cycle.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import compiled as dmp_compiled
from egm_dmp.dmp.jit import Kernel, compile_all, release_compiler_pages

FloatArray = NDArray[np.float64]

__all__ = [
    "CONTACT",
    "IK",
    "IK_OUT_SIZE",
    "KERNELS",
    "OBSERVER",
    "STAGES",
    "warm_up",
]

#: ``out`` of :data:`IK`: q (7), q̇ (7), q̈ (7), saturated, σ_min, λ.
IK_OUT_SIZE = 24
#: Status codes of :data:`IK`.
IK_OK, IK_NOT_FINITE, IK_BAD_SHAPE = 0, 1, 2
#: QL iterations per eigenvalue after which it stops (one or two suffice).
_MAX_ITERATIONS = 60
_EPS = float(np.finfo(np.float64).eps)


# --- helpers (compiled with the kernels) -------------------------------------------------


def _min_eigenvalue(a: FloatArray) -> float:
    """Smallest eigenvalue of the symmetric matrix ``a`` (overwritten): Householder
    tridiagonalisation, then the implicit QL iteration (eigenvalues only)."""
    n = a.shape[0]
    d = np.empty(n)
    e = np.empty(n)
    for i in range(n - 1, 0, -1):
        lo = i - 1
        h = 0.0
        if lo > 0:
            scale = 0.0
            for k in range(lo + 1):
                scale += abs(a[i, k])
            if scale == 0.0:
                e[i] = a[i, lo]
            else:
                for k in range(lo + 1):
                    a[i, k] /= scale
                    h += a[i, k] * a[i, k]
                f = a[i, lo]
                g = -math.sqrt(h) if f >= 0.0 else math.sqrt(h)
                e[i] = scale * g
                h -= f * g
                a[i, lo] = f - g
                f = 0.0
                for j in range(lo + 1):
                    g = 0.0
                    for k in range(j + 1):
                        g += a[j, k] * a[i, k]
                    for k in range(j + 1, lo + 1):
                        g += a[k, j] * a[i, k]
                    e[j] = g / h
                    f += e[j] * a[i, j]
                hh = f / (h + h)
                for j in range(lo + 1):
                    f = a[i, j]
                    g = e[j] - hh * f
                    e[j] = g
                    for k in range(j + 1):
                        a[j, k] -= f * e[k] + g * a[i, k]
        else:
            e[i] = a[i, lo]
    for i in range(n):
        d[i] = a[i, i]
    for i in range(1, n):
        e[i - 1] = e[i]
    e[n - 1] = 0.0
    for lo in range(n):
        for _ in range(_MAX_ITERATIONS):
            m = lo
            while m < n - 1:
                dd = abs(d[m]) + abs(d[m + 1])
                if abs(e[m]) <= _EPS * dd:
                    break
                m += 1
            if m == lo:
                break
            g = (d[lo + 1] - d[lo]) / (2.0 * e[lo])
            r = math.hypot(g, 1.0)
            g = d[m] - d[lo] + e[lo] / (g + (r if g >= 0.0 else -r))
            s = 1.0
            c = 1.0
            p = 0.0
            i = m - 1
            underflow = False
            while i >= lo:
                f = s * e[i]
                b = c * e[i]
                r = math.hypot(f, g)
                e[i + 1] = r
                if r == 0.0:
                    d[i + 1] -= p
                    e[m] = 0.0
                    underflow = True
                    break
                s = f / r
                c = g / r
                g = d[i + 1] - p
                r = (d[i] - g) * s + 2.0 * c * b
                p = s * r
                d[i + 1] = g + p
                g = c * r - b
                i -= 1
            if underflow:
                continue
            d[lo] -= p
            e[lo] = g
            e[m] = 0.0
    smallest = d[0]
    for i in range(1, n):
        if d[i] < smallest:
            smallest = d[i]
    return float(smallest)


def _cholesky_solve(a: FloatArray, b: FloatArray, x: FloatArray) -> bool:
    """Solve ``a x = b`` for symmetric positive definite ``a`` (overwritten by L);
    False (x untouched) when a pivot is not positive, as Eigen's LLT reports it."""
    n = a.shape[0]
    for k in range(n):
        d = a[k, k]
        for j in range(k):
            d -= a[k, j] * a[k, j]
        if d <= 0.0:
            return False
        lkk = math.sqrt(d)
        a[k, k] = lkk
        for i in range(k + 1, n):
            v = a[i, k]
            for j in range(k):
                v -= a[i, j] * a[k, j]
            a[i, k] = v / lkk
    for i in range(n):  # L y = b
        v = b[i]
        for j in range(i):
            v -= a[i, j] * x[j]
        x[i] = v / a[i, i]
    for i in range(n - 1, -1, -1):  # Lᵀ x = y
        v = x[i]
        for j in range(i + 1, n):
            v -= a[j, i] * x[j]
        x[i] = v / a[i, i]
    return True


# --- the kernels ----------------------------------------------------------------------


def _ik(
    jac: FloatArray,
    drift: FloatArray,
    xdd_r: FloatArray,
    q: FloatArray,
    qd: FloatArray,
    q_pref: FloatArray,
    joints: FloatArray,
    settings: FloatArray,
    dt: float,
    out: FloatArray,
) -> int:
    """:func:`egm_dmp.robot.ik.ik_step` from J and J̇q̇ on: a status code, results in ``out``.

    ``joints`` (5, 7): the model's mid_range, range_span_sq, velocity_limit, lower, upper;
    ``settings``: the IkConfig's damping_max, singular_threshold, characteristic_length,
    posture_gain, posture_damping, limit_gain, limit_margin, speed_scale
    (:func:`ik_constants`).
    """
    if (
        jac.shape[0] != 6 or jac.shape[1] != 7 or drift.size != 6 or xdd_r.size != 6
        or q.size != 7 or qd.size != 7 or q_pref.size != 7 or out.size != IK_OUT_SIZE
        or joints.shape[0] != 5 or joints.shape[1] != 7 or settings.size != 8
    ):  # fmt: skip
        return IK_BAD_SHAPE
    mid, span_sq, velocity_limit, lower, upper = (
        joints[0], joints[1], joints[2], joints[3], joints[4]
    )  # fmt: skip
    damping_max, singular_threshold, length = settings[0], settings[1], settings[2]
    kp, kd, limit_gain = settings[3], settings[4], settings[5]
    margin, speed_scale = settings[6], settings[7]
    js = np.empty((6, 7))
    err = np.empty(6)
    for i in range(6):
        f = length if i >= 3 else 1.0
        for k in range(7):
            js[i, k] = jac[i, k] * f if i >= 3 else jac[i, k]
        err[i] = (xdd_r[i] - drift[i]) * f if i >= 3 else xdd_r[i] - drift[i]
    gram = np.empty((6, 6))
    for i in range(6):
        for j in range(i, 6):
            v = 0.0
            for k in range(7):
                v += js[i, k] * js[j, k]
            gram[i, j] = v
            gram[j, i] = v
    work = gram.copy()
    smallest = _min_eigenvalue(work)
    sigma2_min = smallest if smallest > 0.0 else 0.0
    if smallest != smallest:  # NaN in, NaN out (as the reference's max(nan, 0.0))
        sigma2_min = smallest
    eps2 = singular_threshold**2
    lam2 = damping_max**2 * (1.0 - sigma2_min / eps2) if sigma2_min < eps2 else 0.0

    kh = limit_gain / 7.0
    qdd0 = np.empty(7)
    for i in range(7):
        pos = q[i]
        qdd0[i] = kp * (q_pref[i] - pos) - kd * qd[i] - kh * (pos - mid[i]) / span_sq[i]
    rhs = np.empty(6)
    for i in range(6):
        v = 0.0
        for k in range(7):
            v += js[i, k] * qdd0[k]
        rhs[i] = err[i] - v
    if lam2 > 0.0:
        for i in range(6):
            gram[i, i] += lam2
    y = np.empty(6)
    if not _cholesky_solve(gram, rhs, y):
        return IK_NOT_FINITE
    total = 0.0
    for k in range(7):
        v = 0.0
        for i in range(6):
            v += js[i, k] * y[i]
        out[14 + k] = qdd0[k] + v
        total += out[14 + k]
    if total - total != 0.0:
        return IK_NOT_FINITE

    # Integration and clamps, as the reference's per-joint float code.
    ratio = 0.0
    for i in range(7):
        vel = qd[i] + out[14 + i] * dt
        out[7 + i] = vel
        r = abs(vel) / (speed_scale * velocity_limit[i])
        if i == 0 or r > ratio:
            ratio = r
    saturated = ratio > 1.0
    if saturated:
        for i in range(7):
            out[7 + i] = out[7 + i] / ratio
    for i in range(7):
        new = q[i] + out[7 + i] * dt
        old = q[i]
        lo = lower[i] + margin
        hi = upper[i] - margin
        if new < lo and new < old:
            new = lo if lo < old else old
            out[7 + i] = 0.0
            saturated = True
        elif new > hi and new > old:
            new = hi if hi > old else old
            out[7 + i] = 0.0
            saturated = True
        out[i] = new
    out[21] = 1.0 if saturated else 0.0
    out[22] = math.sqrt(sigma2_min)
    out[23] = math.sqrt(lam2)
    return IK_OK


def _observer(
    mass: FloatArray,
    coriolis: FloatArray,
    gravity: FloatArray,
    qd: FloatArray,
    tau: FloatArray,
    dt: float,
    gains: FloatArray,
    momentum_prev: FloatArray,
    residual: FloatArray,
) -> bool:
    """One :meth:`MomentumObserver.update` after the model terms (state in place);
    False (nothing changed) for a wrong shape."""
    if (
        mass.shape[0] != 7 or mass.shape[1] != 7 or coriolis.shape[0] != 7
        or coriolis.shape[1] != 7 or gravity.size != 7 or qd.size != 7 or tau.size != 7
        or gains.size != 7 or momentum_prev.size != 7 or residual.size != 7
    ):  # fmt: skip
        return False
    for i in range(7):
        p = 0.0
        c = 0.0
        for j in range(7):
            p += mass[i, j] * qd[j]
            c += coriolis[j, i] * qd[j]
        beta = gravity[i] - c
        gain = gains[i] * dt
        if gain > 1.0:
            gain = 1.0
        step = (p - momentum_prev[i]) / dt
        step -= tau[i]
        step += beta
        step -= residual[i]
        step *= gain
        residual[i] += step
        momentum_prev[i] = p
    return True


def _wrench_solve(
    jac: FloatArray,
    residual: FloatArray,
    deadzone: FloatArray,
    use_deadzone: bool,
    damping_sq: float,
    tau_ext: FloatArray,
    wrench: FloatArray,
) -> float:
    """Joint dead zone into ``tau_ext``, F̂ into ``wrench``; the fit residual, or −1.0 if
    J Jᵀ + λ² I is not positive definite (``wrench`` then undefined)."""
    for i in range(7):
        r = residual[i]
        if use_deadzone:
            v = abs(r) - deadzone[i]
            if v < 0.0:
                v = 0.0
            sign = 1.0 if r > 0.0 else (-1.0 if r < 0.0 else (0.0 if r == 0.0 else r))
            tau_ext[i] = v * sign
        else:
            tau_ext[i] = r
    gram = np.empty((6, 6))
    rhs = np.empty(6)
    for i in range(6):
        for j in range(i, 6):
            v = 0.0
            for k in range(7):
                v += jac[i, k] * jac[j, k]
            gram[i, j] = v
            gram[j, i] = v
        gram[i, i] += damping_sq
        v = 0.0
        for k in range(7):
            v += jac[i, k] * tau_ext[k]
        rhs[i] = v
    if not _cholesky_solve(gram, rhs, wrench):
        return -1.0
    sq = 0.0
    for k in range(7):
        v = 0.0
        for i in range(6):
            v += jac[i, k] * wrench[i]
        m = tau_ext[k] - v
        sq += m * m
    return math.sqrt(sq)


def _stages(
    wrench: FloatArray,
    dt: float,
    cfg: FloatArray,
    lowpass: FloatArray,
    above: int,
    below: int,
    in_contact: bool,
    tau_external: FloatArray,
    out: FloatArray,
) -> tuple[int, int, bool, bool]:
    """:meth:`WrenchStages.update`'s arithmetic: filtered wrench, disturbance and τ̂_ext into
    ``out`` (6 + 6 + 7); returns (above, below, in_contact, saturated), or the counters
    unchanged and nothing written for arrays of the wrong size."""
    if (
        wrench.size != 6 or cfg.size != 14 or lowpass.size != 6 or tau_external.size != 7
        or out.size != 19
    ):  # fmt: skip
        return above, below, in_contact, False
    cutoff = cfg[0]
    if cutoff > 0.0:
        alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * dt)
        for i in range(6):
            lowpass[i] += alpha * (wrench[i] - lowpass[i])
    else:
        for i in range(6):
            lowpass[i] = wrench[i]
    fx, fy, fz, mx, my, mz = lowpass[0], lowpass[1], lowpass[2], lowpass[3], lowpass[4], lowpass[5]
    force_norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    moment_norm = math.sqrt(mx * mx + my * my + mz * mz)
    force_dz, moment_dz, ratio = cfg[1], cfg[2], cfg[3]
    hit = force_norm > force_dz or moment_norm > moment_dz
    low = force_norm <= ratio * force_dz and moment_norm <= ratio * moment_dz
    above = above + 1 if hit else 0
    below = below + 1 if low else 0
    if not in_contact and above >= cfg[4]:
        in_contact = True
    elif in_contact and below >= cfg[5]:
        in_contact = False
    f_scale = 0.0 if force_norm <= force_dz else (force_norm - force_dz) / force_norm
    m_scale = 0.0 if moment_norm <= moment_dz else (moment_norm - moment_dz) / moment_norm
    out[0], out[1], out[2] = fx * f_scale, fy * f_scale, fz * f_scale
    out[3], out[4], out[5] = mx * m_scale, my * m_scale, mz * m_scale
    for i in range(6):
        out[6 + i] = out[i] * cfg[8 + i]
    saturated = False
    for start, limit in ((6, cfg[6]), (9, cfg[7])):
        x, y, z = out[start], out[start + 1], out[start + 2]
        norm = math.sqrt(x * x + y * y + z * z)
        if norm > limit:
            scale = limit / norm
            out[start], out[start + 1], out[start + 2] = x * scale, y * scale, z * scale
            saturated = True
    for i in range(7):
        out[12 + i] = tau_external[i]
    return above, below, in_contact, saturated


def _contact(
    jac: FloatArray, residual: FloatArray, deadzone: FloatArray, use_deadzone: bool,
    damping_sq: float, tau_ext: FloatArray, wrench: FloatArray, dt: float, cfg: FloatArray,
    lowpass: FloatArray, above: int, below: int, in_contact: bool, out: FloatArray,
) -> tuple[float, int, int, bool, bool]:  # fmt: skip
    """:func:`_wrench_solve`, then :func:`_stages` on its wrench: (fit residual, above,
    below, in_contact, saturated). A fit of −1.0: not positive definite, −2.0: a wrong
    shape; the stages are then untouched."""
    if (
        jac.shape[0] != 6 or jac.shape[1] != 7 or residual.size != 7 or deadzone.size != 7
        or tau_ext.size != 7 or wrench.size != 6 or lowpass.size != 6 or out.size != 19
        or cfg.size != 14
    ):  # fmt: skip
        return -2.0, above, below, in_contact, False
    fit = _wrench_solve(jac, residual, deadzone, use_deadzone, damping_sq, tau_ext, wrench)
    if fit < 0.0:
        return fit, above, below, in_contact, False
    above, below, in_contact, saturated = _stages(
        wrench, dt, cfg, lowpass, above, below, in_contact, tau_ext, out
    )
    return fit, above, below, in_contact, saturated


IK = Kernel(
    _ik,
    "i8(ro2, ro1, ro1, ro1, ro1, ro1, ro2, ro1, f8, w1)",
    helpers=(_min_eigenvalue, _cholesky_solve),
)

OBSERVER = Kernel(_observer, "b1(ro2, ro2, ro1, ro1, ro1, f8, ro1, w1, w1)")
STAGES = Kernel(_stages, "(ro1, f8, ro1, w1, i8, i8, b1, ro1, w1)")
CONTACT = Kernel(
    _contact,
    "(ro2, ro1, ro1, b1, f8, w1, w1, f8, ro1, w1, i8, i8, b1, w1)",
    helpers=(_cholesky_solve, _wrench_solve, _stages),
)

#: Every kernel of this layer.
KERNELS: tuple[Kernel, ...] = (IK, OBSERVER, STAGES, CONTACT)


def warm_up(*, release: bool = True) -> None:
    """Compile or load from the cache every kernel of ``egm_dmp`` (this layer's and
    ``egm_dmp.dmp``'s) before the first cycle (idempotent).

    Args:
        release: Then let Linux reclaim the compiler's resident pages
            (:func:`egm_dmp.dmp.jit.release_compiler_pages`); every kernel is loaded by then.
    """
    dmp_compiled.warm_up()
    for kernel in KERNELS:
        kernel.compile()
        kernel.prime()
    compile_all()  # any other layer's kernels already imported
    if release:
        release_compiler_pages()
