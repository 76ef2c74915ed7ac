"""Bytes ⇄ SI values for ABB EGM: the only place for mm, degrees and ABB axis order.

Robot → us: :class:`RobotDecoder` turns an ``EgmRobot`` datagram into a frozen
:class:`RobotMessage` in SI units and kinematic-chain order, after validating it
once (type, presence, counts, finiteness, unit quaternion, size). Every failure is
a :class:`~egm_dmp.errors.ProtocolError` whose ``reason`` is one of
:data:`PROTOCOL_ERROR_REASONS`; no protobuf exception escapes. A datagram in the
controller's own layout is read straight from its bytes; any other goes through the
generated protobuf classes, which also name every failure.

Us → robot: :class:`SensorEncoder` writes an ``EgmSensor`` (position guidance,
``MSGTYPE_CORRECTION``) byte for byte as protobuf would serialize it, refusing to
produce bytes from a non-finite or wrongly shaped command.

Conventions (``docs/egm-protocol.md`` explains them):

* joints [deg] ↔ [rad], joint speeds [deg/s] ↔ [rad/s], positions [mm] ↔ [m];
* quaternion ``(u0, u1, u2, u3) = (w, x, y, z)``, kept w first;
* YuMi (7 axes): wire ``joints[0..5]`` are ABB axes 1–6 and ``externalJoints[0]`` is
  axis 7; chain order is ``[ax1, ax2, ax7, ax3, ax4, ax5, ax6]``, so wire → chain is
  ``q = [j0, j1, e0, j2, j3, j4, j5]`` and chain → wire is
  ``joints = [q0, q1, q3, q4, q5, q6]``, ``externalJoints = [q2]``;
* ``torqueRef`` (field 14) [N·m]: ABB limits ``EgmJoints`` to 6 values and documents
  no axis 7. egm-dmp's documented extension: axes 1–6 then axis 7 as a 7th element,
  i.e. EGM axis order. A 6-value ``torqueRef`` on a 7-axis arm decodes to ``None``.
"""

from __future__ import annotations

import math
import operator
import re
import struct
from collections.abc import Sequence
from enum import IntEnum
from typing import Any, NamedTuple

import numpy as np
from google.protobuf.internal import api_implementation
from google.protobuf.unknown_fields import UnknownFieldSet
from numpy.typing import ArrayLike, NDArray

from egm_dmp.errors import ProtocolError


def _require_upb_backend() -> None:
    """Refuse the pure-Python (far slower) or broken ``cpp`` protobuf backends.

    Runs before ``egm_pb2`` is imported, because with ``cpp`` selected in
    protobuf 7 that import itself fails with an obscure error.
    """
    backend = api_implementation.Type()
    if backend != "upb":
        raise ImportError(
            f"egm_dmp needs the upb protobuf backend, but {backend!r} is active; "
            "unset the environment variable PROTOCOL_BUFFERS_PYTHON_IMPLEMENTATION"
        )


_require_upb_backend()

from egm_dmp.egm import egm_pb2  # noqa: E402  (must follow the backend check)

__all__ = [
    "DEFAULT_MAX_DATAGRAM",
    "MAX_UDP_PAYLOAD",
    "PROTOCOL_ERROR_REASONS",
    "MciState",
    "MotorState",
    "RapidState",
    "RobotDecoder",
    "RobotMessage",
    "SensorEncoder",
    "TcpPose",
    "decode_robot",
    "joints_chain_to_wire",
    "joints_wire_to_chain",
]

FloatArray = NDArray[np.float64]

MAX_UDP_PAYLOAD = 65507
"""Largest UDP payload over IPv4 [bytes]."""

DEFAULT_MAX_DATAGRAM = 4096
"""Default limit for an ``EgmRobot`` [bytes]; one with every RobotWare 7.16 field is ≈ 1.1 kB."""

PROTOCOL_ERROR_REASONS = frozenset(
    {"oversized", "parse", "wrong_type", "missing", "joint_count", "not_finite", "bad_quaternion"}
)
"""Values of :attr:`ProtocolError.reason` raised by this module."""

_DEG_TO_RAD = math.pi / 180.0
_RAD_TO_DEG = 180.0 / math.pi
_MM_TO_M = 1e-3
_ABB_JOINTS = 6
_UINT32 = 0xFFFFFFFF
_MSGTYPE_DATA = egm_pb2.EgmHeader.MSGTYPE_DATA
_MSGTYPE_CORRECTION = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
_FLOAT64 = np.dtype(np.float64)
_WIRETYPE_FIXED64 = 1
_WIRETYPE_LENGTH_DELIMITED = 2


class MotorState(IntEnum):
    """``EgmMotorState.MotorStateType`` (wire values)."""

    UNDEFINED = 0
    ON = 1
    OFF = 2


class MciState(IntEnum):
    """``EgmMCIState.MCIStateType`` (wire values)."""

    UNDEFINED = 0
    ERROR = 1
    STOPPED = 2
    RUNNING = 3


class RapidState(IntEnum):
    """``EgmRapidCtrlExecState.RapidCtrlExecStateType`` (wire values)."""

    UNDEFINED = 0
    STOPPED = 1
    RUNNING = 2


# Tuple lookups, cheaper than calling IntEnum(value). Closed proto2 enums only ever read
# back known values (unknown ones go to the unknown fields), so indexing is safe.
_MOTOR_STATES = tuple(MotorState)
_MCI_STATES = tuple(MciState)
_RAPID_STATES = tuple(RapidState)


class TcpPose(NamedTuple):
    """A tool pose as reported by the robot (active tool in the active work object).

    Immutable (a named tuple: cheaper to build than a frozen dataclass).

    Attributes:
        position: (3,) TCP position [m].
        quaternion: (4,) unit quaternion (w, x, y, z), normalised.
    """

    position: FloatArray
    quaternion: FloatArray


class RobotMessage(NamedTuple):
    """One decoded ``EgmRobot`` in SI units and chain order (read-only arrays).

    Immutable: a named tuple, because it is cheaper to build each cycle than a frozen
    dataclass of 18 fields. The arrays are read-only views of one buffer per message.

    Attributes:
        seqno: Robot's sequence number (uint32).
        tm_ms: Robot's header time [ms], or None if absent.
        mtype: Header message type (always ``MSGTYPE_DATA`` = 2 once validated).
        q: (n_axes,) measured joint positions, chain order [rad].
        q_planned: (n_axes,) planned joint positions [rad], or None.
        pose: Measured TCP pose, or None if ``feedBack.cartesian`` is absent.
        pose_planned: Planned TCP pose, or None.
        time_s: ``feedBack.time`` as sec + usec·1e-6 [s], or None.
        planned_time_s: ``planned.time`` [s], or None.
        motor_state: Motors on/off (UNDEFINED when absent or a value newer than the schema).
        mci_state: EGM (MCI) state (UNDEFINED when absent).
        rapid_state: RAPID execution state (UNDEFINED when absent).
        mci_convergence_met: Convergence flag, or None when absent.
        torques: (n_axes,) ``torqueRef`` in chain order [N·m], or None when absent or
            not exactly n_axes values.
        measured_force: (6,) ``measuredForce.force`` as sent (presumably [N, N·m]),
            either layout, or None when absent or not 6 values.
        fc_active: ``measuredForce.fcActive``, or None when absent.
        utilization_rate: ``utilizationRate`` [%], or None.
        raw_length: Datagram length [bytes].
    """

    seqno: int
    tm_ms: int | None
    mtype: int
    q: FloatArray
    q_planned: FloatArray | None
    pose: TcpPose | None
    pose_planned: TcpPose | None
    time_s: float | None
    planned_time_s: float | None
    motor_state: MotorState
    mci_state: MciState
    rapid_state: RapidState
    mci_convergence_met: bool | None
    torques: FloatArray | None
    measured_force: FloatArray | None
    fc_active: bool | None
    utilization_rate: float | None
    raw_length: int


