"""A plant that is not the daemon's model: seeded random errors of the links and the friction.

The plant (:mod:`sim_server.plant`) is built from the same URDF as the daemon's model
(:class:`egm_dmp.robot.kinematics.ArmModel`) and, by default, with the friction that
``examples/sim.toml`` used to carry, so a test against it checks the controller against a
copy of its own model. ``egm-sim --model-error F`` (``PlantConfig.model_error``) makes the
plant differ the way a real robot differs from its description: every moving link ``k`` of
the arm gets

* its mass times ``a_k``,
* its rotational inertia about its centre of mass times ``b_k`` (a uniform scaling keeps it
  a physical inertia),
* each coordinate of its centre of mass, in the link's frame, times its own ``c_k,i``,

and every joint ``j`` its viscous and Coulomb friction times ``v_j`` and ``f_j``. Every
factor is drawn independently and uniformly from ``[1 − F, 1 + F]``, ``0 ≤ F < 1``, from a
random stream of its own seeded by the simulator's ``--seed`` and the arm (the two arms of
one run differ), so a seed gives the same plant in every run and the streams of faults and
noise do not change with ``F``. ``F = 0`` leaves the plant exactly as without the option.

Only the plant changes: the daemon's model, its configuration and the tool's load data
(``--tool-mass``, added after the errors) do not. The simulated controller's own servo
(its gravity term and gains, :mod:`sim_server.plant`) uses the perturbed plant, as a real
controller's servo is tuned to the real arm; what the daemon sees is that ``torqueRef``
no longer matches its model: gravity, inertia and friction it does not know.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from egm_dmp.errors import ConfigError

__all__ = ["ModelErrorFactors", "apply_to_links", "check_fraction", "draw_factors"]

FloatArray = NDArray[np.float64]

#: Distinguishes the model-error stream from every other seeded stream of the simulator.
_STREAM = 0x6D6F64656C
_ARM_INDEX = {"right": 0, "left": 1}


def check_fraction(value: float, name: str = "model_error") -> float:
    """``value`` as a float if it is a fraction ``0 ≤ F < 1``.

    Raises:
        ConfigError: Not a finite number in ``[0, 1)``.
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(name, value, "must be a number in [0, 1)")
    if not (math.isfinite(value) and 0.0 <= value < 1.0):
        raise ConfigError(name, value, "must be a fraction in [0, 1) (0.1 = factors within ±10 %)")
    return float(value)


@dataclass(frozen=True)
class ModelErrorFactors:
    """The factors of one arm's plant (module docstring), chain order for the joints.

    Attributes:
        fraction: ``F``: every factor lies in ``[1 − F, 1 + F]``.
        mass: Per moving link, in the order of the model's joints (n,).
        inertia: Per link, on the rotational inertia about its centre of mass (n,).
        com: Per link and coordinate of its centre of mass in the link frame (n, 3).
        viscous: Per joint, on ``F_v`` (7,).
        coulomb: Per joint, on ``F_c`` (7,).
    """

    fraction: float
    mass: FloatArray
    inertia: FloatArray
    com: FloatArray
    viscous: FloatArray
    coulomb: FloatArray

    def all_factors(self) -> FloatArray:
        """Every factor in one flat array."""
        return np.concatenate(
            [self.mass, self.inertia, self.com.ravel(), self.viscous, self.coulomb]
        )


def draw_factors(fraction: float, seed: int, arm: str, links: int = 7) -> ModelErrorFactors:
    """The factors of ``arm``'s plant for ``seed`` (module docstring).

    Args:
        fraction: ``F``, ``0 ≤ F < 1``.
        seed: The simulator's seed, ≥ 0.
        arm: ``"right"`` or ``"left"``.
        links: Moving links of the arm model.

    Raises:
        ConfigError: ``fraction`` is not in ``[0, 1)``, or an unknown arm.
    """
    f = check_fraction(fraction)
    if arm not in _ARM_INDEX:
        raise ConfigError("arm", arm, "must be 'right' or 'left'")
    rng = np.random.default_rng([int(seed), _STREAM, _ARM_INDEX[arm]])

    def draw(*shape: int) -> FloatArray:
        return np.asarray(1.0 + f * rng.uniform(-1.0, 1.0, shape), dtype=np.float64)

    return ModelErrorFactors(
        fraction=f,
        mass=draw(links),
        inertia=draw(links),
        com=draw(links, 3),
        viscous=draw(7),
        coulomb=draw(7),
    )


def apply_to_links(model: pin.Model, factors: ModelErrorFactors) -> None:
    """Scale the inertias of ``model``'s moving links (1 … n) in place.

    Raises:
        ValueError: The model has another number of moving links than ``factors``.
    """
    links = model.njoints - 1
    if links != len(factors.mass):
        raise ValueError(f"the model has {links} moving links, the factors {len(factors.mass)}")
    for k in range(1, model.njoints):
        inertia = model.inertias[k]
        model.inertias[k] = pin.Inertia(
            float(factors.mass[k - 1] * inertia.mass),
            np.asarray(inertia.lever, dtype=np.float64) * factors.com[k - 1],
            float(factors.inertia[k - 1]) * np.asarray(inertia.inertia, dtype=np.float64),
        )
