"""egm_dmp.egm.codec: golden bytes, SI/axis-order round trips, and every rejection reason.

Robot messages are built with the generated egm_pb2 classes in ABB units (mm, degrees, wire
order), so a unit or ordering bug in the codec cannot cancel out against the test.
"""

from __future__ import annotations

import contextlib
import math
import os
import struct
import subprocess
import sys
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from egm_dmp.egm import egm_pb2
from egm_dmp.egm.codec import (
    PROTOCOL_ERROR_REASONS,
    MciState,
    MotorState,
    RapidState,
    RobotDecoder,
    SensorEncoder,
    decode_robot,
    joints_chain_to_wire,
    joints_wire_to_chain,
)
from egm_dmp.errors import ProtocolError

VECTOR_SENSOR = bytes.fromhex(
    "0a040801180312430a36099a9999999999b93f099a9999999999b93f099a9999999999b93f099a9999999999"
    "b93f099a9999999999b93f099a9999999999b93f1a09099a9999999999c93f"
)
VECTOR_ROBOT = bytes.fromhex(
    "0a07080510d209180212490a3609000000000000f03f090000000000000040090000000000000840090000"
    "0000000010400900000000000014400900000000000018401a09090000000000001e40220408641005220208"
    "012a020803300042020802"
)
FORCE_NEW = bytes.fromhex(
    "4a380801" + "".join("11" + struct.pack("<d", v).hex() for v in (1, 2, 3, 4, 5, 6))
)
FORCE_V11 = bytes.fromhex("4a36" + "".join("09" + struct.pack("<d", v).hex() for v in range(1, 7)))
WIRE_TO_CHAIN = [0, 1, 6, 2, 3, 4, 5]  # chain index -> index in (joints[0..5], ext[0])

finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)


def robot_msg(
    joints: list[float] | None = None,
    external: list[float] | None = None,
    *,
    seqno: int = 7,
    pose: bool = False,
) -> Any:
    """A minimal valid EgmRobot in ABB units (degrees)."""
    msg = egm_pb2.EgmRobot()
    msg.header.seqno = seqno
    msg.header.tm = 40
    msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    msg.feedBack.joints.joints.extend([10, 20, 30, 40, 50, 60] if joints is None else joints)
    msg.feedBack.externalJoints.joints.extend([70] if external is None else external)
    if pose:
        set_pose(msg.feedBack.cartesian, (300.0, -100.0, 250.0), (0.5, 0.5, -0.5, 0.5))
    return msg


def set_pose(pose: Any, pos_mm: tuple[float, ...], quat: tuple[float, ...]) -> None:
    pose.pos.x, pose.pos.y, pose.pos.z = pos_mm
    pose.orient.u0, pose.orient.u1, pose.orient.u2, pose.orient.u3 = quat


def reason_of(data: bytes, **kwargs: Any) -> str:
    with pytest.raises(ProtocolError) as info:
        decode_robot(data, **kwargs)
    assert info.value.reason in PROTOCOL_ERROR_REASONS
    return info.value.reason


# --- golden vectors: fixed bytes of known messages ------------------------------------------


def test_decode_robot_vector() -> None:
    m = decode_robot(VECTOR_ROBOT)
    assert (m.seqno, m.tm_ms, m.mtype, m.raw_length) == (5, 1234, 2, 98)
    # ABB axes 1..6 = 1..6 deg and axis 7 = 7.5 deg, in chain order [1, 2, 7, 3, 4, 5, 6].
    np.testing.assert_allclose(m.q, np.radians([1, 2, 7.5, 3, 4, 5, 6]), rtol=1e-15)
    assert m.time_s == pytest.approx(100.000005, abs=1e-9)
    assert m.motor_state is MotorState.ON
    assert m.mci_state is MciState.RUNNING
    assert m.rapid_state is RapidState.RUNNING
    assert m.mci_convergence_met is False
    assert m.q_planned is None and m.pose is None and m.pose_planned is None
    assert m.planned_time_s is None and m.torques is None and m.measured_force is None
    assert m.fc_active is None and m.utilization_rate is None
    with pytest.raises(ValueError):
        m.q[0] = 1.0  # read-only arrays: a frozen value stays frozen


