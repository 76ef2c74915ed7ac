"""Telemetry rows -> the plain values of the ROS 2 messages (no ROS import).

Both the rosbag2 export and the live bridge fill their messages from these, so a bag
and a live graph carry the same numbers.

* Stamps are the robot's clock (telemetry ``t_robot``, the EGM feedback time).
* Joint names are the URDF's, in chain order; positions are the measured ones
  (``q_meas``), velocities the backward difference of consecutive measured positions
  over the robot's clock (EGM feedback carries no joint velocity; the first sample of a
  stream, and a sample after a gap of the clock, report 0). Effort stays empty: the
  controller sends position and velocity references, never torques.
* Quaternions are ROS's (x, y, z, w); the telemetry's are (w, x, y, z).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from egm_dmp.control.telemetry import ARM_NAMES, Mode, TelemetryLayout
from egm_dmp.dmp import quaternion as quat
from egm_dmp.robot.kinematics import joint_names

__all__ = [
    "ArmSample",
    "VelocityEstimator",
    "arm_name",
    "diagnostic_values",
    "event_json",
    "sample",
    "stamp",
]

FloatArray = npt.NDArray[np.float64]


def stamp(t_robot: float) -> tuple[int, int]:
    """Robot time [s] -> (sec, nanosec) of a ``builtin_interfaces/Time``."""
    ns = round(t_robot * 1e9) if math.isfinite(t_robot) and t_robot > 0 else 0
    return ns // 1_000_000_000, ns % 1_000_000_000


def arm_name(row: FloatArray, layout: TelemetryLayout) -> str:
    """The arm a telemetry row belongs to."""
    index = int(row[layout.index("arm")])
    return ARM_NAMES[index] if 0 <= index < len(ARM_NAMES) else ARM_NAMES[0]


@dataclass(frozen=True)
class ArmSample:
    """What one telemetry row says, in ROS conventions.

    Attributes:
        arm: Arm name.
        t_robot: Robot time [s].
        names: URDF joint names, chain order.
        q_meas: Measured joint positions [rad].
        q_ref: Joint position reference sent [rad].
        qd_ref: Joint velocity reference sent [rad/s].
        tcp: Measured TCP pose (x, y, z, qx, qy, qz, qw), or None if unknown.
        goal: Goal pose (same layout), or None if no DMP state.
        wrench: Estimated contact wrench (fx, fy, fz, mx, my, mz).
    """

    arm: str
    t_robot: float
    names: tuple[str, ...]
    q_meas: FloatArray
    q_ref: FloatArray
    qd_ref: FloatArray
    tcp: FloatArray | None
    goal: FloatArray | None
    wrench: FloatArray


def _is_unit(q: FloatArray) -> bool:
    return bool(np.all(np.isfinite(q))) and abs(float(q @ q) - 1.0) < 1e-3


def _pose(y: FloatArray, q_wxyz: FloatArray) -> FloatArray | None:
    if not (np.all(np.isfinite(y)) and _is_unit(q_wxyz)):
        return None
    return np.array([y[0], y[1], y[2], q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])


def sample(row: FloatArray, layout: TelemetryLayout) -> ArmSample:
    """One telemetry row -> its ROS values."""
    arm = arm_name(row, layout)
    y_c, q_c = row[layout.slice("y_c")], row[layout.slice("q_c")]
    goal = None
    if _is_unit(q_c):
        # d_cg = d(q_c conj(q_g)), so q_g = conj(exp(d_cg / 2)) q_c.
        q_g = quat.multiply(quat.conjugate(quat.exp_difference(row[layout.slice("d_cg")])), q_c)
        goal = _pose(y_c - row[layout.slice("yc_minus_g")], q_g)
    return ArmSample(
        arm=arm,
        t_robot=float(row[layout.index("t_robot")]),
        names=joint_names(arm),  # type: ignore[arg-type]
        q_meas=row[layout.slice("q_meas")].copy(),
        q_ref=row[layout.slice("q_ref")].copy(),
        qd_ref=row[layout.slice("qd_ref")].copy(),
        tcp=_pose(row[layout.slice("y_a")], row[layout.slice("q_a")]),
        goal=goal,
        wrench=row[layout.slice("wrench")].copy(),
    )


class VelocityEstimator:
    """Measured joint velocity per arm: backward difference over the robot's clock."""

    def __init__(self) -> None:
        self._last: dict[str, tuple[float, FloatArray]] = {}

    def __call__(self, s: ArmSample) -> FloatArray:
        last = self._last.get(s.arm)
        self._last[s.arm] = (s.t_robot, s.q_meas)
        if last is None:
            return np.zeros_like(s.q_meas)
        dt = s.t_robot - last[0]
        if not (0.0 < dt < 0.1):
            return np.zeros_like(s.q_meas)
        return (s.q_meas - last[1]) / dt


def diagnostic_values(
    row: FloatArray, layout: TelemetryLayout, contact_source: str
) -> dict[str, str]:
    """The key/value pairs of an arm's ``/diagnostics`` status (``contact_source``: the
    configured ``wrench.source``)."""
    mode = int(row[layout.index("mode")])
    try:
        mode_name = Mode(mode).name.lower()
    except ValueError:
        mode_name = str(mode)
    return {
        "mode": mode_name,
        "tau_a": f"{row[layout.index('tau_a')]:.6g}",
        "phase": f"{row[layout.index('x')]:.6g}",
        "contact": "1" if row[layout.index("contact")] > 0.5 else "0",
        "contact_source": contact_source,
        "rejected": str(int(row[layout.index("rejected_count")])),
        "late": str(int(row[layout.index("late_count")])),
        "saturated": "1" if row[layout.index("saturated")] > 0.5 else "0",
    }


def event_json(fields: Mapping[str, object]) -> str:
    """One ``/NS/events`` payload: a compact JSON object."""
    return json.dumps(dict(fields), separators=(",", ":"), sort_keys=True)
