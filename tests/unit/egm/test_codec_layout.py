"""The codec's byte-level paths against the generated protobuf classes.

:class:`~egm_dmp.egm.codec.RobotDecoder` first reads a datagram in the controller's own
layout straight from the bytes and only falls back to parsing it with the protobuf classes
when the layout does not match. Whatever the layout reader accepts must be exactly what the
protobuf path returns (values bit for bit, types), and every datagram, accepted or refused,
must come out of ``decode`` as it comes out of the protobuf path alone (the same message or
the same reason and detail). :class:`~egm_dmp.egm.codec.SensorEncoder` assembles its bytes
itself; they must equal ``SerializeToString`` of an ``EgmSensor`` holding the same values.
"""

from __future__ import annotations

import math
import random
import struct
from typing import Any

import numpy as np
import pytest
from hostile_robot import Q_HOME, mutated, robot_message, structured_hostile, truncated
from hostile_robot import encode_varint as varint
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from egm_dmp.egm import codec, egm_pb2
from egm_dmp.errors import ProtocolError
from sim_server.wire import EgmRobotWriter, RobotStatus

pytestmark = pytest.mark.timeout(120)

FUZZ = settings(
    max_examples=400,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
UINT32 = st.integers(0, 2**32 - 1)
_DOUBLE = struct.Struct("<d")


# -- helpers -------------------------------------------------------------------------------


def read_varint(data: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, pos


def fields(data: bytes) -> list[tuple[int, bytes]]:
    """The top-level fields of a well-formed message: (field number, the field's bytes)."""
    out = []
    pos = 0
    while pos < len(data):
        start = pos
        tag, pos = read_varint(data, pos)
        wire_type = tag & 7
        if wire_type == 0:
            _, pos = read_varint(data, pos)
        elif wire_type == 1:
            pos += 8
        elif wire_type == 2:
            length, pos = read_varint(data, pos)
            pos += length
        elif wire_type == 5:
            pos += 4
        else:
            raise ValueError(f"wire type {wire_type}")
        out.append((tag >> 3, data[start:pos]))
    return out


def length_delimited(number: int, body: bytes) -> bytes:
    return varint(number << 3 | 2) + varint(len(body)) + body


def protobuf_outcome(data: bytes, n_axes: int) -> Any:
    """What the protobuf classes alone make of ``data``: the message or (reason, detail)."""
    decoder = codec.RobotDecoder(n_axes, max_datagram=codec.MAX_UDP_PAYLOAD)
    try:
        return decoder._decode_protobuf(data, len(data))
    except ProtocolError as exc:
        return (exc.reason, str(exc))


def same(a: Any, b: Any) -> bool:
    """Equal, arrays bit for bit, read-only, float64; the same types throughout."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.dtype == b.dtype == np.float64
            and a.shape == b.shape
            and not a.flags.writeable
            and not b.flags.writeable
            and a.tobytes() == b.tobytes()
        )
    if isinstance(a, tuple) and isinstance(b, tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(same, a, b))
    return type(a) is type(b) and a == b


def check(data: bytes, n_axes: int = 7) -> bool:
    """The layout reader only accepts what the protobuf path accepts, equally; ``decode``
    equals the protobuf path on every input. Returns whether the layout reader accepted."""
    expected = protobuf_outcome(data, n_axes)
    fast = codec._read_layout(data, n_axes, 1e-3)  # must never raise
    if fast is not None:
        assert isinstance(expected, codec.RobotMessage), (expected, data.hex())
        assert same(fast, expected), (fast, expected, data.hex())
    decoder = codec.RobotDecoder(n_axes, max_datagram=codec.MAX_UDP_PAYLOAD)
    try:
        got: Any = decoder.decode(data)
    except ProtocolError as exc:
        got = (exc.reason, str(exc))
    assert same(got, expected), (got, expected, data.hex())
    return fast is not None


def sim_datagrams() -> list[bytes]:
    """What egm-sim sends: RobotWare 7 with and without measuredForce, RobotWare 6 with and
    without the V1.1 one, at a few seqno, tm and clock values."""
    out = []
    status = RobotStatus(True, egm_pb2.EgmMCIState.MCI_RUNNING, True, False)
    quat = np.array([0.5, 0.5, -0.5, 0.5])
    for robotware, force in ((7, False), (7, True), (6, False), (6, True)):
        writer = EgmRobotWriter(epoch=1.7e9, robotware=robotware, measured_force=force)
        for seqno, t in ((0, 0.0), (127, 0.5), (128, 0.004), (70_000, 280.0), (2**32 - 1, 1e6)):
            q = Q_HOME + 0.01 * seqno % 0.3
            out.append(
                writer.build(
                    seqno=seqno,
                    t=t,
                    q_measured=q,
                    pose_measured=(np.array([0.3, -0.2, 0.25]), quat),
                    q_planned=q,
                    pose_planned=(np.array([0.31, -0.2, 0.25]), quat),
                    torque=np.arange(7.0) - 3.0,
                    status=status,
                    utilization=12.5,
                    force=np.arange(6.0) + 0.5,
                )
            )
    return out


# -- the decoder ---------------------------------------------------------------------------


def test_the_group_names_follow_the_pattern() -> None:
    """``_read_layout`` unpacks ``groups()`` by position, in the order of this tuple."""
    index = codec._LAYOUT_PATTERN.groupindex
    assert tuple(sorted(index, key=index.__getitem__)) == codec._LAYOUT_GROUPS


def test_what_the_controller_sends_takes_the_layout_path() -> None:
    """The simulator's datagrams and the test robot's, on either arm size (else useless)."""
    datagrams = sim_datagrams()
    for kwargs in ({}, {"torques": False}, {"cartesian": False}):
        datagrams.append(robot_message(7, Q_HOME, 12.5, **kwargs).SerializeToString())
    for data in datagrams:
        assert check(data), data.hex()
        assert check(data, n_axes=6), data.hex()


def test_layout_values_are_the_wire_values() -> None:
    """Not only equal to the protobuf path: equal to what was written (units, order)."""
    msg = robot_message(4_000_000_000, Q_HOME, 1.7e9 + 0.25)
    msg.feedBack.cartesian.orient.u0, msg.feedBack.cartesian.orient.u1 = 0.6, 0.8
    msg.measuredForce.fcActive = True
    msg.measuredForce.force.extend([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    out = codec._read_layout(msg.SerializeToString(), 7, 1e-3)
    assert out is not None
    assert out.seqno == 4_000_000_000
    assert out.tm_ms == msg.header.tm
    assert out.pose is not None
    np.testing.assert_array_equal(out.q, Q_HOME)  # degrees → radians, axis 7 third
    np.testing.assert_allclose(out.pose.position, [0.3, -0.2, 0.25], rtol=1e-15)
    np.testing.assert_allclose(out.pose.quaternion, [0.6, 0.8, 0.0, 0.0], rtol=1e-15)
    assert out.time_s == out.planned_time_s == msg.feedBack.time.sec + 0.25
    np.testing.assert_array_equal(out.torques, [0.5, -1.0, 0.01, 0.25, 0.1, -0.2, 0.05])
    np.testing.assert_array_equal(out.measured_force, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert out.fc_active is True
    assert out.mci_convergence_met is False
    assert (out.motor_state, out.mci_state, out.rapid_state) == (
        codec.MotorState.ON,
        codec.MciState.RUNNING,
        codec.RapidState.RUNNING,
    )


def test_every_hostile_class_is_refused_with_the_protobuf_reason() -> None:
    for reason, data in structured_hostile(5, 1.0):
        for n_axes in (7, 6):
            check(data, n_axes)
        with pytest.raises(ProtocolError) as info:
            codec.RobotDecoder(7).decode(data)
        assert info.value.reason == reason


def test_random_mutations_and_truncations_agree() -> None:
    rng = random.Random(3)
    valid = sim_datagrams()
    for _ in range(3000):
        base = rng.choice(valid)
        check(mutated(rng, base))
        check(truncated(rng, base))


def test_reordered_fields_agree() -> None:
    """Protobuf takes fields in any order; the layout reader only the controller's."""
    rng = random.Random(4)
    for base in sim_datagrams()[::3]:
        parts = [raw for _, raw in fields(base)]
        for _ in range(30):
            shuffled = parts[:]
            rng.shuffle(shuffled)
            check(b"".join(shuffled))


def test_each_top_level_field_missing_or_doubled_agrees() -> None:
    for base in sim_datagrams()[::2]:
        parts = fields(base)
        for i in range(len(parts)):
            rest = [raw for j, (_, raw) in enumerate(parts) if j != i]
            check(b"".join(rest))
            check(b"".join(raw for _, raw in parts) + parts[i][1])  # a field twice: merged


def test_each_sub_field_missing_agrees() -> None:
    """Every leaf of feedBack and planned cleared in turn (required ones included)."""
    leaves = (
        "joints",
        "externalJoints",
        "cartesian",
        "cartesian.pos",
        "cartesian.orient",
        "cartesian.euler",
        "cartesian.pos.x",
        "cartesian.orient.u3",
        "cartesian.euler.z",
        "time",
        "time.sec",
        "time.usec",
    )
    for part in ("feedBack", "planned"):
        for leaf in leaves:
            msg = robot_message(9, Q_HOME, 1.5)
            *parents, name = f"{part}.{leaf}".split(".")
            target: Any = msg
            for parent in parents:
                target = getattr(target, parent)
            target.ClearField(name)
            for n_axes in (7, 6):
                check(msg.SerializePartialToString(), n_axes)


def test_two_measured_forces_are_merged_as_protobuf_does() -> None:
    """measuredForce in place (field 9 between 8 and 10) and once more at the end."""
    v11 = length_delimited(9, b"".join(b"\x09" + _DOUBLE.pack(v) for v in range(6)))
    tried = 0
    for data in sim_datagrams():
        parts = fields(data)
        forces = [raw for number, raw in parts if number == 9]
        if not forces:
            continue
        before = b"".join(raw for number, raw in parts if number < 9)
        after = b"".join(raw for number, raw in parts if number > 9)
        in_place = before + forces[0] + after
        assert check(in_place)
        for late in (forces[0], v11):
            check(in_place + late)  # V1.1 twice: 12 unknown values, no measured_force
            check(before + late + after + late)
        tried += 1
    assert tried == 10


def test_the_clock_cache_stays_small() -> None:
    decoder = codec.RobotDecoder(7)
    for sec in range(100):
        data = robot_message(sec, Q_HOME, 1000.0 + sec).SerializeToString()
        assert decoder.decode(data).time_s == 1000.0 + sec
        assert len(codec._SECONDS) <= 8


def test_unknown_fields_go_to_the_protobuf_path() -> None:
    base = robot_message(9, Q_HOME, 1.5).SerializeToString()
    parts = [raw for _, raw in fields(base)]
    extras = (
        b"\x78\x05",  # field 15, varint: newer than the schema
        b"\xa0\x06\x01",  # field 100
        length_delimited(7, b"\x09" + _DOUBLE.pack(1.0)),  # testSignals
        b"\x58\x03",  # moveIndex: known, read by the layout, ignored
        b"\x5d\x00\x00\x00\x00",  # field 11 as fixed32: the wrong wire type
    )
    for extra in extras:
        for at in range(len(parts) + 1):
            check(b"".join(parts[:at]) + extra + b"".join(parts[at:]))


def _packed(joints: bytes) -> bytes:
    """EgmJoints content ``(09 d)*`` as one packed field ``0a LEN d*``."""
    values = b"".join(joints[i + 1 : i + 9] for i in range(0, len(joints), 9))
    return length_delimited(1, values)


def test_packed_arrays_and_long_varints_agree() -> None:
    """Encodings protobuf accepts and the controller does not use: packed repeated
    doubles, varints and lengths with redundant continuation bytes."""
    msg = robot_message(300, Q_HOME, 2.0)
    joints = msg.feedBack.joints.SerializeToString()  # (09 d) × 6
    packed = _packed(joints)
    assert egm_pb2.EgmJoints.FromString(packed).joints[:] == msg.feedBack.joints.joints[:]
    feedback = msg.feedBack.SerializeToString()
    assert length_delimited(1, joints) in feedback
    feedback = feedback.replace(length_delimited(1, joints), length_delimited(1, packed))
    parts = [raw for _, raw in fields(msg.SerializeToString())]
    assert check(b"".join(parts))
    assert not check(b"".join([parts[0], length_delimited(2, feedback), *parts[2:]]))
    # seqno 300 in 2 bytes, then with redundant continuation bytes up to 6; a header
    # length in 2 bytes. Up to 5 bytes the layout reads them as protobuf does.
    tm = varint(msg.header.tm)
    for seq in (b"\xac\x02", b"\xac\x82\x00", b"\xac\x82\x80\x80\x00", b"\xac\x82\x80\x80\x80\x00"):
        body = b"\x08" + seq + b"\x10" + tm + b"\x18\x02"
        assert check(b"\x0a" + varint(len(body)) + body + b"".join(parts[1:])) == (len(seq) <= 5)
        assert not check(b"\x0a" + bytes((len(body) | 0x80, 0)) + body + b"".join(parts[1:]))
    # Five-byte seqno and tm values above 32 bits: upb keeps their low 32 bits.
    for big in (b"\xff\xff\xff\xff\x1f", b"\x80\x80\x80\x80\x7f"):
        for body in (b"\x08" + big + b"\x18\x02", b"\x08\x01\x10" + big + b"\x18\x02"):
            assert not check(b"\x0a" + varint(len(body)) + body + b"".join(parts[1:]))


def test_every_single_byte_changed_agrees() -> None:
    """Each byte of three datagrams in turn set to neighbouring and boundary values: a
    wrong tag, length prefix, varint continuation or double at every position."""
    datagrams = sim_datagrams()
    for data in (datagrams[3], datagrams[18], robot_message(5, Q_HOME, 2.0).SerializeToString()):
        for pos, byte in enumerate(data):
            for value in {byte - 2, byte - 1, byte + 1, byte + 2, 0x00, 0x7F, 0x80, 0xFF}:
                if 0 <= value <= 0xFF and value != byte:
                    check(data[:pos] + bytes((value,)) + data[pos + 1 :])


def test_clock_varints_beyond_64_bits_agree() -> None:
    """A 10-byte EgmClock varint: exactly 2⁶⁴ − 1, or more bits than upb keeps."""
    msg = robot_message(5, Q_HOME, 2.0)
    parts = [raw for _, raw in fields(msg.SerializeToString())]
    for usec in (b"\xff" * 9 + b"\x01", b"\xff" * 9 + b"\x7f", b"\x80" * 9 + b"\x02"):
        clock = b"\x08\x02\x10" + usec
        feedback = msg.feedBack.SerializeToString()
        old_clock = length_delimited(4, msg.feedBack.time.SerializeToString())
        assert feedback.endswith(old_clock)
        feedback = feedback[: -len(old_clock)] + length_delimited(4, clock)
        assert not check(b"".join([parts[0], length_delimited(2, feedback), *parts[2:]]))


_SANE = st.floats(-400.0, 400.0)
_ODD = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, -0.0, 5e-324])
_REPEATED = (
    "feedBack.joints.joints",
    "feedBack.externalJoints.joints",
    "planned.joints.joints",
    "planned.externalJoints.joints",
    "torqueRef.joints",
    "measuredForce.force",
)
_SCALARS = (
    "feedBack.cartesian.pos.x",
    "feedBack.cartesian.orient.u1",
    "feedBack.cartesian.euler.z",
    "planned.cartesian.pos.z",
    "planned.cartesian.orient.u3",
    "utilizationRate",
)
_CLEARABLE = (
    "header.tm",
    "header.seqno",
    "header.mtype",
    "feedBack.cartesian",
    "feedBack.cartesian.euler",
    "feedBack.cartesian.orient.u2",
    "feedBack.externalJoints",
    "feedBack.time",
    "feedBack.time.usec",
    "planned",
    "planned.joints",
    "planned.cartesian",
    "planned.time",
    "motorState",
    "mciState",
    "mciConvergenceMet",
    "rapidExecState",
    "utilizationRate",
    "torqueRef",
    "measuredForce",
    "measuredForce.fcActive",
)


