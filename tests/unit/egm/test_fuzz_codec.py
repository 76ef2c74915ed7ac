"""Fuzzing the robot-side codec: whatever the bytes, only ProtocolError escapes, and what
is accepted is finite, unit-quaternion and exactly what the wire said.

The CI sample is a few thousand inputs (Hypothesis, derandomized, plus a seeded batch of
the soak's own generators); ``scripts/fuzz_soak.py`` and ``scripts/fuzz_atheris.py`` run
the same checks at ≥ 100 000 inputs.
"""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np
import pytest
from hostile_robot import (
    Q_HOME,
    mutated,
    oracle_accepts,
    random_bytes,
    robot_bytes,
    robot_message,
    truncated,
    wrong_message_types,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from egm_dmp.egm import egm_pb2
from egm_dmp.egm.codec import PROTOCOL_ERROR_REASONS, RobotDecoder, RobotMessage
from egm_dmp.errors import ProtocolError

pytestmark = pytest.mark.timeout(60)

FUZZ = settings(
    max_examples=600,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
VALID = robot_bytes(123, Q_HOME, 17.25)
DECODER = RobotDecoder(7)


def decode_or_reason(data: bytes) -> RobotMessage | str:
    """The decoded message, or the ProtocolError reason. Any other exception fails."""
    try:
        return DECODER.decode(data)
    except ProtocolError as exc:
        assert exc.reason in PROTOCOL_ERROR_REASONS
        return exc.reason


def check_accepted(msg: RobotMessage, data: bytes) -> None:
    """An accepted message is finite, unit-quaternion and equal to the wire values."""
    raw = egm_pb2.EgmRobot()
    raw.ParseFromString(data)
    fb = raw.feedBack
    j, e = list(fb.joints.joints), fb.externalJoints.joints[0]
    expected = np.radians([j[0], j[1], e, j[2], j[3], j[4], j[5]])
    assert msg.q.shape == (7,)
    assert np.isfinite(msg.q).all()
    np.testing.assert_allclose(msg.q, expected, rtol=1e-15, atol=0.0)
    assert msg.seqno == raw.header.seqno
    for arr in (msg.q_planned, msg.torques, msg.measured_force):
        assert arr is None or np.isfinite(arr).all()
    for pose in (msg.pose, msg.pose_planned):
        if pose is not None:
            assert np.isfinite(pose.position).all()
            assert abs(float(np.linalg.norm(pose.quaternion)) - 1.0) < 1e-12
    for value in (msg.time_s, msg.planned_time_s, msg.utilization_rate):
        assert value is None or math.isfinite(value)


def judge(data: bytes) -> None:
    """Only ProtocolError; the verdict agrees with the independent oracle."""
    out = decode_or_reason(data)
    accepted = isinstance(out, RobotMessage)
    assert accepted == oracle_accepts(data), (out, data.hex())
    if isinstance(out, RobotMessage):
        check_accepted(out, data)


@FUZZ
@given(st.binary(max_size=700))
def test_arbitrary_bytes(data: bytes) -> None:
    judge(data)


_OPS = st.lists(
    st.tuples(
        st.integers(0, 4), st.integers(0, 10_000), st.integers(0, 255), st.binary(max_size=9)
    ),
    min_size=1,
    max_size=6,
)


def _apply(ops: list[tuple[int, int, int, bytes]], valid: bytes) -> bytes:
    data = bytearray(valid)
    for op, where, value, chunk in ops:
        pos = where % (len(data) + 1)
        if op == 0 and pos < len(data):
            data[pos] ^= 1 << (value % 8)
        elif op == 1 and pos < len(data):
            data[pos] = value
        elif op == 2:
            data[pos:pos] = chunk
        elif op == 3:
            del data[pos : pos + 1 + value % 16]
        else:
            data = data[:pos]
    return bytes(data)


@FUZZ
@given(_OPS)
def test_mutations_of_a_valid_message(ops: list[tuple[int, int, int, bytes]]) -> None:
    judge(_apply(ops, VALID))


_ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)
_SANE = st.floats(-1e3, 1e3, allow_nan=False)


@st.composite
def _robot_fields(draw: Any) -> bytes:
    """An EgmRobot with every used field independently present, absent or odd."""
    msg = robot_message(draw(st.integers(0, 2**32 - 1)), Q_HOME, 3.0)
    values = st.one_of(_SANE, _ANY_FLOAT)
    if draw(st.booleans()):
        del msg.feedBack.joints.joints[:]
        msg.feedBack.joints.joints.extend(draw(st.lists(values, min_size=0, max_size=8)))
    if draw(st.booleans()):
        del msg.feedBack.externalJoints.joints[:]
        msg.feedBack.externalJoints.joints.extend(draw(st.lists(values, max_size=3)))
    if draw(st.booleans()):
        o = msg.feedBack.cartesian.orient
        o.u0, o.u1, o.u2, o.u3 = (draw(st.one_of(st.floats(-1.1, 1.1), _ANY_FLOAT)) for _ in "0123")
    if draw(st.booleans()):
        msg.feedBack.cartesian.pos.x = draw(values)
    if draw(st.booleans()):
        msg.planned.joints.joints[draw(st.integers(0, 5))] = draw(values)
    if draw(st.booleans()):
        del msg.torqueRef.joints[:]
        msg.torqueRef.joints.extend(draw(st.lists(values, max_size=8)))
    if draw(st.booleans()):
        msg.measuredForce.force.extend(draw(st.lists(values, max_size=7)))
    if draw(st.booleans()):
        msg.utilizationRate = draw(values)
    for path in draw(st.sets(st.sampled_from(_OPTIONAL_PATHS), max_size=2)):
        *parents, leaf = path.split(".")
        target: Any = msg
        for name in parents:
            target = getattr(target, name)
        target.ClearField(leaf)
    if draw(st.booleans()):
        msg.header.mtype = draw(st.sampled_from(egm_pb2.EgmHeader.MessageType.values()))
    return msg.SerializePartialToString()


_OPTIONAL_PATHS = (
    "header",
    "header.seqno",
    "feedBack",
    "feedBack.joints",
    "feedBack.externalJoints",
    "feedBack.cartesian",
    "feedBack.cartesian.orient",
    "feedBack.cartesian.euler",
    "feedBack.time",
    "feedBack.time.sec",
    "planned",
    "planned.joints",
    "planned.cartesian.pos",
    "torqueRef",
    "motorState",
)


@FUZZ
@given(_robot_fields())
def test_structured_fields(data: bytes) -> None:
    judge(data)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.lists(_ANY_FLOAT, min_size=6, max_size=7))