def _check_n_axes(n_axes: int) -> None:
    if n_axes not in (6, 7):
        raise ValueError(f"n_axes must be 6 or 7, got {n_axes!r}")


def _all_finite(values: Sequence[float]) -> bool:
    """True if no value is NaN or ±Inf (fast path: one sum, exact check on failure)."""
    total = sum(values)
    if total - total == 0.0:
        return True
    # The sum of finite values can overflow to Inf; only a per-value check is conclusive.
    return all(math.isfinite(v) for v in values)


def _not_finite(values: Sequence[float], field: str) -> ProtocolError:
    index = next(i for i, v in enumerate(values) if not math.isfinite(v))
    return ProtocolError("not_finite", f"{field} (index {index} of {len(values)})")


def _frozen(values: Sequence[float], field: str) -> FloatArray:
    """Read-only float array of ``values``; ProtocolError("not_finite") on NaN/Inf."""
    if not _all_finite(values):
        raise _not_finite(values, field)
    return _read_only(list(values))


def _wire_to_chain_rad(
    joints: Sequence[float], external: Sequence[float], n_axes: int
) -> list[float]:
    """Reorder wire joints to chain order and convert [deg] → [rad] (or [deg/s] → [rad/s])."""
    to_rad = _DEG_TO_RAD
    if n_axes == 7:
        ax1, ax2, ax3, ax4, ax5, ax6 = joints
        ax7 = external[0]
        return [v * to_rad for v in (ax1, ax2, ax7, ax3, ax4, ax5, ax6)]
    return [v * to_rad for v in joints]


def joints_wire_to_chain(
    joints_deg: Sequence[float], external_deg: Sequence[float], n_axes: int = 7
) -> FloatArray:
    """ABB wire joints [deg] to a chain-order vector [rad] (also for speeds, deg/s → rad/s).

    Args:
        joints_deg: (6,) ``EgmJoints.joints``, ABB axes 1–6 [deg].
        external_deg: ``externalJoints.joints`` [deg]; element 0 is axis 7 (ignored if n_axes=6).
        n_axes: 7 for a YuMi arm, 6 for a six-axis robot.

    Returns:
        (n_axes,) joint vector in chain order [rad].

    Raises:
        ProtocolError: ``joint_count`` or ``not_finite``.
    """
    _check_n_axes(n_axes)
    if len(joints_deg) != _ABB_JOINTS:
        raise ProtocolError("joint_count", f"joints has {len(joints_deg)} values, expected 6")
    if n_axes == 7 and len(external_deg) < 1:
        raise ProtocolError("joint_count", "externalJoints is empty, a 7-axis arm needs axis 7")
    return _frozen(_wire_to_chain_rad(joints_deg, external_deg, n_axes), "joints")


def joints_chain_to_wire(q: ArrayLike) -> tuple[list[float], list[float]]:
    """Chain-order joints [rad] to ABB wire lists [deg] (also for speeds, rad/s → deg/s).

    Args:
        q: (7,) chain order ``[ax1, ax2, ax7, ax3, ax4, ax5, ax6]`` or (6,) [rad].

    Returns:
        ``(joints, external_joints)``: 6 values for ABB axes 1–6 and ``[axis 7]``
        (empty for a six-axis robot) [deg].

    Raises:
        ProtocolError: ``joint_count`` (not (6,) or (7,)) or ``not_finite``.
    """
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape not in ((6,), (7,)):
        raise ProtocolError("joint_count", f"q has shape {arr.shape}, expected (6,) or (7,)")
    return _chain_to_wire_deg(arr, "q", arr.shape[0])


def _chain_to_wire_deg(arr: FloatArray, field: str, n_axes: int) -> tuple[list[float], list[float]]:
    if not np.isfinite(arr).all():
        index = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise ProtocolError("not_finite", f"{field}[{index}]")
    deg: list[float] = (arr * _RAD_TO_DEG).tolist()
    if n_axes == 7:
        return [deg[0], deg[1], deg[3], deg[4], deg[5], deg[6]], [deg[2]]
    return deg, []


def _add_joints(values: list[float], part: Any, name: str, n_axes: int) -> None:
    """Append the joints of an EgmFeedBack/EgmPlanned in chain order [rad] (hot path)."""
    joints = part.joints.joints
    if len(joints) != _ABB_JOINTS:
        raise ProtocolError("joint_count", f"{name}.joints has {len(joints)} values, expected 6")
    external = part.externalJoints.joints
    to_rad = _DEG_TO_RAD
    if n_axes == 7:
        if len(external) < 1:
            raise ProtocolError("joint_count", f"{name}.externalJoints is empty, need axis 7")
        # A slice copies the upb container into a list once; indexing the list is cheaper.
        wire = joints[:]
        chain = [
            wire[0] * to_rad,  # axis 1
            wire[1] * to_rad,  # axis 2
            external[0] * to_rad,  # axis 7
            wire[2] * to_rad,  # axis 3
            wire[3] * to_rad,  # axis 4
            wire[4] * to_rad,  # axis 5
            wire[5] * to_rad,  # axis 6
        ]
    else:
        chain = [v * to_rad for v in joints]
    total = sum(chain)
    if total - total != 0.0 and not _all_finite(chain):
        raise _not_finite(chain, name + ".joints (chain order)")
    values += chain


def _add_tcp_pose(values: list[float], pose: Any, name: str, tolerance: float) -> None:
    """Append an EgmPose (mm, u0..u3) as position [m] and normalised w-first quaternion."""
    if not (pose.HasField("pos") and pose.HasField("orient")):
        raise ProtocolError("missing", name + (".orient" if pose.HasField("pos") else ".pos"))
    pos = pose.pos
    orient = pose.orient
    x, y, z = pos.x, pos.y, pos.z
    w, i, j, k = orient.u0, orient.u1, orient.u2, orient.u3
    if not _all_finite((x, y, z, w, i, j, k)):
        raise ProtocolError("not_finite", name)
    norm = math.sqrt(w * w + i * i + j * j + k * k)
    if not abs(norm - 1.0) <= tolerance:
        raise ProtocolError("bad_quaternion", f"{name}.orient has norm {norm:.6g}")
    values += (x * _MM_TO_M, y * _MM_TO_M, z * _MM_TO_M, w / norm, i / norm, j / norm, k / norm)