def test_encode_sensor_vector() -> None:
    encoder = SensorEncoder()
    first = egm_pb2.EgmSensor.FromString(encoder.encode(np.zeros(7), None, None))
    assert first.header.seqno == 0
    # Chain order: axis 7 (0.2 deg) is the third element.
    q = np.radians([0.1, 0.1, 0.2, 0.1, 0.1, 0.1, 0.1])
    assert encoder.encode(q, None, None) == VECTOR_SENSOR

    encoder.reset(next_seqno=1)
    assert encoder.encode(q, None, None) == VECTOR_SENSOR


def test_sensor_vector_is_not_a_robot_message() -> None:
    assert reason_of(VECTOR_SENSOR) == "wrong_type"


# --- encoder --------------------------------------------------------------------------------


def test_seqno_increments_by_exactly_one_and_resets() -> None:
    encoder = SensorEncoder()
    q = np.zeros(7)
    seqnos = [egm_pb2.EgmSensor.FromString(encoder.encode(q, q, 5)).header.seqno for _ in range(5)]
    assert seqnos == [0, 1, 2, 3, 4]
    encoder.reset()
    assert egm_pb2.EgmSensor.FromString(encoder.encode(q, q, 5)).header.seqno == 0
    encoder.reset(next_seqno=2**32 - 1)
    encoder.encode(q, q, 5)
    assert encoder.next_seqno == 0  # uint32 wrap


@settings(max_examples=200, deadline=None)
@given(
    q=st.lists(st.floats(-7, 7), min_size=7, max_size=7),
    qd=st.lists(st.floats(-4, 4), min_size=7, max_size=7),
    tm=st.integers(0, 2**40),
)
def test_encode_wire_order_and_units(q: list[float], qd: list[float], tm: int) -> None:
    encoder = SensorEncoder()
    msg = egm_pb2.EgmSensor.FromString(encoder.encode(np.array(q), np.array(qd), tm))
    assert msg.header.mtype == egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    assert msg.header.tm == tm % 2**32
    for part, values in ((msg.planned, q), (msg.speedRef, qd)):
        wire = list(part.joints.joints) + list(part.externalJoints.joints)
        assert len(part.joints.joints) == 6 and len(part.externalJoints.joints) == 1
        # ABB axis a (1..7) sits at chain index [0, 1, 3, 4, 5, 6, 2][a - 1].
        expected = [values[i] * 180.0 / math.pi for i in (0, 1, 3, 4, 5, 6, 2)]
        np.testing.assert_allclose(wire, expected, rtol=1e-14, atol=1e-300)


def test_encode_updates_in_place_and_clears_speed() -> None:
    encoder = SensorEncoder()
    encoder.encode(np.ones(7), np.ones(7), 1)
    msg = egm_pb2.EgmSensor.FromString(encoder.encode(np.full(7, 0.5), None, None))
    assert not msg.HasField("speedRef") and not msg.header.HasField("tm")
    np.testing.assert_allclose(msg.planned.joints.joints, [math.degrees(0.5)] * 6)


@pytest.mark.parametrize(
    ("q", "qd", "reason"),
    [
        (np.zeros(6), np.zeros(7), "joint_count"),
        (np.zeros(7), np.zeros(8), "joint_count"),
        (np.zeros((7, 1)), None, "joint_count"),
        (np.array([0, 0, np.nan, 0, 0, 0, 0]), None, "not_finite"),
        (np.zeros(7), np.array([0, 0, 0, 0, 0, 0, np.inf]), "not_finite"),
    ],
)
def test_encode_refuses_bad_commands(q: Any, qd: Any, reason: str) -> None:
    encoder = SensorEncoder()
    with pytest.raises(ProtocolError) as info:
        encoder.encode(q, qd, 0)
    assert info.value.reason == reason
    assert encoder.next_seqno == 0  # no datagram produced, no number consumed
    with pytest.raises(ValueError):
        encoder.encode(np.zeros(7), None, -1)


def test_six_axis_encoder_sends_no_external_joints() -> None:
    encoder = SensorEncoder(n_axes=6)
    msg = egm_pb2.EgmSensor.FromString(encoder.encode(np.arange(6.0), np.zeros(6), 0))
    np.testing.assert_allclose(msg.planned.joints.joints, np.degrees(np.arange(6.0)))
    assert not msg.planned.HasField("externalJoints")


# --- decoder: round trips -------------------------------------------------------------------


unit_quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda v: sum(x * x for x in v) > 1e-3
)


