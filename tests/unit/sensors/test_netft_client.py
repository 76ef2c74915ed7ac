"""The RDT client against the simulated sensor, on real UDP sockets on 127.0.0.1.

Both run in one thread (:mod:`netft_peer`), as in the daemon. Every wait is bounded.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from netft_peer import SensorLoop

from egm_dmp.sensors.netft import REJECTION_REASONS, NetFtClient
from egm_dmp.sensors.rdt import (
    CMD_START_STREAMING,
    decode_record,
    encode_request,
)
from sim_server.netft import SimNetFt

WRENCH = np.array([1.5, -2.0, 3.25, 0.125, -0.25, 0.375])
QUANTUM = 1e-6  # one count at 1e6 counts per N and per N·m


def _constant(_t: float) -> np.ndarray:
    return WRENCH


def _client(server: SimNetFt) -> NetFtClient:
    return NetFtClient(
        "127.0.0.1",
        port=server.address[1],
        bind="127.0.0.1",
        counts_per_force=1e6,
        counts_per_torque=1e6,
    )


@pytest.fixture
def make_loop() -> Iterator[Callable[..., SensorLoop]]:
    made: list[SensorLoop] = []

    def make(
        source: Callable[[float], np.ndarray] = _constant,
        mute_from: float | None = None,
        mute_until: float | None = None,
    ) -> SensorLoop:
        server = SimNetFt(source, mute_from=mute_from, mute_until=mute_until)
        loop = SensorLoop(server, _client(server))
        made.append(loop)
        return loop

    yield make
    for loop in made:
        loop.client.close()
        loop.server.close()


def _no_rejections(client: NetFtClient) -> None:
    counters = client.counters
    assert {r: counters[r] for r in REJECTION_REASONS if counters[r]} == {}


def test_stream_delivers_the_reading(make_loop: Callable[..., SensorLoop]) -> None:
    loop = make_loop()
    loop.client.start()
    samples = loop.collect(20)
    assert len(samples) == 20
    for sample in samples:
        np.testing.assert_allclose(sample.wrench, WRENCH, rtol=0, atol=QUANTUM)
    sequences = [s.rdt_sequence for s in samples]
    assert sequences == sorted(sequences) and len(set(sequences)) == 20
    assert loop.client.counters["start_requests"] == 1
    assert loop.server.counters["starts"] == 1
    _no_rejections(loop.client)
    assert loop.events == []


def test_stop_ends_the_stream_and_the_retries(make_loop: Callable[..., SensorLoop]) -> None:
    loop = make_loop()
    loop.client.start()
    assert len(loop.collect(5)) == 5
    loop.client.stop()
    assert loop.run_until(lambda: not loop.server.streaming, timeout=2.0)
    assert loop.run_until(lambda: loop.client.latest(loop.now()) is None, timeout=2.0)
    # Not streaming: no start request is repeated however long nothing arrives.
    t_end = loop.now() + 0.3
    loop.run_until(lambda: loop.now() > t_end, timeout=2.0)
    assert loop.client.counters["start_requests"] == 1
    assert loop.server.counters["stops"] == 1


def test_sensor_going_silent_makes_the_reading_stale_and_start_is_retried(
    make_loop: Callable[..., SensorLoop],
) -> None:
    loop = make_loop(mute_from=0.3)
    loop.client.start()
    before = loop.collect(5)
    assert len(before) == 5 and all(s.time < 0.3 for s in before)
    # The silent sensor receives (and ignores) the client's repeated start requests.
    assert loop.run_until(lambda: loop.server.counters["ignored_while_muted"] >= 3)
    assert loop.client.counters["start_requests"] >= 4
    assert loop.client.latest(loop.now()) is None
    _no_rejections(loop.client)


def test_stream_restarts_after_the_sensor_comes_back(
    make_loop: Callable[..., SensorLoop],
) -> None:
    loop = make_loop(mute_from=0.2, mute_until=0.5)
    loop.client.start()
    last_before = 0
    while loop.now() < 0.2:  # the clock advances, so this ends
        sample = loop.step()
        if sample is not None:
            last_before = max(last_before, sample.rdt_sequence)
    assert last_before > 0
    # The sensor came back with its stream ended: only a new start request brings data.
    after = loop.collect(5, accept=lambda s: s.time >= 0.5)
    assert len(after) == 5
    assert loop.server.counters["starts"] >= 2
    assert loop.client.counters["start_requests"] >= 2
    # The new stream counts from 1 again, and its records are taken, not rejected as old.
    assert after[0].rdt_sequence < last_before
    for sample in after:
        np.testing.assert_allclose(sample.wrench, WRENCH, atol=QUANTUM)
    _no_rejections(loop.client)


def test_bias_request_zeroes_the_reading(make_loop: Callable[..., SensorLoop]) -> None:
    loop = make_loop()
    loop.client.start()
    assert len(loop.collect(5)) == 5
    loop.client.request_bias()
    assert loop.run_until(lambda: loop.server.counters["biases"] == 1, timeout=2.0)
    first_biased = loop.server.rdt_sequence + 1
    after = loop.collect(5, accept=lambda s: s.rdt_sequence >= first_biased)
    assert len(after) == 5
    for sample in after:
        np.testing.assert_allclose(sample.wrench, 0.0, atol=QUANTUM)
    assert loop.client.counters["bias_requests"] == 1


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unreachable_sensor_at_start_raises_nothing_and_start_is_retried() -> None:
    with NetFtClient(
        "127.0.0.1",
        port=_free_port(),  # nobody listens there
        bind="127.0.0.1",
        counts_per_force=1e6,
        counts_per_torque=1e6,
        restart_after=0.125,
    ) as client:
        client.start()
        events = []
        # The caller's clock, in exact binary steps: retries at 1/8 s, 2/8 s, ..., 8/8 s.
        for i in range(65):
            events += client.poll(i / 64)
            time.sleep(0.001)
            assert client.latest(i / 64) is None
        assert client.counters["start_requests"] == 1 + 8
        assert client.counters["accepted"] == 0
        assert {e.reason for e in events} <= {"recv_error", "send_error"}


def test_send_failure_is_counted_and_reported_not_raised() -> None:
    # Sending to the broadcast address without SO_BROADCAST fails at once (EACCES).
    with NetFtClient(
        "255.255.255.255",
        port=49152,
        bind="127.0.0.1",
        counts_per_force=1e6,
        counts_per_torque=1e6,
        restart_after=0.125,
    ) as client:
        client.start()
        events = client.poll(0.0)
        assert [(e.reason, e.new) for e in events] == [("send_error", 1)]
        for i in range(1, 17):
            events += client.poll(i / 16)
        assert client.counters["send_error"] == 1 + 8
        assert client.counters["start_requests"] == 0
        client.request_bias()
        client.stop()
        assert client.counters["send_error"] == 1 + 8 + 2


def test_finite_stream_sends_exactly_the_requested_count() -> None:
    with (
        SimNetFt(_constant) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer,
    ):
        peer.bind(("127.0.0.1", 0))
        peer.settimeout(0.5)
        peer.sendto(b"\x12\x34", server.address)  # malformed: counted, ignored
        peer.sendto(encode_request(CMD_START_STREAMING, 5), server.address)
        t0 = time.monotonic()
        deadline = t0 + 2.0
        while server.counters["records"] < 5 and time.monotonic() < deadline:
            server.service(time.monotonic() - t0)
            time.sleep(0.001)
        for _ in range(20):
            server.service(time.monotonic() - t0 + 1.0)
        assert not server.streaming
        records = [decode_record(peer.recv(64)) for _ in range(5)]
        assert [r.rdt_sequence for r in records] == [1, 2, 3, 4, 5]
        np.testing.assert_allclose(records[0].wrench(1e6, 1e6), WRENCH, atol=QUANTUM)
        peer.settimeout(0.05)
        with pytest.raises(TimeoutError):
            peer.recv(64)
        assert server.counters["bad_requests"] == 1
        assert server.counters["records"] == 5