def _read_only(values: list[float]) -> FloatArray:
    """One read-only float64 array of ``values``: a view of immutable bytes.

    ``np.frombuffer`` over ``bytes`` is read-only by construction, which costs half of
    ``np.array`` followed by clearing the writeable flag.
    """
    arr: FloatArray = np.frombuffer(_PACK_DOUBLES[len(values)](*values))  # float64 by default
    return arr


#: ``struct`` packers of n native doubles, n = 0 .. 63 (a decoded message holds at most 41).
_PACK_DOUBLES = tuple(struct.Struct(f"{n}d").pack for n in range(64))


def _clock_seconds(part: Any) -> float | None:
    """EgmClock [s] + [µs] as seconds, or None if absent (completeness checked by caller)."""
    if not part.HasField("time"):
        return None
    clock = part.time
    sec: int = clock.sec
    usec: int = clock.usec
    return sec + usec * 1e-6


def _legacy_force(force_msg: Any) -> list[float]:
    """V1.1 ``force = 1`` values, found among the unknown fields under the RobotWare 7 schema.

    The two ``EgmMeasuredForce`` layouts are described in ``docs/egm-protocol.md``.
    """
    values: list[float] = []
    unknown = UnknownFieldSet(force_msg)
    for index in range(len(unknown)):
        field = unknown[index]
        if field.field_number != 1:
            continue
        if field.wire_type == _WIRETYPE_FIXED64:
            values.append(struct.unpack("<d", struct.pack("<Q", field.data))[0])
        elif field.wire_type == _WIRETYPE_LENGTH_DELIMITED:
            data = bytes(field.data)
            if len(data) % 8:
                raise ProtocolError(
                    "parse", f"measuredForce packed V1.1 force of {len(data)} bytes"
                )
            values.extend(v for (v,) in struct.iter_unpack("<d", data))
    return values


#: Six unpacked V1.1 force values: (tag 0x09 = field 1, fixed64; the double) × 6.
_V11_SIX = struct.Struct("<" + "Bd" * 6).unpack_from
_V11_SIX_TAGS = (1 << 3 | _WIRETYPE_FIXED64,) * 6


def _six_v11_forces(force_msg: Any, has_fc_active: bool) -> list[float]:
    """The values :func:`_legacy_force` finds when a RobotWare 6 controller sent exactly
    six unpacked ones and nothing else unknown; [] for anything else.

    The message re-serialized is its known field (``fcActive``, two bytes, first) and then
    its unknown fields byte for byte; reading those bytes at once costs a fraction of
    building an ``UnknownFieldSet``.
    """
    raw = force_msg.SerializeToString()
    start = 2 if has_fc_active else 0
    if len(raw) - start != 54:
        return []
    items = _V11_SIX(raw, start)
    if items[0::2] != _V11_SIX_TAGS:
        return []
    return list(items[1::2])


def _incomplete(part: Any, name: str) -> ProtocolError:
    fields = ",".join(f"{name}.{f}" for f in part.FindInitializationErrors())
    return ProtocolError("missing", fields)


def _convert(msg: Any, length: int, n_axes: int, tolerance: float) -> RobotMessage:
    """Validate a parsed EgmRobot and convert it (see :class:`RobotDecoder`).

    Every converted value goes into one list, in the order of the checks; the arrays of
    the result are read-only views of one buffer made from that list at the end.
    """
    if not msg.HasField("header"):
        raise ProtocolError("missing", "header")
    header = msg.header
    mtype = header.mtype
    if mtype != _MSGTYPE_DATA:
        raise ProtocolError(
            "wrong_type", f"header.mtype = {mtype}, expected MSGTYPE_DATA ({_MSGTYPE_DATA})"
        )
    if not header.HasField("seqno"):
        raise ProtocolError("missing", "header.seqno")
    if not msg.HasField("feedBack"):
        raise ProtocolError("missing", "feedBack")
    feedback = msg.feedBack
    # The parser accepts a message whose proto2 "required" leaves are unset. One check per
    # used part covers pos x/y/z, orient u0..u3, euler and time sec/usec. The state
    # messages are left out on purpose: an enum value newer than our schema reads as
    # "unset" there, and is reported as UNDEFINED instead of rejecting the datagram.
    if not feedback.IsInitialized():
        raise _incomplete(feedback, "feedBack")
    if not feedback.HasField("joints"):
        raise ProtocolError("missing", "feedBack.joints")
    values: list[float] = []
    _add_joints(values, feedback, "feedBack", n_axes)
    # Offsets into ``values`` of the optional parts (-1: absent).
    at_pose = at_q_planned = at_pose_planned = at_torques = at_force = -1
    if feedback.HasField("cartesian"):
        at_pose = len(values)
        _add_tcp_pose(values, feedback.cartesian, "feedBack.cartesian", tolerance)
    time_s = _clock_seconds(feedback)

    planned_time_s = None
    if msg.HasField("planned"):
        planned = msg.planned
        if not planned.IsInitialized():
            raise _incomplete(planned, "planned")
        if planned.HasField("joints"):
            at_q_planned = len(values)
            _add_joints(values, planned, "planned", n_axes)
        if planned.HasField("cartesian"):
            at_pose_planned = len(values)
            _add_tcp_pose(values, planned.cartesian, "planned.cartesian", tolerance)
        planned_time_s = _clock_seconds(planned)

    if msg.HasField("torqueRef"):
        wire_torques = msg.torqueRef.joints[:]
        if len(wire_torques) == n_axes:
            # Project extension: axis 7 is the 7th element (EGM axis order), see module doc.
            if n_axes == 7:
                ax1, ax2, ax3, ax4, ax5, ax6, ax7 = wire_torques
                chain_torques = [ax1, ax2, ax7, ax3, ax4, ax5, ax6]
            else:
                chain_torques = wire_torques
            if not _all_finite(chain_torques):
                raise _not_finite(chain_torques, "torqueRef")
            at_torques = len(values)
            values += chain_torques

    fc_active = None
    if msg.HasField("measuredForce"):
        force_msg = msg.measuredForce
        fc_active = force_msg.fcActive if force_msg.HasField("fcActive") else None
        force = force_msg.force[:] or _legacy_force(force_msg)
        if len(force) == 6:
            if not _all_finite(force):
                raise _not_finite(force, "measuredForce.force")
            at_force = len(values)
            values += force

    utilization_rate = None
    if msg.HasField("utilizationRate"):
        utilization_rate = msg.utilizationRate
        if not math.isfinite(utilization_rate):
            raise ProtocolError("not_finite", "utilizationRate")

    buf = _read_only(values)
    return RobotMessage(
        header.seqno,
        header.tm if header.HasField("tm") else None,
        mtype,
        buf[:n_axes],
        None if at_q_planned < 0 else buf[at_q_planned : at_q_planned + n_axes],
        None
        if at_pose < 0
        else TcpPose(buf[at_pose : at_pose + 3], buf[at_pose + 3 : at_pose + 7]),
        None
        if at_pose_planned < 0
        else TcpPose(
            buf[at_pose_planned : at_pose_planned + 3],
            buf[at_pose_planned + 3 : at_pose_planned + 7],
        ),
        time_s,
        planned_time_s,
        _MOTOR_STATES[msg.motorState.state],
        _MCI_STATES[msg.mciState.state],
        _RAPID_STATES[msg.rapidExecState.state],
        msg.mciConvergenceMet if msg.HasField("mciConvergenceMet") else None,
        None if at_torques < 0 else buf[at_torques : at_torques + n_axes],
        None if at_force < 0 else buf[at_force : at_force + 6],
        fc_active,
        utilization_rate,
        length,
    )


