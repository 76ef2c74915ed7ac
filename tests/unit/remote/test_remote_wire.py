"""The command channel's framing, MAC, reasons, value checks, addresses and key files."""

from __future__ import annotations

import hashlib
import hmac
import math
from pathlib import Path

import pytest

from egm_dmp.errors import ConfigError
from egm_dmp.remote import control_pb2, wire
from egm_dmp.remote.channel import is_loopback, parse_address, read_key

KEY = b"k" * 32


def _status_request() -> control_pb2.Request:
    return control_pb2.Request(
        id=3, counter=4, arm=control_pb2.ARM_BOTH, status=control_pb2.Status()
    )


def test_envelope_carries_the_payload_and_its_hmac_sha256() -> None:
    request = _status_request()
    data = wire.encode(request, KEY)
    envelope = control_pb2.Envelope.FromString(data)
    assert envelope.payload == request.SerializeToString()
    assert envelope.mac == hmac.new(KEY, envelope.payload, hashlib.sha256).digest()
    assert wire.parse_request(wire.decode(data, KEY)) == request


def test_without_a_key_the_mac_is_empty_and_not_checked() -> None:
    data = wire.encode(_status_request(), None)
    assert control_pb2.Envelope.FromString(data).mac == b""
    signed = wire.encode(_status_request(), KEY)
    assert wire.decode(signed, None) == wire.decode(data, None)


@pytest.mark.parametrize(
    "mac", [b"", b"\0" * 32, wire.mac_of(b"other", b"x")], ids=["missing", "zeros", "other-key"]
)
def test_a_keyed_decode_rejects_a_bad_mac(mac: bytes) -> None:
    payload = _status_request().SerializeToString()
    data = control_pb2.Envelope(payload=payload, mac=mac).SerializeToString()
    with pytest.raises(wire.Rejected) as rejected:
        wire.decode(data, KEY)
    assert rejected.value.reason == wire.BAD_MAC


def test_a_changed_payload_breaks_the_mac() -> None:
    envelope = control_pb2.Envelope.FromString(wire.encode(_status_request(), KEY))
    changed = control_pb2.Request.FromString(envelope.payload)
    changed.arm = control_pb2.ARM_LEFT
    envelope.payload = changed.SerializeToString()
    with pytest.raises(wire.Rejected, match=wire.BAD_MAC):
        wire.decode(envelope.SerializeToString(), KEY)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xff\xff\xff",
        b"\x0a\x10short",  # payload length beyond the end
        control_pb2.Envelope(mac=b"m").SerializeToString(),  # no payload
        # Canonical order is payload then mac; the same fields twice over are not an envelope.
        control_pb2.Envelope(payload=b"\x08\x01").SerializeToString() * 2,
    ],
    ids=["empty", "garbage", "truncated", "no-payload", "repeated"],
)
def test_malformed_envelopes(data: bytes) -> None:
    with pytest.raises(wire.Rejected) as rejected:
        wire.decode(data, None)
    assert rejected.value.reason == wire.MALFORMED


def test_oversized_is_checked_before_parsing() -> None:
    data = wire.encode(_status_request(), None)
    assert wire.decode(data, None, max_datagram=len(data)) == _status_request().SerializeToString()
    with pytest.raises(wire.Rejected, match=wire.OVERSIZED):
        wire.decode(data, None, max_datagram=len(data) - 1)


def test_encode_refuses_a_datagram_over_64_kib() -> None:
    big = control_pb2.Request(queue=control_pb2.Queue(names=["x" * 1000] * 70))
    with pytest.raises(ValueError, match="exceeds"):
        wire.encode(big, KEY)
    assert wire.MAX_DATAGRAM == 65536


def test_a_request_without_command_parses_and_names_none() -> None:
    request = wire.parse_request(control_pb2.Request(id=1).SerializeToString())
    assert wire.command_of(request) is None
    assert wire.command_of(_status_request()) == "status"


def test_reasons_are_the_documented_strings() -> None:
    assert wire.REJECTIONS == ("malformed", "oversized", "bad_mac", "replay", "unknown_sender")
    assert {
        wire.UNKNOWN_DMP,
        wire.BAD_VALUE,
        wire.BAD_ORIENTATION,
        wire.UNREACHABLE,
        wire.WRONG_ARM,
        wire.BUSY,
        wire.NO_ROBOT,
        wire.EMPTY,
    } == {
        "unknown_dmp",
        "bad_value",
        "bad_orientation",
        "unreachable",
        "wrong_arm",
        "busy",
        "no_robot",
        "empty_request",
    }
    assert set(wire.REFUSALS).isdisjoint(wire.REJECTIONS)
    refusal = wire.refused(wire.BUSY, "running")
    assert (refusal.ok, refusal.reason, refusal.detail) == (False, "busy", "running")


