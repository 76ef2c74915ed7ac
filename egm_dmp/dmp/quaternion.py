"""Unit quaternions, w first, and the paper's difference map on H minus -1.

Quaternions are NumPy arrays ``q = (w, x, y, z)`` (scalar first, Hamilton
product). Angular velocities are world-frame (spatial) vectors, so the
kinematics is ``q̇ = ½ ω ⊗ q`` (left multiplication). The paper leaves this
open; the consistent choice used throughout is to take every difference on the
left as well, ``d(q_a ⊗ q̄_b)``, which also matches the world-aligned Jacobian rows
of the kinematics. Mixing left and right conventions gives a controller that
works near the identity but turns the error direction for large errors.

The difference map of the paper (Eq. ``quat_diff``) is

    d(q) = 2 · Im log(q) = 2 · atan2(‖u‖, w) · u / ‖u‖ ,   q = (w, u),

an angle-axis vector with norm in [0, 2π). It is *not* sign invariant:
``d(-q) != d(q)``, which is what lets a movement rotate by more than π. It is
a homeomorphism from H∖{-1} onto the open ball of radius 2π; its inverse is
:func:`exp_difference` (divide by 2, then the exponential map).

Behaviour near -1 (the removed point). Close to ``q = -1`` the direction
``u/‖u‖`` is ill conditioned: a tiny change of ``q`` turns ``d(q)`` by a large
angle, while its norm stays close to 2π. We keep the exact formula as long as
``‖u‖ > NEAR_MINUS_ONE`` (1e-9), where it is still accurate to about 1e-7 rad
of direction per 1e-16 of input. Inside that ball, and at -1 itself, the
direction is undefined, and :func:`log_difference` returns
``(2π − ‖u‖·2) · axis`` along the caller's ``fallback_axis`` (default x).
The value is finite, bounded by 2π, never NaN, and a spring ``−k d`` along any
axis rotates the state *away* from -1, towards +1. The control layer
additionally flags ``‖d‖ > 2π − margin`` (see :mod:`egm_dmp.dmp.coupling`).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "IDENTITY",
    "NEAR_MINUS_ONE",
    "as_quaternion",
    "conjugate",
    "difference",
    "exp_difference",
    "exp_pure",
    "from_axis_angle",
    "from_matrix",
    "integrate_angular_velocity",
    "log_difference",
    "log_pure",
    "make_continuous",
    "multiply",
    "normalize",
    "so3_angle",
    "to_matrix",
]

FloatArray = NDArray[np.float64]

IDENTITY: FloatArray = np.array([1.0, 0.0, 0.0, 0.0])
IDENTITY.setflags(write=False)

#: Below this norm of the vector part (and with w < 0) the difference map
#: treats the quaternion as the removed point -1.
NEAR_MINUS_ONE = 1e-9

_X_AXIS = np.array([1.0, 0.0, 0.0])


def as_quaternion(q: ArrayLike, *, tol: float = 1e-6) -> FloatArray:
    """Validate and normalise a quaternion.

    Args:
        q: Four numbers ``(w, x, y, z)``.
        tol: Accepted deviation of the norm from 1 before normalising.

    Returns:
        A new unit quaternion, shape (4,).

    Raises:
        ValueError: if ``q`` does not have 4 finite entries or its norm is
            further than ``tol`` from 1.
    """
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape != (4,):
        raise ValueError(f"quaternion must have shape (4,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"quaternion has non-finite entries: {arr}")
    norm = float(np.linalg.norm(arr))
    if abs(norm - 1.0) > tol:
        raise ValueError(f"quaternion norm {norm:.9g} is not 1 (tolerance {tol})")
    return arr / norm


def normalize(q: ArrayLike) -> FloatArray:
    """Return ``q / ‖q‖``. Raises ValueError for a zero or non-finite input."""
    arr = np.asarray(q, dtype=np.float64)
    norm = float(np.linalg.norm(arr))
    if not math.isfinite(norm) or norm == 0.0:
        raise ValueError(f"cannot normalise quaternion {arr}")
    return arr / norm


def multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a ⊗ b`` of two quaternions, shape (4,) each."""
    aw, ax, ay, az = float(a[0]), float(a[1]), float(a[2]), float(a[3])
    bw, bx, by, bz = float(b[0]), float(b[1]), float(b[2]), float(b[3])
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def conjugate(q: FloatArray) -> FloatArray:
    """Conjugate ``q̄ = (w, −u)``; the inverse of a unit quaternion."""
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=np.float64)


def exp_pure(r: FloatArray) -> FloatArray:
    """Exponential of the pure quaternion ``(0, r)``: ``(cos‖r‖, sin‖r‖ r/‖r‖)``.

    Args:
        r: Vector part, shape (3,) [rad, half-angle convention].
    """
    rx, ry, rz = float(r[0]), float(r[1]), float(r[2])
    n = math.sqrt(rx * rx + ry * ry + rz * rz)
    if n < 1e-12:
        # Second-order Taylor expansion; exact to double precision here.
        return normalize(np.array([1.0 - 0.5 * n * n, rx, ry, rz]))
    s = math.sin(n) / n
    return np.array([math.cos(n), s * rx, s * ry, s * rz])