_new_tuple = tuple.__new__  # builds a named tuple without its Python-level __new__


def _convert_fast(msg: Any, length: int, n_axes: int, tolerance: float) -> RobotMessage | None:
    """:func:`_convert` in fewer interpreter operations, or None to let :func:`_convert` decide.

    It runs the same checks, but only to accept: any failed check, or a value sum that
    is not finite (also when finite values overflow), returns None, and the caller then
    runs :func:`_convert`, which either names the first failure or (after an overflow)
    accepts. So whatever this returns is what :func:`_convert` returns, value for value.
    Presence tests that an empty value already settles are left out: an absent header
    reads as mtype UNDEFINED, an absent ``feedBack`` or ``feedBack.joints`` as no joints,
    an absent ``orient`` as a zero quaternion, an absent ``torqueRef`` as no torques.
    """
    # An absent header reads as mtype UNDEFINED, an absent feedBack as one without joints.
    header = msg.header
    if header.mtype != _MSGTYPE_DATA or not header.HasField("seqno"):
        return None
    feedback = msg.feedBack
    if not feedback.IsInitialized():
        return None
    to_rad = _DEG_TO_RAD
    mm = _MM_TO_M
    wire = feedback.joints.joints[:]
    if len(wire) != _ABB_JOINTS:
        return None
    j0, j1, j2, j3, j4, j5 = wire
    if n_axes == 7:
        external = feedback.externalJoints.joints[:1]
        if not external:
            return None
        values = [
            j0 * to_rad,
            j1 * to_rad,
            external[0] * to_rad,
            j2 * to_rad,
            j3 * to_rad,
            j4 * to_rad,
            j5 * to_rad,
        ]
    else:
        values = [j0 * to_rad, j1 * to_rad, j2 * to_rad, j3 * to_rad, j4 * to_rad, j5 * to_rad]
    at_pose = at_q_planned = at_pose_planned = at_torques = at_force = -1
    if feedback.HasField("cartesian"):
        cartesian = feedback.cartesian
        if not cartesian.HasField("pos"):
            return None
        pos = cartesian.pos
        orient = cartesian.orient
        w, i, j, k = orient.u0, orient.u1, orient.u2, orient.u3
        norm = math.sqrt(w * w + i * i + j * j + k * k)
        if not abs(norm - 1.0) <= tolerance:  # also NaN, Inf and an absent orient
            return None
        at_pose = n_axes
        values += (pos.x * mm, pos.y * mm, pos.z * mm, w / norm, i / norm, j / norm, k / norm)
    time_s = None
    if feedback.HasField("time"):
        clock = feedback.time
        time_s = clock.sec + clock.usec * 1e-6

    planned_time_s = None
    if msg.HasField("planned"):
        planned = msg.planned
        if not planned.IsInitialized():
            return None
        if planned.HasField("joints"):
            wire = planned.joints.joints[:]
            if len(wire) != _ABB_JOINTS:
                return None
            j0, j1, j2, j3, j4, j5 = wire
            at_q_planned = len(values)
            if n_axes == 7:
                external = planned.externalJoints.joints[:1]
                if not external:
                    return None
                values += (
                    j0 * to_rad,
                    j1 * to_rad,
                    external[0] * to_rad,
                    j2 * to_rad,
                    j3 * to_rad,
                    j4 * to_rad,
                    j5 * to_rad,
                )
            else:
                values += (
                    j0 * to_rad,
                    j1 * to_rad,
                    j2 * to_rad,
                    j3 * to_rad,
                    j4 * to_rad,
                    j5 * to_rad,
                )
        if planned.HasField("cartesian"):
            cartesian = planned.cartesian
            if not cartesian.HasField("pos"):
                return None
            pos = cartesian.pos
            orient = cartesian.orient
            w, i, j, k = orient.u0, orient.u1, orient.u2, orient.u3
            norm = math.sqrt(w * w + i * i + j * j + k * k)
            if not abs(norm - 1.0) <= tolerance:
                return None
            at_pose_planned = len(values)
            values += (pos.x * mm, pos.y * mm, pos.z * mm, w / norm, i / norm, j / norm, k / norm)
        if planned.HasField("time"):
            clock = planned.time
            planned_time_s = clock.sec + clock.usec * 1e-6

    wire = msg.torqueRef.joints[:]
    if len(wire) == n_axes:
        at_torques = len(values)
        if n_axes == 7:
            ax1, ax2, ax3, ax4, ax5, ax6, ax7 = wire
            values += (ax1, ax2, ax7, ax3, ax4, ax5, ax6)
        else:
            values += wire

    fc_active = None
    if msg.HasField("measuredForce"):
        force_msg = msg.measuredForce
        has_fc = force_msg.HasField("fcActive")
        fc_active = force_msg.fcActive if has_fc else None
        force = force_msg.force[:]
        if not force:
            force = _six_v11_forces(force_msg, has_fc)
        if not force:
            try:
                force = _legacy_force(force_msg)
            except ProtocolError:
                return None  # _convert reports it, unless an earlier check fails first
        if len(force) == 6:
            at_force = len(values)
            values += force

    utilization_rate = None
    total = sum(values)
    if msg.HasField("utilizationRate"):
        utilization_rate = msg.utilizationRate
        total += utilization_rate
    if total - total != 0.0:
        return None

    buf = np.frombuffer(_PACK_DOUBLES[len(values)](*values))
    return _message(
        buf,
        n_axes,
        header.seqno,
        header.tm if header.HasField("tm") else None,
        (at_q_planned, at_pose, at_pose_planned, at_torques, at_force),
        time_s,
        planned_time_s,
        (msg.motorState.state, msg.mciState.state, msg.rapidExecState.state),
        msg.mciConvergenceMet if msg.HasField("mciConvergenceMet") else None,
        fc_active,
        utilization_rate,
        length,
    )


