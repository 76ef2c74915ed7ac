"""RDT codec golden bytes, and the client's handling of hostile datagrams on real UDP sockets."""

from __future__ import annotations

import math
import socket
import struct
import time
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from egm_dmp.errors import ProtocolError
from egm_dmp.sensors.netft import REJECTION_REASONS, NetFtClient
from egm_dmp.sensors.rdt import (
    CMD_SET_BIAS,
    CMD_START_STREAMING,
    CMD_STOP_STREAMING,
    ONROBOT_HEX_COUNTS_PER_FORCE,
    ONROBOT_HEX_COUNTS_PER_TORQUE,
    RdtError,
    RdtRecord,
    decode_record,
    decode_request,
    encode_record,
    encode_request,
)

# -- codec: golden bytes ------------------------------------------------------------------------


def test_requests_are_the_documented_bytes() -> None:
    assert encode_request(CMD_START_STREAMING) == b"\x12\x34\x00\x02\x00\x00\x00\x00"
    assert encode_request(CMD_STOP_STREAMING) == b"\x12\x34\x00\x00\x00\x00\x00\x00"
    assert encode_request(CMD_SET_BIAS) == b"\x12\x34\x00\x42\x00\x00\x00\x00"
    assert encode_request(CMD_START_STREAMING, 1000) == b"\x12\x34\x00\x02\x00\x00\x03\xe8"
    request = decode_request(b"\x12\x34\x00\x02\x00\x00\x03\xe8")
    assert (request.command, request.count) == (CMD_START_STREAMING, 1000)


def test_request_out_of_range_or_malformed_is_a_typed_error() -> None:
    for command, count in ((0x10000, 0), (-1, 0), (2, 1 << 32), (2, -1)):
        with pytest.raises(RdtError) as info:
            encode_request(command, count)
        assert info.value.reason == "range"
    with pytest.raises(RdtError) as info:
        decode_request(b"\x12\x34\x00\x02\x00\x00\x00")
    assert info.value.reason == "length"
    with pytest.raises(RdtError) as info:
        decode_request(b"\x43\x21\x00\x02\x00\x00\x00\x00")
    assert info.value.reason == "header"


def test_record_built_by_hand_decodes_to_si() -> None:
    data = struct.pack(">IIIiiiiii", 7, 99, 0, 1_500_000, -2_000_000, 3, 250_000, -1, 0)
    record = decode_record(data)
    assert record == RdtRecord(7, 99, 0, (1_500_000, -2_000_000, 3, 250_000, -1, 0))
    wrench = record.wrench(1e6, 1e6)
    np.testing.assert_allclose(wrench, [1.5, -2.0, 3e-6, 0.25, -1e-6, 0.0], rtol=0, atol=1e-15)
    # ATI boxes often count torque per N·mm: 1000 counts per N·mm = 1e6 counts per N·m.
    np.testing.assert_allclose(record.wrench(1e6, 1e9)[3:], [2.5e-4, -1e-9, 0.0], atol=1e-18)


def test_record_bytes_are_big_endian() -> None:
    # Written out byte by byte: 1, 2, status 0, Fx = 1e6, Fy = -1e6, the rest 0 but Tz = 1.
    data = bytes.fromhex(
        "00000001 00000002 00000000 000f4240 fff0bdc0 00000000 00000000 00000000 00000001"
    )
    record = decode_record(data)
    assert (record.rdt_sequence, record.ft_sequence) == (1, 2)
    assert record.counts == (1_000_000, -1_000_000, 0, 0, 0, 1)
    assert encode_record(1, 2, 0, record.counts) == data


def test_onrobot_hex_scale() -> None:
    record = decode_record(struct.pack(">IIIiiiiii", 1, 1, 0, 123_456, 0, -10_000, 123_456, 0, 0))
    wrench = record.wrench(ONROBOT_HEX_COUNTS_PER_FORCE, ONROBOT_HEX_COUNTS_PER_TORQUE)
    np.testing.assert_allclose(wrench, [12.3456, 0.0, -1.0, 1.23456, 0.0, 0.0], rtol=1e-12)


def test_every_length_but_36_is_rejected_as_length() -> None:
    for n in range(101):
        if n == 36:
            continue
        with pytest.raises(RdtError) as info:
            decode_record(bytes(n))
        assert info.value.reason == "length"
        assert isinstance(info.value, ProtocolError)
    # Two records in one datagram (buffered streaming) are not accepted either.
    with pytest.raises(RdtError):
        decode_record(bytes(72))


@pytest.mark.parametrize("status", [0x8000_0000, 0x0002_0000, 0x8001_0000, 1])
def test_non_zero_status_is_rejected(status: int) -> None:
    with pytest.raises(RdtError) as info:
        decode_record(struct.pack(">IIIiiiiii", 1, 1, status, 0, 0, 0, 0, 0, 0))
    assert info.value.reason == "status"
    assert f"{status:08x}" in info.value.detail