def _target(msg: Any, path: str) -> tuple[Any, str]:
    *parents, leaf = path.split(".")
    for name in parents:
        msg = getattr(msg, name)
    return msg, leaf


@st.composite
def layout_messages(draw: Any) -> bytes:
    """An EgmRobot in the controller's layout with drawn values (seqno and tm over uint32,
    clocks over uint64, near-unit quaternions, optional parts on or off), then up to two
    deviations: an odd value (NaN, Inf, huge), a repeated field resized, a field cleared,
    a state value newer than the schema, a V1.1 measuredForce in or out of place."""
    msg = robot_message(draw(UINT32), Q_HOME, 3.0, cartesian=draw(st.booleans()))
    msg.header.tm = draw(UINT32)
    for part in (msg.feedBack, msg.planned):
        part.joints.joints[:] = draw(st.lists(_SANE, min_size=6, max_size=6))
        part.externalJoints.joints[:] = [draw(_SANE)]
        if part.HasField("cartesian"):
            u = draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4))
            norm = math.sqrt(sum(v * v for v in u))
            u = [1.0, 0.0, 0.0, 0.0] if norm < 0.1 else [v / norm for v in u]
            scale = draw(st.sampled_from([1.0, 1.0, 1.0005, 0.9995, 1.002]))
            o = part.cartesian.orient
            o.u0, o.u1, o.u2, o.u3 = (v * scale for v in u)
            p = part.cartesian.pos
            p.x, p.y, p.z = (draw(_SANE) for _ in range(3))
        part.time.sec = draw(st.integers(0, 2**64 - 1))
        part.time.usec = draw(st.one_of(st.integers(0, 999_999), st.integers(0, 2**64 - 1)))
    if draw(st.booleans()):
        msg.planned.time.CopyFrom(msg.feedBack.time)
    msg.motorState.state = draw(st.sampled_from([0, 1, 2]))  # type: ignore[assignment]
    msg.mciState.state = draw(st.sampled_from([0, 1, 2, 3]))  # type: ignore[assignment]
    msg.rapidExecState.state = draw(st.sampled_from([0, 1, 2]))  # type: ignore[assignment]
    msg.mciConvergenceMet = draw(st.booleans())
    msg.torqueRef.joints[:] = draw(st.lists(_SANE, min_size=7, max_size=7))
    if draw(st.booleans()):
        msg.measuredForce.force[:] = draw(st.lists(_SANE, min_size=6, max_size=6))
        if draw(st.booleans()):
            msg.measuredForce.fcActive = draw(st.booleans())
    msg.utilizationRate = draw(_SANE)
    v11 = False
    states: dict[int, int] = {}
    for kind in draw(st.lists(st.integers(0, 4), max_size=2)):
        if kind == 0:
            target, leaf = _target(msg, draw(st.sampled_from(_SCALARS)))
            setattr(target, leaf, draw(_ODD))
        elif kind == 1:
            target, leaf = _target(msg, draw(st.sampled_from(_REPEATED)))
            values = getattr(target, leaf)
            values[:] = draw(st.lists(st.one_of(_SANE, _ODD), min_size=0, max_size=8))
        elif kind == 2:
            target, leaf = _target(msg, draw(st.sampled_from(_CLEARABLE)))
            target.ClearField(leaf)
        elif kind == 3:
            # motorState, mciState or rapidExecState with a value the schema does not know
            # (protobuf files it among the unknown fields) or a multi-byte varint.
            states[draw(st.sampled_from([4, 5, 8]))] = draw(st.sampled_from([4, 7, 200, 2**31]))
        else:
            v11 = True
    data: bytes = msg.SerializePartialToString()
    if states:
        data = b"".join(
            length_delimited(number, b"\x08" + varint(states[number])) if number in states else raw
            for number, raw in fields(data)
        )
    if v11:
        # A V1.1 measuredForce (field 1 as fixed64): in place, first or appended at the end.
        values = draw(st.lists(_SANE, min_size=5, max_size=7))
        force = length_delimited(9, b"".join(b"\x09" + _DOUBLE.pack(v) for v in values))
        parts = fields(data)
        at = draw(st.sampled_from([0, sum(number < 9 for number, _ in parts), len(parts)]))
        data = b"".join([raw for _, raw in parts[:at]] + [force] + [raw for _, raw in parts[at:]])
    return data


