"""EGM session behaviour: CommTimeout, restart with seqno 0, hostile datagrams, RAPID state."""

from __future__ import annotations

import functools
import itertools
import math
import socket

import numpy as np
import pytest
from egm_peer import EgmPeer, angle_deg, chain_joints, sensor_bytes

from egm_dmp.egm import egm_pb2
from sim_server import ArmConfig, SessionConfig, SimConfig, SimRobot, get_scenario

T = 0.004
STOPPED = egm_pb2.EgmMCIState.MCI_STOPPED
RUNNING = egm_pb2.EgmMCIState.MCI_RUNNING


def _sim(peer: EgmPeer, comm_timeout: float = 0.2, scenario: str = "hold") -> SimRobot:
    cfg = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        lockstep=True,
        reply_timeout=0.02,
        scenario=scenario,
        session=SessionConfig(comm_timeout=comm_timeout),
    )
    return SimRobot(cfg)


def test_comm_timeout_ends_the_session_and_a_new_one_restarts_seqno() -> None:
    peer = EgmPeer()
    with _sim(peer) as sim:
        ch = sim.channel("right")
        sim.start_background(lockstep_ticks=200)
        first = peer.receive(2.0)
        assert first is not None
        hold = chain_joints(first)
        moved = hold + np.radians(2.0)
        peer.send(moved)
        msgs = [first, *peer.serve(lambda m: moved, count=49)]
        # The sensor goes silent: the arm holds its last reference, then the session ends.
        silent = peer.serve(lambda m: None, timeout=1.0)
        sim.stop()
        stats = ch.stats()
        assert sim.error is None
        # The last reply answers the message at tm and is taken at the next tick.
        last_rx = msgs[-1].header.tm / 1000.0 + T
        assert len(stats.session_ends) == 1
        t_end, reason = stats.session_ends[0]
        assert reason == "comm_timeout"
        assert last_rx + 0.2 - 1e-9 <= t_end <= last_rx + 0.2 + T
        assert silent[-1].mciState.state == STOPPED, "the last message says STOPPED"
        assert all(m.mciState.state == RUNNING for m in silent[:-1])
        # Without replies the arm keeps going to the last reference it got.
        before = angle_deg(chain_joints(msgs[-1]), moved)
        assert angle_deg(chain_joints(silent[-1]), moved) < 0.5 * before
        assert stats.missing_replies > 0
        # Nothing is streamed any more; a new session starts from seqno 0.
        sim.start_session()
        sim.start_background(lockstep_ticks=20)
        again = peer.serve(lambda m: moved, count=20)
        sim.stop()
    peer.close()
    assert [m.header.seqno for m in again] == list(range(20))
    assert again[0].mciState.state == RUNNING
    assert ch.stats().sessions_started == 2


def test_garbage_and_foreign_datagrams_are_counted_and_ignored() -> None:
    peer = EgmPeer()
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    with _sim(peer, comm_timeout=5.0) as sim:
        ch = sim.channel("right")
        sim.start_background(lockstep_ticks=120)
        first = peer.receive(2.0)
        assert first is not None
        hold = chain_joints(first)
        bad_q = hold.copy()
        bad_q[0] = math.nan
        wrong_type = egm_pb2.EgmSensor()
        wrong_type.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
        wrong_type.planned.joints.joints.extend([0.0] * 6)
        wrong_type.planned.externalJoints.joints.append(0.0)
        five = egm_pb2.EgmSensor()
        five.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
        five.planned.joints.joints.extend([0.0] * 5)
        hostile = [
            b"\xff\xfe\x00garbage",
            b"",
            first.SerializeToString(),  # an EgmRobot echoed back
            sensor_bytes(999, bad_q),
            wrong_type.SerializeToString(),
            five.SerializeToString(),
            bytes(range(256)) * 8,
        ]
        peer.send(hold)
        for _ in range(10):
            msg = peer.receive(2.0)
            assert msg is not None
            for data in hostile:
                peer.send_raw(data)
            stranger.sendto(sensor_bytes(5, hold + 0.3), ch.local_address)
            peer.send(hold)
        rest = peer.serve(lambda m: hold, count=100)
        sim.stop()
        stats = ch.stats()
        assert sim.error is None
    peer.close()
    stranger.close()
    assert len(rest) == 100, "still streaming"
    assert stats.malformed_total >= 10 * len(hostile)
    assert stats.foreign == 10
    for reason in ("decode_error", "wrong_type", "not_finite", "wrong_joint_count"):
        assert stats.malformed.get(reason, 0) >= 10, reason
    assert angle_deg(chain_joints(rest[-1]), hold) < 1e-3, "the arm held"


