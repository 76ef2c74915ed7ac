"""Scripted external wrenches at the TCP, and the simulator's torque sign convention.

Sign convention (stated once here; every other module of ``sim_server`` refers to it):

* ``F = [f; m]`` [N, N·m] is the wrench that the **environment applies on the robot**
  (a hand pushing the flange), with the force acting at the origin of ``tool0`` and the
  moment taken about that origin, both in **world-aligned (base, ``yumi_body``) axes**:
  Pinocchio's ``LOCAL_WORLD_ALIGNED`` frame at ``yumi_tool0_*``. The wrench the robot
  applies on the environment is ``-F``.
* The plant integrates ``M(q) q̈ + C(q, q̇) q̇ + g(q) + τ_f(q̇) = τ_m + J(q)ᵀ F``
  (``J`` the 6×7 ``LOCAL_WORLD_ALIGNED`` frame Jacobian of tool0, linear rows first,
  chain joint order), i.e. ``JᵀF`` is added to the motor torque given to ``aba``.
* The **reported** joint torque (``EgmRobot.torqueRef``) is the servo's motor torque
  ``τ_m`` [N·m], positive in the direction of positive joint rotation. It therefore
  includes the friction the motor overcomes and the inertial and Coriolis torques. At rest
  (``q̇ = q̈ = 0``) it is ``τ_m = g(q) − J(q)ᵀ F``: when the arm holds against a push,
  the motor torque equals gravity minus the push's joint torque.
  Equivalently, ``τ_m − rnea(q, q̇, q̈) − τ_f = −JᵀF``, which is the same sign as
  Pinocchio's ``rnea(q, v, a, fext) − rnea(q, v, a) = −JᵀF``.

The profiles below are pure functions of time: a :class:`WrenchEvent` describes one
push (a constant wrench faded in and out with raised-cosine ramps), and
:func:`wrench_at` sums the events active at a time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from egm_dmp.errors import ConfigError

__all__ = ["TimeBase", "WrenchEvent", "ramp_weight", "wrench_at"]

FloatArray = NDArray[np.float64]

#: What an event's time is measured from: the start of the arm's current EGM session,
#: or the start of the simulation.
TimeBase = Literal["session", "sim"]


@dataclass(frozen=True)
class WrenchEvent:
    """One scripted push on the TCP of one arm.

    The wrench rises from zero over ``ramp`` seconds starting at ``start`` (raised
    cosine, so force and its rate are continuous, like a hand), stays at ``wrench``, and
    falls back to zero over ``ramp`` seconds ending at ``start + duration``. With
    ``duration = None`` it never ends (a static push).

    Attributes:
        start: Begin of the rise [s], relative to ``time_base``.
        duration: Total length including both ramps [s], or ``None`` for forever.
        wrench: ``(fx, fy, fz, mx, my, mz)`` on the robot [N, N·m] (module docstring).
        ramp: Rise and fall time [s]; 0 gives steps.
        arm: ``"right"``, ``"left"`` or ``None`` for both arms.
        time_base: ``"session"`` (default) or ``"sim"``.
    """

    start: float
    duration: float | None
    wrench: tuple[float, float, float, float, float, float]
    ramp: float = 0.2
    arm: str | None = "right"
    time_base: TimeBase = "session"

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in self.wrench) or len(self.wrench) != 6:
            raise ConfigError("wrench_event.wrench", self.wrench, "must be 6 finite numbers")
        if self.ramp < 0.0 or not math.isfinite(self.ramp):
            raise ConfigError("wrench_event.ramp", self.ramp, "must be finite and >= 0")
        if self.duration is not None and not self.duration >= 2.0 * self.ramp:
            raise ConfigError("wrench_event.duration", self.duration, "must be >= 2 * ramp")
        if self.arm not in (None, "right", "left"):
            raise ConfigError("wrench_event.arm", self.arm, "must be 'right', 'left' or None")
        if self.time_base not in ("session", "sim"):
            raise ConfigError("wrench_event.time_base", self.time_base, "'session' or 'sim'")

    def weight(self, t: float) -> float:
        """Scale factor in [0, 1] of the event at time ``t`` [s] (same time base)."""
        return ramp_weight(t, self.start, self.duration, self.ramp)


def ramp_weight(t: float, start: float, duration: float | None, ramp: float) -> float:
    """Raised-cosine window: 0 before ``start``, 1 on the plateau, 0 after the end.

    Args:
        t: Time [s].
        start: Start of the rise [s].
        duration: Total length [s] (``None``: the window never closes).
        ramp: Rise/fall time [s].

    Returns:
        The window value in [0, 1].
    """
    rel = t - start
    if rel < 0.0:
        return 0.0
    if duration is not None:
        if rel >= duration:
            return 0.0
        to_end = duration - rel
        if ramp > 0.0 and to_end < ramp:
            return 0.5 * (1.0 - math.cos(math.pi * to_end / ramp))
    if ramp > 0.0 and rel < ramp:
        return 0.5 * (1.0 - math.cos(math.pi * rel / ramp))
    return 1.0


def wrench_at(
    events: Iterable[WrenchEvent], arm: str, t_sim: float, t_session: float | None
) -> FloatArray:
    """Sum of the scripted wrenches on one arm at one instant.

    Args:
        events: The scripted events (any arm).
        arm: ``"right"`` or ``"left"``.
        t_sim: Time since the start of the simulation [s].
        t_session: Time since the start of the arm's current session [s], or ``None``
            when no session has started (session-relative events are then inactive).

    Returns:
        The wrench on the robot, shape (6,) [N, N·m], world axes at tool0.
    """
    total = np.zeros(6)
    for event in events:
        if event.arm is not None and event.arm != arm:
            continue
        if event.time_base == "sim":
            t = t_sim
        elif t_session is None:
            continue
        else:
            t = t_session
        w = event.weight(t)
        if w > 0.0:
            total += w * np.asarray(event.wrench, dtype=np.float64)
    return total
