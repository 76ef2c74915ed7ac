"""EGM datagrams of the simulated controller, built with the generated protobuf classes.

This module deliberately does **not** use ``egm_dmp.egm.codec``: it does its own unit and
axis-order conversions, so that a conversion bug in the codec shows up in loopback tests
instead of cancelling out. Conventions on the wire (``docs/egm-protocol.md``):

* joints in degrees, ABB axis order: ``joints = [q0, q1, q3, q4, q5, q6]`` and
  ``externalJoints = [q2]`` for the chain order ``q = [ax1, ax2, ax7, ax3, ax4, ax5, ax6]``;
* tool0 position in mm, quaternion ``u0`` = w, Euler [deg] with R = Rz(z)·Ry(y)·Rx(x);
* ``torqueRef.joints`` carries **7** values [N·m]: axes 1-6, then axis 7 as the 7th value
  (the project's documented extension; ABB limits repeated fields to 6 and does not say
  where YuMi's axis 7 goes);
* ``measuredForce`` (optional) carries the six values of a force/torque sensor
  ``(fx, fy, fz, tx, ty, tz)`` [N, N·m] in the RobotWare 7 layout (``fcActive = 1`` false,
  ``force = 2``) or, for a RobotWare 6 controller, the V1.1 layout (``force = 1``), which
  the generated RobotWare 7 class cannot write: those bytes are appended by hand to the
  serialized message (a protobuf field may come in any order). RobotWare 6 sends no
  ``torqueRef``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from google.protobuf.message import DecodeError
from numpy.typing import NDArray

from egm_dmp.egm import egm_pb2

__all__ = [
    "EgmRobotWriter",
    "RobotStatus",
    "SensorReference",
    "chain_from_wire",
    "euler_zyx_deg",
    "parse_sensor",
    "torque_to_wire",
    "v11_measured_force",
    "wire_from_chain",
]

FloatArray = NDArray[np.float64]

_DEG = 180.0 / math.pi
_RAD = math.pi / 180.0
#: Chain index of each wire value: joints[0..5] then externalJoints[0].
_WIRE_ORDER = (0, 1, 3, 4, 5, 6, 2)
#: EgmRobot.measuredForce: field 9, length-delimited.
_MEASURED_FORCE_TAG = bytes([(9 << 3) | 2])
#: V1.1 EgmMeasuredForce.force: field 1, wire type fixed64 (one tag per value, unpacked).
_V11_FORCE_TAG = (1 << 3) | 1
_V11_FORCE = struct.Struct("<" + "Bd" * 6)


def v11_measured_force(force: FloatArray) -> bytes:
    """The bytes of a RobotWare 6 (V1.1) ``measuredForce`` field of an EgmRobot, six values."""
    values = [float(v) for v in force]
    body = _V11_FORCE.pack(*(x for v in values for x in (_V11_FORCE_TAG, v)))
    return _MEASURED_FORCE_TAG + bytes([len(body)]) + body


def wire_from_chain(q: FloatArray) -> tuple[list[float], float]:
    """Chain order [rad] → (6 EGM joints [deg], axis 7 [deg])."""
    return [float(q[i]) * _DEG for i in _WIRE_ORDER[:6]], float(q[2]) * _DEG


def chain_from_wire(joints: list[float], axis7: float) -> FloatArray:
    """(6 EGM joints [deg], axis 7 [deg]) → chain order [rad], shape (7,)."""
    j = joints
    return np.array([j[0], j[1], axis7, j[2], j[3], j[4], j[5]], dtype=np.float64) * _RAD


def torque_to_wire(tau: FloatArray) -> list[float]:
    """Chain-order torques [N·m] → torqueRef order: axes 1-6, then axis 7."""
    return [float(tau[i]) for i in _WIRE_ORDER]


def euler_zyx_deg(rotation: FloatArray) -> tuple[float, float, float]:
    """ABB Euler angles (x, y, z) [deg] of a rotation matrix, R = Rz(z)·Ry(y)·Rx(x)."""
    r = rotation
    x = math.atan2(r[2, 1], r[2, 2])
    y = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    z = math.atan2(r[1, 0], r[0, 0])
    return x * _DEG, y * _DEG, z * _DEG


def _quat_to_matrix(w: float, x: float, y: float, z: float) -> FloatArray:
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class RobotStatus:
    """The state flags of one EgmRobot."""

    motors_on: bool
    mci_state: int  # egm_pb2.EgmMCIState.MCIStateType value
    rapid_running: bool
    convergence_met: bool


class EgmRobotWriter:
    """One reusable EgmRobot, refilled and serialized every tick (no allocation of messages).

    Args:
        epoch: EgmClock time of simulated time 0 [s since 1970].
        robotware: 7 (with ``torqueRef``) or 6 (without, V1.1 ``measuredForce``).
        measured_force: Send ``measuredForce``.
    """

    def __init__(self, epoch: float, *, robotware: int = 7, measured_force: bool = False) -> None:
        if robotware not in (6, 7):
            raise ValueError(f"robotware must be 6 or 7, got {robotware!r}")
        self._epoch = epoch
        self._robotware = robotware
        self._measured_force = measured_force
        msg = egm_pb2.EgmRobot()
        msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
        for part in (msg.feedBack, msg.planned):
            part.joints.joints.extend([0.0] * 6)
            part.externalJoints.joints.append(0.0)
            for name in ("x", "y", "z"):
                setattr(part.cartesian.pos, name, 0.0)
                setattr(part.cartesian.euler, name, 0.0)
            part.cartesian.orient.u0 = 1.0
            part.cartesian.orient.u1 = 0.0
            part.cartesian.orient.u2 = 0.0
            part.cartesian.orient.u3 = 0.0
            part.time.sec = 0
            part.time.usec = 0
        msg.motorState.state = egm_pb2.EgmMotorState.MOTORS_ON
        msg.mciState.state = egm_pb2.EgmMCIState.MCI_RUNNING
        msg.rapidExecState.state = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
        msg.mciConvergenceMet = False
        msg.utilizationRate = 0.0
        if robotware == 7:
            msg.torqueRef.joints.extend([0.0] * 7)
            if measured_force:
                msg.measuredForce.fcActive = False
                msg.measuredForce.force.extend([0.0] * 6)
        self.message = msg

    def build(
        self,
        *,
        seqno: int,
        t: float,
        q_measured: FloatArray,
        pose_measured: tuple[FloatArray, FloatArray],
        q_planned: FloatArray,
        pose_planned: tuple[FloatArray, FloatArray],
        torque: FloatArray,
        status: RobotStatus,
        utilization: float,
        force: FloatArray | None = None,
    ) -> bytes:
        """Fill and serialize the EgmRobot of one tick.

        Args:
            seqno: Header sequence number (uint32, wraps).
            t: Simulated time [s]; ``tm`` is its milliseconds, EgmClock is ``epoch + t``.
            q_measured: Measured joints, chain order [rad].
            pose_measured: Measured tool0 ``(position [m], quaternion wxyz)``.
            q_planned: The controller's joint reference, chain order [rad].
            pose_planned: Its tool0 pose.
            torque: Motor torques, chain order [N·m] (sign: :mod:`sim_server.contact`).
            status: Motor, MCI, RAPID states and the convergence flag.
            utilization: ``utilizationRate`` [%].
            force: The sensor reading for ``measuredForce`` (6,) [N, N·m]; zeros if the
                writer sends ``measuredForce`` and none is given.

        Returns:
            The serialized datagram.
        """
        msg = self.message
        msg.header.seqno = seqno & 0xFFFFFFFF
        msg.header.tm = round(t * 1000.0) & 0xFFFFFFFF
        stamp = self._epoch + t
        sec = math.floor(stamp)
        usec = min(999_999, round((stamp - sec) * 1e6))
        for part, q, pose in (
            (msg.feedBack, q_measured, pose_measured),
            (msg.planned, q_planned, pose_planned),
        ):
            joints, axis7 = wire_from_chain(q)
            target = part.joints.joints
            for i in range(6):
                target[i] = joints[i]
            part.externalJoints.joints[0] = axis7
            position, quat = pose
            cart = part.cartesian
            cart.pos.x = float(position[0]) * 1000.0
            cart.pos.y = float(position[1]) * 1000.0
            cart.pos.z = float(position[2]) * 1000.0
            w, x, y, z = (float(c) for c in quat)
            cart.orient.u0, cart.orient.u1, cart.orient.u2, cart.orient.u3 = w, x, y, z
            ex, ey, ez = euler_zyx_deg(_quat_to_matrix(w, x, y, z))
            cart.euler.x, cart.euler.y, cart.euler.z = ex, ey, ez
            part.time.sec = sec
            part.time.usec = usec
        msg.motorState.state = (
            egm_pb2.EgmMotorState.MOTORS_ON
            if status.motors_on
            else egm_pb2.EgmMotorState.MOTORS_OFF
        )
        msg.mciState.state = status.mci_state  # type: ignore[assignment]
        msg.rapidExecState.state = (
            egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
            if status.rapid_running
            else egm_pb2.EgmRapidCtrlExecState.RAPID_STOPPED
        )
        msg.mciConvergenceMet = status.convergence_met
        msg.utilizationRate = utilization
        if self._robotware == 6:
            data = msg.SerializeToString()
            if self._measured_force:
                data += v11_measured_force(np.zeros(6) if force is None else force)
            return data
        values = torque_to_wire(torque)
        target = msg.torqueRef.joints
        for i in range(7):
            target[i] = values[i]
        if self._measured_force:
            forces = msg.measuredForce.force
            for i, v in enumerate(np.zeros(6) if force is None else force):
                forces[i] = float(v)
        return msg.SerializeToString()


@dataclass(frozen=True)
class SensorReference:
    """A validated EgmSensor joint reference, chain order, SI units.

    Attributes:
        seqno: Header sequence number, or ``None`` if the sensor sent no header seqno.
        q: Position reference [rad], shape (7,).
        v: Speed feed-forward [rad/s], shape (7,), or ``None`` without speedRef.
    """

    seqno: int | None
    q: FloatArray
    v: FloatArray | None


def _joint_values(joints: egm_pb2.EgmJoints, ext: egm_pb2.EgmJoints) -> FloatArray | str:
    if len(joints.joints) != 6:
        return "wrong_joint_count"
    if len(ext.joints) < 1:
        return "missing_axis7"
    values = chain_from_wire(list(joints.joints), float(ext.joints[0]))
    if not np.all(np.isfinite(values)):
        return "not_finite"
    return values


def parse_sensor(data: bytes, lower: FloatArray, upper: FloatArray) -> SensorReference | str:
    """Parse and check one EgmSensor datagram (joint guidance).

    Args:
        data: The datagram.
        lower: Lower axis limits [rad], chain order.
        upper: Upper axis limits [rad], chain order.

    Returns:
        The reference, or a short rejection tag: ``"decode_error"``, ``"wrong_type"``
        (mtype set and not MSGTYPE_CORRECTION), ``"no_joint_reference"`` (no
        planned.joints, e.g. a pose-mode or path-correction message),
        ``"wrong_joint_count"``, ``"missing_axis7"``, ``"not_finite"``,
        ``"out_of_range"`` (outside the axis ranges), ``"bad_speed"``.
    """
    try:
        # A fresh message each time: re-parsing into a reused one grows its upb arena
        # without bound (about 1 kB per call).
        msg = egm_pb2.EgmSensor.FromString(data)
    except DecodeError:
        return "decode_error"
    header = msg.header
    if (
        msg.HasField("header")
        and header.HasField("mtype")
        and header.mtype != egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    ):
        return "wrong_type"
    if not (msg.HasField("planned") and msg.planned.HasField("joints")):
        return "no_joint_reference"
    q = _joint_values(msg.planned.joints, msg.planned.externalJoints)
    if isinstance(q, str):
        return q
    if np.any(q < lower) or np.any(q > upper):
        return "out_of_range"
    v: FloatArray | None = None
    if msg.HasField("speedRef") and msg.speedRef.HasField("joints"):
        speed = _joint_values(msg.speedRef.joints, msg.speedRef.externalJoints)
        if isinstance(speed, str):
            return "bad_speed"
        v = speed
    seqno = int(header.seqno) if msg.HasField("header") and header.HasField("seqno") else None
    return SensorReference(seqno=seqno, q=q, v=v)