def _message(
    buf: FloatArray,
    n_axes: int,
    seqno: int,
    tm: int | None,
    at: tuple[int, int, int, int, int],
    time_s: float | None,
    planned_time_s: float | None,
    states: tuple[int, int, int],
    converged: bool | None,
    fc_active: bool | None,
    utilization_rate: float | None,
    length: int,
) -> RobotMessage:
    """The :class:`RobotMessage` over ``buf`` (the doubles of one datagram, read-only
    views): ``at`` holds the offsets of the planned joints, the pose, the planned pose, the
    torques and the force in it (-1: absent), ``states`` the motor, MCI and RAPID codes.
    Both decode paths end here, so that they cannot build different messages."""
    at_q_planned, at_pose, at_pose_planned, at_torques, at_force = at
    return _new_tuple(
        RobotMessage,
        (
            seqno,
            tm,
            _MSGTYPE_DATA,
            buf[:n_axes],
            None if at_q_planned < 0 else buf[at_q_planned : at_q_planned + n_axes],
            None
            if at_pose < 0
            else _new_tuple(TcpPose, (buf[at_pose : at_pose + 3], buf[at_pose + 3 : at_pose + 7])),
            None
            if at_pose_planned < 0
            else _new_tuple(
                TcpPose,
                (
                    buf[at_pose_planned : at_pose_planned + 3],
                    buf[at_pose_planned + 3 : at_pose_planned + 7],
                ),
            ),
            time_s,
            planned_time_s,
            _MOTOR_STATES[states[0]],
            _MCI_STATES[states[1]],
            _RAPID_STATES[states[2]],
            converged,
            None if at_torques < 0 else buf[at_torques : at_torques + n_axes],
            None if at_force < 0 else buf[at_force : at_force + 6],
            fc_active,
            utilization_rate,
            length,
        ),
    )


# -- the controller's own layout, read straight from the bytes ---------------------------
#
# RobotWare and egm-sim serialize an EgmRobot the same way every cycle: fields in number
# order, repeated doubles unpacked (one tag per value), the same sub-messages each time.
# Only the varints (seqno, tm, the clocks) change length. One regular expression, matched
# in C, checks every tag and fixed length of that layout and captures the variable parts;
# ``struct`` reads the doubles. A datagram that differs in any way (a field more or less,
# another order, packed arrays, a state value newer than the schema, an over-long varint)
# does not match and goes to the protobuf classes, which remain the reference.

#: A uint32 varint of at most 5 bytes whose value fits 32 bits (upb would truncate more).
_RE_U32 = rb"(?:[\x80-\xff]{0,3}[\x00-\x7f]|[\x80-\xff]{4}[\x00-\x0f])"
#: A uint64 varint of at most 9 bytes (63 bits, so never truncated).
_RE_U64 = rb"[\x80-\xff]{0,8}[\x00-\x7f]"


def _re_doubles(tag: bytes, count: int) -> bytes:
    """``count`` unpacked doubles of one field: the tag and 8 bytes each."""
    return (tag + rb".{8}") * count


_RE_JOINTS = rb"\x0a\x36" + _re_doubles(rb"\x09", 6)  # EgmJoints.joints, 6 values
#: pos (x, y, z), then orient (u0..u3): the start of an EgmPose in field order.
_RE_POS_ORIENT = (
    rb"\x0a\x1b\x09.{8}\x11.{8}\x19.{8}"  # pos: EgmCartesian, 27 bytes
    rb"\x12\x24\x09.{8}\x11.{8}\x19.{8}\x21.{8}"  # orient: EgmQuaternion, 36 bytes
)
_RE_EULER = rb"\x1a\x1b\x09.{8}\x11.{8}\x19.{8}"  # euler: EgmEuler, not read


#: An EgmFeedBack or EgmPlanned after its tag: the length, then joints, cartesian,
#: externalJoints, time. Captured (``NAME`` is ``fb`` or ``pl``): ``NAME_len`` (the length
#: varint) and ``NAME`` (the content), to compare them; ``NAME_jp`` (joints and pose) or
#: ``NAME_j`` (joints only); ``NAME_ext`` (the one external joint); ``NAME_clk_len``,
#: ``NAME_clk``, ``NAME_sec``, ``NAME_usec`` (the EgmClock).
_RE_PART = (
    rb"(?P<NAME_len>[\x80-\xff]?[\x00-\x7f])(?P<NAME>"
    rb"(?:(?P<NAME_jp>%(joints)s\x12\x60%(pos_orient)s)%(euler)s|(?P<NAME_j>%(joints)s))"
    rb"(?:\x1a\x09\x09(?P<NAME_ext>.{8}))?"
    rb"(?:\x22(?P<NAME_clk_len>[\x00-\x7f])"
    rb"(?P<NAME_clk>\x08(?P<NAME_sec>%(u64)s)\x10(?P<NAME_usec>%(u64)s)))?"
    rb")"
) % {b"joints": _RE_JOINTS, b"pos_orient": _RE_POS_ORIENT, b"euler": _RE_EULER, b"u64": _RE_U64}

_LAYOUT_PATTERN = re.compile(
    rb"\x0a(?P<h_len>[\x00-\x7f])"  # header, mtype = MSGTYPE_DATA
    rb"(?P<h>\x08(?P<seqno>%(u32)s)(?:\x10(?P<tm>%(u32)s))?\x18\x02)"
    rb"\x12%(feedback)s"
    rb"(?:\x1a%(planned)s)?"
    rb"(?:\x22\x02\x08(?P<motor>[\x00-\x02]))?"  # motorState, a known value
    rb"(?:\x2a\x02\x08(?P<mci>[\x00-\x03]))?"  # mciState
    rb"(?:\x30(?P<conv>[\x00\x01]))?"  # mciConvergenceMet
    rb"(?:\x42\x02\x08(?P<rapid>[\x00-\x02]))?"  # rapidExecState
    # measuredForce: RobotWare 7 (fcActive = 1, force = 2) or V1.1 (force = 1), 6 values.
    rb"(?:\x4a(?:\x38\x08(?P<fc>[\x00\x01])|\x36)(?P<force>%(force)s|%(six)s))?"
    rb"(?:\x51(?P<util>.{8}))?"  # utilizationRate
    rb"(?:\x58%(u32)s)?"  # moveIndex, not read
    rb"(?:\x72(?:\x3f(?P<tq7>%(seven)s)|\x36(?P<tq6>%(six)s)))?"  # torqueRef, 7 or 6 values
    # A V1.1 measuredForce after the rest (how egm-sim appends a RobotWare 6 one).
    rb"(?:\x4a\x36(?P<force_late>%(six)s))?"
    % {
        b"u32": _RE_U32,
        b"feedback": _RE_PART.replace(b"NAME", b"fb"),
        b"planned": _RE_PART.replace(b"NAME", b"pl"),
        b"force": _re_doubles(rb"\x11", 6),
        b"six": _re_doubles(rb"\x09", 6),
        b"seven": _re_doubles(rb"\x09", 7),
    },
    re.DOTALL,
)
_LAYOUT = _LAYOUT_PATTERN.fullmatch

#: The groups of :data:`_LAYOUT_PATTERN`, in the order ``groups()`` returns them.
_LAYOUT_GROUPS = (
    "h_len", "h", "seqno", "tm",
    "fb_len", "fb", "fb_jp", "fb_j", "fb_ext", "fb_clk_len", "fb_clk", "fb_sec", "fb_usec",
    "pl_len", "pl", "pl_jp", "pl_j", "pl_ext", "pl_clk_len", "pl_clk", "pl_sec", "pl_usec",
    "motor", "mci", "conv", "rapid", "fc", "force", "util", "tq7", "tq6", "force_late",
)  # fmt: skip