@settings(max_examples=200, deadline=None)
@given(
    joints=st.lists(finite, min_size=6, max_size=6),
    external=st.lists(finite, min_size=1, max_size=6),
    pos=st.lists(finite, min_size=3, max_size=3),
    quat=unit_quaternions,
    torques=st.lists(finite, min_size=7, max_size=7),
    seqno=st.integers(0, 2**32 - 1),
)
def test_decode_si_and_axis_mapping(
    joints: list[float],
    external: list[float],
    pos: list[float],
    quat: list[float],
    torques: list[float],
    seqno: int,
) -> None:
    norm = math.sqrt(sum(x * x for x in quat))
    unit = tuple(x / norm for x in quat)
    msg = robot_msg(joints, external, seqno=seqno)
    set_pose(msg.feedBack.cartesian, tuple(pos), unit)
    msg.planned.MergeFromString(msg.feedBack.SerializeToString())  # same layout
    msg.torqueRef.joints.extend(torques)
    m = RobotDecoder().decode(msg.SerializeToString())

    wire = [*joints, external[0]]
    expected_q = [math.radians(wire[i]) for i in WIRE_TO_CHAIN]
    np.testing.assert_allclose(m.q, expected_q, rtol=1e-14, atol=1e-300)
    assert m.q_planned is not None
    np.testing.assert_array_equal(m.q_planned, m.q)
    assert m.pose is not None
    np.testing.assert_allclose(m.pose.position, np.array(pos) / 1000.0, rtol=1e-14, atol=1e-300)
    np.testing.assert_allclose(m.pose.quaternion, unit, atol=1e-12)  # w first = u0
    assert m.torques is not None
    np.testing.assert_array_equal(m.torques, [torques[i] for i in WIRE_TO_CHAIN])
    assert m.seqno == seqno

    # And back: chain -> wire reproduces the wire joints (to rounding).
    wire_joints, wire_external = joints_chain_to_wire(m.q)
    np.testing.assert_allclose(wire_joints, joints, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(wire_external, external[:1], rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(joints_wire_to_chain(joints, external), m.q)


def test_six_axis_decoder_ignores_external_joints() -> None:
    m = decode_robot(robot_msg(external=[]).SerializeToString(), n_axes=6)
    np.testing.assert_allclose(m.q, np.radians([10, 20, 30, 40, 50, 60]))


def test_quaternion_near_unit_is_normalised() -> None:
    msg = robot_msg()
    set_pose(msg.feedBack.cartesian, (0, 0, 0), (1.0005, 0, 0, 0))
    m = decode_robot(msg.SerializeToString())
    assert m.pose is not None
    np.testing.assert_allclose(m.pose.quaternion, [1, 0, 0, 0], atol=1e-15)


def test_six_torques_on_a_seven_axis_arm_are_not_guessed() -> None:
    msg = robot_msg()
    msg.torqueRef.joints.extend([1, 2, 3, 4, 5, 6])
    assert decode_robot(msg.SerializeToString()).torques is None


def test_states_utilization_and_times() -> None:
    msg = robot_msg()
    msg.motorState.state = egm_pb2.EgmMotorState.MOTORS_OFF
    msg.mciState.state = egm_pb2.EgmMCIState.MCI_ERROR
    msg.rapidExecState.state = egm_pb2.EgmRapidCtrlExecState.RAPID_STOPPED
    msg.mciConvergenceMet = True
    msg.utilizationRate = 87.5
    msg.planned.joints.joints.extend([1, 2, 3, 4, 5, 6])
    msg.planned.externalJoints.joints.append(7)
    msg.planned.time.sec, msg.planned.time.usec = 3, 250_000
    m = decode_robot(msg.SerializeToString())
    assert (m.motor_state, m.mci_state, m.rapid_state) == (
        MotorState.OFF,
        MciState.ERROR,
        RapidState.STOPPED,
    )
    assert m.mci_convergence_met is True and m.utilization_rate == 87.5
    assert m.planned_time_s == pytest.approx(3.25)
    assert m.time_s is None


# --- measuredForce: both layouts (docs/egm-protocol.md) -------------------------------------


def test_measured_force_new_layout() -> None:
    assert len(FORCE_NEW) == 58
    msg = egm_pb2.EgmRobot.FromString(FORCE_NEW)
    assert msg.measuredForce.fcActive and list(msg.measuredForce.force) == [1, 2, 3, 4, 5, 6]
    m = decode_robot(robot_msg().SerializeToString() + FORCE_NEW)
    assert m.fc_active is True
    np.testing.assert_array_equal(m.measured_force, [1, 2, 3, 4, 5, 6])


def test_measured_force_v11_layout() -> None:
    assert len(FORCE_V11) == 56
    assert list(egm_pb2.EgmRobot.FromString(FORCE_V11).measuredForce.force) == []
    m = decode_robot(robot_msg().SerializeToString() + FORCE_V11)
    assert m.fc_active is None
    np.testing.assert_array_equal(m.measured_force, [1, 2, 3, 4, 5, 6])


def test_measured_force_v11_packed() -> None:
    body = b"\x0a\x30" + struct.pack("<6d", -1.5, 2, 3, 4, 5, 6e3)
    force = b"\x4a" + bytes([len(body)]) + body
    m = decode_robot(robot_msg().SerializeToString() + force)
    np.testing.assert_array_equal(m.measured_force, [-1.5, 2, 3, 4, 5, 6e3])
    bad = b"\x4a\x07\x0a\x05" + b"\x00" * 5
    assert reason_of(robot_msg().SerializeToString() + bad) == "parse"


# --- decoder: tolerance and rejection -------------------------------------------------------


def test_unknown_fields_are_tolerated() -> None:
    base = robot_msg(pose=True)
    reference = decode_robot(base.SerializeToString())
    # Field 99 (varint) at top level, field 15 (double) inside feedBack, unknown enum value.
    base.feedBack.MergeFromString(b"\x79" + struct.pack("<d", 1.0))
    data = base.SerializeToString() + b"\x98\x06\x2a" + b"\x22\x02\x08\x07"
    m = decode_robot(data)
    np.testing.assert_array_equal(m.q, reference.q)
    assert m.pose is not None and reference.pose is not None
    np.testing.assert_array_equal(m.pose.quaternion, reference.pose.quaternion)
    assert m.motor_state is MotorState.UNDEFINED  # state 7 is newer than our schema


def _without(path: str) -> bytes:
    msg = robot_msg(pose=True)
    *parents, leaf = path.split(".")
    target = msg
    for name in parents:
        target = getattr(target, name)
    target.ClearField(leaf)
    data: bytes = msg.SerializePartialToString()
    return data


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"\x00" * 5000, "oversized"),
        (b"\xff\xff\xff\xff", "parse"),
        (VECTOR_ROBOT[:-3], "parse"),
        (_without("header"), "missing"),
        (_without("header.seqno"), "missing"),
        (_without("header.mtype"), "wrong_type"),
        (_without("feedBack"), "missing"),
        (_without("feedBack.joints"), "missing"),
        (_without("feedBack.cartesian.pos.y"), "missing"),
        (_without("feedBack.cartesian.orient"), "missing"),
        (_without("feedBack.externalJoints"), "joint_count"),
        (robot_msg([1, 2, 3, 4, 5]).SerializeToString(), "joint_count"),
        (robot_msg([1, 2, 3, 4, 5, 6, 7]).SerializeToString(), "joint_count"),
    ],
)
def test_rejections(data: bytes, reason: str) -> None:
    assert reason_of(data) == reason


