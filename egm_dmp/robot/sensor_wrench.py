"""Contact wrench at tool0 from a force/torque sensor between the flange and a tool.

A sensor reports the wrench its tool side transmits, in the sensor frame ``S``, about the sensor
origin: a reading of ``+F`` along the sensor's x axis is a force ``+F`` on the robot along that
axis. What the rest of egm-dmp wants is the wrench the environment applies **on** the robot,
force at tool0 and moment about tool0, in base axes (the convention of
:mod:`egm_dmp.robot.wrench`). Per sample::

    w    = raw − b                                bias b, sensor frame
    g_S  = R_bSᵀ (m g)                            tool weight, sensor frame
    f_S  = w_f − g_S,    m_S = w_m − c × g_S      tool weight removed (c: its COM in S)
    f    = R_bS f_S,     m_s = R_bS m_S           into base axes
    m    = m_s + r × f,  r = R_b0 p_0S            moment moved from the sensor origin to tool0

with ``R_bS = R_b0 R_0S`` the sensor's orientation in base from the measured tool0 orientation
``R_b0`` and the mounting ``(p_0S, R_0S)`` (the sensor pose in tool0), and ``r`` the vector from
tool0 to the sensor origin. The last line is the usual change of reference point: a force ``f``
acting at a point ``P`` has the moment ``(P − O_s) × f`` about the sensor origin and
``(P − O_0) × f = (P − O_s) × f + (O_s − O_0) × f`` about tool0.

**Bias.** A sensor's zero drifts with temperature and mounting stress, so the bias is measured
(tared) while the arm holds still and nothing touches the tool: ``b`` is the mean of the
readings minus the weight's reading at the orientation of each sample. It therefore needs a
correct ``tool_mass`` and ``tool_com``; with the tool weight left at 0 the tare absorbs the
weight at the tare orientation, which is right only as long as the orientation does not change.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from egm_dmp.dmp.quaternion import as_quaternion, to_matrix
from egm_dmp.errors import ConfigError

__all__ = ["IDENTITY_MOUNT", "SensorWrench"]

FloatArray = NDArray[np.float64]

#: A sensor whose origin and axes coincide with tool0's: ``(x, y, z, qw, qx, qy, qz)``.
IDENTITY_MOUNT: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


def _finite(name: str, value: ArrayLike, size: int) -> FloatArray:
    arr = np.array(value, dtype=np.float64).reshape(-1)
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise ConfigError(name, value, f"must be {size} finite numbers")
    return arr


class SensorWrench:
    """Turns raw sensor readings into the contact wrench at tool0 in base axes.

    Not thread safe; one per sensor. Before a tare the bias is zero.

    Args:
        sensor_pose_in_tool0: ``(x, y, z, qw, qx, qy, qz)``: the sensor origin [m] and its
            orientation (unit quaternion, w first) in the tool0 frame.
        tool_mass: Mass on the tool side of the sensor [kg], >= 0.
        tool_com: Centre of mass of that tool in the sensor frame (3,) [m].
        gravity: Gravity acceleration in base axes (3,) [m/s²]
            (:attr:`egm_dmp.robot.kinematics.ArmModel.gravity_vector`).

    Raises:
        ConfigError: a non-finite value, a quaternion that is not of unit norm, a negative mass.
    """

    def __init__(
        self,
        sensor_pose_in_tool0: ArrayLike = IDENTITY_MOUNT,
        tool_mass: float = 0.0,
        tool_com: ArrayLike = (0.0, 0.0, 0.0),
        gravity: ArrayLike = (0.0, 0.0, -9.81),
    ) -> None:
        pose = _finite("sensor_pose_in_tool0", sensor_pose_in_tool0, 7)
        try:
            q = as_quaternion(pose[3:])
        except ValueError as exc:
            raise ConfigError("sensor_pose_in_tool0", sensor_pose_in_tool0, str(exc)) from None
        if not (math.isfinite(tool_mass) and tool_mass >= 0.0):
            raise ConfigError("tool_mass", tool_mass, "must be finite and >= 0")
        self._p_0S = pose[:3].copy()
        self._R_0S = to_matrix(q)
        self._com = _finite("tool_com", tool_com, 3)
        self._weight = float(tool_mass) * _finite("gravity", gravity, 3)
        self._bias = np.zeros(6)
        self._tared = False
        self._tare_sum = np.zeros(6)
        self._tare_count = 0

    # -- the tool's weight ------------------------------------------------------------------

    def weight_reading(self, R_base_tool0: ArrayLike) -> FloatArray:
        """What the tool's weight alone makes the sensor read (6,), sensor frame.

        Args:
            R_base_tool0: Orientation of tool0 in the base frame (3, 3).
        """
        R_bS = np.asarray(R_base_tool0, dtype=np.float64) @ self._R_0S
        g_S = R_bS.T @ self._weight
        return np.concatenate((g_S, _cross(self._com, g_S)))

    # -- bias -------------------------------------------------------------------------------

    @property
    def bias(self) -> FloatArray:
        """The bias subtracted from every reading (6,), sensor frame (a copy)."""
        return self._bias.copy()

    @property
    def is_tared(self) -> bool:
        """True once a tare has set the bias."""
        return self._tared

    def add_tare_sample(self, raw: ArrayLike, R_base_tool0: ArrayLike) -> None:
        """Add one reading, taken while nothing touches the tool, to the running tare.

        Raises:
            ValueError: ``raw`` is not 6 finite numbers.
        """
        w = np.asarray(raw, dtype=np.float64)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ValueError(f"a tare sample must be 6 finite numbers, got {w!r}")
        self._tare_sum += w - self.weight_reading(R_base_tool0)
        self._tare_count += 1

    @property
    def tare_samples(self) -> int:
        """Readings in the running tare since the last :meth:`finish_tare`."""
        return self._tare_count

    def finish_tare(self) -> FloatArray:
        """Set the bias to the running tare's mean and start a new running tare.

        Returns:
            The new bias (6,).

        Raises:
            ValueError: no sample was added.
        """
        if self._tare_count == 0:
            raise ValueError("no tare samples")
        self._bias = self._tare_sum / self._tare_count
        self._tared = True
        self._tare_sum = np.zeros(6)
        self._tare_count = 0
        return self._bias.copy()

    def tare(self, raw_samples: ArrayLike, R_base_tool0: ArrayLike) -> FloatArray:
        """Set the bias from readings taken while nothing touches the tool.

        Args:
            raw_samples: Readings (N, 6) or one reading (6,), sensor frame.
            R_base_tool0: The tool0 orientation of all samples (3, 3), or of each (N, 3, 3).

        Returns:
            The new bias (6,).

        Raises:
            ValueError: no sample, or shapes that do not match.
        """
        samples = np.asarray(raw_samples, dtype=np.float64)
        if samples.ndim == 1:
            samples = samples[None, :]
        rotations = np.asarray(R_base_tool0, dtype=np.float64)
        if samples.ndim != 2 or samples.shape[1] != 6 or samples.shape[0] == 0:
            raise ValueError(f"tare samples must have shape (N, 6), N >= 1, got {samples.shape}")
        if rotations.shape == (3, 3):
            rotations = np.broadcast_to(rotations, (samples.shape[0], 3, 3))
        if rotations.shape != (samples.shape[0], 3, 3):
            raise ValueError(
                f"rotations must be (3, 3) or ({samples.shape[0]}, 3, 3), got {rotations.shape}"
            )
        self._tare_sum = np.zeros(6)
        self._tare_count = 0
        for w, R in zip(samples, rotations, strict=True):
            self.add_tare_sample(w, R)
        return self.finish_tare()

    # -- the contact wrench -----------------------------------------------------------------

    def to_tool0_base(self, raw: ArrayLike, R_base_tool0: ArrayLike) -> FloatArray:
        """The contact wrench on the robot, force at tool0 and moment about it, base axes (6,).

        Args:
            raw: The sensor's reading (6,) [N, N·m], sensor frame, about the sensor origin.
            R_base_tool0: Measured orientation of tool0 in the base frame (3, 3).
        """
        w = np.asarray(raw, dtype=np.float64) - self._bias
        R_b0 = np.asarray(R_base_tool0, dtype=np.float64)
        R_bS = R_b0 @ self._R_0S
        # The module docstring's steps, with R_bS R_bSᵀ = I used to rotate the weight back:
        # R_bS (w_f − g_S) = R_bS w_f − m g and R_bS (c × g_S) = (R_bS c) × m g.
        out = np.empty(6)
        f = R_bS @ w[:3] - self._weight
        out[:3] = f
        out[3:] = (
            R_bS @ w[3:] - _cross(R_bS @ self._com, self._weight) + _cross(R_b0 @ self._p_0S, f)
        )
        return out


def _cross(u: FloatArray, v: FloatArray) -> FloatArray:
    """``u × v`` of two 3-vectors, without the large fixed cost of ``np.cross`` on small arrays."""
    u0, u1, u2 = u.tolist()
    v0, v1, v2 = v.tolist()
    return np.array((u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0))