#: Canonical varint encodings of the lengths 0..255 (a part of this layout is shorter).
_LENGTHS = tuple(bytes((n,)) if n < 0x80 else bytes((n & 0x7F | 0x80, n >> 7)) for n in range(256))
#: Readers of the captured blocks: their tags and lengths skipped, doubles little-endian.
_JOINTS_POSE = struct.Struct("<2x" + "xd" * 6 + "4x" + "xd" * 3 + "2x" + "xd" * 4).unpack
_JOINTS = struct.Struct("<2x" + "xd" * 6).unpack
_SIX = struct.Struct("<" + "xd" * 6).unpack
_SEVEN = struct.Struct("<" + "xd" * 7).unpack
_DOUBLE = struct.Struct("<d").unpack


def _varint(raw: bytes) -> int:
    """The value of a varint the layout matched (continuation bits set on all but the last)."""
    n = len(raw)
    if n == 1:
        return raw[0]
    if n == 2:
        return raw[0] & 0x7F | raw[1] << 7
    if n == 3:
        return raw[0] & 0x7F | (raw[1] & 0x7F) << 7 | raw[2] << 14
    if n == 4:
        return raw[0] & 0x7F | (raw[1] & 0x7F) << 7 | (raw[2] & 0x7F) << 14 | raw[3] << 21
    if n == 5:
        low = raw[0] & 0x7F | (raw[1] & 0x7F) << 7 | (raw[2] & 0x7F) << 14
        return low | (raw[3] & 0x7F) << 21 | raw[4] << 28
    value = 0
    for shift, byte in enumerate(raw):
        value |= (byte & 0x7F) << (7 * shift)
    return value


#: EgmClock seconds by their varint bytes: they change once per second, the µs every cycle.
_SECONDS: dict[bytes, int] = {}


def _clock(sec: bytes, usec: bytes) -> float:
    """``sec + usec · 1e-6`` of an EgmClock's varints, as :func:`_clock_seconds` computes it."""
    seconds = _SECONDS.get(sec)
    if seconds is None:
        if len(_SECONDS) >= 8:
            _SECONDS.clear()
        seconds = _SECONDS[sec] = _varint(sec)
    return seconds + _varint(usec) * 1e-6


def _layout_part(
    values: list[float],
    jp: bytes | None,
    j: bytes | None,
    ext: bytes | None,
    n_axes: int,
    tolerance: float,
) -> bool:
    """Append a part's joints (chain order [rad]) and pose (position [m], normalised
    quaternion); False if the protobuf path must decide (no axis 7, a bad quaternion).

    Finiteness is checked by the caller, over all values at once.
    """
    to_rad = _DEG_TO_RAD
    if jp is not None:
        j0, j1, j2, j3, j4, j5, x, y, z, w, i, k, m = _JOINTS_POSE(jp)
    elif j is not None:
        j0, j1, j2, j3, j4, j5 = _JOINTS(j)
    else:  # the pattern always captures one of the two
        return False
    if n_axes == 7:
        if ext is None:
            return False
        (e0,) = _DOUBLE(ext)
        values += (
            j0 * to_rad,
            j1 * to_rad,
            e0 * to_rad,
            j2 * to_rad,
            j3 * to_rad,
            j4 * to_rad,
            j5 * to_rad,
        )
    else:
        values += (j0 * to_rad, j1 * to_rad, j2 * to_rad, j3 * to_rad, j4 * to_rad, j5 * to_rad)
    if jp is not None:
        norm = math.sqrt(w * w + i * i + k * k + m * m)
        if not abs(norm - 1.0) <= tolerance:  # also NaN and Inf; a zero norm never divides
            return False
        mm = _MM_TO_M
        values += (x * mm, y * mm, z * mm, w / norm, i / norm, k / norm, m / norm)
    return True


def _read_layout(data: bytes, n_axes: int, tolerance: float) -> RobotMessage | None:
    """Decode a datagram in the controller's own layout, or None for the protobuf path.

    Whatever it returns equals :func:`_convert` of the parsed message (same values, same
    types, bit for bit): the layout leaves the parser no choice, and every check that
    could fail (shape, finiteness, quaternion norm) makes it return None instead, so
    that the protobuf path names the failure.
    """
    match = _LAYOUT(data)
    if match is None:
        return None
    (
        h_len, h, seqno, tm,
        fb_len, fb, fb_jp, fb_j, fb_ext, fb_clk_len, fb_clk, fb_sec, fb_usec,
        pl_len, pl, pl_jp, pl_j, pl_ext, pl_clk_len, pl_clk, pl_sec, pl_usec,
        motor, mci, conv, rapid, fc, force, util, tq7, tq6, force_late,
    ) = match.groups()  # fmt: skip
    # Every length prefix must be the length of what the pattern found after it.
    if h_len[0] != len(h) or _LENGTHS[len(fb)] != fb_len:
        return None
    if fb_clk is not None and fb_clk_len[0] != len(fb_clk):
        return None
    if pl is not None and (
        _LENGTHS[len(pl)] != pl_len or (pl_clk is not None and pl_clk_len[0] != len(pl_clk))
    ):
        return None
    if force is not None and force_late is not None:
        return None  # two measuredForce fields: protobuf merges them

    values: list[float] = []
    if not _layout_part(values, fb_jp, fb_j, fb_ext, n_axes, tolerance):
        return None
    at_pose = at_q_planned = at_pose_planned = at_torques = at_force = -1
    if fb_jp is not None:
        at_pose = n_axes
    time_s = None if fb_clk is None else _clock(fb_sec, fb_usec)
    planned_time_s = None
    if pl is not None:
        at_q_planned = len(values)
        if not _layout_part(values, pl_jp, pl_j, pl_ext, n_axes, tolerance):
            return None
        if pl_jp is not None:
            at_pose_planned = at_q_planned + n_axes
        if pl_clk is not None:
            planned_time_s = time_s if pl_clk == fb_clk else _clock(pl_sec, pl_usec)
    torques = tq7 if n_axes == 7 else tq6
    if torques is not None:
        at_torques = len(values)
        if n_axes == 7:
            ax1, ax2, ax3, ax4, ax5, ax6, ax7 = _SEVEN(torques)
            values += (ax1, ax2, ax7, ax3, ax4, ax5, ax6)
        else:
            values += _SIX(torques)
    if force is None:
        force = force_late
    if force is not None:
        at_force = len(values)
        values += _SIX(force)
    total = sum(values)
    utilization_rate = None
    if util is not None:
        (utilization_rate,) = _DOUBLE(util)
        total += utilization_rate
    if total - total != 0.0:
        return None  # NaN or Inf somewhere (or an overflow of finite ones): let _convert say
    buf = np.frombuffer(_PACK_DOUBLES[len(values)](*values))
    return _message(
        buf,
        n_axes,
        _varint(seqno),
        None if tm is None else _varint(tm),
        (at_q_planned, at_pose, at_pose_planned, at_torques, at_force),
        time_s,
        planned_time_s,
        (
            0 if motor is None else motor[0],
            0 if mci is None else mci[0],
            0 if rapid is None else rapid[0],
        ),
        None if conv is None else conv == b"\x01",
        None if fc is None else fc == b"\x01",
        utilization_rate,
        len(data),
    )