def test_arm_names_and_values() -> None:
    assert [wire.arm_value(n) for n in ("right", "left", "both")] == [0, 1, 2]
    assert [wire.arm_name(v) for v in (0, 1, 2)] == ["right", "left", "both"]
    assert control_pb2.Request().arm == control_pb2.ARM_RIGHT  # the default arm
    with pytest.raises(ValueError):
        wire.arm_value("Right")
    # proto3 enums are open: a number from a newer client parses and is refused.
    request = control_pb2.Request.FromString(b"\x18\x07")
    with pytest.raises(wire.Refusal) as refusal:
        wire.arm_name(request.arm)
    assert refusal.value.reason == wire.WRONG_ARM


def test_position_checks() -> None:
    assert wire.position_or_none([]) is None
    assert wire.position_or_none([0.1, -0.2, 0.3]) == (0.1, -0.2, 0.3)
    for bad in ([0.1, 0.2], [0.1, 0.2, 0.3, 0.4], [0.1, math.inf, 0.3], [math.nan, 0, 0]):
        with pytest.raises(wire.Refusal) as refusal:
            wire.position_or_none(bad, "goal_position")
        assert refusal.value.reason == wire.BAD_VALUE
        assert "goal_position" in refusal.value.detail


def test_orientation_checks_and_normalisation() -> None:
    assert wire.orientation_or_none(()) is None
    q = wire.orientation_or_none([1.0 + 5e-7, 0.0, 0.0, 0.0])
    assert q is not None and q[0] == 1.0 and q[1:] == (0.0, 0.0, 0.0)
    s = math.sqrt(0.5)
    assert wire.orientation_or_none([s, 0.0, s, 0.0]) == pytest.approx((s, 0.0, s, 0.0))
    with pytest.raises(wire.Refusal) as tilted:
        wire.orientation_or_none([1.0, 0.01, 0.0, 0.0])
    assert tilted.value.reason == wire.BAD_ORIENTATION
    with pytest.raises(wire.Refusal) as zero:
        wire.orientation_or_none([0.0, 0.0, 0.0, 0.0])
    assert zero.value.reason == wire.BAD_ORIENTATION
    for bad in ([1.0, 0.0, 0.0], [math.nan, 0.0, 0.0, 1.0]):
        with pytest.raises(wire.Refusal) as refusal:
            wire.orientation_or_none(bad)
        assert refusal.value.reason == wire.BAD_VALUE


def test_duration_checks() -> None:
    assert wire.check_duration(0.0) is None
    assert wire.check_duration(2.5) == 2.5
    for bad in (-1.0, math.inf, math.nan):
        with pytest.raises(wire.Refusal, match=wire.BAD_VALUE):
            wire.check_duration(bad)


def test_parse_address() -> None:
    assert parse_address("127.0.0.1:6600") == ("127.0.0.1", 6600)
    assert parse_address("robot-pc") == ("robot-pc", None)
    assert parse_address("127.0.0.1:0") == ("127.0.0.1", 0)
    for bad in ("", ":6600", "127.0.0.1:", "host:x", "host:70000", "a b:1"):
        with pytest.raises(ConfigError):
            parse_address(bad, "control.allow")
    with pytest.raises(ConfigError, match="HOST:PORT"):
        parse_address("127.0.0.1", need_port=True)


def test_loopback() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("127.3.2.1") and is_loopback("localhost")
    assert is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.125.1")
    assert not is_loopback("robot-pc")  # names are not resolved


def test_key_file(tmp_path: Path) -> None:
    path = tmp_path / "key"
    path.write_bytes(b"\x00binary\xffkey\n")
    assert read_key(path) == b"\x00binary\xffkey"
    path.write_bytes(b"key\r\n")
    assert read_key(str(path)) == b"key"
    path.write_bytes(b"key\n\n")
    assert read_key(path) == b"key\n"  # only the one trailing newline is dropped
    path.write_bytes(b"\n")
    with pytest.raises(ConfigError, match="empty") as empty:
        read_key(path)
    assert empty.value.field == "control.key_file"
    with pytest.raises(ConfigError, match="cannot read"):
        read_key(tmp_path / "missing", "key")
