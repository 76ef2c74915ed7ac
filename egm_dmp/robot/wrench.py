"""Contact wrench at tool0 from joint torques, and the load disturbance it drives.

The paper's experiments perturb the robot by hand: contact torques are estimated, mapped "to
Cartesian contact forces and torques using the robot Jacobian", and "a corresponding acceleration
was then added to the reference acceleration ÿ_r as a load disturbance" (Section "Experiments").
The paper gives no filter, dead zone or gain. This module implements one concrete chain, one
cycle per EGM sample::

    τ        = τ_m − τ̂_f(q̇),           τ̂_f = F_v q̇ + F_c tanh(q̇ / v_s)        friction allowance
    r        = momentum observer(τ)                                          (momentum_observer)
    τ̂_ext    = soft_deadzone(r, d_joint)                                    per joint
    F̂        = (J Jᵀ + λ² I₆)⁻¹ J τ̂_ext,   residual ‖τ̂_ext − Jᵀ F̂‖          DLS of τ_ext = Jᵀ F
    F̂_f      = first-order low-pass(F̂)                                      optional
    F̂_dz     = soft dead zone on ‖force‖ and on ‖moment‖                     direction kept
    a_dist   = sat(mask · F̂_dz,force / m_v),   α_dist = sat(mask · F̂_dz,moment / I_v)

``F`` is the wrench the environment applies **on** the robot, force at the tool0 origin and moment
about it, in base (``yumi_body``) axes; a push therefore accelerates the reference in the push
direction (the robot yields). ``in_contact`` is a hysteresis on ``‖F̂_f‖``.

**Defaults** (none of them comes from the paper; all are starting points for YuMi, whose inertia
and friction parameters are estimates, see ``robot_description/README.md``): ``K_O = 50 s⁻¹`` per
joint (63 % after ≈ 20 ms, ``K_O T = 0.2`` at 4 ms); no friction model and no joint dead zone
(set ``friction_coulomb`` and ``joint_deadzone`` from an identification); λ = 0.01; force / moment
dead zones 3 N and 0.3 N·m; contact entered after 2 cycles above them and left after 25 cycles
(100 ms) below half of them; no low-pass; ``m_v = 2 kg``, ``I_v = 0.05 kg·m²``; saturations
2 m/s² and 6 rad/s²; all six axes enabled.

**Where the wrench comes from** (``wrench.source``). ``"torque"`` is the chain above (EGM
``torqueRef``). ``"egm_force"`` and ``"netft"`` read a force/torque sensor between the flange and
the tool instead: :class:`SensorContactEstimator` removes the sensor's bias (tared while the arm
holds), the tool's weight at the measured orientation, and moves the reading to tool0 in base
axes (:class:`~egm_dmp.robot.sensor_wrench.SensorWrench`), which replaces the first four lines.
From ``F̂`` on, both paths run the same :class:`WrenchStages` (low-pass, dead zones, contact
hysteresis, virtual mass, saturation), so a given wrench yields the same disturbance whatever its
source.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import eigenpy  # ships with pin
import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import jit
from egm_dmp.errors import ConfigError, EgmDmpError
from egm_dmp.robot import compiled
from egm_dmp.robot.kinematics import ArmModel
from egm_dmp.robot.momentum_observer import MomentumObserver
from egm_dmp.robot.sensor_wrench import SensorWrench

__all__ = [
    "WRENCH_SOURCES",
    "ContactEstimate",
    "ContactEstimator",
    "EstimateStatus",
    "NetFtConfig",
    "SensorContactEstimator",
    "WrenchConfig",
    "WrenchSensorConfig",
    "WrenchStages",
    "cleared_estimate",
    "friction_torque",
    "saturate_norm",
    "soft_deadzone_norm",
]

FloatArray = NDArray[np.float64]

_SUCCESS = eigenpy.ComputationInfo.Success


#: Where the contact wrench comes from (``wrench.source``).
WRENCH_SOURCES: tuple[str, ...] = ("torque", "egm_force", "netft", "none")

WrenchSource = Literal["torque", "egm_force", "netft", "none"]


def _seven(value: float) -> tuple[float, ...]:
    return (value,) * 7


def _check_number(name: str, value: object, *, positive: bool) -> None:
    """A finite number, > 0 (``positive``) or >= 0; else ConfigError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(name, value, "must be a number")
    if not math.isfinite(value):
        raise ConfigError(name, value, "must be finite")
    if positive and value <= 0.0:
        raise ConfigError(name, value, "must be > 0")
    if value < 0.0:
        raise ConfigError(name, value, "must be >= 0")


def _check_vector(name: str, values: object, size: int) -> None:
    if not isinstance(values, tuple) or len(values) != size:
        raise ConfigError(name, values, f"must be {size} numbers")
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(name, values, "entries must be finite numbers")