_EgmRobot = egm_pb2.EgmRobot


class RobotDecoder:
    """Decodes ``EgmRobot`` datagrams.

    A datagram in the layout RobotWare and egm-sim send (fields in number order, unpacked
    repeated doubles, the usual sub-messages) is read from its bytes with one regular
    expression and ``struct``; any other, and any that fails a check, is parsed into a
    fresh protobuf message and converted from it. Both give the same result.

    Not thread-safe: use one decoder per channel (per receiving thread).

    Validation, in this order (``ProtocolError.reason``): size above ``max_datagram``
    (``oversized``); protobuf refuses the bytes (``parse``); no header (``missing``);
    ``header.mtype != MSGTYPE_DATA``, e.g. an ``EgmSensor`` (``wrong_type``); no seqno,
    feedBack or feedBack.joints, a required leaf of feedBack/planned unset, a cartesian
    without pos or orient (``missing``); not exactly 6 joints, or no externalJoints on a
    7-axis arm (``joint_count``); NaN/Inf in any value used (``not_finite``); a
    quaternion with ``|‖q‖ − 1| > quaternion_tolerance`` (``bad_quaternion``). Unknown
    fields are ignored; optional extras of unexpected length decode to None.

    Args:
        n_axes: 7 (YuMi arm: 6 joints + axis 7 in ``externalJoints[0]``) or 6.
        max_datagram: Larger datagrams are refused [bytes], at most 65507.
        quaternion_tolerance: Accepted ``|‖q‖ − 1|``; accepted ones are normalised.

    Raises:
        ValueError: On invalid settings.
    """

    def __init__(
        self,
        n_axes: int = 7,
        *,
        max_datagram: int = DEFAULT_MAX_DATAGRAM,
        quaternion_tolerance: float = 1e-3,
    ) -> None:
        _check_n_axes(n_axes)
        if not 0 < max_datagram <= MAX_UDP_PAYLOAD:
            raise ValueError(f"max_datagram must be in 1..{MAX_UDP_PAYLOAD}, got {max_datagram}")
        if not 0.0 < quaternion_tolerance < 1.0:
            raise ValueError(f"quaternion_tolerance must be in (0, 1), got {quaternion_tolerance}")
        self._n_axes = n_axes
        self._max_datagram = max_datagram
        self._tolerance = quaternion_tolerance

    @property
    def n_axes(self) -> int:
        """Number of robot axes (6 or 7)."""
        return self._n_axes

    def decode(self, data: bytes | bytearray | memoryview) -> RobotMessage:
        """Parse and validate one datagram from the robot.

        Args:
            data: The UDP payload.

        Returns:
            The message in SI units and chain order.

        Raises:
            ProtocolError: reason ``oversized``, ``parse``, ``wrong_type``, ``missing``,
                ``joint_count``, ``not_finite`` or ``bad_quaternion``.
        """
        if not isinstance(data, bytes):
            data = bytes(data)  # the protobuf API takes bytes; a copy of <= 4 kB is cheap
        length = len(data)
        if length > self._max_datagram:
            raise ProtocolError("oversized", f"{length} bytes > {self._max_datagram}")
        try:
            out = _read_layout(data, self._n_axes, self._tolerance)
        except Exception:  # not expected (the pattern fixes every shape); protobuf decides
            out = None
        return self._decode_protobuf(data, length) if out is None else out

    def _decode_protobuf(self, data: bytes, length: int) -> RobotMessage:
        """The protobuf classes' path: any layout, and the reasons of every refusal."""
        try:
            # A fresh message per datagram: re-parsing into one reused message grows its
            # upb arena with every call, while a dropped message frees its arena, and
            # FromString is no slower (docs/benchmarks.md).
            msg = _EgmRobot.FromString(data)
        except Exception as exc:  # DecodeError, but upb may raise other types on odd input
            raise ProtocolError("parse", f"{type(exc).__name__}: {exc}") from exc
        n_axes, tolerance = self._n_axes, self._tolerance
        out = _convert_fast(msg, length, n_axes, tolerance)
        return _convert(msg, length, n_axes, tolerance) if out is None else out


def decode_robot(
    data: bytes | bytearray | memoryview,
    *,
    n_axes: int = 7,
    max_datagram: int = DEFAULT_MAX_DATAGRAM,
    quaternion_tolerance: float = 1e-3,
) -> RobotMessage:
    """One-shot :meth:`RobotDecoder.decode` (allocates a decoder; use the class in loops)."""
    decoder = RobotDecoder(
        n_axes, max_datagram=max_datagram, quaternion_tolerance=quaternion_tolerance
    )
    return decoder.decode(data)


#: One-byte varints 0..127.
_SMALL_VARINTS = tuple(bytes((n,)) for n in range(0x80))


def _varint_bytes(value: int) -> bytes:
    """The canonical varint of a uint32 (as protobuf writes it)."""
    if value < 0x80:
        return _SMALL_VARINTS[value]
    if value < 0x4000:
        return bytes((value & 0x7F | 0x80, value >> 7))
    low = value & 0x7F | 0x80
    if value < 0x200000:
        return bytes((low, value >> 7 & 0x7F | 0x80, value >> 14))
    if value < 0x10000000:
        return bytes((low, value >> 7 & 0x7F | 0x80, value >> 14 & 0x7F | 0x80, value >> 21))
    return bytes(
        (
            low,
            value >> 7 & 0x7F | 0x80,
            value >> 14 & 0x7F | 0x80,
            value >> 21 & 0x7F | 0x80,
            value >> 28,  # at most 4 bits for a uint32
        )
    )


# An EgmSensor after its header, as protobuf serializes it (fields in number order,
# repeated doubles unpacked): planned = 2 {joints = 1 {6 × (0x09, double)}, externalJoints
# = 3 {(0x09, double)}} and, when given, speedRef = 3 with the same two fields. The tags and
# lengths are constant arguments of one ``struct`` call; only the doubles vary.
_JOINT_PART = "BBBB" + "Bd" * 6  # tag, length, joints tag, 0x36, the six joints
_EXTERNAL = "BBBd"  # externalJoints tag, 0x09, joints tag, axis 7
_BODY_7 = struct.Struct("<" + _JOINT_PART + _EXTERNAL).pack
_BODY_7_SPEED = struct.Struct("<" + (_JOINT_PART + _EXTERNAL) * 2).pack
_BODY_6 = struct.Struct("<" + _JOINT_PART).pack
_BODY_6_SPEED = struct.Struct("<" + _JOINT_PART * 2).pack
_MTYPE_CORRECTION = bytes((3 << 3, _MSGTYPE_CORRECTION))  # header.mtype, a one-byte varint


