"""The simulated arm follows EGM joint references over real UDP (lock-step, 127.0.0.1)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pinocchio as pin
import pytest
from egm_peer import EgmPeer, angle_deg, chain_joints, chain_torques

import robot_description
from egm_dmp.egm import egm_pb2
from sim_server import ArmConfig, SessionConfig, SimConfig, SimRobot

T = 0.004


def _right_arm_model() -> tuple[pin.Model, int]:
    full = pin.buildModelFromUrdf(str(robot_description.urdf_path()))
    lock = [full.getJointId(n) for n in full.names[1:] if not n.endswith("_r")]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    return model, model.getFrameId("yumi_tool0_r")


@pytest.fixture
def peer() -> Iterator[EgmPeer]:
    p = EgmPeer()
    yield p
    p.close()


def _sim(peer: EgmPeer, **kwargs: object) -> SimRobot:
    session = kwargs.pop("session", SessionConfig(cond_time=0.2))
    cfg = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        lockstep=True,
        reply_timeout=0.5,
        epoch=1_000_000.0,
        session=session,  # type: ignore[arg-type]
        **kwargs,  # type: ignore[arg-type]
    )
    return SimRobot(cfg)


def test_converges_to_reference_and_reports_convergence(peer: EgmPeer) -> None:
    n = 500
    with _sim(peer) as sim:
        sim.start_background(lockstep_ticks=n)
        first = peer.receive(2.0)
        assert first is not None
        home = chain_joints(first)
        target = home + np.radians([5.0, -4.0, 6.0, 3.0, -8.0, 5.0, 10.0])
        peer.send(target)
        msgs = [first, *peer.serve(lambda m: target, count=n)]
        sim.stop()
    assert len(msgs) == n + 1
    errors = [angle_deg(chain_joints(m), target) for m in msgs]
    assert errors[-1] < 0.05, "the arm ends well inside the ±0.5 deg window"
    assert errors[10] > 0.5, "it cannot jump there (reference handling + servo)"
    # mciConvergenceMet: set only after CondTime (0.2 s) inside the window, then stays.
    flags = [m.mciConvergenceMet for m in msgs]
    inside = [e <= 0.5 for e in errors]
    first_in = inside.index(True)
    assert all(inside[first_in:]), "no overshoot out of the window"
    first_flag = flags.index(True)
    assert first_flag - first_in == pytest.approx(0.2 / T, abs=1)
    assert all(flags[first_flag:])
    assert not any(flags[:first_flag])


def test_message_content_as_a_controller_sends_it(peer: EgmPeer) -> None:
    model, tool = _right_arm_model()
    data = model.createData()
    with _sim(peer) as sim:
        sim.start_background(lockstep_ticks=100)
        first = peer.receive(2.0)
        assert first is not None
        hold = chain_joints(first)
        msgs = [first, *peer.serve(lambda m: hold + np.radians([0, 0, 20, 0, 0, 0, 0]), count=100)]
        sim.stop()
    seqnos = [m.header.seqno for m in msgs]
    assert seqnos == list(range(101))
    assert [m.header.tm for m in msgs] == [4 * k for k in range(101)]
    for k, m in enumerate(msgs):
        assert m.header.mtype == egm_pb2.EgmHeader.MSGTYPE_DATA
        assert m.ByteSize() < 1024
        assert m.IsInitialized()
        for part in (m.feedBack, m.planned):
            assert len(part.joints.joints) == 6
            assert len(part.externalJoints.joints) == 1
            t = part.time.sec + part.time.usec * 1e-6
            assert t == pytest.approx(1_000_000.0 + k * T, abs=2e-6)
        assert len(m.torqueRef.joints) == 7
        assert m.motorState.state == egm_pb2.EgmMotorState.MOTORS_ON
        assert m.mciState.state == egm_pb2.EgmMCIState.MCI_RUNNING
        assert m.rapidExecState.state == egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
        assert m.HasField("mciConvergenceMet")
    # The reported tool0 pose is the forward kinematics of the reported joints,
    # computed here independently (mm, u0 = w, Euler ZYX in degrees).
    last = msgs[-1]
    q = chain_joints(last)
    assert angle_deg(q[[0, 1, 3, 4, 5, 6]], hold[[0, 1, 3, 4, 5, 6]]) < 0.5
    assert math.degrees(q[2] - hold[2]) > 1.0, "axis 7 (externalJoints[0]) moved"
    pin.framesForwardKinematics(model, data, q)
    placement = data.oMf[tool]
    pos = last.feedBack.cartesian.pos
    assert [pos.x, pos.y, pos.z] == pytest.approx(list(placement.translation * 1000.0), abs=1e-6)
    o = last.feedBack.cartesian.orient
    quat = pin.Quaternion(placement.rotation)  # Pinocchio: x, y, z, w
    expected = np.array([quat.w, quat.x, quat.y, quat.z])
    got = np.array([o.u0, o.u1, o.u2, o.u3])
    assert min(np.abs(got - expected).max(), np.abs(got + expected).max()) < 1e-9
    rot = placement.rotation
    e = last.feedBack.cartesian.euler
    rz, ry, rx = (math.radians(v) for v in (e.z, e.y, e.x))
    rebuilt = pin.utils.rotate("z", rz) @ pin.utils.rotate("y", ry) @ pin.utils.rotate("x", rx)
    assert np.allclose(rebuilt, rot, atol=1e-9)
    # At rest the torques are gravity (no contact), in wire order axes 1-6 then 7.
    g = pin.computeGeneralizedGravity(model, data, chain_joints(msgs[0]))
    assert chain_torques(msgs[0]) == pytest.approx(list(g), abs=1e-9)


def test_ideal_mode_follows_the_reference_exactly(peer: EgmPeer) -> None:
    n = 200
    with _sim(peer, ideal=True) as sim:
        sim.start_background(lockstep_ticks=n)
        first = peer.receive(2.0)
        assert first is not None
        home = chain_joints(first)
        sent: list[np.ndarray] = []

        def reference(msg: egm_pb2.EgmRobot) -> np.ndarray:
            k = msg.header.seqno
            q = home + np.radians(10.0) * math.sin(2 * math.pi * 0.5 * k * T) * np.ones(7)
            sent.append(q)
            return np.asarray(q, dtype=np.float64)

        peer.send(reference(first))
        msgs = [first, *peer.serve(reference, count=n, timeout=2.0)]
        sim.stop()
    # Message k+1 reports exactly the reference sent in reply to message k.
    worst = max(angle_deg(chain_joints(msgs[k + 1]), sent[k]) for k in range(n))
    assert worst < 1e-9
    assert angle_deg(chain_joints(msgs[n // 2], planned=True), sent[n // 2 - 1]) < 1e-9


def test_references_out_of_range_or_while_motors_off_are_ignored(peer: EgmPeer) -> None:
    with _sim(peer) as sim:
        ch = sim.channel("right")
        sim.start_background(lockstep_ticks=150)
        first = peer.receive(2.0)
        assert first is not None
        home = chain_joints(first)
        far = home.copy()
        far[1] = math.radians(80.0)  # axis 2 range is -143.5..43.5 deg
        peer.send(far)
        msgs = peer.serve(lambda m: far, count=20)
        ch.set_motors(False)
        moved = home + np.radians(3.0)
        msgs += peer.serve(lambda m: moved, count=100)
        sim.stop()
        stats = ch.stats()
    assert stats.malformed.get("out_of_range", 0) >= 20
    assert angle_deg(chain_joints(msgs[-1]), home) < 1e-6, "the arm held"
    assert msgs[-1].motorState.state == egm_pb2.EgmMotorState.MOTORS_OFF
    assert stats.ignored > 50


def test_lockstep_runs_without_faults_are_bit_identical() -> None:
    runs = []
    for _ in range(2):
        p = EgmPeer()
        with _sim(p) as sim:
            sim.start_background(lockstep_ticks=150)
            first = p.receive(2.0)
            assert first is not None
            target = chain_joints(first) + np.radians(4.0)
            p.send(target)
            msgs = [first, *p.serve(lambda m, q=target: q, count=150)]  # type: ignore[misc]
            sim.stop()
        p.close()
        runs.append([m.SerializeToString() for m in msgs])
    assert runs[0] == runs[1]