@dataclass(frozen=True)
class WrenchSensorConfig:
    """A force/torque sensor between the flange and the tool (``wrench.source`` ``"egm_force"``
    or ``"netft"``).

    A reading of ``+F`` along the sensor's x axis is a force ``+F`` on the robot along that
    axis; the moment is about the sensor origin.

    Attributes:
        pose: The sensor frame in tool0: ``x, y, z`` [m], then the unit quaternion
            ``qw, qx, qy, qz``.
        tool_mass: Mass of everything below the sensor (the tool) [kg], >= 0.
        tool_com: Its centre of mass in the sensor frame [m].
        bias_on_start: Tare the sensor's bias while the arm holds at the start of each
            session (the movement waits until the tare is done).
        tare_time: Length of that tare, from the session's first valid reading [s], > 0.
        stale_after: No valid reading for this long makes the sensor stale: the arm holds
            until fresh readings return [s], > 0.
        max_force: A reading with a force component beyond this is rejected as an
            overload [N], > 0; set it to the sensor's rated range or below.
        max_torque: The same for the torque components [N·m], > 0.
    """

    pose: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    tool_mass: float = 0.0
    tool_com: tuple[float, ...] = (0.0, 0.0, 0.0)
    bias_on_start: bool = True
    tare_time: float = 0.1
    stale_after: float = 0.05
    max_force: float = 200.0
    max_torque: float = 10.0

    def __post_init__(self) -> None:
        _check_vector("wrench.sensor.pose", self.pose, 7)
        norm = math.sqrt(sum(v * v for v in self.pose[3:]))
        if abs(norm - 1.0) > 1e-3:
            raise ConfigError(
                "wrench.sensor.pose", self.pose, f"the quaternion's norm is {norm:.6g}, not 1"
            )
        _check_vector("wrench.sensor.tool_com", self.tool_com, 3)
        _check_number("wrench.sensor.tool_mass", self.tool_mass, positive=False)
        for name in ("tare_time", "stale_after", "max_force", "max_torque"):
            _check_number(f"wrench.sensor.{name}", getattr(self, name), positive=True)
        if not isinstance(self.bias_on_start, bool):
            raise ConfigError("wrench.sensor.bias_on_start", self.bias_on_start, "true or false")


@dataclass(frozen=True)
class NetFtConfig:
    """The RDT sensor (ATI Net F/T, OnRobot HEX) of ``wrench.source = "netft"``.

    Attributes:
        address: The sensor's ``HOST`` or ``HOST:PORT`` (RDT's port 49152 when omitted).
        counts_per_force: Counts per newton, from the sensor's configuration (ATI:
            ``cfgcpf`` of ``netftapi2.xml``; OnRobot HEX: 10000), > 0.
        counts_per_torque: Counts per newton-metre (ATI: ``cfgcpt``, converted to N·m if the
            sensor's torque unit is N·mm; OnRobot HEX: 100000), > 0.
        restart_after: Re-send the start request after this long without a valid
            record [s], > 0.
        bind: Local address of the daemon's sensor socket.
        local_port: Local UDP port of that socket (0 = any free port).
    """

    address: str = "192.168.1.1:49152"
    counts_per_force: float = 1_000_000.0
    counts_per_torque: float = 1_000_000.0
    restart_after: float = 0.1
    bind: str = "0.0.0.0"
    local_port: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.address, str) or not self.address:
            raise ConfigError("wrench.netft.address", self.address, "expected HOST[:PORT]")
        for name in ("counts_per_force", "counts_per_torque", "restart_after"):
            _check_number(f"wrench.netft.{name}", getattr(self, name), positive=True)
        if isinstance(self.local_port, bool) or not (
            isinstance(self.local_port, int) and 0 <= self.local_port <= 65535
        ):
            raise ConfigError("wrench.netft.local_port", self.local_port, "must be in 0..65535")


