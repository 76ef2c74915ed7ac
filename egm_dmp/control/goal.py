"""A goal that moves smoothly toward a commanded target: first order in position and
orientation.

A new goal for a running DMP is not applied at once: the DMP's spring pulls on
``g − y_c`` with gain ``α_z β_z / τ_a²``, so a goal that jumps by 5 cm makes the
reference acceleration jump by several m/s². :class:`GoalFilter` moves a
*filtered* goal toward the commanded *target* instead, and the control cycle
re-goals the running DMP on the filtered goal every cycle
(:func:`egm_dmp.dmp.coupling.retarget`).

* Position: a first-order low-pass with time constant T, discretised exactly for a
  target held over the step, ``g ← g + a (g_t − g)`` with ``a = 1 − exp(−dt/T)``.
* Orientation: the geodesic equivalent on S³, ``q_g ← exp(a · log(q_t ⊗ q̄_g)) ⊗ q_g``,
  a rotation by the fraction ``a`` of the remaining rotation about its own (world)
  axis. Before that, the target is sign-aligned with the filtered goal: q and −q
  are the same orientation, and ``log(q_t ⊗ q̄_g)`` taken with the other sign is the
  long way round (angle 2π − θ).

Both errors then decay as ``exp(−t/T)``. Once both are within
:data:`SETTLE_POSITION` [m] and :data:`SETTLE_ANGLE` [rad] the filtered goal snaps
to the target and :attr:`GoalFilter.moving` turns false. ``T = 0`` applies a new
target at the next :meth:`GoalFilter.step`.

Runs once per control cycle: the arithmetic is on Python floats.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from egm_dmp.dmp import quaternion as quat

__all__ = ["SETTLE_ANGLE", "SETTLE_POSITION", "GoalFilter"]

FloatArray = NDArray[np.float64]

#: Position distance [m] below which the filtered goal snaps to the target.
SETTLE_POSITION = 1e-9
#: Rotation angle [rad] below which the filtered orientation snaps to the target.
SETTLE_ANGLE = 1e-9


def _position(value: ArrayLike, name: str) -> list[float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite numbers [m], got {arr!r}")
    out: list[float] = arr.tolist()
    return out


def _orientation(value: ArrayLike) -> list[float]:
    out: list[float] = quat.as_quaternion(value).tolist()
    return out


class GoalFilter:
    """A filtered goal pose that follows a target pose (module docstring).

    Args:
        time_constant: T [s], >= 0.

    Raises:
        ValueError: for a negative or non-finite time constant.
    """

    def __init__(self, time_constant: float) -> None:
        if not (math.isfinite(time_constant) and time_constant >= 0.0):
            raise ValueError(f"time_constant must be finite and >= 0 [s], got {time_constant!r}")
        self.time_constant = float(time_constant)
        self._p = [0.0, 0.0, 0.0]
        self._q = [1.0, 0.0, 0.0, 0.0]
        self._pt = [0.0, 0.0, 0.0]
        self._qt = [1.0, 0.0, 0.0, 0.0]
        self._moving = False
        # (dt, a) of the latest step: the cycle's period rarely changes.
        self._dt = -1.0
        self._a = 1.0

    # -- state ---------------------------------------------------------------------------

    @property
    def position(self) -> FloatArray:
        """Filtered goal position (3,) [m] (a new array)."""
        return np.array(self._p)

    @property
    def orientation(self) -> FloatArray:
        """Filtered goal orientation (4,) wxyz, sign-continuous over the filter's path."""
        return np.array(self._q)

    @property
    def target_position(self) -> FloatArray:
        """Target position (3,) [m]."""
        return np.array(self._pt)

    @property
    def target_orientation(self) -> FloatArray:
        """Target orientation (4,) wxyz, sign-aligned with the filtered goal when it was set."""
        return np.array(self._qt)

    @property
    def moving(self) -> bool:
        """The filtered goal has not yet settled on the target."""
        return self._moving

    # -- commands ------------------------------------------------------------------------

    def reset(self, position: ArrayLike, orientation: ArrayLike) -> None:
        """Put both the filtered goal and the target at this pose (not moving).

        Raises:
            ValueError: for a non-finite position or a non-unit quaternion.
        """
        p = _position(position, "position")
        q = _orientation(orientation)
        self._p, self._pt = p, list(p)
        self._q, self._qt = q, list(q)
        self._moving = False

    def settle(self) -> None:
        """Put the filtered goal on the target at once (not moving): the movement it
        served is gone, so nothing is left to filter toward."""
        self._p = list(self._pt)
        self._q = list(self._qt)
        self._moving = False

    def set_target(self, position: ArrayLike | None, orientation: ArrayLike | None) -> None:
        """A new target; ``None`` keeps that part of the current target.

        The target orientation is sign-aligned with the current filtered goal, so the
        filter takes the short way (at most π) to it.

        Raises:
            ValueError: for a non-finite position or a non-unit quaternion (the target
                is then unchanged).
        """
        pt = self._pt if position is None else _position(position, "position")
        qt = self._qt
        if orientation is not None:
            qt = _orientation(orientation)
        q = self._q
        if qt[0] * q[0] + qt[1] * q[1] + qt[2] * q[2] + qt[3] * q[3] < 0.0:
            qt = [-qt[0], -qt[1], -qt[2], -qt[3]]
        self._pt, self._qt = list(pt), list(qt)
        self._moving = not self._settled()

    def step(self, dt: float) -> bool:
        """Advance the filtered goal by ``dt`` [s] (> 0); True while it is still moving.

        When both remaining errors are within the settle thresholds, the filtered
        goal is set to the target exactly and False is returned.
        """
        if not self._moving:
            return False
        if dt != self._dt:
            if not (dt > 0.0 and math.isfinite(dt)):
                raise ValueError(f"dt must be finite and > 0 [s], got {dt!r}")
            t = self.time_constant
            self._a = 1.0 if t == 0.0 else -math.expm1(-dt / t)
            self._dt = dt
        a = self._a
        p, pt = self._p, self._pt
        self._p = [p[0] + a * (pt[0] - p[0]), p[1] + a * (pt[1] - p[1]), p[2] + a * (pt[2] - p[2])]
        # r = q_t ⊗ q̄_g; its half-angle log scaled by a, exponentiated, applied on the left.
        qw, qx, qy, qz = self._q
        tw, tx, ty, tz = self._qt
        rw = tw * qw + tx * qx + ty * qy + tz * qz
        rx = -tw * qx + tx * qw - ty * qz + tz * qy
        ry = -tw * qy + tx * qz + ty * qw - tz * qx
        rz = -tw * qz - tx * qy + ty * qx + tz * qw
        n = math.sqrt(rx * rx + ry * ry + rz * rz)
        if n > 0.0:
            half = a * math.atan2(n, rw)  # rw >= 0: the target is sign-aligned
            s = math.sin(half) / n
            ew, ex, ey, ez = math.cos(half), s * rx, s * ry, s * rz
            w = ew * qw - ex * qx - ey * qy - ez * qz
            x = ew * qx + ex * qw + ey * qz - ez * qy
            y = ew * qy - ex * qz + ey * qw + ez * qx
            z = ew * qz + ex * qy - ey * qx + ez * qw
            k = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
            self._q = [w * k, x * k, y * k, z * k]
        if self._settled():
            self._p = list(self._pt)
            self._q = list(self._qt)
            self._moving = False
        return self._moving

    def _settled(self) -> bool:
        p, pt = self._p, self._pt
        dx, dy, dz = pt[0] - p[0], pt[1] - p[1], pt[2] - p[2]
        if dx * dx + dy * dy + dz * dz > SETTLE_POSITION * SETTLE_POSITION:
            return False
        q, qt = self._q, self._qt
        # The angle between two unit quaternions from the vector part of q_t ⊗ q̄_g:
        # robust for tiny angles, where acos of the dot product is not.
        qw, qx, qy, qz = q
        tw, tx, ty, tz = qt
        rx = -tw * qx + tx * qw - ty * qz + tz * qy
        ry = -tw * qy + tx * qz + ty * qw - tz * qx
        rz = -tw * qz - tx * qy + ty * qx + tz * qw
        rw = tw * qw + tx * qx + ty * qy + tz * qz
        angle = 2.0 * math.atan2(math.sqrt(rx * rx + ry * ry + rz * rz), abs(rw))
        return angle <= SETTLE_ANGLE