def _constant(q: np.ndarray, msg: egm_pb2.EgmRobot) -> np.ndarray:
    del msg
    return q


def test_rapid_stop_and_motors_off_are_reported_and_hold_the_arm() -> None:
    for name, field, off in (
        ("rapid-stop", "rapidExecState", egm_pb2.EgmRapidCtrlExecState.RAPID_STOPPED),
        ("motors-off", "motorState", egm_pb2.EgmMotorState.MOTORS_OFF),
    ):
        peer = EgmPeer()
        with _sim(peer, comm_timeout=5.0, scenario=name) as sim:
            sim.start_background(lockstep_ticks=500)
            first = peer.receive(2.0)
            assert first is not None
            target = chain_joints(first) + np.radians(10.0)
            peer.send(target)
            msgs = [first, *peer.serve(functools.partial(_constant, target), count=500)]
            sim.stop()
        peer.close()
        states = [getattr(m, field).state for m in msgs]
        stopped = [i for i, s in enumerate(states) if s == off]
        assert stopped[0] == pytest.approx(1.0 / T, abs=1)
        assert stopped[-1] == pytest.approx(1.5 / T, abs=1)
        q_during = [chain_joints(msgs[i]) for i in stopped[5:]]
        assert max(angle_deg(q, q_during[0]) for q in q_during) < 0.05, name
        assert angle_deg(chain_joints(msgs[-1]), target) < 0.5, "resumes afterwards"


def test_scenario_restart_starts_a_second_session() -> None:
    peer = EgmPeer()
    assert get_scenario("restart").events
    with _sim(peer, comm_timeout=5.0, scenario="restart") as sim:
        sim.start_background(lockstep_ticks=600)
        msgs = peer.serve(lambda m: chain_joints(m), count=600, timeout=1.0)
        sim.stop()
        stats = sim.channel("right").stats()
    peer.close()
    seqnos = [m.header.seqno for m in msgs]
    restart = seqnos.index(0, 1)
    assert seqnos[restart - 1] == round(1.0 / T)
    assert msgs[restart - 1].mciState.state == STOPPED
    assert msgs[restart].header.tm == round(2.0 / T) * 4
    assert stats.session_ends[0][1] == "scenario"


def test_with_retry_a_new_session_follows_each_comm_timeout_until_the_sensor_answers() -> None:
    """A controller started before its sensor: like a RAPID program that retries
    EGMRunJoint, it opens a new session (seqno 0) after each CommTimeout, and the first
    one the sensor answers goes on."""
    peer = EgmPeer()
    cfg = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        lockstep=True,
        reply_timeout=0.005,
        session=SessionConfig(comm_timeout=0.2, retry_after=0.1),
    )
    with SimRobot(cfg) as sim:
        ch = sim.channel("right")
        sim.start_background(lockstep_ticks=400)
        unanswered = peer.serve(lambda m: None, count=120)  # nobody listens yet
        answered = peer.serve(chain_joints, count=100)  # the sensor is up: hold the arm
        sim.stop()
        stats = ch.stats()
    peer.close()
    assert sim.error is None
    sessions: list[list[egm_pb2.EgmRobot]] = []
    for msg in unanswered + answered:
        if msg.header.seqno == 0:
            sessions.append([])
        sessions[-1].append(msg)
    assert len(sessions) == 3
    for ended in sessions[:2]:  # 0.2 s of ticks, then one last message saying STOPPED
        assert [m.header.seqno for m in ended] == list(range(51))
        assert ended[-1].mciState.state == STOPPED
    for before, after in itertools.pairwise(sessions):
        gap = (after[0].header.tm - before[-1].header.tm) / 1000.0
        assert gap == pytest.approx(0.1, abs=1e-3)  # the retry's delay after the end
        assert after[0].mciState.state == RUNNING
    assert [m.header.seqno for m in sessions[2]] == list(range(len(sessions[2])))
    assert all(m.mciState.state == RUNNING for m in sessions[2])
    assert [reason for _, reason in stats.session_ends] == ["comm_timeout"] * 2
    assert stats.sessions_started == 3 and stats.applied > 0


def test_without_retry_a_comm_timeout_ends_streaming_for_good() -> None:
    peer = EgmPeer()
    cfg = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        lockstep=True,
        reply_timeout=0.005,
        session=SessionConfig(comm_timeout=0.2),
    )
    with SimRobot(cfg) as sim:
        sim.start_background(lockstep_ticks=200)
        got = peer.serve(lambda m: None, timeout=0.5)
        sim.stop()
        stats = sim.channel("right").stats()
    peer.close()
    assert [m.header.seqno for m in got] == list(range(51))
    assert stats.sessions_started == 1
