"""Limit-aware time scaling: the DMP slows down so that its joint reference stays feasible.

Every equation of the coupled DMP is divided by the same τ_a, so raising τ_a re-times the
movement along the same path. This module adds a term ``c`` to τ_a (``τ_a = τ(1 + k_c eᵀe +
… + c)``, the hook the shared τ_a uses) from the command of the previous cycle:

* the limit ratio ``r = max(max_i |q̇_i|/q̇max_i, sqrt(max_i |Δq̇_i|/(q̈max Δt)))``: the DMP's
  speeds scale as 1/τ_a and its accelerations as 1/τ_a², hence the square root;
* above ``MARGIN`` the term rises toward the value that brings ``r`` back to ``MARGIN``, at
  a rate bounded so that the coupling's own braking ``−z τ̇_a/τ_a²`` (in joint space about
  ``|q̇_i| τ̇_a/τ_a``) stays within ``BRAKE_SHARE`` of the acceleration limit;
* below ``MARGIN × RELEASE`` it decays, at up to ``RECOVERY_RATE`` (the rate grows
  continuously with the distance below), so τ_a returns to its nominal value once the limits
  stop binding; in between it is held (no chatter).

The joint-space limiter (:mod:`egm_dmp.control.limiter`) stays as the last safety net.
``[coupling] limits = "clip"`` turns the term off (the limiter alone, as before); the
ratios are measured either way, for the telemetry (``limit_ratio``, ``limit_bound``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "BOUND_ACCEL",
    "BOUND_NONE",
    "BOUND_SPEED",
    "BRAKE_SHARE",
    "MARGIN",
    "RECOVERY_RATE",
    "RELEASE",
    "LimitTimeScale",
]

FloatArray = NDArray[np.float64]

#: Largest limit ratio the time scaling aims for [1].
MARGIN = 0.9
#: The term decays once the ratio is below ``MARGIN × RELEASE`` [1].
RELEASE = 0.9
#: Decay rate of the term when the limits no longer bind [1/s].
RECOVERY_RATE = 2.0
#: Share of the joint acceleration limit the coupling's braking may take [1].
BRAKE_SHARE = 0.5
#: Codes of :attr:`LimitTimeScale.bound`: no limit binds (the ratio at most ``MARGIN``),
#: the speed limit, the acceleration limit (the larger of the two ratios).
BOUND_NONE, BOUND_SPEED, BOUND_ACCEL = 0, 1, 2


class LimitTimeScale:
    """The τ_a term of one arm (module docstring).

    Args:
        vmax: Joint speed limits (7,) [rad/s].
        accel: Joint acceleration limit [rad/s²].
        adapts: Whether the term follows the ratio (``limits = "time_scale"``); False:
            the ratios are only measured (``"clip"``).

    Attributes:
        term: The current term ``c`` [1].
        term_rate: Its rate of the latest update [1/s].
        ratio: The limit ratio of the latest command [1].
        speed_ratio: ``max_i |q̇_i|/q̇max_i`` of the latest command [1].
        accel_ratio: ``max_i |Δq̇_i|/(q̈max Δt)`` of the latest command [1].
        bound: Which limit binds (``BOUND_*``).
    """

    def __init__(self, vmax: FloatArray, accel: float, *, adapts: bool = True) -> None:
        self._vmax: list[float] = np.asarray(vmax, dtype=np.float64).tolist()
        self._accel = float(accel)
        self.adapts = adapts
        self.bound = BOUND_NONE
        self.term = 0.0
        self.term_rate = 0.0
        self.ratio = 0.0
        self.speed_ratio = 0.0
        self.accel_ratio = 0.0

    def reset(self) -> None:
        """Back to the nominal time (a new movement)."""
        self.term = self.term_rate = 0.0
        self.ratio = self.speed_ratio = self.accel_ratio = 0.0
        self.bound = BOUND_NONE

    def update(
        self, qd: FloatArray, qd_prev: FloatArray | list[float], tau_ratio: float, dt: float
    ) -> None:
        """Measure the command (:meth:`measure`) and, if :attr:`adapts`, advance the term
        over ``dt``, with ``tau_ratio`` = τ_a/τ of the cycle."""
        ratio, fastest = self.measure(qd, qd_prev, dt)
        if not self.adapts:
            return
        term = self.term
        if ratio > MARGIN:
            wanted = term + tau_ratio * (ratio / MARGIN - 1.0)
            # τ̇_a/τ_a ≤ share × q̈max / max|q̇|: the braking the rise commands.
            rise = BRAKE_SHARE * self._accel / max(fastest, 1e-9) * tau_ratio
            new = min(wanted, term + rise * dt)
        elif ratio < MARGIN * RELEASE:
            # Full decay rate from 10 % of the margin below the release ratio; continuous
            # in the ratio, so that a rounding difference cannot switch the rate.
            weight = min(1.0, (MARGIN * RELEASE - ratio) / (0.1 * MARGIN))
            new = term * math.exp(-RECOVERY_RATE * weight * dt)
        else:
            new = term
        self.term_rate = (new - term) / dt
        self.term = new

    def measure(
        self, qd: FloatArray, qd_prev: FloatArray | list[float], dt: float
    ) -> tuple[float, float]:
        """The ratios of the command's speeds ``qd`` after the previous command's
        ``qd_prev`` (7,) [rad/s] over ``dt`` [s], into the attributes; returns the limit
        ratio and the largest joint speed [rad/s]."""
        speed = 0.0
        change = 0.0
        fastest = 0.0
        for v, p, v_max in zip(qd.tolist(), list(qd_prev), self._vmax, strict=True):
            r = abs(v) / v_max
            if r > speed:
                speed = r
            d = abs(v - p)
            if d > change:
                change = d
            if abs(v) > fastest:
                fastest = abs(v)
        accel = change / (self._accel * dt)
        root = math.sqrt(accel)
        ratio = max(speed, root)
        self.speed_ratio, self.accel_ratio, self.ratio = speed, accel, ratio
        if ratio <= MARGIN:
            self.bound = BOUND_NONE
        else:
            self.bound = BOUND_SPEED if speed >= root else BOUND_ACCEL
        return ratio, fastest