@FUZZ
@given(layout_messages())
def test_layout_messages_agree(data: bytes) -> None:
    check(data)


@FUZZ
@given(layout_messages())
def test_layout_messages_agree_on_six_axes(data: bytes) -> None:
    check(data, n_axes=6)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(layout_messages(), st.integers(0, 10_000), st.binary(min_size=1, max_size=3))
def test_layout_messages_with_a_byte_changed_agree(data: bytes, where: int, chunk: bytes) -> None:
    pos = where % len(data)
    check(data[:pos] + chunk + data[pos + len(chunk) :])
    check(data[:pos])


def test_finite_values_whose_sum_overflows_are_accepted() -> None:
    """The layout reader declines (one sum over all values), the protobuf path accepts."""
    msg = robot_message(1, Q_HOME, 1.0)
    msg.torqueRef.joints[0] = 1e308
    msg.torqueRef.joints[1] = 1e308
    data = msg.SerializeToString()
    assert not check(data)
    assert isinstance(codec.RobotDecoder(7).decode(data), codec.RobotMessage)


# -- the encoder ---------------------------------------------------------------------------


def reference_bytes(
    n_axes: int, seqno: int, tm: int | None, q: list[float], qd: list[float] | None
) -> bytes:
    """The EgmSensor protobuf would serialize for this command (ABB units, wire order)."""
    msg = egm_pb2.EgmSensor()
    msg.header.seqno = seqno
    if tm is not None:
        msg.header.tm = tm % 2**32
    msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION

    def fill(target: Any, values: list[float]) -> None:
        deg = [v * (180.0 / math.pi) for v in values]
        if n_axes == 7:
            target.joints.joints.extend([deg[0], deg[1], deg[3], deg[4], deg[5], deg[6]])
            target.externalJoints.joints.append(deg[2])
        else:
            target.joints.joints.extend(deg)

    fill(msg.planned, q)
    if qd is not None:
        fill(msg.speedRef, qd)
    data: bytes = msg.SerializeToString()
    return data