@dataclass(frozen=True)
class WrenchConfig:
    """Settings of the contact estimation (SI units; defaults in the module docstring).

    Attributes:
        source: Where the contact wrench comes from: ``"torque"`` (EGM ``torqueRef``
            through the momentum observer; RobotWare 7 at External Motion Interface level
            Raw), ``"egm_force"`` (EGM ``measuredForce``, ABB's Force Control option),
            ``"netft"`` (an ATI Net F/T or OnRobot HEX over RDT, ``[wrench.netft]``) or
            ``"none"`` (no contact estimate).
        observer_gain: Momentum-observer gains ``K_O`` (7,) [1/s], chain order.
        nominal_period: Expected cycle time ``T`` [s]; ``K_O·T < 1`` is required.
        max_gap: A cycle longer than this re-anchors the observer and clears the estimate [s].
        friction_viscous: ``F_v`` (7,) [N·m·s/rad], ≥ 0.
        friction_coulomb: ``F_c`` (7,) [N·m], ≥ 0.
        friction_speed_scale: ``v_s`` of the tanh Coulomb model [rad/s], > 0.
        joint_deadzone: Soft dead zone on each residual ``r_i`` (7,) [N·m], ≥ 0; set it to the
            Coulomb uncertainty near zero speed.
        damping: λ of the damped pseudo-inverse of ``Jᵀ`` (Jacobian singular-value units), ≥ 0.
        force_deadzone: Radius of the soft dead zone on ``‖force‖`` [N], ≥ 0.
        moment_deadzone: Radius of the soft dead zone on ``‖moment‖`` [N·m], ≥ 0.
        contact_release_ratio: Contact ends below this fraction of the dead zones, in (0, 1].
        contact_enter_cycles: Consecutive cycles above a dead zone to enter contact, ≥ 1.
        contact_exit_cycles: Consecutive cycles below the release level to leave contact, ≥ 1.
        lowpass_cutoff: Cut-off of the first-order low-pass on ``F̂`` [Hz]; 0 disables it.
        virtual_mass: ``m_v`` [kg], > 0.
        virtual_inertia: ``I_v`` [kg·m²], > 0.
        max_linear_accel: Saturation of ``‖a_dist‖`` [m/s²], > 0.
        max_angular_accel: Saturation of ``‖α_dist‖`` [rad/s²], > 0.
        axis_mask: Enable flags of ``(x, y, z, rx, ry, rz)`` of the disturbance (base axes).
        sensor: The force/torque sensor of ``"egm_force"`` and ``"netft"``
            (``[wrench.sensor]``, :class:`WrenchSensorConfig`).
        netft: The RDT sensor's link (``[wrench.netft]``, :class:`NetFtConfig`).
    """

    source: WrenchSource = "torque"
    observer_gain: tuple[float, ...] = field(default_factory=lambda: _seven(50.0))
    nominal_period: float = 0.004
    max_gap: float = 0.1
    friction_viscous: tuple[float, ...] = field(default_factory=lambda: _seven(0.0))
    friction_coulomb: tuple[float, ...] = field(default_factory=lambda: _seven(0.0))
    friction_speed_scale: float = 0.005
    joint_deadzone: tuple[float, ...] = field(default_factory=lambda: _seven(0.0))
    damping: float = 0.01
    force_deadzone: float = 3.0
    moment_deadzone: float = 0.3
    contact_release_ratio: float = 0.5
    contact_enter_cycles: int = 2
    contact_exit_cycles: int = 25
    lowpass_cutoff: float = 0.0
    virtual_mass: float = 2.0
    virtual_inertia: float = 0.05
    max_linear_accel: float = 2.0
    max_angular_accel: float = 6.0
    axis_mask: tuple[bool, ...] = (True, True, True, True, True, True)
    sensor: WrenchSensorConfig = field(default_factory=WrenchSensorConfig)
    netft: NetFtConfig = field(default_factory=NetFtConfig)

    def __post_init__(self) -> None:
        if self.source not in WRENCH_SOURCES:
            raise ConfigError("wrench.source", self.source, f"must be one of {WRENCH_SOURCES}")
        if not isinstance(self.sensor, WrenchSensorConfig):
            raise ConfigError("wrench.sensor", self.sensor, "must be a WrenchSensorConfig")
        if not isinstance(self.netft, NetFtConfig):
            raise ConfigError("wrench.netft", self.netft, "must be a NetFtConfig")
        positive = (
            "nominal_period",
            "max_gap",
            "friction_speed_scale",
            "virtual_mass",
            "virtual_inertia",
            "max_linear_accel",
            "max_angular_accel",
        )
        non_negative = ("damping", "force_deadzone", "moment_deadzone", "lowpass_cutoff")
        for name in positive + non_negative:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"wrench.{name}", value, "must be a number")
            if not math.isfinite(value):
                raise ConfigError(f"wrench.{name}", value, "must be finite")
            if name in positive and value <= 0.0:
                raise ConfigError(f"wrench.{name}", value, "must be > 0")
            if value < 0.0:
                raise ConfigError(f"wrench.{name}", value, "must be >= 0")
        for name in ("observer_gain", "friction_viscous", "friction_coulomb", "joint_deadzone"):
            values = getattr(self, name)
            if not isinstance(values, tuple) or len(values) != 7:
                raise ConfigError(f"wrench.{name}", values, "must be a tuple of 7 numbers")
            for v in values:
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise ConfigError(f"wrench.{name}", values, "entries must be finite numbers")
                if name == "observer_gain" and v <= 0.0:
                    raise ConfigError(f"wrench.{name}", values, "entries must be > 0")
                if v < 0.0:
                    raise ConfigError(f"wrench.{name}", values, "entries must be >= 0")
        worst = max(self.observer_gain) * self.nominal_period
        if worst >= 1.0:
            raise ConfigError(
                "wrench.observer_gain",
                self.observer_gain,
                f"K_O*T = {worst:.3g} must be < 1 (T = nominal_period)",
            )
        if self.max_gap < self.nominal_period:
            raise ConfigError("wrench.max_gap", self.max_gap, "must be >= nominal_period")
        if not 0.0 < self.contact_release_ratio <= 1.0:
            raise ConfigError(
                "wrench.contact_release_ratio", self.contact_release_ratio, "must be in (0, 1]"
            )
        for name in ("contact_enter_cycles", "contact_exit_cycles"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"wrench.{name}", value, "must be an integer >= 1")
        mask = self.axis_mask
        if (
            not isinstance(mask, tuple)
            or len(mask) != 6
            or not all(isinstance(m, bool) for m in mask)
        ):
            raise ConfigError("wrench.axis_mask", mask, "must be a tuple of 6 booleans")


