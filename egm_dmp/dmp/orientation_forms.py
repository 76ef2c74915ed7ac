"""Orientation helpers for the two DMP forms: batch difference maps and the log/exp Jacobian.

Two orientation forms are supported (see :mod:`egm_dmp.dmp.primitive`):

* ``"paper"``: the spring of the paper acts on q_c directly,
  ``τ_a ω̇_z = α_z(−β_z d_cg − ω_z) + f_o``, ``τ_a ω_c = ω_z``.
* ``"log_linear"``: a Euclidean DMP on ε_c = d(q_c ⊗ q̄_g) (Koutras & Doulgeri
  2019 style), so the spring is linear in the difference space, and
  ``q_c = exp(ε_c/2) ⊗ q_g``.

For the second form the world-frame angular velocity is ``ω_c = J(ε_c) ε̇_c``
where J is the *left* Jacobian of the exponential map with rotation vector ε
(q̇ = ½ ω ⊗ q, left multiplication, as everywhere in :mod:`egm_dmp.dmp`):

    J(ε) = I + a(θ) [ε]× + b(θ) [ε]×²,   θ = ‖ε‖,
    a(θ) = (1 − cos θ)/θ²,   b(θ) = (θ − sin θ)/θ³.

It is valid for every θ (the map ε ↦ exp(ε/2) covers S³ for θ < 2π) and
singular only at θ = 2π, the removed point −1. Its time derivative applied to
ε̇ is, because [ε̇]× ε̇ = 0,

    J̇ ε̇ = a′/θ (ε·ε̇) (ε × ε̇) + b′/θ (ε·ε̇) ε × (ε × ε̇) + b ε̇ × (ε × ε̇),

with a′/θ = (θ sin θ − 2(1 − cos θ))/θ⁴ and b′/θ = ((1 − cos θ)θ − 3(θ − sin θ))/θ⁵,
replaced by their Taylor series below θ = 1e-2.

The batch functions work on (n, 4) arrays for learning; the scalar ones work on
Python floats because the control step calls them on 3-vectors, where NumPy's
per-call overhead dominates.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp.quaternion import NEAR_MINUS_ONE

FloatArray = NDArray[np.float64]

Vec3 = tuple[float, float, float]

__all__ = [
    "batch_continuous",
    "batch_log_difference",
    "batch_multiply_conjugate",
    "jacobian_terms",
    "left_jacobian",
    "left_jacobian_rate",
]

_SMALL_ANGLE = 1e-2


def batch_multiply_conjugate(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise ``a_k ⊗ b̄_k`` for quaternion arrays of shape (n, 4)."""
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bx, by, bz = b[:, 0], -b[:, 1], -b[:, 2], -b[:, 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def batch_log_difference(q: FloatArray) -> FloatArray:
    """Row-wise difference map ``d(q_k) = 2 atan2(‖u‖, w) u/‖u‖``, (n, 4) -> (n, 3) [rad].

    Same convention as :func:`egm_dmp.dmp.quaternion.log_difference`; rows within
    NEAR_MINUS_ONE of the removed point −1 get the x axis, as there.
    """
    u = q[:, 1:]
    n = np.sqrt(np.sum(u * u, axis=1))
    angle = 2.0 * np.arctan2(n, q[:, 0])
    safe = n > 0.0
    k = np.where(safe, angle / np.where(safe, n, 1.0), 0.0)
    out: FloatArray = k[:, None] * u
    near_minus_one = (n < NEAR_MINUS_ONE) & (q[:, 0] < 0.0)
    if np.any(near_minus_one):
        out[near_minus_one] = 0.0
        out[near_minus_one, 0] = 2.0 * (math.pi - n[near_minus_one])
    return out


def batch_continuous(q: FloatArray) -> FloatArray:
    """Vectorised :func:`egm_dmp.dmp.quaternion.make_continuous` (same rule, same result).

    The sign of sample k is the product of the signs of all consecutive dot
    products up to k, which is what the sequential flip produces.
    """
    dots = np.sum(q[1:] * q[:-1], axis=1)
    signs = np.concatenate(([1.0], np.cumprod(np.where(dots < 0.0, -1.0, 1.0))))
    out: FloatArray = q * signs[:, None]
    return out


def jacobian_terms(theta: float) -> tuple[float, float, float, float]:
    """Coefficients ``(a, b, a′/θ, b′/θ)`` of J(ε) and its derivative at θ = ‖ε‖."""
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


def _cross(u: Vec3, v: Vec3) -> Vec3:
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def left_jacobian(eps: Vec3, eps_dot: Vec3) -> Vec3:
    """``ω = J(ε) ε̇``: world-frame angular velocity of exp(ε/2)⊗q_g [rad/s]."""
    theta = math.sqrt(eps[0] * eps[0] + eps[1] * eps[1] + eps[2] * eps[2])
    a, b, _, _ = jacobian_terms(theta)
    c1 = _cross(eps, eps_dot)
    c2 = _cross(eps, c1)
    return (
        eps_dot[0] + a * c1[0] + b * c2[0],
        eps_dot[1] + a * c1[1] + b * c2[1],
        eps_dot[2] + a * c1[2] + b * c2[2],
    )


def left_jacobian_rate(eps: Vec3, eps_dot: Vec3, eps_ddot: Vec3) -> tuple[Vec3, Vec3]:
    """``(ω, ω̇)`` with ω = J ε̇ and ω̇ = J ε̈ + J̇ ε̇ (module docstring) [rad/s, rad/s²]."""
    theta = math.sqrt(eps[0] * eps[0] + eps[1] * eps[1] + eps[2] * eps[2])
    a, b, da, db = jacobian_terms(theta)
    c1 = _cross(eps, eps_dot)
    c2 = _cross(eps, c1)
    omega = (
        eps_dot[0] + a * c1[0] + b * c2[0],
        eps_dot[1] + a * c1[1] + b * c2[1],
        eps_dot[2] + a * c1[2] + b * c2[2],
    )
    d1 = _cross(eps, eps_ddot)
    d2 = _cross(eps, d1)
    c3 = _cross(eps_dot, c1)
    proj = eps[0] * eps_dot[0] + eps[1] * eps_dot[1] + eps[2] * eps_dot[2]
    ka = da * proj
    kb = db * proj
    omega_dot = (
        eps_ddot[0] + a * d1[0] + b * d2[0] + ka * c1[0] + kb * c2[0] + b * c3[0],
        eps_ddot[1] + a * d1[1] + b * d2[1] + ka * c1[1] + kb * c2[1] + b * c3[1],
        eps_ddot[2] + a * d1[2] + b * d2[2] + ka * c1[2] + kb * c2[2] + b * c3[2],
    )
    return omega, omega_dot
