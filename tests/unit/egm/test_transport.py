"""UDP transport on 127.0.0.1: draining, source filtering, oversize, counters."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import pytest

from egm_dmp.egm.transport import Datagram, UdpChannel


@pytest.fixture
def channel() -> Iterator[UdpChannel]:
    with UdpChannel("right", "127.0.0.1", 0, robot_host="127.0.0.1", max_datagram=256) as ch:
        yield ch


@pytest.fixture
def robot() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(1.0)
    yield sock
    sock.close()


def _wait_drain(channel: UdpChannel, expected: int, timeout: float = 1.0) -> list[bytes]:
    got: list[bytes] = []
    deadline = time.monotonic() + timeout
    while len(got) < expected and time.monotonic() < deadline:
        got.extend(d.data for d in channel.drain())
    return got


def test_drain_returns_every_queued_datagram_in_order(
    channel: UdpChannel, robot: socket.socket
) -> None:
    payloads = [f"m{i}".encode() for i in range(50)]
    for p in payloads:
        robot.sendto(p, channel.local_address)
    time.sleep(0.05)
    batch = channel.drain()
    assert [d.data for d in batch] == payloads
    assert all(d.source == robot.getsockname() for d in batch)
    times = [d.recv_ns for d in batch]
    assert times == sorted(times)
    assert channel.counters.accepted == 50
    assert channel.counters.max_batch == 50
    assert channel.drain() == []


def test_reply_goes_to_the_source_address(channel: UdpChannel, robot: socket.socket) -> None:
    robot.sendto(b"hello", channel.local_address)
    (dgram,) = _wait_drain_datagrams(channel, 1)
    assert channel.send(b"reply", dgram.source)
    data, addr = robot.recvfrom(64)
    assert data == b"reply"
    assert addr == channel.local_address
    assert channel.counters.sent == 1


def _wait_drain_datagrams(channel: UdpChannel, n: int) -> list[Datagram]:
    out: list[Datagram] = []
    deadline = time.monotonic() + 1.0
    while len(out) < n and time.monotonic() < deadline:
        out.extend(channel.drain())
    return out


def test_foreign_ip_is_dropped_and_counted(robot: socket.socket) -> None:
    # Only 127.0.0.2 may talk; our sender is 127.0.0.1.
    with UdpChannel("left", "127.0.0.1", 0, robot_host="127.0.0.2") as ch:
        for _ in range(5):
            robot.sendto(b"x", ch.local_address)
        time.sleep(0.05)
        assert ch.drain() == []
        assert ch.counters.foreign == 5
        assert ch.counters.accepted == 0
        assert ch.counters.last_foreign == robot.getsockname()


def test_port_filter(robot: socket.socket) -> None:
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    try:
        port = robot.getsockname()[1]
        with UdpChannel("r", "127.0.0.1", 0, robot_host="127.0.0.1", robot_port=port) as ch:
            other.sendto(b"intruder", ch.local_address)
            robot.sendto(b"robot", ch.local_address)
            got = _wait_drain(ch, 1)
            time.sleep(0.02)
            got += [d.data for d in ch.drain()]
            assert got == [b"robot"]
            assert ch.counters.foreign == 1
            # No reply ever goes to the intruder.
            other.settimeout(0.05)
            with pytest.raises(TimeoutError):
                other.recvfrom(64)
    finally:
        other.close()


def test_oversized_datagram_is_dropped(channel: UdpChannel, robot: socket.socket) -> None:
    robot.sendto(b"a" * 256, channel.local_address)  # exactly at the limit: accepted
    robot.sendto(b"b" * 257, channel.local_address)
    robot.sendto(b"c" * 60000, channel.local_address)
    robot.sendto(b"ok", channel.local_address)
    time.sleep(0.05)
    got = [d.data for d in channel.drain()]
    assert got == [b"a" * 256, b"ok"]
    assert channel.counters.oversized == 2


def test_send_to_closed_port_is_counted_not_raised(channel: UdpChannel) -> None:
    dead = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dead.bind(("127.0.0.1", 0))
    address = dead.getsockname()
    dead.close()
    for _ in range(3):
        channel.send(b"x", address)
        time.sleep(0.01)
        channel.drain()  # ICMP errors surface here; they must not raise
    assert channel.counters.sent + channel.counters.send_errors == 3


def test_batch_limit_bounds_one_drain(robot: socket.socket) -> None:
    with UdpChannel("r", "127.0.0.1", 0, robot_host="127.0.0.1", max_batch=10) as ch:
        for i in range(25):
            robot.sendto(bytes([i]), ch.local_address)
        time.sleep(0.05)
        first = ch.drain()
        assert len(first) == 10
        rest = ch.drain() + ch.drain()
        assert [d.data[0] for d in first + rest] == list(range(25))


class _CountingSocket:
    """A channel's socket that counts its ``recvfrom`` calls (and raises none itself)."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self.reads = 0
        self.raised = 0

    def __getattr__(self, name: str) -> object:
        return getattr(self._sock, name)

    def recvfrom(self, size: int) -> tuple[bytes, tuple[str, int]]:
        self.reads += 1
        try:
            return self._sock.recvfrom(size)
        except OSError:
            self.raised += 1
            raise


def test_a_drain_of_one_datagram_reads_once_and_raises_nothing(
    channel: UdpChannel, robot: socket.socket
) -> None:
    """After the last queued datagram the channel asks the kernel (FIONREAD) instead of
    reading until ``recvfrom`` raises: no exception object per cycle."""
    counting = _CountingSocket(channel._sock)
    channel._sock = counting  # type: ignore[assignment]
    for k in range(3):
        robot.sendto(bytes([k]) * 10, channel.local_address)
        time.sleep(0.01)
        assert [d.data for d in channel.drain()] == [bytes([k]) * 10]
    assert (counting.reads, counting.raised) == (3, 0)
    robot.sendto(b"a", channel.local_address)
    robot.sendto(b"b", channel.local_address)
    time.sleep(0.01)
    assert [d.data for d in channel.drain()] == [b"a", b"b"]
    assert (counting.reads, counting.raised) == (5, 0)


def test_a_zero_length_datagram_is_read_by_the_next_drain(
    channel: UdpChannel, robot: socket.socket
) -> None:
    """FIONREAD says 0 for an empty datagram as for none: it is left queued, and read
    (as an empty payload) first by the next drain, with what came after it."""
    for data in (b"first", b"", b"third"):
        robot.sendto(data, channel.local_address)
    time.sleep(0.02)
    assert [d.data for d in channel.drain()] == [b"first"]
    assert [d.data for d in channel.drain()] == [b"", b"third"]
    assert channel.drain() == []


def test_a_datagram_compares_by_value_and_has_no_dict() -> None:
    a = Datagram(b"x", ("127.0.0.1", 1), 5)
    assert a == Datagram(b"x", ("127.0.0.1", 1), 5) and a != Datagram(b"x", ("127.0.0.1", 1), 6)
    assert not hasattr(a, "__dict__")