class EstimateStatus(enum.Enum):
    """How a :class:`ContactEstimate` came about."""

    OK = "ok"
    """A normal observer update."""
    RESYNCED = "resynced"
    """First sample, explicit reset or a gap longer than ``max_gap``: estimate cleared."""
    REJECTED = "rejected"
    """Invalid input (non-finite, wrong length, ``dt <= 0``) or a model failure: the previous
    estimate is returned unchanged with this flag, and the state is untouched."""


_OK = EstimateStatus.OK


@dataclass(frozen=True)
class ContactEstimate:
    """One cycle's contact estimate; arrays are read-only copies.

    Attributes:
        wrench: Raw ``F̂ = [force (N); moment (N·m)]`` on the robot at tool0, base axes (6,).
        wrench_filtered: ``F̂`` after the low-pass and the soft dead zones (6,).
        tau_external: ``τ̂_ext`` after the joint dead zone (7,) [N·m], chain order.
        in_contact: Hysteresis decision on the low-passed wrench.
        residual: ``‖τ̂_ext − Jᵀ F̂‖`` [N·m]: model error or a contact away from tool0.
        accel_disturbance: ``[a_dist (m/s²); α_dist (rad/s²)]`` to add to ``ÿ_r``, ``ω̇_r`` (6,).
        saturated: Whether ``a_dist`` or ``α_dist`` was limited.
        status: See :class:`EstimateStatus`.
    """

    wrench: FloatArray
    wrench_filtered: FloatArray
    tau_external: FloatArray
    in_contact: bool
    residual: float
    accel_disturbance: FloatArray
    saturated: bool
    status: EstimateStatus


def _frozen(values: FloatArray) -> FloatArray:
    out = np.array(values, dtype=np.float64)
    out.setflags(write=False)
    return out


def _frozen_list(values: list[float]) -> FloatArray:
    out = np.array(values)
    out.setflags(write=False)
    return out


def _deadzone_scale(norm: float, radius: float) -> float:
    """Factor of :func:`soft_deadzone_norm`: ``(‖v‖ − r) / ‖v‖`` outside, 0 inside."""
    return 0.0 if norm <= radius else (norm - radius) / norm


def _saturate(values: list[float], start: int, limit: float) -> bool:
    """:func:`saturate_norm` in place on ``values[start : start + 3]``; True if scaled."""
    x, y, z = values[start], values[start + 1], values[start + 2]
    norm = math.sqrt(x * x + y * y + z * z)
    if norm <= limit:
        return False
    scale = limit / norm
    values[start : start + 3] = [x * scale, y * scale, z * scale]
    return True


def friction_torque(
    qd: FloatArray, viscous: FloatArray, coulomb: FloatArray, speed_scale: float
) -> FloatArray:
    """Friction model ``τ̂_f = F_v q̇ + F_c tanh(q̇ / v_s)`` (7,) [N·m]: viscous plus smoothed Coulomb.

    Args:
        qd: Joint speeds (7,) [rad/s].
        viscous: ``F_v`` (7,) [N·m·s/rad].
        coulomb: ``F_c`` (7,) [N·m].
        speed_scale: ``v_s`` [rad/s], > 0.
    """
    result: FloatArray = viscous * qd + coulomb * np.tanh(qd / speed_scale)
    return result


def soft_deadzone_norm(vector: FloatArray, radius: float) -> FloatArray:
    """Shrink ``‖vector‖`` by ``radius`` keeping the direction; zero inside (continuous).

    Args:
        vector: Any vector, e.g. a force (3,) [N].
        radius: Dead-zone radius, ≥ 0, in the vector's unit.
    """
    norm = math.sqrt(float(vector @ vector))
    if norm <= radius:
        return vector * 0.0
    result: FloatArray = vector * ((norm - radius) / norm)
    return result


def saturate_norm(vector: FloatArray, limit: float) -> tuple[FloatArray, bool]:
    """Scale ``vector`` down to ``‖vector‖ ≤ limit`` keeping its direction.

    Returns:
        ``(limited vector, whether it was scaled)``.
    """
    norm = math.sqrt(float(vector @ vector))
    if norm <= limit:
        return vector, False
    return vector * (limit / norm), True