def test_encode_record_refuses_values_that_do_not_fit() -> None:
    with pytest.raises(RdtError) as info:
        encode_record(1, 1, 0, (1 << 31, 0, 0, 0, 0, 0))
    assert info.value.reason == "range"
    with pytest.raises(RdtError):
        encode_record(1 << 32, 1, 0, (0, 0, 0, 0, 0, 0))


def test_bad_scale_is_refused() -> None:
    record = decode_record(bytes(36))
    for cpf in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError):
            record.wrench(cpf, 1.0)


@given(st.binary(min_size=0, max_size=120))
def test_any_bytes_decode_or_raise_a_typed_error(data: bytes) -> None:
    try:
        record = decode_record(data)
    except RdtError as exc:
        assert exc.reason in ("length", "status")
        return
    assert record.status == 0
    assert np.all(np.isfinite(record.wrench(1e6, 1e6)))


# -- the client against hostile datagrams ---------------------------------------------------------

FORCE_LIMIT = 100.0
TORQUE_LIMIT = 10.0


def _record(seq: int, wrench: tuple[float, ...], status: int = 0) -> bytes:
    counts = [round(v * 1e6) for v in wrench]
    return struct.pack(">IIIiiiiii", seq, seq, status, *counts)


@pytest.fixture
def sensor() -> Iterator[socket.socket]:
    """Stands in for the sensor: the client accepts records from this address only."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    yield sock
    sock.close()


@pytest.fixture
def client(sensor: socket.socket) -> Iterator[NetFtClient]:
    with NetFtClient(
        "127.0.0.1",
        port=sensor.getsockname()[1],
        bind="127.0.0.1",
        counts_per_force=1e6,
        counts_per_torque=1e6,
        force_limit=FORCE_LIMIT,
        torque_limit=TORQUE_LIMIT,
        stale_after=10.0,
    ) as c:
        yield c


def _poll_until_seen(client: NetFtClient, datagrams: int, now: float = 1.0) -> list[str]:
    """Poll until the client has read ``datagrams`` datagrams in all; reasons of the events."""
    reasons: list[str] = []
    deadline = time.monotonic() + 2.0
    while client.counters["datagrams"] < datagrams and time.monotonic() < deadline:
        reasons.extend(e.reason for e in client.poll(now))
    assert client.counters["datagrams"] == datagrams
    return reasons


def _rejections(client: NetFtClient) -> dict[str, int]:
    counters = client.counters
    return {reason: counters[reason] for reason in REJECTION_REASONS if counters[reason]}


GOOD = (1.5, -2.0, 3.0, 0.1, -0.2, 0.3)


def _send_good(sensor: socket.socket, client: NetFtClient, seq: int = 1000) -> None:
    sensor.sendto(_record(seq, GOOD), client.local_address)


def _assert_only_good_used(client: NetFtClient, seq: int = 1000) -> None:
    sample = client.latest(1.0)
    assert sample is not None
    assert sample.rdt_sequence == seq
    np.testing.assert_allclose(sample.wrench, GOOD, atol=1e-9)
    assert client.counters["accepted"] == 1


def test_newest_of_a_burst_is_kept(sensor: socket.socket, client: NetFtClient) -> None:
    for seq in range(1, 11):
        sensor.sendto(_record(seq, (seq, 0, 0, 0, 0, 0)), client.local_address)
    _poll_until_seen(client, 10)
    sample = client.latest(1.0)
    assert sample is not None and sample.rdt_sequence == 10
    assert sample.wrench[0] == pytest.approx(10.0)
    assert client.counters["accepted"] == 10
    assert _rejections(client) == {}
    with pytest.raises(ValueError):
        sample.wrench[0] = 0.0  # read-only: the caller cannot corrupt the kept sample


def test_random_bytes_and_wrong_lengths_are_counted_never_used(
    sensor: socket.socket, client: NetFtClient
) -> None:
    _send_good(sensor, client)
    rng = np.random.default_rng(7)
    lengths = [n for n in range(101) if n != 36] + [int(n) for n in rng.integers(37, 1500, 20)]
    for n in lengths:
        sensor.sendto(rng.bytes(n), client.local_address)
    # 36 random bytes with a non-zero status word: decodes, but flagged.
    junk = bytearray(rng.bytes(36))
    junk[8] |= 0x80
    sensor.sendto(bytes(junk), client.local_address)
    _poll_until_seen(client, 1 + len(lengths) + 1)
    assert _rejections(client) == {"length": len(lengths), "status": 1}
    _assert_only_good_used(client)


def test_non_zero_status_is_counted_never_used(sensor: socket.socket, client: NetFtClient) -> None:
    _send_good(sensor, client)
    for i, status in enumerate((0x8000_0000, 0x0002_0000, 0x8001_0000, 0x0010_0000)):
        sensor.sendto(_record(2000 + i, (50.0, 0, 0, 0, 0, 0), status), client.local_address)
    _poll_until_seen(client, 5)
    assert _rejections(client) == {"status": 4}
    _assert_only_good_used(client)


def test_foreign_senders_are_counted_never_used(sensor: socket.socket, client: NetFtClient) -> None:
    _send_good(sensor, client)
    same_ip_other_port = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other_ip = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        same_ip_other_port.bind(("127.0.0.1", 0))
        other_ip.bind(("127.0.0.2", 0))
        for i, sock in enumerate((same_ip_other_port, other_ip)):
            sock.sendto(_record(5000 + i, (9.0, 9.0, 9.0, 0, 0, 0)), client.local_address)
        _poll_until_seen(client, 3)
    finally:
        same_ip_other_port.close()
        other_ip.close()
    assert _rejections(client) == {"foreign": 2}
    _assert_only_good_used(client)


def test_overload_is_counted_never_used(sensor: socket.socket, client: NetFtClient) -> None:
    _send_good(sensor, client)
    hostile = [
        (FORCE_LIMIT + 1.0, 0, 0, 0, 0, 0),
        (0, -FORCE_LIMIT - 0.001, 0, 0, 0, 0),
        (0, 0, 0, 0, 0, -TORQUE_LIMIT - 0.5),
        (0, 0, 0, TORQUE_LIMIT * 2, 0, 0),
        (2147.0, 2147.0, 2147.0, 2147.0, 2147.0, 2147.0),  # near full scale of the counts
    ]
    for i, wrench in enumerate(hostile):
        sensor.sendto(_record(3000 + i, wrench), client.local_address)
    _poll_until_seen(client, 1 + len(hostile))
    assert _rejections(client) == {"overload": len(hostile)}
    _assert_only_good_used(client)


def test_duplicates_and_reordered_records_are_counted_never_used(
    sensor: socket.socket, client: NetFtClient
) -> None:
    _send_good(sensor, client, seq=1000)
    for seq in (1000, 999, 10):
        sensor.sendto(_record(seq, (7.0, 0, 0, 0, 0, 0)), client.local_address)
    _poll_until_seen(client, 4)
    assert _rejections(client) == {"sequence": 3}
    _assert_only_good_used(client, seq=1000)
    # The sequence counter wraps: 5 comes after 2**32 - 16 (in steps of less than 2**31).
    for seq in (1000 + 0x7000_0000, 0xE000_0000, 0xFFFF_FFF0, 5):
        sensor.sendto(_record(seq, GOOD), client.local_address)
    _poll_until_seen(client, 8)
    sample = client.latest(1.0)
    assert sample is not None and sample.rdt_sequence == 5
    assert client.counters["sequence"] == 3


def test_an_absurd_scale_gives_not_finite_never_used(sensor: socket.socket) -> None:
    # Counts are integers, so a reading can only overflow through a scale near zero.
    with NetFtClient(
        "127.0.0.1",
        port=sensor.getsockname()[1],
        bind="127.0.0.1",
        counts_per_force=1e-310,
        counts_per_torque=1.0,
    ) as client:
        sensor.sendto(
            struct.pack(">IIIiiiiii", 1, 1, 0, 2**31 - 1, 0, 0, 0, 0, 0), client.local_address
        )
        sensor.sendto(struct.pack(">IIIiiiiii", 2, 2, 0, 0, 0, 0, 5, 0, 0), client.local_address)
        _poll_until_seen(client, 2)
        assert _rejections(client) == {"not_finite": 1}
        sample = client.latest(1.0)
        assert sample is not None and sample.rdt_sequence == 2
        assert np.all(np.isfinite(sample.wrench))


def test_rejection_events_are_at_most_one_per_reason_per_interval(
    sensor: socket.socket, client: NetFtClient
) -> None:
    address = client.local_address
    sensor.sendto(b"short", address)
    assert _poll_until_seen(client, 1, now=10.0) == ["length"]  # the first one at once
    for _ in range(5):
        sensor.sendto(b"short", address)
    sensor.sendto(_record(1, GOOD, status=0x8000_0000), address)
    # Within the interval: only the new reason is reported.
    assert _poll_until_seen(client, 7, now=10.5) == ["status"]
    events = client.poll(11.0)  # one interval after the first: the five pending ones
    assert [(e.reason, e.new, e.total) for e in events] == [("length", 5, 6)]
    assert client.poll(11.2) == []