_COMMAND = st.floats(-10.0, 10.0) | st.floats(-1e300, 1e300) | st.sampled_from([0.0, -0.0])


@settings(max_examples=500, deadline=None, derandomize=True)
@given(
    st.sampled_from([7, 6]),
    UINT32,
    st.one_of(st.none(), UINT32, st.integers(2**32, 2**40)),
    st.lists(_COMMAND, min_size=7, max_size=7),
    st.one_of(st.none(), st.lists(_COMMAND, min_size=7, max_size=7)),
)
def test_encoder_bytes_are_protobufs(
    n_axes: int, seqno: int, tm: int | None, q: list[float], qd: list[float] | None
) -> None:
    encoder = codec.SensorEncoder(n_axes)
    encoder.reset(seqno)
    q, qd = q[:n_axes], None if qd is None else qd[:n_axes]
    assert encoder.encode(np.array(q), qd, tm) == reference_bytes(n_axes, seqno, tm, q, qd)
    assert encoder.next_seqno == (seqno + 1) % 2**32


def test_encoder_sequence_is_protobufs() -> None:
    """Many datagrams in a row: speedRef on and off, tm absent, seqno wrapping at 2³²."""
    rng = random.Random(8)
    for n_axes in (7, 6):
        encoder = codec.SensorEncoder(n_axes)
        encoder.reset(2**32 - 50)
        for _ in range(200):
            seqno = encoder.next_seqno
            q = [rng.uniform(-3.0, 3.0) for _ in range(n_axes)]
            qd = None if rng.random() < 0.3 else [rng.uniform(-2.0, 2.0) for _ in range(n_axes)]
            tm = None if rng.random() < 0.1 else rng.randrange(2**33)
            assert encoder.encode(q, qd, tm) == reference_bytes(n_axes, seqno, tm, q, qd)
        assert encoder.next_seqno == 150