class WrenchStages:
    """The stages after the contact wrench, shared by every source (module docstring)::

        F̂_f    = first-order low-pass(F̂)                    optional
        F̂_dz   = soft dead zone on ‖force‖ and on ‖moment‖   direction kept
        a_dist = sat(mask · F̂_dz,force / m_v),   α_dist = sat(mask · F̂_dz,moment / I_v)

    plus the contact hysteresis on ``‖F̂_f‖``. :class:`ContactEstimator` feeds it the wrench of
    the momentum observer, :class:`SensorContactEstimator` that of a force/torque sensor.
    Plain arithmetic on six floats; never raises for finite input.

    Args:
        config: Validated settings (dead zones, hysteresis, low-pass, virtual mass, limits).
    """

    def __init__(self, config: WrenchConfig) -> None:
        self._config = config
        # Axis mask and virtual mass / inertia in one gain: a_dist = mask · F̂_dz / (m_v | I_v).
        gain = np.array(config.axis_mask, dtype=np.float64) * np.array(
            [1.0 / config.virtual_mass] * 3 + [1.0 / config.virtual_inertia] * 3
        )
        self._accel_gain_list: list[float] = gain.tolist()
        # The settings of the compiled path (egm_dmp.robot.compiled's _stages), in its order.
        self._kernel_config = np.array(
            [
                config.lowpass_cutoff,
                config.force_deadzone,
                config.moment_deadzone,
                config.contact_release_ratio,
                config.contact_enter_cycles,
                config.contact_exit_cycles,
                config.max_linear_accel,
                config.max_angular_accel,
                *self._accel_gain_list,
            ]
        )
        self._wrench_lowpass = np.zeros(6)
        self._above = 0
        self._below = 0
        self._in_contact = False

    @property
    def in_contact(self) -> bool:
        """The latest contact decision."""
        return self._in_contact

    def clear(self) -> None:
        """Forget the low-pass state and the contact decision."""
        self._wrench_lowpass[:] = 0.0
        self._above = 0
        self._below = 0
        self._in_contact = False

    def update(
        self,
        wrench: FloatArray,
        dt: float,
        tau_external: Sequence[float] | FloatArray,
        residual: float,
    ) -> ContactEstimate:
        """One cycle from the contact wrench ``F̂`` (6,) on the robot at tool0, base axes.

        Args:
            wrench: ``F̂`` [N, N·m], finite; kept (made read-only) in the estimate.
            dt: Time since the previous update [s], > 0 (the low-pass step).
            tau_external: The joint torques of the contact (7 values) for the estimate
                (copied).
            residual: The fit residual for the estimate [N·m].
        """
        if jit.use_compiled:
            return self._compiled_update(wrench, dt, tau_external, residual)
        cfg = self._config
        lowpass = self._wrench_lowpass
        if cfg.lowpass_cutoff > 0.0:
            alpha = 1.0 - math.exp(-2.0 * math.pi * cfg.lowpass_cutoff * dt)
            lowpass += alpha * (wrench - lowpass)
        else:
            lowpass[:] = wrench
        # Per-axis arithmetic on six floats: soft dead zones on ‖force‖ and ‖moment‖ (as
        # soft_deadzone_norm), the gain, and the saturations (as saturate_norm).
        fx, fy, fz, mx, my, mz = lowpass.tolist()
        force_norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        moment_norm = math.sqrt(mx * mx + my * my + mz * mz)
        self._update_contact(force_norm, moment_norm)
        f_scale = _deadzone_scale(force_norm, cfg.force_deadzone)
        m_scale = _deadzone_scale(moment_norm, cfg.moment_deadzone)
        filtered = [
            fx * f_scale,
            fy * f_scale,
            fz * f_scale,
            mx * m_scale,
            my * m_scale,
            mz * m_scale,
        ]
        g0, g1, g2, g3, g4, g5 = self._accel_gain_list
        accel = [
            filtered[0] * g0,
            filtered[1] * g1,
            filtered[2] * g2,
            filtered[3] * g3,
            filtered[4] * g4,
            filtered[5] * g5,
        ]
        sat_lin = _saturate(accel, 0, cfg.max_linear_accel)
        sat_ang = _saturate(accel, 3, cfg.max_angular_accel)
        wrench.setflags(write=False)
        # Filtered wrench, disturbance and τ̂_ext: read-only views of one buffer.
        out = _frozen_list(filtered + accel + list(tau_external))
        return ContactEstimate(
            wrench=wrench,
            wrench_filtered=out[:6],
            tau_external=out[12:],
            in_contact=self._in_contact,
            residual=residual,
            accel_disturbance=out[6:12],
            saturated=sat_lin or sat_ang,
            status=EstimateStatus.OK,
        )

    def _compiled_update(
        self,
        wrench: FloatArray,
        dt: float,
        tau_external: Sequence[float] | FloatArray,
        residual: float,
    ) -> ContactEstimate:
        """:meth:`update` through :data:`egm_dmp.robot.compiled.STAGES`."""
        out = np.empty(19)
        tau = tau_external if isinstance(tau_external, np.ndarray) else np.array(tau_external)
        above, below, in_contact, saturated = compiled.STAGES.fn(
            wrench, dt, self._kernel_config, self._wrench_lowpass, self._above, self._below,
            self._in_contact, tau, out,
        )  # fmt: skip
        return self._estimate(wrench, out, above, below, in_contact, saturated, residual)

    def _estimate(
        self,
        wrench: FloatArray,
        out: FloatArray,
        above: int,
        below: int,
        in_contact: bool,
        saturated: bool,
        residual: float,
    ) -> ContactEstimate:
        """The estimate of a compiled update (``out``: the filtered wrench, the disturbance,
        τ̂_ext), with the contact counters it returned."""
        self._above = above
        self._below = below
        self._in_contact = in_contact
        wrench.setflags(write=False)
        out.setflags(write=False)
        # Assembled without the frozen dataclass's __init__ (egm_dmp.dmp.jit.assemble).
        return jit.assemble(
            ContactEstimate,
            {
                "wrench": wrench,
                "wrench_filtered": out[:6],
                "tau_external": out[12:],
                "in_contact": in_contact,
                "residual": residual,
                "accel_disturbance": out[6:12],
                "saturated": saturated,
                "status": _OK,
            },
        )

    def _update_contact(self, force_norm: float, moment_norm: float) -> None:
        cfg = self._config
        above = force_norm > cfg.force_deadzone or moment_norm > cfg.moment_deadzone
        ratio = cfg.contact_release_ratio
        # <=: with a zero dead zone a zero wrench must still release the contact.
        below = (
            force_norm <= ratio * cfg.force_deadzone and moment_norm <= ratio * cfg.moment_deadzone
        )
        self._above = self._above + 1 if above else 0
        self._below = self._below + 1 if below else 0
        if not self._in_contact and self._above >= cfg.contact_enter_cycles:
            self._in_contact = True
        elif self._in_contact and self._below >= cfg.contact_exit_cycles:
            self._in_contact = False


