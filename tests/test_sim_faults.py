"""Seeded fault injection on both directions is reproducible and does what it says."""

from __future__ import annotations

import itertools
from typing import Any

import pytest
from egm_peer import EgmPeer, chain_joints

from egm_dmp.errors import ConfigError
from sim_server import ArmConfig, FaultConfig, SessionConfig, SimConfig, SimRobot, parse_fault_spec

FAULTS = FaultConfig(
    drop=0.1, duplicate=0.05, reorder=0.05, delay_prob=0.05, delay=0.012, corrupt=0.05
)


def _run(seed: int, faults: FaultConfig, ticks: int = 300) -> tuple[list[int], int, dict[str, Any]]:
    peer = EgmPeer()
    cfg = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        lockstep=True,
        reply_timeout=0.05,
        seed=seed,
        faults=faults,
        session=SessionConfig(comm_timeout=5.0),
    )
    with SimRobot(cfg) as sim:
        thread = sim.start_background(lockstep_ticks=ticks)
        first = peer.receive(2.0)
        assert first is not None
        hold = chain_joints(first)
        peer.send(hold)
        msgs = [first, *peer.serve(lambda m: hold, until_done=thread)]
        sim.stop()
        stats = sim.channel("right").stats()
        assert sim.error is None
    peer.close()
    counters: dict[str, Any] = {
        "out": stats.faults_out,
        "in": stats.faults_in,
        "malformed": stats.malformed,
        "sent": stats.sent,
        "built": stats.built,
    }
    return [m.header.seqno for m in msgs], peer.undecodable, counters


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