def test_sensor_messages_are_the_wrong_type(seqno: int, joints: list[float]) -> None:
    sensor = egm_pb2.EgmSensor()
    sensor.header.seqno = seqno
    sensor.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    sensor.planned.joints.joints.extend(joints[:6])
    sensor.planned.externalJoints.joints.extend(joints[6:])
    assert decode_or_reason(sensor.SerializeToString()) == "wrong_type"


def test_seeded_batch_of_the_soak_generators() -> None:
    """2 000 inputs of each soak generator (seed 5), verdicts equal to the oracle."""
    rng = random.Random(5)
    verdicts = {"random": 0, "truncated": 0, "mutated": 0, "accepted": 0}
    for _ in range(2000):
        for kind, data in (
            ("random", random_bytes(rng)),
            ("truncated", truncated(rng, VALID)),
            ("mutated", mutated(rng, VALID)),
        ):
            judge(data)
            verdicts[kind] += 1
            verdicts["accepted"] += isinstance(decode_or_reason(data), RobotMessage)
    for data in wrong_message_types(rng):
        assert decode_or_reason(data) == "wrong_type"
    # Truncations and random bytes never pass; a share of the mutations (bytes inside a
    # float, unknown fields) legitimately does, and was checked value by value above.
    assert 0 < verdicts["accepted"] < 1000