def cleared_estimate() -> ContactEstimate:
    """An estimate of no contact: zero wrench and disturbance, status ``RESYNCED``."""
    zero6 = _frozen(np.zeros(6))
    return ContactEstimate(
        wrench=zero6,
        wrench_filtered=zero6,
        tau_external=_frozen(np.zeros(7)),
        in_contact=False,
        residual=0.0,
        accel_disturbance=zero6,
        saturated=False,
        status=EstimateStatus.RESYNCED,
    )


class ContactEstimator:
    """Per-cycle contact wrench and load-disturbance estimation for one arm, from joint torques.

    Real-time contract: :meth:`update` is called once per EGM sample; it never raises (bad input
    or a model failure returns the previous estimate with ``status = REJECTED`` and leaves the
    state untouched). It allocates only its small result arrays.

    Args:
        model: The arm model; ``J``, ``M``, ``C``, ``g`` in chain order.
        config: Validated settings.

    Raises:
        ConfigError: ``config`` is not a :class:`WrenchConfig`.

    Attributes:
        rejected_count: Number of rejected updates since construction.
        resync_count: Number of re-anchorings (first sample, gaps, resets).
    """

    def __init__(self, model: ArmModel, config: WrenchConfig) -> None:
        if not isinstance(config, WrenchConfig):
            raise ConfigError("wrench", config, "must be a WrenchConfig")
        self._model = model
        self._config = config
        self._observer = MomentumObserver(model, np.array(config.observer_gain), config.max_gap)
        self._stages = WrenchStages(config)
        self._viscous = np.array(config.friction_viscous)
        self._coulomb = np.array(config.friction_coulomb)
        self._joint_deadzone = np.array(config.joint_deadzone)
        self._damping_sq_eye = config.damping**2 * np.eye(6)
        self._damping_sq = config.damping**2
        self._has_friction = bool(self._viscous.any() or self._coulomb.any())
        self._has_joint_deadzone = bool(self._joint_deadzone.any())
        self._tau = np.empty(7)
        self._tau_ext = np.empty(7)
        self.rejected_count = 0
        self.resync_count = 0
        self._last = cleared_estimate()
        # An update made by a fused kernel outside (egm_dmp.control.compiled's CYCLE): its
        # estimate, kept in that kernel's buffer until someone asks (:meth:`defer`).
        self._deferred: FloatArray | None = None

    @property
    def config(self) -> WrenchConfig:
        """The settings in use."""
        return self._config

    @property
    def last(self) -> ContactEstimate:
        """The latest estimate (a cleared one before the first update)."""
        if self._deferred is not None:
            self._settle()
        return self._last

    @property
    def observer(self) -> MomentumObserver:
        """The momentum observer."""
        return self._observer

    @property
    def stages(self) -> WrenchStages:
        """The stages after the wrench."""
        return self._stages

    def defer(self, buffer: FloatArray) -> None:
        """Take an update made outside, on the observer's and the stages' own arrays, whose
        estimate is in ``buffer``: the raw wrench (6), the filtered wrench (6), the
        disturbance (6), τ̂_ext (7), then in contact, the fit residual, saturated, and the
        hysteresis counters above and below. The estimate (:attr:`last`) and the counters
        are taken from it when next needed; until then ``buffer`` must not change except
        by such an update. While deferred, the stages' counters are read from ``buffer``
        (:meth:`deferred_counters`)."""
        self._deferred = buffer

    def deferred_counters(self, buffer: FloatArray) -> None:
        """Write the stages' contact state into ``buffer`` (the layout of :meth:`defer`)
        unless an update deferred to it is pending (then it is there already)."""
        if self._deferred is buffer:
            return
        if self._deferred is not None:
            self._settle()
        st = self._stages
        buffer[25] = 1.0 if st._in_contact else 0.0
        buffer[28] = st._above
        buffer[29] = st._below

    def _settle(self) -> None:
        """The deferred update's estimate and counters, taken from its buffer."""
        buf = self._deferred
        assert buf is not None
        self._deferred = None
        values = buf[:30].copy()
        st = self._stages
        st._in_contact = bool(values[25] != 0.0)
        st._above = int(values[28])
        st._below = int(values[29])
        values.setflags(write=False)
        self._last = ContactEstimate(
            wrench=values[0:6],
            wrench_filtered=values[6:12],
            tau_external=values[18:25],
            in_contact=st._in_contact,
            residual=float(values[26]),
            accel_disturbance=values[12:18],
            saturated=bool(values[27] != 0.0),
            status=_OK,
        )

    def _clear(self) -> None:
        if self._deferred is not None:
            self._settle()
        self._stages.clear()
        self.resync_count += 1
        self._last = cleared_estimate()

    def reset(self, q: FloatArray, qd: FloatArray) -> None:
        """Re-anchor the observer at ``(q, q̇)`` and clear the estimate and contact state.

        Args:
            q: Joint positions (7,) [rad], finite.
            qd: Joint speeds (7,) [rad/s], finite.

        Raises:
            ValueError: ``q`` or ``qd`` is not a finite (7,) vector.
            ModelError: The model failed.
        """
        q_arr, qd_arr = np.asarray(q, dtype=np.float64), np.asarray(qd, dtype=np.float64)
        for name, arr in (("q", q_arr), ("qd", qd_arr)):
            if arr.shape != (7,) or not np.isfinite(arr).all():
                raise ValueError(f"{name} must be a finite (7,) vector, got {arr!r}")
        self._observer.reset(q_arr, qd_arr)
        self._clear()

    def _reject(self) -> ContactEstimate:
        self.rejected_count += 1
        if self._deferred is not None:
            self._settle()
        if self._last.status is not EstimateStatus.REJECTED:
            self._last = dataclasses.replace(self._last, status=EstimateStatus.REJECTED)
        return self._last

    def update(
        self,
        q: FloatArray,
        qd: FloatArray,
        tau_measured: FloatArray,
        dt: float,
        *,
        jacobian: FloatArray | None = None,
    ) -> ContactEstimate:
        """One cycle: measured joint state and torques in, contact estimate out.

        Args:
            q: Joint positions (7,) [rad], chain order.
            qd: Joint speeds (7,) [rad/s] (e.g. a filtered finite difference of ``q``).
            tau_measured: Motor torques ``τ_m`` (7,) [N·m] (EGM ``torqueRef`` after decoding).
            dt: Measured time since the previous sample [s].
            jacobian: ``J(q)`` (6, 7) if the caller already has it (read only), else
                computed here.

        Returns:
            The new estimate, or the previous one flagged ``REJECTED`` on invalid input.
        """
        if self._deferred is not None:
            self._settle()
        try:
            q_arr = np.asarray(q, dtype=np.float64)
            qd_arr = np.asarray(qd, dtype=np.float64)
            tau_arr = np.asarray(tau_measured, dtype=np.float64)
            dt_f = float(dt)
        except (TypeError, ValueError):
            return self._reject()
        if q_arr.shape != (7,) or qd_arr.shape != (7,) or tau_arr.shape != (7,):
            return self._reject()
        # One finiteness test for all inputs: a NaN or ±inf anywhere makes the sum non-finite
        # (so does an overflow from |x| ~ 1e308, which is no valid input either). Python's
        # sum over tolist() is cheaper than three numpy reductions on seven values.
        if not (
            dt_f > 0.0
            and math.isfinite(
                dt_f + sum(q_arr.tolist()) + sum(qd_arr.tolist()) + sum(tau_arr.tolist())
            )
        ):
            return self._reject()
        cfg = self._config
        tau = self._tau
        if self._has_friction:
            np.subtract(
                tau_arr,
                friction_torque(qd_arr, self._viscous, self._coulomb, cfg.friction_speed_scale),
                out=tau,
            )
        elif jit.use_compiled:
            tau = tau_arr  # the observer only reads it
        else:
            tau[:] = tau_arr
        observer = self._observer
        try:
            # J first: the observer mutates its state only after its own model calls succeeded,
            # so a failure anywhere leaves the state as it was.
            jac = self._model.jacobian(q_arr) if jacobian is None else jacobian
            updated = observer.update(q_arr, qd_arr, tau, dt_f)
        except (EgmDmpError, ValueError):
            return self._reject()
        if not updated:
            self._clear()
            return self._last
        residual = observer.residual
        tau_ext = self._tau_ext
        if jit.use_compiled:
            fast = self._compiled_finish(jac, residual, dt_f)
            if fast is not None:
                self._last = fast
                return fast
        if self._has_joint_deadzone:
            # Soft per-joint dead zone: sign(r)·max(|r| − d, 0), continuous at the edge.
            np.abs(residual, out=tau_ext)
            tau_ext -= self._joint_deadzone
            np.maximum(tau_ext, 0.0, out=tau_ext)
            tau_ext *= np.sign(residual)
        else:
            tau_ext[:] = residual
        wrench = self._solve_wrench(jac, tau_ext)
        if wrench is None:
            return self._reject()
        misfit = tau_ext - jac.T @ wrench
        fit_error = math.sqrt(float(misfit @ misfit))
        self._last = self._stages.update(wrench, dt_f, tau_ext.tolist(), fit_error)
        return self._last

    def _compiled_finish(
        self, jac: FloatArray, residual: FloatArray, dt: float
    ) -> ContactEstimate | None:
        """The rest of :meth:`update` in one compiled call (:data:`egm_dmp.robot.compiled.CONTACT`).

        None leaves the case to the NumPy code, with the stages untouched: J Jᵀ + λ² I not
        positive definite (λ = 0 at a singularity, where the LU solve decides), or a J that
        is not a (6, 7) float64 array.
        """
        st = self._stages
        wrench = np.empty(6)
        out = np.empty(19)
        result = compiled.CONTACT.call(
            jac, residual, self._joint_deadzone, self._has_joint_deadzone,
            self._damping_sq, self._tau_ext, wrench, dt, st._kernel_config,
            st._wrench_lowpass, st._above, st._below, st._in_contact, out,
        )  # fmt: skip
        if result is jit.FALLBACK:
            return None
        fit, above, below, in_contact, saturated = result
        if fit < 0.0:
            return None
        return st._estimate(wrench, out, above, below, in_contact, saturated, fit)

    def _solve_wrench(self, jac: FloatArray, tau_ext: FloatArray) -> FloatArray | None:
        """``F̂ = (J Jᵀ + λ² I₆)⁻¹ J τ̂_ext``, or None if the system is singular.

        A Cholesky factorisation (Eigen, through Pinocchio's eigenpy) is a fifth of the
        cost of ``np.linalg.solve``; the matrix is positive definite for λ > 0. When it
        is not (λ = 0 at a singularity), the LU solve decides as before.
        """
        gram = jac @ jac.T
        gram += self._damping_sq_eye
        rhs = jac @ tau_ext
        llt = eigenpy.LLT(gram)
        if llt.info() == _SUCCESS:
            solved: FloatArray = llt.solve(rhs)
            return solved
        try:
            return np.asarray(np.linalg.solve(gram, rhs), dtype=np.float64)
        except np.linalg.LinAlgError:
            return None


