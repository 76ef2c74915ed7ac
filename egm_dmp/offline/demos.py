"""Synthetic demonstrations: one reaching movement with a large rotation, for every figure.

One generator serves the bundled paper setups (:mod:`egm_dmp.offline.setups`), the
benchmark (:mod:`egm_dmp.tools.bench`) and the tests, so that every number we quote
comes from the same movement. The recipe, with progress ``s(t)`` a
minimum-jerk profile over the duration ``T``:

    position     p(s) = origin + (0.3 s, 0.1 sin(π s), 0.05 s²)            [m]
    orientation  q(s) = q_z(θ_tot s) ⊗ q_x(0.3 sin(π s)) ⊗ q_base          (w, x, y, z)

By default 1000 samples span T = 4 s, endpoints included. The y excursion and the
wobble about x return to zero at the goal, so they test the forcing term of an axis
with no net displacement; θ_tot sets how far the rotation gets towards a full turn.
With ``origin = 0`` and ``q_base = 1`` the path starts at the origin with the
identity orientation. Otherwise the world-frame rotation ``q_z ⊗ q_x`` is applied to
the tool's base orientation, so a gripper pointing down stays a gripper pointing down.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from egm_dmp.dmp import quaternion as quat

FloatArray = NDArray[np.float64]

__all__ = ["demo_orientation", "demo_position", "min_jerk", "resample_pose", "synthetic_demo"]


def min_jerk(t: ArrayLike, duration: float) -> FloatArray:
    """Minimum-jerk progress ``s = 10u³ − 15u⁴ + 6u⁵`` with ``u = t/duration``.

    Args:
        t: Times [s], any shape.
        duration: Movement duration T [s]; ``u`` is clipped to [0, 1].

    Returns:
        Progress in [0, 1], same shape as ``t``.
    """
    u = np.clip(np.asarray(t, dtype=np.float64) / duration, 0.0, 1.0)
    return np.asarray(u**3 * (10.0 - 15.0 * u + 6.0 * u**2), dtype=np.float64)


def demo_position(s: ArrayLike, origin: ArrayLike = (0.0, 0.0, 0.0)) -> FloatArray:
    """Position ``origin + (0.3 s, 0.1 sin(π s), 0.05 s²)`` [m], shape (n, 3)."""
    s_arr = np.asarray(s, dtype=np.float64)
    path = np.stack([0.3 * s_arr, 0.1 * np.sin(np.pi * s_arr), 0.05 * s_arr**2], axis=1)
    return np.asarray(path + np.asarray(origin, dtype=np.float64), dtype=np.float64)


def demo_orientation(
    s: ArrayLike, total_rotation: float, base_orientation: ArrayLike = quat.IDENTITY
) -> FloatArray:
    """Orientation ``q_z(θ s) ⊗ q_x(0.3 sin(π s)) ⊗ q_base``, sign-continuous.

    Args:
        s: Progress values in [0, 1], shape (n,).
        total_rotation: θ_tot [rad], rotation about world z from start to goal.
        base_orientation: Tool orientation at ``s = 0`` before the wobble, (4,).

    Returns:
        Unit quaternions, shape (n, 4); the first one has the sign of
        ``base_orientation``.
    """
    base = quat.as_quaternion(base_orientation)
    s_arr = np.asarray(s, dtype=np.float64)
    out = np.empty((len(s_arr), 4))
    z_axis = np.array([0.0, 0.0, 1.0])
    x_axis = np.array([1.0, 0.0, 0.0])
    for k, sk in enumerate(s_arr):
        qz = quat.from_axis_angle(z_axis, total_rotation * float(sk))
        qx = quat.from_axis_angle(x_axis, 0.3 * math.sin(math.pi * float(sk)))
        out[k] = quat.multiply(quat.multiply(qz, qx), base)
    return quat.make_continuous(out)


def synthetic_demo(
    total_rotation: float,
    n: int = 1000,
    duration: float = 4.0,
    flip_signs: bool = False,
    nonuniform: bool = False,
    seed: int = 0,
    *,
    origin: ArrayLike = (0.0, 0.0, 0.0),
    base_orientation: ArrayLike = quat.IDENTITY,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The synthetic demonstration (see the module docstring).

    Args:
        total_rotation: Rotation about world z from start to goal, θ_tot [rad].
        n: Number of samples (at least 2).
        duration: Demo duration T [s]; samples span [0, T], endpoints included.
        flip_signs: If true, every quaternion with ``w < 0`` is negated, as a
            robot reporting ``w >= 0`` would do (this inserts hemisphere jumps).
        nonuniform: If true, the inner sample times are jittered by up to ±40 %
            of the nominal spacing (seeded); they stay strictly increasing.
        seed: Seed of the jitter.
        origin: Start position [m], shape (3,); zero by default.
        base_orientation: Start orientation (w, x, y, z); identity by default.

    Returns:
        ``(t, positions, quaternions)``: shapes (n,) [s], (n, 3) [m], (n, 4) wxyz.

    Raises:
        ValueError: for ``n < 2`` or a non-positive duration.
    """
    if n < 2:
        raise ValueError(f"n must be at least 2, got {n}")
    if not duration > 0.0:
        raise ValueError(f"duration must be positive, got {duration}")
    t = np.linspace(0.0, duration, n)
    if nonuniform:
        rng = np.random.default_rng(seed)
        h = duration / (n - 1)
        t[1:-1] += rng.uniform(-0.4 * h, 0.4 * h, size=n - 2)
    s = min_jerk(t, duration)
    positions = demo_position(s, origin)
    quaternions = demo_orientation(s, total_rotation, base_orientation)
    if flip_signs:
        quaternions = np.where(quaternions[:, :1] < 0.0, -quaternions, quaternions)
    return t, positions, quaternions


def resample_pose(
    t_query: ArrayLike, t: ArrayLike, positions: ArrayLike, quaternions: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Interpolate a sampled pose path at other times.

    Positions are interpolated linearly; orientations along the S³ geodesic
    between neighbouring samples, ``q = exp(α d(q_{k+1} q̄_k)/2) ⊗ q_k``, after
    making the samples sign-continuous. Query times outside ``[t_0, t_end]``
    are clamped to the end samples.

    Args:
        t_query: Times [s], shape (m,).
        t: Sample times [s], shape (n,), strictly increasing.
        positions: [m], shape (n, 3).
        quaternions: (w, x, y, z), shape (n, 4).

    Returns:
        ``(positions, quaternions)`` at ``t_query``: shapes (m, 3) and (m, 4).
    """
    tq = np.asarray(t_query, dtype=np.float64)
    ts = np.asarray(t, dtype=np.float64)
    ps = np.asarray(positions, dtype=np.float64)
    qs = quat.make_continuous(quaternions)
    t_clamped = np.clip(tq, ts[0], ts[-1])
    # Index of the sample that starts each query's interval, and the fraction into it.
    start = np.clip(np.searchsorted(ts, t_clamped, side="right") - 1, 0, len(ts) - 2)
    alpha = (t_clamped - ts[start]) / (ts[start + 1] - ts[start])
    p_out = ps[start] + alpha[:, None] * (ps[start + 1] - ps[start])
    q_out = np.empty((len(tq), 4))
    for i, (first, fraction) in enumerate(zip(start, alpha, strict=True)):
        step = quat.difference(qs[first + 1], qs[first])
        q_out[i] = quat.multiply(quat.exp_difference(float(fraction) * step), qs[first])
    return p_out, q_out
