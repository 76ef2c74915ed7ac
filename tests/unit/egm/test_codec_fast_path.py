"""The decoder's fast path and its checked path agree on every input.

On its protobuf path (datagrams not in the controller's own layout, which
``test_codec_layout.py`` covers), :class:`~egm_dmp.egm.codec.RobotDecoder` first tries a
shortened conversion that only accepts, and falls back to the checked one (which names
the failure) whenever it declines. A bug in the shortcut would accept what the checked
path refuses, or return other values; these tests run both on the same parsed messages
and compare everything: the verdict, the reason and detail of every refusal, and each
value of every accepted message, bit for bit.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import pytest
from hostile_robot import Q_HOME, mutated, robot_bytes, robot_message, structured_hostile
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_codec_layout import same

from egm_dmp.egm import codec, egm_pb2
from egm_dmp.errors import ProtocolError

pytestmark = pytest.mark.timeout(60)

FUZZ = settings(
    max_examples=500,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _outcome(convert: Any, data: bytes, n_axes: int) -> Any:
    try:
        msg = egm_pb2.EgmRobot.FromString(data)
    except Exception:  # the parse is shared by both paths; nothing to compare
        return "unparsable"
    try:
        return convert(msg, len(data), n_axes, 1e-3)
    except ProtocolError as exc:
        return (exc.reason, str(exc))


def check(data: bytes, n_axes: int = 7) -> None:
    """``decode`` (fast path first) equals the checked path alone, for this datagram."""
    checked = _outcome(codec._convert, data, n_axes)
    fast = _outcome(codec._convert_fast, data, n_axes)
    if fast is not None and not isinstance(fast, str):
        # The shortcut may only accept, and only what the checked path accepts, equally.
        assert isinstance(fast, codec.RobotMessage), fast
        assert same(fast, checked), (fast, checked, data.hex())
    if checked != "unparsable":
        decoder = codec.RobotDecoder(n_axes, max_datagram=codec.MAX_UDP_PAYLOAD)
        try:
            decoded: Any = decoder.decode(data)
        except ProtocolError as exc:
            decoded = (exc.reason, str(exc))
        assert same(decoded, checked), (decoded, checked, data.hex())


def test_typical_messages_take_the_fast_path() -> None:
    """The messages a robot sends are decoded by the shortcut (else it would be useless)."""
    for kwargs in ({}, {"torques": False}, {"cartesian": False}):
        data = robot_bytes(7, Q_HOME, 12.5, **kwargs)
        msg = egm_pb2.EgmRobot.FromString(data)
        assert codec._convert_fast(msg, len(data), 7, 1e-3) is not None, kwargs
        check(data)


def test_every_hostile_class_agrees() -> None:
    for _name, data in structured_hostile(5, 1.0):
        check(data)
        check(data, n_axes=6)


def test_random_mutations_agree() -> None:
    rng = random.Random(11)
    valid = robot_bytes(123, Q_HOME, 17.25)
    for _ in range(3000):
        check(mutated(rng, valid))


_ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True, width=64)
_VALUES = st.one_of(st.floats(-1e3, 1e3), _ANY_FLOAT, st.sampled_from([1e308, -1e308]))


@st.composite
def _fields(draw: Any) -> bytes:
    """An EgmRobot whose used fields are each present, absent, resized or odd."""
    msg = robot_message(draw(st.integers(0, 2**32 - 1)), Q_HOME, 3.0)
    for part in (msg.feedBack, msg.planned):
        if draw(st.booleans()):
            del part.joints.joints[:]
            part.joints.joints.extend(draw(st.lists(_VALUES, max_size=8)))
        if draw(st.booleans()):
            del part.externalJoints.joints[:]
            part.externalJoints.joints.extend(draw(st.lists(_VALUES, max_size=2)))
        if draw(st.booleans()):
            o = part.cartesian.orient
            o.u0, o.u1, o.u2, o.u3 = (
                draw(st.one_of(st.floats(-1.1, 1.1), _VALUES)) for _ in "0123"
            )
        if draw(st.booleans()):
            part.cartesian.pos.y = draw(_VALUES)
        for leaf in draw(st.sets(st.sampled_from(_LEAVES), max_size=2)):
            *parents, name = leaf.split(".")
            target: Any = part
            for parent in parents:
                target = getattr(target, parent)
            target.ClearField(name)
    if draw(st.booleans()):
        del msg.torqueRef.joints[:]
        msg.torqueRef.joints.extend(draw(st.lists(_VALUES, max_size=8)))
    if draw(st.booleans()):
        msg.measuredForce.force.extend(draw(st.lists(_VALUES, max_size=7)))
    if draw(st.booleans()):
        msg.measuredForce.fcActive = draw(st.booleans())
    if draw(st.booleans()):
        msg.utilizationRate = draw(_VALUES)
    if draw(st.booleans()):
        msg.mciConvergenceMet = draw(st.booleans())
    for top in draw(st.sets(st.sampled_from(_TOP), max_size=2)):
        *parents, name = top.split(".")
        target = msg
        for parent in parents:
            target = getattr(target, parent)
        target.ClearField(name)
    return msg.SerializePartialToString()


_LEAVES = (
    "joints",
    "externalJoints",
    "cartesian",
    "cartesian.pos",
    "cartesian.orient",
    "cartesian.euler",
    "cartesian.pos.x",
    "cartesian.orient.u2",
    "time",
    "time.usec",
)
_TOP = ("header", "header.seqno", "header.tm", "header.mtype", "feedBack", "planned")


@FUZZ
@given(_fields())
def test_structured_fields_agree(data: bytes) -> None:
    check(data)


@FUZZ
@given(_fields())
def test_structured_fields_agree_on_six_axes(data: bytes) -> None:
    check(data, n_axes=6)


def test_v11_force_layouts_agree() -> None:
    """The older ``force = 1`` layout (unknown fields): unpacked, packed, malformed, with and
    without ``fcActive`` before or after it, with other unknown fields among it."""
    head = robot_bytes(3, Q_HOME, 1.0)
    force = [1.0, -2.0, 3.5, 0.25, -0.5, 0.125, 7.0]
    packed = np.array(force, "<f8").tobytes()

    def unpacked(values: list[float]) -> bytes:
        return b"".join(b"\x09" + np.array([v], "<f8").tobytes() for v in values)

    tails = (
        unpacked(force[:6]),
        unpacked(force[:5]),
        unpacked(force),
        unpacked(force[:3]) + b"\x18\x05" + unpacked(force[3:6]),  # an unknown varint among
        unpacked(force[:6]) + b"\x18\x05",
        unpacked(force[:5]) + b"\x19" + packed[:8],  # 54 bytes, but field 3 last
        unpacked([1.0, float("nan"), 0.0, 0.0, 0.0, 0.0]),
        b"\x0a\x30" + packed[:48],
        b"\x0a\x07" + packed[:7],  # not a whole number of doubles
        b"\x0a\x28" + packed[:40],  # five values
    )
    for tail in tails:
        for body in (tail, b"\x08\x01" + tail, tail + b"\x08\x00", b"\x08\x07" + tail):
            # measuredForce: field 9, length-delimited (every body here is < 128 bytes).
            data = head + b"\x4a" + bytes([len(body)]) + body
            check(data)