class SensorContactEstimator:
    """Per-cycle contact wrench and load disturbance from a force/torque sensor's readings.

    The reading (sensor frame, about the sensor origin) goes through
    :class:`~egm_dmp.robot.sensor_wrench.SensorWrench` (bias, tool weight at the measured
    orientation, moment moved to tool0, base axes) and then the same :class:`WrenchStages` as
    the torque observer's wrench. The caller decides when to tare (while the arm holds and
    nothing touches the tool) and never passes a stale or rejected reading.

    Args:
        config: Validated settings; ``config.sensor`` describes the sensor.
        gravity: Gravity in base axes (3,) [m/s²]
            (:attr:`egm_dmp.robot.kinematics.ArmModel.gravity_vector`).

    Attributes:
        tares: Tares finished since construction.
        tare_bias: The bias of the latest tare (6,), sensor frame, or None.
    """

    def __init__(self, config: WrenchConfig, gravity: FloatArray) -> None:
        if not isinstance(config, WrenchConfig):
            raise ConfigError("wrench", config, "must be a WrenchConfig")
        self._config = config
        self._gravity = np.array(gravity, dtype=np.float64)
        self._stages = WrenchStages(config)
        self._zero7 = np.zeros(7)
        self._zero7.setflags(write=False)
        self._sensor = self._new_sensor()
        self._tared = False
        self.tares = 0
        self.tare_bias: FloatArray | None = None
        self._last = cleared_estimate()

    def _new_sensor(self) -> SensorWrench:
        s = self._config.sensor
        return SensorWrench(s.pose, s.tool_mass, s.tool_com, self._gravity)

    @property
    def config(self) -> WrenchConfig:
        """The settings in use."""
        return self._config

    @property
    def last(self) -> ContactEstimate:
        """The latest estimate (a cleared one before the first update)."""
        return self._last

    @property
    def tared(self) -> bool:
        """True once a tare finished since the last :meth:`reset`."""
        return self._tared

    @property
    def tare_samples(self) -> int:
        """Readings in the running tare."""
        return self._sensor.tare_samples

    def reset(self, *, untare: bool) -> None:
        """Clear the estimate and the contact state; with ``untare``, drop the bias too
        (a new session that tares again)."""
        if untare:
            self._sensor = self._new_sensor()
            self._tared = False
        self._stages.clear()
        self._last = cleared_estimate()

    def add_tare_sample(self, raw: FloatArray, R_base_tool0: FloatArray) -> None:
        """Add a reading taken while nothing touches the tool to the running tare.

        Raises:
            ValueError: ``raw`` is not 6 finite numbers.
        """
        self._sensor.add_tare_sample(raw, R_base_tool0)

    def finish_tare(self) -> FloatArray:
        """Set the bias from the running tare (:meth:`SensorWrench.finish_tare`).

        Raises:
            ValueError: no sample was added.
        """
        bias = self._sensor.finish_tare()
        self._tared = True
        self.tares += 1
        self.tare_bias = bias
        return bias

    def update(self, raw: FloatArray, R_base_tool0: FloatArray, dt: float) -> ContactEstimate:
        """One cycle from a valid reading (6,) and the measured tool0 orientation (3, 3).

        ``tau_external`` of the estimate is zero (no joint-space estimate) and ``residual``
        0. A non-finite result (it cannot come from finite input) clears the estimate.
        """
        wrench = self._sensor.to_tool0_base(raw, R_base_tool0)
        if not math.isfinite(sum(wrench.tolist())) or not dt > 0.0:
            self._stages.clear()
            self._last = cleared_estimate()
            return self._last
        self._last = self._stages.update(wrench, dt, self._zero7, 0.0)
        return self._last
