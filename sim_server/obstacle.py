"""Stiff obstacles in the simulated world: a plane or an axis-aligned box that tool0 cannot enter.

An :class:`Obstacle` pushes on the **tool0 origin** of an arm when that point is inside it: with
penetration depth ``δ > 0`` along the outward unit normal ``n``, the force on the robot is

    f = n · max(0, k δ + d δ̇),     δ̇ = −n · ṗ

(a spring-damper that only pushes: Kelvin-Voigt contact without adhesion), at tool0, with no
moment. It enters the plant like any contact wrench (:mod:`sim_server.contact` convention: on the
robot, base axes), but per 1 kHz sub-step and with its stiffness and damping taken implicitly
(:mod:`sim_server.plant`), so a stiff wall stays stable on light wrist links.

Shapes, in ``yumi_body`` (base) axes [m]:

* ``plane``: through ``point`` with normal ``normal`` (normalized here); the side the normal
  points to is free, the other side is solid. ``δ = −n · (p − point)``.
* ``box``: centre ``point``, half-sizes ``size`` (all > 0). Inside, the tool is pushed out
  through the nearest face: ``δ`` is the smallest distance to a face, ``n`` that face's normal.

An obstacle exists from the start of the simulation until ``until`` (simulated time [s] since
the simulation start, None = always): a scenario or ``--obstacle-until`` removes it then.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from egm_dmp.errors import ConfigError

__all__ = [
    "DEFAULT_DAMPING",
    "DEFAULT_STIFFNESS",
    "ContactForce",
    "Obstacle",
    "contact_force",
    "parse_obstacle",
]

FloatArray = NDArray[np.float64]

#: Contact stiffness [N/m] unless given: 50 N pushes 0.5 mm into the obstacle.
DEFAULT_STIFFNESS = 1e5
#: Contact damping [N·s/m] unless given.
DEFAULT_DAMPING = 300.0

Shape = Literal["plane", "box"]


def _three(name: str, values: Sequence[float]) -> tuple[float, float, float]:
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ConfigError(name, tuple(values), "must be 3 finite numbers")
    return float(values[0]), float(values[1]), float(values[2])


@dataclass(frozen=True)
class Obstacle:
    """One rigid obstacle (module docstring).

    Attributes:
        shape: ``"plane"`` or ``"box"``.
        point: Plane point or box centre, base axes [m].
        size: Plane normal (any length > 0; the free side) or box half-sizes [m].
        stiffness: k [N/m], > 0.
        damping: d [N·s/m], >= 0.
        until: Simulated time at which it disappears [s], or None.
        arm: The arm it acts on (``"right"``, ``"left"``) or None for every arm.
    """

    shape: Shape
    point: tuple[float, float, float]
    size: tuple[float, float, float]
    stiffness: float = DEFAULT_STIFFNESS
    damping: float = DEFAULT_DAMPING
    until: float | None = None
    arm: str | None = None

    def __post_init__(self) -> None:
        if self.shape not in ("plane", "box"):
            raise ConfigError("obstacle.shape", self.shape, "must be 'plane' or 'box'")
        _three("obstacle.point", self.point)
        size = np.array(_three("obstacle.size", self.size))
        if self.shape == "plane" and not np.linalg.norm(size) > 0.0:
            raise ConfigError("obstacle.normal", self.size, "must not be zero")
        if self.shape == "box" and not np.all(size > 0.0):
            raise ConfigError("obstacle.size", self.size, "half-sizes must be > 0")
        if not (math.isfinite(self.stiffness) and self.stiffness > 0.0):
            raise ConfigError("obstacle.stiffness", self.stiffness, "must be finite and > 0")
        if not (math.isfinite(self.damping) and self.damping >= 0.0):
            raise ConfigError("obstacle.damping", self.damping, "must be finite and >= 0")
        if self.until is not None and not math.isfinite(self.until):
            raise ConfigError("obstacle.until", self.until, "must be finite")
        if self.arm not in (None, "right", "left"):
            raise ConfigError("obstacle.arm", self.arm, "must be 'right', 'left' or None")

    def present(self, t: float, arm: str) -> bool:
        """True if the obstacle exists at simulated time ``t`` [s] for ``arm``."""
        return (self.arm is None or self.arm == arm) and (self.until is None or t < self.until)

    def penetration(self, p: FloatArray) -> tuple[float, FloatArray]:
        """``(δ, n)``: depth of ``p`` inside [m] (<= 0 outside) and the outward unit normal."""
        a = np.asarray(self.point, dtype=np.float64)
        b = np.asarray(self.size, dtype=np.float64)
        if self.shape == "plane":
            n = b / float(np.linalg.norm(b))
            return -float(n @ (p - a)), n
        rel = p - a
        depth = b - np.abs(rel)
        axis = int(np.argmin(depth))
        n = np.zeros(3)
        n[axis] = 1.0 if rel[axis] >= 0.0 else -1.0
        return float(depth[axis]), n


@dataclass(frozen=True)
class ContactForce:
    """The obstacles' force on tool0 and its linearization (base axes).

    Attributes:
        force: f on the robot at tool0 [N], shape (3,).
        stiffness: ``−∂f/∂p`` [N/m], shape (3, 3).
        damping: ``−∂f/∂ṗ`` [N·s/m], shape (3, 3).
    """

    force: FloatArray
    stiffness: FloatArray
    damping: FloatArray


def contact_force(
    obstacles: Sequence[Obstacle], p: FloatArray, v: FloatArray
) -> ContactForce | None:
    """Sum of the forces of ``obstacles`` on a tool0 at ``p`` [m] moving at ``v`` [m/s].

    Returns:
        None when no obstacle pushes (the common case, cheap).
    """
    result: ContactForce | None = None
    for obstacle in obstacles:
        depth, n = obstacle.penetration(p)
        if depth <= 0.0:
            continue
        push = obstacle.stiffness * depth - obstacle.damping * float(n @ v)
        if push <= 0.0:
            continue  # separating faster than the spring pushes: no pull
        nn = np.outer(n, n)
        if result is None:
            result = ContactForce(np.zeros(3), np.zeros((3, 3)), np.zeros((3, 3)))
        result.force[:] += push * n
        result.stiffness[:] += obstacle.stiffness * nn
        result.damping[:] += obstacle.damping * nn
    return result


def parse_obstacle(text: str, until: float | None = None) -> Obstacle:
    """Parse ``plane:px,py,pz,nx,ny,nz[:k,d]`` or ``box:cx,cy,cz,hx,hy,hz[:k,d]``.

    Args:
        text: The specification (base axes, metres; k [N/m], d [N·s/m]).
        until: Removal time [s of simulated time], or None.

    Raises:
        ConfigError: A malformed specification.
    """
    parts = text.split(":")
    shape = parts[0].strip()
    if shape not in ("plane", "box") or len(parts) not in (2, 3):
        raise ConfigError(
            "obstacle",
            text,
            "expected plane:px,py,pz,nx,ny,nz[:k,d] or box:cx,cy,cz,hx,hy,hz[:k,d]",
        )
    try:
        geometry = [float(v) for v in parts[1].split(",")]
        gains = [float(v) for v in parts[2].split(",")] if len(parts) == 3 else []
    except ValueError:
        raise ConfigError("obstacle", text, "expected comma-separated numbers") from None
    if len(geometry) != 6:
        raise ConfigError("obstacle", text, "expected 6 numbers after the shape")
    if len(parts) == 3 and len(gains) != 2:
        raise ConfigError("obstacle", text, "expected k,d after the second colon")
    k, d = gains if gains else (DEFAULT_STIFFNESS, DEFAULT_DAMPING)
    return Obstacle(
        shape,  # type: ignore[arg-type]
        _three("obstacle.point", geometry[:3]),
        _three("obstacle.size", geometry[3:]),
        stiffness=k,
        damping=d,
        until=until,
    )
