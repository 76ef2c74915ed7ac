"""The command channel end to end in one process: the real ControlServer and Client over 127.0.0.1.

A stand-in daemon (``control_responder.Responder``) answers on the server from a thread; raw
UDP sockets play clients that misbehave. Every datagram that must not reach the daemon is
checked three ways: counted under its reason, never returned by ``receive()``, never answered.
"""

from __future__ import annotations

import random
import select
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from control_responder import Responder

from egm_dmp.errors import ConfigError
from egm_dmp.remote import control_pb2, wire
from egm_dmp.remote.client import (
    STATUS_KEYS,
    Client,
    CommandRefused,
    NoAnswer,
    WaitTimeout,
)
from egm_dmp.remote.server import ControlServer, Incoming

pytestmark = pytest.mark.timeout(30)
KEY = b"a shared secret of the test"


@pytest.fixture
def keyed() -> Iterator[Responder]:
    responder = Responder(ControlServer("127.0.0.1", 0, key=KEY))
    yield responder
    responder.close()


@pytest.fixture
def open_server() -> Iterator[Responder]:
    responder = Responder(ControlServer("127.0.0.1", 0))
    yield responder
    responder.close()


class RawPeer:
    """A UDP socket that sends whatever bytes a test wants."""

    def __init__(self, host: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.address = self.sock.getsockname()

    def send(self, data: bytes, to: tuple[str, int]) -> None:
        self.sock.sendto(data, to)

    def answers(self, wait: float = 0.3) -> list[bytes]:
        """Every datagram that arrives within ``wait`` seconds of the last one."""
        got = []
        while select.select([self.sock], [], [], wait)[0]:
            got.append(self.sock.recv(70000))
        return got

    def close(self) -> None:
        self.sock.close()


def _request(
    request_id: int, counter: int, arm: control_pb2.Arm = control_pb2.ARM_RIGHT
) -> control_pb2.Request:
    return control_pb2.Request(id=request_id, counter=counter, arm=arm, status=control_pb2.Status())


def _drain_until(server: ControlServer, rejected: int, limit: float = 5.0) -> list[Incoming]:
    """Call ``receive()`` until ``rejected`` datagrams are counted; everything it returned."""
    returned: list[Incoming] = []
    deadline = time.monotonic() + limit
    while sum(server.rejections.values()) < rejected and time.monotonic() < deadline:
        select.select([server], [], [], 0.05)
        returned += server.receive()
    return returned


# -- a working channel -----------------------------------------------------------------


def test_status_of_both_arms_has_the_documented_keys(keyed: Responder) -> None:
    with Client(keyed.address, KEY) as client:
        status = client.status()
    assert set(status) == {"arms", "counters", "kernels"}
    assert status["kernels"] == {}  # this stand-in daemon sends none
    assert set(status["arms"]) == {"right", "left"}
    for arm in ("right", "left"):
        assert set(status["arms"][arm]) == set(STATUS_KEYS)
        assert status["arms"][arm]["orientation"] == [0.0, 1.0, 0.0, 0.0]
    assert status["arms"]["left"]["position"] == [0.3, 0.2, 0.25]
    assert status["arms"]["right"]["counters"] == {"cycles": 1000}
    assert keyed.commands() == ["status"]


def test_every_command_reaches_the_daemon_once_with_its_fields(keyed: Responder) -> None:
    with Client(keyed.address, KEY) as client:
        library = client.list()
        started = client.start(
            "reach",
            arm="left",
            goal_position=[0.4, 0.1, 0.2],
            goal_orientation=(0.0, 1.0, 0.0, 0.0),
            duration=3.0,
        )
        moved = client.goal(arm="left", position=[0.41, 0.1, 0.2])
        queued = client.queue(["wave", "reach"], arm="left")
        stopped = client.stop("left")
    assert [d["name"] for d in library] == ["reach", "wave"]
    assert library[0]["tau"] == 2.0 and library[0]["goal_orientation"] == [0.0, 1.0, 0.0, 0.0]
    assert started["arms"]["left"]["dmp"] == "reach"
    assert started["arms"]["left"]["goal_position"] == [0.4, 0.1, 0.2]
    assert moved["arms"]["left"]["goal_position"] == [0.41, 0.1, 0.2]
    assert queued["arms"]["left"]["queue"] == ["wave", "reach"]
    assert stopped["arms"]["left"]["queue"] == [] and stopped["arms"]["left"]["dmp"] == ""
    assert keyed.commands() == ["list", "start", "goal", "queue", "stop"]
    start = keyed.handled[1]
    assert start.arm == control_pb2.ARM_LEFT
    assert start.start.name == "reach" and start.start.duration == 3.0
    assert list(start.start.goal_orientation) == [0.0, 1.0, 0.0, 0.0]
    assert list(keyed.handled[2].goal.orientation) == []  # None: unchanged
    server = keyed.server
    assert server.requests == server.answered == 5
    assert server.retries == 0 and sum(server.rejections.values()) == 0


def test_a_start_without_options_leaves_goal_and_duration_to_the_dmp(keyed: Responder) -> None:
    with Client(keyed.address, KEY) as client:
        client.start("wave")
    start = keyed.handled[0].start
    assert start.name == "wave"
    assert list(start.goal_position) == [] and list(start.goal_orientation) == []
    assert start.duration == 0.0


def test_a_refusal_raises_with_the_daemons_reason(keyed: Responder) -> None:
    with Client(keyed.address, KEY) as client:
        with pytest.raises(CommandRefused) as refused:
            client.start("nonexistent")
        assert refused.value.reason == wire.UNKNOWN_DMP
        assert "nonexistent" in refused.value.detail
        with pytest.raises(CommandRefused) as bad:
            client.goal(position=[0.1, float("nan"), 0.2])
        assert bad.value.reason == wire.BAD_VALUE
        with pytest.raises(CommandRefused) as tilted:
            client.goal(orientation=[1.0, 0.1, 0.0, 0.0])
        assert tilted.value.reason == wire.BAD_ORIENTATION
        # A refused command is still one answered request, not a retry.
        assert keyed.server.answered == 3 and keyed.server.retries == 0


def test_wait_polls_until_done(keyed: Responder) -> None:
    with Client(keyed.address, KEY) as client:
        answer = client.wait("right", timeout=10.0, poll=0.01)
    assert answer["done"] is True
    assert keyed.commands() == ["wait"] * 3  # done_after=3


def test_wait_times_out_with_a_typed_error() -> None:
    responder = Responder(ControlServer("127.0.0.1", 0, key=KEY), done_after=None)
    try:
        with Client(responder.address, KEY) as client, pytest.raises(WaitTimeout) as timeout:
            client.wait("left", timeout=0.2, poll=0.02)
    finally:
        responder.close()
    assert isinstance(timeout.value, TimeoutError)
    assert timeout.value.arm == "left" and timeout.value.last["done"] is False
    assert len(responder.handled) >= 2


def test_a_client_reads_its_key_from_a_file(keyed: Responder, tmp_path: Path) -> None:
    path = tmp_path / "control.key"
    path.write_bytes(KEY + b"\n")  # an editor's trailing newline is not part of the key
    with Client(keyed.address, path) as client:
        assert set(client.status("right")["arms"]) == {"right"}


def test_an_arm_name_other_than_right_left_both_is_a_value_error(keyed: Responder) -> None:
    with Client(keyed.address, KEY) as client:
        with pytest.raises(ValueError, match="arm"):
            client.stop("middle")
        with pytest.raises(ValueError, match="arm"):
            client.status("RIGHT")
    assert keyed.handled == []


# -- authentication --------------------------------------------------------------------


def test_a_wrong_key_gets_no_answer_and_is_counted(keyed: Responder) -> None:
    client = Client(keyed.address, b"another key", timeout=0.1, retries=2)
    with client, pytest.raises(NoAnswer) as silence:
        client.status()
    assert silence.value.attempts == 3
    assert keyed.server.rejections[wire.BAD_MAC] == 3
    assert keyed.handled == [] and keyed.server.answered == 0


def test_a_request_without_mac_is_rejected_by_a_keyed_server(keyed: Responder) -> None:
    client = Client(keyed.address, None, timeout=0.1, retries=0)
    with client, pytest.raises(NoAnswer):
        client.status()
    assert keyed.server.rejections[wire.BAD_MAC] == 1
    assert keyed.handled == []


def test_an_exact_replay_is_rejected(keyed: Responder) -> None:
    peer = RawPeer()
    try:
        data = wire.encode(_request(7, time.time_ns()), KEY)
        peer.send(data, keyed.server.local_address)
        first = peer.answers()
        peer.send(data, keyed.server.local_address)  # the same bytes, recorded and played again
        second = peer.answers()
    finally:
        peer.close()
    assert len(first) == 1 and second == []
    assert keyed.server.rejections[wire.REPLAY] == 1
    assert len(keyed.handled) == 1


def test_a_fresh_request_with_an_old_counter_is_a_replay(keyed: Responder) -> None:
    peer = RawPeer()
    try:
        peer.send(wire.encode(_request(1, 1000), KEY), keyed.server.local_address)
        assert len(peer.answers()) == 1
        peer.send(wire.encode(_request(2, 999), KEY), keyed.server.local_address)
        assert peer.answers() == []
        peer.send(wire.encode(_request(3, 1000), KEY), keyed.server.local_address)
        assert peer.answers() == []
        peer.send(wire.encode(_request(4, 1001), KEY), keyed.server.local_address)
        assert len(peer.answers()) == 1
    finally:
        peer.close()
    assert keyed.server.rejections[wire.REPLAY] == 2
    assert [r.id for r in keyed.handled] == [1, 4]


def test_a_retry_is_answered_from_the_cache_and_not_delivered_again(keyed: Responder) -> None:
    peer = RawPeer()
    try:
        peer.send(wire.encode(_request(42, 5000), KEY), keyed.server.local_address)
        first = peer.answers()
        # The answer was "lost": the client sends the same id with a fresh counter and MAC.
        peer.send(wire.encode(_request(42, 5001), KEY), keyed.server.local_address)
        again = peer.answers()
    finally:
        peer.close()
    assert len(first) == 1 and again == first
    response = wire.parse_response(wire.decode(first[0], KEY))
    assert response.id == 42 and response.ok
    assert len(keyed.handled) == 1
    assert keyed.server.retries == 1 and keyed.server.answered == 1


def test_a_client_retry_during_a_slow_answer_acts_once() -> None:
    """The first answer comes after the client's timeout: its retries must not act again."""
    responder = Responder(ControlServer("127.0.0.1", 0, key=KEY), delay_first=0.5)
    try:
        with Client(responder.address, KEY, timeout=0.2, retries=5) as client:
            answer = client.stop("right")
        # The retries sent during the slow answer wait in the socket until the
        # responder's next read; give it that read before looking.
        deadline = time.monotonic() + 5.0
        while responder.server.retries < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        responder.close()
    assert "right" in answer["arms"]
    assert responder.commands() == ["stop"]
    assert responder.server.retries >= 1  # the client did retry while the answer was pending
    assert responder.server.answered == 1


def test_a_retry_before_the_first_answer_is_not_delivered_twice() -> None:
    """Request and retry wait in the socket together: one delivery, and the retry is counted."""
    server = ControlServer("127.0.0.1", 0, key=KEY)
    peer = RawPeer()
    try:
        peer.send(wire.encode(_request(8, 100), KEY), server.local_address)
        peer.send(wire.encode(_request(8, 101), KEY), server.local_address)
        delivered: list[Incoming] = []
        deadline = time.monotonic() + 5.0
        while server.requests + server.retries < 2 and time.monotonic() < deadline:
            select.select([server], [], [], 0.05)
            delivered += server.receive()
        assert [incoming.request.id for incoming in delivered] == [8]
        assert server.retries == 1
        server.respond(delivered[0], control_pb2.Response(ok=True))
        assert len(peer.answers()) == 1
    finally:
        peer.close()
        server.close()


def test_without_a_key_retries_are_recognised_by_source_and_id(open_server: Responder) -> None:
    one, two = RawPeer(), RawPeer()
    address = open_server.server.local_address
    try:
        one.send(wire.encode(_request(9, 0), None), address)
        first = one.answers()
        one.send(wire.encode(_request(9, 0), None), address)  # counter ignored without a key
        again = one.answers()
        two.send(wire.encode(_request(9, 0), None), address)  # same id, another client
        other = two.answers()
    finally:
        one.close()
        two.close()
    assert len(first) == 1 and again == first and len(other) == 1
    assert len(open_server.handled) == 2
    assert open_server.server.retries == 1
    assert open_server.server.rejections[wire.REPLAY] == 0


def test_a_client_ignores_forged_and_foreign_answers() -> None:
    """A fake daemon answers with a bad MAC and with another id: neither is taken."""
    fake = RawPeer()
    try:
        with Client(fake.address, KEY, timeout=0.3, retries=0) as client:
            sock = fake.sock

            def reply_badly() -> None:
                data, source = sock.recvfrom(70000)
                request = wire.parse_request(wire.decode(data, KEY))
                forged = control_pb2.Response(id=request.id, ok=True)
                envelope = control_pb2.Envelope(payload=forged.SerializeToString(), mac=b"\0" * 32)
                sock.sendto(envelope.SerializeToString(), source)
                sock.sendto(
                    wire.encode(control_pb2.Response(id=request.id + 1, ok=True), KEY), source
                )

            thread = threading.Thread(target=reply_badly)
            thread.start()
            with pytest.raises(NoAnswer) as silence:
                client.status()
            thread.join(timeout=5)
    finally:
        fake.close()
    assert "bad_mac" in silence.value.detail


# -- who may send, and what -----------------------------------------------------------


def test_a_sender_outside_the_allow_list_is_ignored() -> None:
    server = ControlServer("127.0.0.1", 0, key=KEY, allow=["127.0.0.2"])
    responder = Responder(server)
    stranger, friend = RawPeer("127.0.0.1"), RawPeer("127.0.0.2")
    try:
        stranger.send(wire.encode(_request(1, 10), KEY), server.local_address)
        friend.send(wire.encode(_request(2, 11), KEY), server.local_address)
        from_stranger, from_friend = stranger.answers(), friend.answers()
    finally:
        stranger.close()
        friend.close()
        responder.close()
    assert from_stranger == [] and len(from_friend) == 1
    assert server.rejections[wire.UNKNOWN_SENDER] == 1
    assert [r.id for r in responder.handled] == [2]


def test_an_allow_entry_with_a_port_admits_only_that_port() -> None:
    friend, same_host = RawPeer(), RawPeer()
    server = ControlServer("127.0.0.1", 0, allow=[f"127.0.0.1:{friend.address[1]}"])
    try:
        friend.send(wire.encode(_request(1, 0), None), server.local_address)
        same_host.send(wire.encode(_request(2, 0), None), server.local_address)
        returned = _drain_until(server, 1)
        returned += server.receive()
    finally:
        friend.close()
        same_host.close()
        server.close()
    assert [incoming.request.id for incoming in returned] == [1]
    assert server.rejections[wire.UNKNOWN_SENDER] == 1


@pytest.mark.parametrize("key", [KEY, None], ids=["keyed", "open"])
def test_garbage_is_counted_by_reason_and_never_delivered(key: bytes | None) -> None:
    server = ControlServer("127.0.0.1", 0, key=key, max_datagram=1024)
    peer = RawPeer()
    rng = random.Random(20261216)
    valid = wire.encode(_request(5, 77), key)
    garbage = {
        wire.MALFORMED: [
            bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 200))) for _ in range(20)
        ]
        + [valid[:-3], valid[: len(valid) // 2], b"", b"\x0a\x05abc"],
        wire.OVERSIZED: [b"\x0a" + bytes(1100), wire.encode(_request(6, 78), key) + bytes(1100)],
    }
    # Random bytes that happen to be a canonical envelope would be a bad MAC or a bad request:
    # the generator seed above gives none, so each lands under "malformed".
    try:
        for datagrams in garbage.values():
            for data in datagrams:
                peer.send(data, server.local_address)
        total = sum(len(d) for d in garbage.values())
        returned = _drain_until(server, total)
        answered = peer.answers(0.1)
    finally:
        peer.close()
        server.close()
    assert returned == [] and answered == []
    assert server.rejections[wire.MALFORMED] == len(garbage[wire.MALFORMED])
    assert server.rejections[wire.OVERSIZED] == len(garbage[wire.OVERSIZED])
    assert server.requests == 0


def test_an_envelope_with_a_valid_mac_but_a_broken_request_is_malformed() -> None:
    server = ControlServer("127.0.0.1", 0, key=KEY)
    peer = RawPeer()
    payload = b"\x08"  # field 1 varint, value missing
    envelope = control_pb2.Envelope(payload=payload, mac=wire.mac_of(KEY, payload))
    try:
        peer.send(envelope.SerializeToString(), server.local_address)
        returned = _drain_until(server, 1)
    finally:
        peer.close()
        server.close()
    assert returned == []
    assert server.rejections[wire.MALFORMED] == 1


def test_an_answer_too_large_for_a_datagram_becomes_a_refusal() -> None:
    server = ControlServer("127.0.0.1", 0, key=KEY)
    peer = RawPeer()
    try:
        peer.send(wire.encode(_request(3, 1), KEY), server.local_address)
        select.select([server], [], [], 5.0)
        (incoming,) = server.receive()
        huge = control_pb2.Response(ok=True, library=[control_pb2.DmpInfo(name="x" * 70_000)])
        server.respond(incoming, huge)
        (data,) = peer.answers()
    finally:
        peer.close()
        server.close()
    response = wire.parse_response(wire.decode(data, KEY))
    assert response.id == 3 and not response.ok and response.reason == wire.TOO_LARGE


# -- no daemon, no answer -----------------------------------------------------------


def test_no_daemon_listening_is_no_answer() -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens on this port now
    client = Client(("127.0.0.1", port), timeout=0.1, retries=1)
    with client, pytest.raises(NoAnswer) as silence:
        client.status()
    assert silence.value.address == ("127.0.0.1", port)


def test_a_daemon_that_never_reads_is_no_answer() -> None:
    server = ControlServer("127.0.0.1", 0, key=KEY)  # bound, but receive() is never called
    try:
        client = Client(server.local_address, KEY, timeout=0.05, retries=2)
        with client, pytest.raises(NoAnswer) as silence:
            client.list()
    finally:
        server.close()
    assert silence.value.attempts == 3


# -- binding rules ---------------------------------------------------------------------


def test_a_non_loopback_address_needs_a_key() -> None:
    with pytest.raises(ConfigError) as refused:
        ControlServer("0.0.0.0", 0)
    assert refused.value.field == "control.address"
    server = ControlServer("0.0.0.0", 0, key=KEY)
    try:
        assert server.local_address[0] == "0.0.0.0" and server.local_address[1] > 0
        assert server.authenticated
    finally:
        server.close()


def test_a_malformed_allow_entry_is_a_config_error() -> None:
    with pytest.raises(ConfigError) as bad:
        ControlServer("127.0.0.1", 0, allow=["127.0.0.1:notaport"])
    assert bad.value.field == "control.allow"


def test_receive_on_a_closed_server_returns_nothing() -> None:
    server = ControlServer("127.0.0.1", 0)
    server.close()
    assert server.receive() == []