def test_oversized_limit_is_configurable() -> None:
    data = robot_msg(pose=True).SerializeToString()
    assert reason_of(data, max_datagram=len(data) - 1) == "oversized"
    assert decode_robot(data, max_datagram=len(data)).raw_length == len(data)
    with pytest.raises(ValueError):
        RobotDecoder(max_datagram=70_000)


def test_wrong_message_type() -> None:
    msg = robot_msg()
    msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    assert reason_of(msg.SerializeToString()) == "wrong_type"
    path = egm_pb2.EgmSensorPathCorr()
    path.header.mtype = egm_pb2.EgmHeader.MSGTYPE_PATH_CORRECTION
    path.pathCorr.pos.x = path.pathCorr.pos.y = path.pathCorr.pos.z = 0.0
    path.pathCorr.age = 1
    assert reason_of(path.SerializeToString()) == "wrong_type"


@pytest.mark.parametrize("where", ["joints", "external", "pos", "quat", "torque", "force", "util"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_not_finite(where: str, bad: float) -> None:
    msg = robot_msg(pose=True)
    if where == "joints":
        msg.feedBack.joints.joints[3] = bad
    elif where == "external":
        msg.feedBack.externalJoints.joints[0] = bad
    elif where == "pos":
        msg.feedBack.cartesian.pos.z = bad
    elif where == "quat":
        msg.feedBack.cartesian.orient.u2 = bad
    elif where == "torque":
        msg.torqueRef.joints.extend([0, 0, 0, 0, 0, 0, bad])
    elif where == "force":
        msg.measuredForce.force.extend([0, bad, 0, 0, 0, 0])
    else:
        msg.utilizationRate = bad
    assert reason_of(msg.SerializeToString()) == "not_finite"


def test_huge_finite_values_are_not_called_infinite() -> None:
    m = decode_robot(robot_msg([1e308, 1e308, 0, 0, 0, 0]).SerializeToString())
    assert np.isfinite(m.q).all()


@pytest.mark.parametrize("quat", [(0, 0, 0, 0), (1.01, 0, 0, 0), (0.5, 0.5, 0.5, 0.4)])
def test_bad_quaternion(quat: tuple[float, ...]) -> None:
    msg = robot_msg()
    set_pose(msg.feedBack.cartesian, (0, 0, 0), quat)
    assert reason_of(msg.SerializeToString()) == "bad_quaternion"


def test_planned_part_is_validated_too() -> None:
    msg = robot_msg()
    msg.planned.joints.joints.extend([1, 2, 3])
    assert reason_of(msg.SerializeToString()) == "joint_count"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_garbage_never_leaks_protobuf_errors(data: bytes) -> None:
    decoder = RobotDecoder()
    try:
        decoder.decode(data)
    except ProtocolError as exc:
        assert exc.reason in PROTOCOL_ERROR_REASONS


@settings(max_examples=100, deadline=None)
@given(cut=st.integers(0, 97))
def test_decoder_state_does_not_leak_between_datagrams(cut: int) -> None:
    decoder = RobotDecoder()
    good = decoder.decode(VECTOR_ROBOT)
    with contextlib.suppress(ProtocolError):
        decoder.decode(VECTOR_ROBOT[:cut])
    again = decoder.decode(VECTOR_ROBOT)
    np.testing.assert_array_equal(again.q, good.q)
    assert again.time_s == good.time_s


# --- runtime --------------------------------------------------------------------------------


def test_refuses_non_upb_backend() -> None:
    env = {**os.environ, "PROTOCOL_BUFFERS_PYTHON_IMPLEMENTATION": "python"}
    result = subprocess.run(
        [sys.executable, "-c", "import egm_dmp.egm.codec"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode != 0
    assert "PROTOCOL_BUFFERS_PYTHON_IMPLEMENTATION" in result.stderr


def _rss_kib() -> int:
    with open("/proc/self/status", encoding="ascii") as status:
        return int(status.read().split("VmRSS:")[1].split()[0])


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs Linux /proc")
def test_decoding_many_datagrams_does_not_grow_memory() -> None:
    """A 250 Hz daemon decodes ~900,000 datagrams an hour: memory must not grow per call.

    Re-parsing into one reused upb message grows by about a kilobyte per call
    (``docs/benchmarks.md``), which would pass the 200 MB RSS budget within an hour.
    """
    data = robot_msg().SerializeToString()
    decoder = RobotDecoder()
    for _ in range(2_000):  # warm up allocator pools
        decoder.decode(data)
    before = _rss_kib()
    for _ in range(50_000):
        decoder.decode(data)
    assert _rss_kib() - before < 5_000  # a 1 kB/call leak would be ~50,000 kB


def test_speed_ref_comes_back_after_a_message_without_it() -> None:
    encoder = SensorEncoder()
    encoder.encode(np.ones(7), np.full(7, 0.1), 1)
    encoder.encode(np.ones(7), None, 2)
    msg = egm_pb2.EgmSensor.FromString(encoder.encode(np.ones(7), np.full(7, 0.2), 3))
    np.testing.assert_allclose(msg.speedRef.joints.joints, [math.degrees(0.2)] * 6)
    np.testing.assert_allclose(msg.speedRef.externalJoints.joints, [math.degrees(0.2)])
    msg = egm_pb2.EgmSensor.FromString(encoder.encode(np.ones(7), np.full(7, 0.3), 4))
    np.testing.assert_allclose(msg.speedRef.joints.joints, [math.degrees(0.3)] * 6)