def log_pure(q: FloatArray, fallback_axis: FloatArray | None = None) -> FloatArray:
    """Vector part of ``log(q)`` for a unit quaternion: ``atan2(‖u‖, w) u/‖u‖``.

    The angle ``atan2(‖u‖, w)`` lies in [0, π], so the result has norm in
    [0, π]. Near -1 it follows the rule of the module docstring.

    Args:
        q: Unit quaternion, shape (4,).
        fallback_axis: Unit axis used where the direction is undefined
            (at and very near -1). Defaults to x.

    Returns:
        Shape (3,) [rad, half-angle].
    """
    w = float(q[0])
    ux, uy, uz = float(q[1]), float(q[2]), float(q[3])
    n = math.sqrt(ux * ux + uy * uy + uz * uz)
    if n < NEAR_MINUS_ONE and w < 0.0:
        axis = _X_AXIS if fallback_axis is None else fallback_axis
        return (math.pi - n) * np.asarray(axis, dtype=np.float64)
    if n == 0.0:
        return np.zeros(3)
    angle = math.atan2(n, w)
    k = angle / n
    return np.array([k * ux, k * uy, k * uz])


def log_difference(q: FloatArray, fallback_axis: FloatArray | None = None) -> FloatArray:
    """The paper's difference map ``d(q) = 2 Im log(q)``, norm in [0, 2π).

    Args:
        q: Unit quaternion, shape (4,), typically ``q1 ⊗ q̄2``.
        fallback_axis: Axis used at and very near the removed point -1.

    Returns:
        Angle-axis vector, shape (3,) [rad].
    """
    return 2.0 * log_pure(q, fallback_axis)


def exp_difference(d: FloatArray) -> FloatArray:
    """Inverse of :func:`log_difference`: ``exp(d/2)``.

    Args:
        d: Angle-axis vector, shape (3,) [rad]. Any norm is accepted; norms
            of 2π and above wrap around the sphere S³.
    """
    return exp_pure(0.5 * np.asarray(d, dtype=np.float64))


def difference(
    q1: FloatArray, q2: FloatArray, fallback_axis: FloatArray | None = None
) -> FloatArray:
    """``d(q1 ⊗ q̄2)``: the rotation [rad] that takes ``q2`` to ``q1`` (world frame)."""
    return log_difference(multiply(q1, conjugate(q2)), fallback_axis)


def integrate_angular_velocity(q: FloatArray, omega: FloatArray, dt: float) -> FloatArray:
    """Integrate ``q̇ = ½ ω ⊗ q`` over ``dt`` with constant world-frame ``ω``.

    Computes ``exp(dt/2 · ω) ⊗ q`` and renormalises. The sign of ``q`` is
    never re-canonicalised, so sampled paths stay continuous on S³.

    Args:
        q: Unit quaternion, shape (4,).
        omega: Angular velocity in the world frame, shape (3,) [rad/s].
        dt: Time step [s].
    """
    out = multiply(exp_pure(0.5 * dt * np.asarray(omega, dtype=np.float64)), q)
    return out / math.sqrt(float(out @ out))


def make_continuous(quaternions: ArrayLike) -> FloatArray:
    """Flip signs so that consecutive samples have a non-negative dot product.

    Args:
        quaternions: Sequence of unit quaternions, shape (n, 4).

    Returns:
        A new array, shape (n, 4), with the first sample's sign kept.
    """
    qs = np.array(quaternions, dtype=np.float64, copy=True)
    if qs.ndim != 2 or qs.shape[1] != 4:
        raise ValueError(f"expected shape (n, 4), got {qs.shape}")
    for k in range(1, len(qs)):
        if float(qs[k] @ qs[k - 1]) < 0.0:
            qs[k] = -qs[k]
    return qs


def from_axis_angle(axis: ArrayLike, angle: float) -> FloatArray:
    """Quaternion of a rotation by ``angle`` [rad] about ``axis`` (normalised)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    return np.concatenate(([math.cos(0.5 * angle)], math.sin(0.5 * angle) * a))


def to_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrix of a unit quaternion, shape (3, 3)."""
    w, x, y, z = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def from_matrix(rotation: ArrayLike) -> FloatArray:
    """Unit quaternion of a rotation matrix, with ``w >= 0`` (Shepperd's method).

    The sign is arbitrary by nature: align it with the previous sample (see
    :func:`make_continuous`) when building a continuous path.
    """
    m = np.asarray(rotation, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f"rotation matrix must be 3x3, got {m.shape}")
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out = normalize(np.array(q))
    return out if out[0] >= 0.0 else -out


def so3_angle(q1: FloatArray, q2: FloatArray) -> float:
    """Rotation angle [rad] in [0, π] between two orientations, sign invariant."""
    c = abs(float(np.dot(q1, q2)))
    return 2.0 * math.acos(min(1.0, c))
