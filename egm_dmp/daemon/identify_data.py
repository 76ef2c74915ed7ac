"""What a friction identification takes and gives: its settings, the recording of the
robot's answers to the excitation, and the fit (:mod:`egm_dmp.daemon.identify` runs it)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from egm_dmp.control.excitation import Excitation, ExcitationConfig
from egm_dmp.errors import ConfigError
from egm_dmp.robot.friction import FrictionFit

__all__ = ["IdentifyRecording", "IdentifyResult", "IdentifySettings"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class IdentifySettings:
    """Settings of an identification run (SI units).

    Attributes:
        excitation: Shape of the motion.
        settle_time: Part of each constant-speed window left out at its start [s]; longer
            than the robot's lag plus the servo's settling.
        connect_timeout: Wait for the first ``EgmRobot`` [s].
        silence_timeout: Silence of the robot that ends the run [s].
        max_duration: Bound on the whole run, wall clock [s].
        return_tolerance: Largest ``|q − q0|`` per joint accepted as "back at the start" [rad].
        return_timeout: Longest extra hold after the plan to get there [s].
        relative_tolerance: Accepted fit uncertainty, fraction of the friction torque.
        absolute_tolerance: Accepted fit uncertainty whatever the friction [N·m].
    """

    excitation: ExcitationConfig = field(default_factory=ExcitationConfig)
    settle_time: float = 0.25
    connect_timeout: float = 10.0
    silence_timeout: float = 1.0
    max_duration: float = 110.0
    return_tolerance: float = 0.005
    return_timeout: float = 3.0
    relative_tolerance: float = 0.1
    absolute_tolerance: float = 0.01

    def __post_init__(self) -> None:
        for name in (
            "settle_time",
            "connect_timeout",
            "silence_timeout",
            "max_duration",
            "return_tolerance",
            "return_timeout",
            "relative_tolerance",
            "absolute_tolerance",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"identify.{name}", value, "must be finite and >= 0")
        for name in ("connect_timeout", "silence_timeout", "max_duration"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"identify.{name}", getattr(self, name), "must be > 0")


@dataclass(frozen=True)
class IdentifyRecording:
    """What the robot reported during the excitation, chain order.

    Attributes:
        arm: The arm.
        plan: The excitation that was streamed.
        t: Robot clock since the first message (N,) [s].
        q: Measured joints (N, 7) [rad].
        tau: ``torqueRef`` (N, 7) [N·m].
        q_ref: Reference sent in reply to each sample (N, 7) [rad].
        window: Window label per sample and joint (N, 7), -1 outside (settle left out).
        q_final: Measured joints at the end [rad].
        datagrams: Valid messages received.
        rejected: Invalid datagrams (no reply).
        not_current: Duplicate or stale messages (answered, not recorded).
        missing_torque: Current messages without ``torqueRef`` (not recorded).
        no_clock: Messages without a robot clock (the nominal period was assumed).
        wall_time: Wall-clock time from the first message to the end [s].
    """

    arm: str
    plan: Excitation
    t: FloatArray
    q: FloatArray
    tau: FloatArray
    q_ref: FloatArray
    window: NDArray[np.int64]
    q_final: FloatArray
    datagrams: int
    rejected: int
    not_current: int
    missing_torque: int
    no_clock: int
    wall_time: float

    @property
    def return_error(self) -> float:
        """Largest ``|q_final − q0|`` over the joints [rad]."""
        return float(np.max(np.abs(self.q_final - self.plan.q0)))


@dataclass(frozen=True)
class IdentifyResult:
    """A finished identification.

    Attributes:
        recording: The data.
        fit: The friction fit.
    """

    recording: IdentifyRecording
    fit: FrictionFit
