"""Seeded fault injection on both directions is reproducible and does what it says."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
from egm_peer import EgmPeer, chain_joints
from google.protobuf.message import DecodeError

from egm_dmp.egm import egm_pb2
from egm_dmp.errors import ConfigError
from sim_server import ArmConfig, FaultConfig, SessionConfig, SimConfig, SimRobot, parse_fault_spec
from sim_server.faults import FaultInjector

FAULTS = FaultConfig(
    drop=0.1, duplicate=0.05, reorder=0.05, delay_prob=0.05, delay=0.012, corrupt=0.05
)
#: EgmClock of simulated time 0 [s since 1970]. Fixed, so the datagrams are the same bytes
#: in every run: a corruption's effect (decodable or not, which seqno survives) depends on
#: the bytes it hits, and a wall-clock epoch changes the stamps and even their lengths.
EPOCH = 1_700_000_000.0


def _run(seed: int, faults: FaultConfig, ticks: int = 300) -> tuple[list[int], int, dict[str, Any]]:
    """Lock-step run against a sensor that answers every datagram, even an undecodable one.

    Answering everything means the simulator never waits out its reply timeout, so the
    run does not depend on how fast this machine is (the timeout is generous for a
    loaded CI machine, and would only be reached by a stall of a whole second).
    """
    peer = EgmPeer()
    cfg = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        lockstep=True,
        reply_timeout=1.0,
        seed=seed,
        epoch=EPOCH,
        faults=faults,
        session=SessionConfig(comm_timeout=5.0),
    )
    msgs: list[egm_pb2.EgmRobot] = []
    undecodable = 0
    with SimRobot(cfg) as sim:
        thread = sim.start_background(lockstep_ticks=ticks)
        peer.sock.settimeout(0.05)
        hold: Any = None
        while True:
            # Asked before the wait: a thread that had ended before a silent wait sent
            # nothing more. Asked after it, the last tick's datagrams could still be
            # unread when the thread is found ended.
            finished = not thread.is_alive()
            try:
                data, address = peer.sock.recvfrom(65536)
            except TimeoutError:
                if finished:
                    break
                continue
            peer.robot = (str(address[0]), int(address[1]))
            msg = egm_pb2.EgmRobot()
            try:
                msg.ParseFromString(data)
                ok = msg.HasField("header") and msg.HasField("feedBack")
            except DecodeError:
                ok = False
            if ok:
                msgs.append(msg)
                if hold is None:
                    hold = chain_joints(msg)
            else:
                undecodable += 1
            if hold is not None:
                peer.send(hold)
            else:
                peer.send_raw(b"")
        sim.stop()
        stats = sim.channel("right").stats()
        truth = sim.channel("right").truth
        assert sim.error is None and truth is not None
    peer.close()
    assert stats.missing_replies == 0, "the simulator waited out a reply: not lock-step"
    counters: dict[str, Any] = {
        "out": stats.faults_out,
        "in": stats.faults_in,
        "malformed": stats.malformed,
        "sent": stats.sent,
        "built": stats.built,
        # The plant too: which references were applied when must not depend on timing.
        "q_final": tuple(truth.q.tolist()),
    }
    return [m.header.seqno for m in msgs], undecodable, counters


def test_same_seed_same_faults_other_seed_other_faults() -> None:
    a = _run(7, FAULTS)
    b = _run(7, FAULTS)
    c = _run(8, FAULTS)
    assert a == b
    assert a[0] != c[0]
    seqnos, undecodable, counters = a
    out = counters["out"]
    # Every kind happened, at roughly its rate (301 messages built).
    assert counters["built"] == 301
    for kind, p in (("drop", 0.1), ("duplicate", 0.05), ("reorder", 0.05), ("corrupt", 0.05)):
        assert 0 < out[kind] < 3 * p * 301 + 5, kind
    assert sum(counters["in"].values()) > 0
    # What the sensor saw matches what was injected.
    assert len(set(seqnos)) < 301 - out["drop"] + 1
    assert len(seqnos) + undecodable == counters["sent"]
    assert any(b < a for a, b in itertools.pairwise(seqnos)), "reordered"
    assert any(b == a for a, b in itertools.pairwise(seqnos)), "duplicated"


def test_silence_window_and_no_faults_by_default() -> None:
    seqnos, undecodable, counters = _run(1, FaultConfig(silence=((0.2, 0.4),), direction="out"))
    missing = set(range(301)) - set(seqnos)
    assert missing == set(range(50, 100))
    assert counters["out"] == {"silence": 50}
    clean, undecodable, counters = _run(1, FaultConfig())
    assert clean == list(range(301)) and undecodable == 0
    assert counters["out"] == {} and counters["in"] == {}


def test_fault_spec_parsing() -> None:
    cfg = parse_fault_spec("drop=0.05, duplicate=0.01,silence=1-2,silence=3.5-4,direction=in")
    assert cfg == FaultConfig(
        drop=0.05, duplicate=0.01, silence=((1.0, 2.0), (3.5, 4.0)), direction="in"
    )
    assert parse_fault_spec("") == FaultConfig()
    for bad in ("drop=2", "loss=0.1", "drop", "delay=x", "silence=3-1", "direction=up"):
        with pytest.raises(ConfigError):
            parse_fault_spec(bad)


def test_fault_fate_depends_on_the_datagram_index_only() -> None:
    """Lengths, contents and arrival times of the datagrams do not shift later faults."""
    cfg = FaultConfig(
        drop=0.2, duplicate=0.1, reorder=0.1, delay_prob=0.1, delay=0.012, corrupt=0.3
    )
    rng = np.random.default_rng(11)

    def fates(lengths: np.ndarray, times: np.ndarray, fill: int) -> list[dict[str, int]]:
        injector = FaultInjector(cfg, np.random.default_rng(3))
        seen = []
        for n, t in zip(lengths, times, strict=True):
            injector.submit(bytes([fill]) * int(n), float(t))
            seen.append(dict(injector.counts))
        return seen

    n = 500
    a = fates(rng.integers(1, 400, n), np.arange(n) * 0.004, 0x11)
    b = fates(rng.integers(1, 400, n), np.sort(rng.uniform(0.0, 3.0, n)), 0xEE)
    assert a == b
    assert all(a[-1][kind] > 0 for kind in ("drop", "duplicate", "reorder", "delay", "corrupt"))