@pytest.mark.parametrize(
    ("seqno", "tm"),
    [
        (0, 0),
        (100, 16_300),
        (16_350, 2**21 - 300),
        (2**28 - 40, 2**28 - 200),
        (2**32 - 60, 2**32 - 90),
    ],
)
def test_encoder_across_varint_boundaries_is_protobufs(seqno: int, tm: int) -> None:
    """A daemon's stream: seqno +1 and tm +4 per datagram across the points where their
    varints grow (and wrap at 2³²), with a reset, tm left out and tm going back among them."""
    rng = random.Random(seqno)
    for n_axes in (7, 6):
        encoder = codec.SensorEncoder(n_axes)
        encoder.reset(seqno)
        clock = tm
        for k in range(300):
            if k == 150:
                encoder.reset((seqno + 7) % 2**32)
            expected_seqno = encoder.next_seqno
            sent: int | None = clock
            if k % 37 == 5:
                sent = None
            elif k % 53 == 7:
                sent = max(0, clock - 1000)
            q = [rng.uniform(-3.0, 3.0) for _ in range(n_axes)]
            qd = [rng.uniform(-2.0, 2.0) for _ in range(n_axes)] if k % 3 else None
            data = encoder.encode(q, qd, sent)
            assert data == reference_bytes(n_axes, expected_seqno, sent, q, qd), (k, sent)
            clock += 4


def test_encoder_refusals_consume_no_seqno() -> None:
    encoder = codec.SensorEncoder(7)
    for q, qd, tm, error in (
        ([0.0] * 6, None, 1, ProtocolError),
        ([0.0] * 6 + [math.nan], None, 1, ProtocolError),
        ([0.0] * 7, [math.inf] * 7, 1, ProtocolError),
        ([0.0] * 7, None, -1, ValueError),
        ([0.0] * 7, None, 1.5, TypeError),
    ):
        with pytest.raises(error):
            encoder.encode(q, qd, tm)  # type: ignore[arg-type]
    assert encoder.next_seqno == 0
    assert encoder.encode([0.0] * 7, None, 1) == reference_bytes(7, 0, 1, [0.0] * 7, None)