class SensorEncoder:
    """Encodes joint references as ``EgmSensor`` datagrams (position guidance).

    The bytes are those protobuf's ``SerializeToString`` writes for an ``EgmSensor``
    holding ``header`` (seqno, tm, ``MSGTYPE_CORRECTION``), ``planned`` (joints and, for
    7 axes, externalJoints) and optionally ``speedRef``; they are assembled directly
    (the header's varints, then one ``struct`` call for the rest).
    ``header.seqno`` is 0 on the first message after construction or :meth:`reset`,
    then +1 per produced datagram (wrapping at 2³²); a refused command consumes no number.

    Args:
        n_axes: 7 (YuMi arm) or 6.
    """

    def __init__(self, n_axes: int = 7) -> None:
        _check_n_axes(n_axes)
        self._n_axes = n_axes
        self._shape = (n_axes,)
        self._next_seqno = 0
        # The header field ``0a len 08 seqno 10 tm 18 03`` as last written. Beyond their
        # first byte, the varints of seqno and tm are fixed by ``value >> 7``, which changes
        # every 128 datagrams (seqno) or 0.128 s (tm); meanwhile only the first bytes are
        # rewritten.
        self._head = bytearray()
        self._seqno_high = self._tm_high = -1
        self._seqno_more = self._tm_more = 0  # 0x80 if the varint has more bytes, else 0
        self._tm_at = 0  # index of tm's first byte in the header

    @property
    def next_seqno(self) -> int:
        """The ``seqno`` the next datagram will carry."""
        return self._next_seqno

    def reset(self, next_seqno: int = 0) -> None:
        """Start a new session: the next datagram carries ``next_seqno``."""
        if not 0 <= next_seqno <= _UINT32:
            raise ValueError(f"next_seqno must be a uint32, got {next_seqno}")
        self._next_seqno = next_seqno

    def _wire(self, values: ArrayLike, field: str) -> tuple[float, ...]:
        """``values`` [rad] as wire joints [deg]: axes 1-6, then axis 7 for a 7-axis arm."""
        arr = values if type(values) is np.ndarray else np.asarray(values, dtype=np.float64)
        if arr.shape != self._shape:
            raise ProtocolError(
                "joint_count", f"{field} has shape {arr.shape}, expected {self._shape}"
            )
        if arr.dtype is not _FLOAT64:  # the canonical float64 dtype is one object
            arr = arr.astype(np.float64)
        # tolist() then float arithmetic on locals: cheaper than numpy ufuncs on 7 values.
        k = _RAD_TO_DEG
        if self._n_axes == 7:
            a1, a2, a7, a3, a4, a5, a6 = arr.tolist()
            a7 *= k
        else:
            a1, a2, a3, a4, a5, a6 = arr.tolist()
            a7 = 0.0
        a1 *= k
        a2 *= k
        a3 *= k
        a4 *= k
        a5 *= k
        a6 *= k
        total = a1 + a2 + a3 + a4 + a5 + a6 + a7
        if total - total != 0.0:  # NaN or Inf in degrees (or finite ones overflowing the sum)
            deg = [v * k for v in arr.tolist()]
            if not all(math.isfinite(v) for v in deg):
                index = next(i for i, v in enumerate(deg) if not math.isfinite(v))
                raise ProtocolError("not_finite", f"{field}[{index}]")
        if self._n_axes == 7:
            return a1, a2, a3, a4, a5, a6, a7
        return a1, a2, a3, a4, a5, a6

    def encode(self, q_ref: ArrayLike, qd_ref: ArrayLike | None, tm_ms: int | None) -> bytes:
        """Build the next datagram.

        Args:
            q_ref: (n_axes,) joint position reference, chain order [rad]
                → ``planned.joints`` / ``planned.externalJoints`` [deg].
            qd_ref: (n_axes,) joint speed feed-forward [rad/s] → ``speedRef`` [deg/s],
                or None to send no ``speedRef``.
            tm_ms: Sender time [ms] (taken modulo 2³²), or None to leave ``tm`` unset.

        Returns:
            The serialized ``EgmSensor``.

        Raises:
            ProtocolError: ``joint_count`` (wrong shape) or ``not_finite``; nothing is
                produced and the sequence number is not consumed.
            ValueError: If ``tm_ms`` is negative.
            TypeError: If ``tm_ms`` is not an integer.
        """
        q = self._wire(q_ref, "q_ref")
        v = self._wire(qd_ref, "qd_ref") if qd_ref is not None else None
        if tm_ms is None:
            header = b"\x08" + _varint_bytes(self._next_seqno) + _MTYPE_CORRECTION
            head: bytes | bytearray = b"\x0a" + _SMALL_VARINTS[len(header)] + header
        else:
            if tm_ms < 0:
                raise ValueError(f"tm_ms must be >= 0, got {tm_ms}")
            seqno, tm = self._next_seqno, operator.index(tm_ms) & _UINT32
            head = self._head
            if seqno >> 7 == self._seqno_high and tm >> 7 == self._tm_high:
                head[3] = seqno & 0x7F | self._seqno_more
                head[self._tm_at] = tm & 0x7F | self._tm_more
            else:
                head = self._new_head(seqno, tm)
        if self._n_axes == 7:
            j1, j2, j3, j4, j5, j6, j7 = q
            if v is None:
                # planned: 2 + 54 joints, 2 + 9 externalJoints = 67 bytes.
                body = _BODY_7(
                    0x12, 67, 0x0A, 54, 9, j1, 9, j2, 9, j3, 9, j4, 9, j5, 9, j6, 0x1A, 9, 9, j7
                )
            else:
                s1, s2, s3, s4, s5, s6, s7 = v
                body = _BODY_7_SPEED(
                    0x12, 67, 0x0A, 54, 9, j1, 9, j2, 9, j3, 9, j4, 9, j5, 9, j6, 0x1A, 9, 9, j7,
                    0x1A, 67, 0x0A, 54, 9, s1, 9, s2, 9, s3, 9, s4, 9, s5, 9, s6, 0x1A, 9, 9, s7,
                )  # fmt: skip
        else:
            j1, j2, j3, j4, j5, j6 = q
            if v is None:
                body = _BODY_6(0x12, 56, 0x0A, 54, 9, j1, 9, j2, 9, j3, 9, j4, 9, j5, 9, j6)
            else:
                s1, s2, s3, s4, s5, s6 = v
                body = _BODY_6_SPEED(
                    0x12, 56, 0x0A, 54, 9, j1, 9, j2, 9, j3, 9, j4, 9, j5, 9, j6,
                    0x1A, 56, 0x0A, 54, 9, s1, 9, s2, 9, s3, 9, s4, 9, s5, 9, s6,
                )  # fmt: skip
        self._next_seqno = (self._next_seqno + 1) & _UINT32
        return b"".join((head, body))

    def _new_head(self, seqno: int, tm: int) -> bytearray:
        """Write the header field for ``seqno`` and ``tm`` and remember its layout."""
        seqno_bytes, tm_bytes = _varint_bytes(seqno), _varint_bytes(tm)
        header = b"\x08" + seqno_bytes + b"\x10" + tm_bytes + _MTYPE_CORRECTION
        head = self._head = bytearray(b"\x0a" + _SMALL_VARINTS[len(header)] + header)
        self._seqno_high, self._tm_high = seqno >> 7, tm >> 7
        self._seqno_more = 0x80 if seqno >> 7 else 0
        self._tm_more = 0x80 if tm >> 7 else 0
        self._tm_at = 4 + len(seqno_bytes)
        return head
