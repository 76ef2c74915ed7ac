"""Scripted contact at the TCP shows up in the reported joint torques: τ = g(q) − JᵀF at rest."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from egm_peer import EgmPeer, chain_joints, chain_torques

import robot_description
from egm_dmp.egm import egm_pb2
from sim_server import (
    ArmConfig,
    PlantConfig,
    Scenario,
    SimConfig,
    SimRobot,
    WrenchEvent,
)

PUSH = (-8.0, 5.0, -6.0, 0.3, -0.2, 0.4)  # on the robot, world axes at tool0 [N, N·m]


def _model() -> tuple[pin.Model, pin.Data, int]:
    full = pin.buildModelFromUrdf(str(robot_description.urdf_path()))
    lock = [full.getJointId(n) for n in full.names[1:] if not n.endswith("_r")]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    return model, model.createData(), model.getFrameId("yumi_tool0_r")


def _run_hold(
    scenario: Scenario, ticks: int, plant: PlantConfig | None = None, *, ideal: bool = False
) -> tuple[list[egm_pb2.EgmRobot], SimRobot]:
    peer = EgmPeer()
    cfg = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        lockstep=True,
        reply_timeout=0.5,
        plant=plant or PlantConfig(),
        ideal=ideal,
    )
    sim = SimRobot(cfg, scenario=scenario)
    try:
        sim.start_background(lockstep_ticks=ticks)
        first = peer.receive(2.0)
        assert first is not None
        hold = chain_joints(first)
        peer.send(hold)
        msgs = [first, *peer.serve(lambda m: hold, count=ticks)]
        sim.stop()
    finally:
        peer.close()
        sim.close()
    return msgs, sim


def test_static_push_torques_equal_gravity_minus_jacobian_transpose_wrench() -> None:
    scenario = Scenario("push", "", wrenches=(WrenchEvent(0.1, None, PUSH, ramp=0.2),))
    msgs, sim = _run_hold(scenario, 400)
    model, data, tool = _model()
    truth = sim.channel("right").truth
    assert truth is not None
    assert truth.wrench == pytest.approx(PUSH)
    f = np.array(PUSH)
    last = msgs[-1]
    q = chain_joints(last)
    g = pin.computeGeneralizedGravity(model, data, q)
    jac = pin.computeFrameJacobian(model, data, q, tool, pin.LOCAL_WORLD_ALIGNED)
    expected = g - jac.T @ f
    reported = chain_torques(last)
    assert np.max(np.abs(reported - expected)) < 1e-3
    # The push is clearly visible: far larger than the agreement above.
    assert np.max(np.abs(jac.T @ f)) > 0.5
    # The servo (with integral action) holds the commanded position against the push.
    assert np.max(np.abs(q - chain_joints(msgs[0]))) < np.radians(0.05)


def test_push_moves_the_tool_the_way_it_pushes_before_the_servo_recovers() -> None:
    push = (0.0, 0.0, -20.0, 0.0, 0.0, 0.0)
    scenario = Scenario("step", "", wrenches=(WrenchEvent(0.1, 0.5, push, ramp=0.0),))
    msgs, _ = _run_hold(scenario, 200)
    z = np.array([m.feedBack.cartesian.pos.z for m in msgs])
    dip = z[25:75].min() - z[0]
    assert dip < -0.05, "a 20 N downward push lowers the flange (mm)"
    assert abs(z[-1] - z[0]) < 0.05, "and the servo brings it back after release"


def test_torque_noise_is_seeded_gaussian() -> None:
    scenario = Scenario("none", "")
    plant = PlantConfig(torque_noise_std=0.05, joint_noise_std=1e-5)
    a, _ = _run_hold(scenario, 150, plant)
    b, _ = _run_hold(scenario, 150, plant)
    ta = np.array([chain_torques(m) for m in a[50:]])
    tb = np.array([chain_torques(m) for m in b[50:]])
    assert np.array_equal(ta, tb), "same seed, same noise"
    model, data, _ = _model()
    resid = np.array(
        [
            chain_torques(m) - pin.computeGeneralizedGravity(model, data, chain_joints(m))
            for m in a[50:]
        ]
    )
    assert np.std(resid) == pytest.approx(0.05, rel=0.2)


def test_ideal_mode_reports_the_torque_the_motors_would_need() -> None:
    scenario = Scenario("push", "", wrenches=(WrenchEvent(0.0, None, PUSH, ramp=0.0),))
    msgs, _ = _run_hold(scenario, 20, ideal=True)
    model, data, tool = _model()
    q = chain_joints(msgs[-1])
    assert np.array_equal(q, chain_joints(msgs[0])), "contact does not move an ideal arm"
    g = pin.computeGeneralizedGravity(model, data, q)
    jac = pin.computeFrameJacobian(model, data, q, tool, pin.LOCAL_WORLD_ALIGNED)
    assert chain_torques(msgs[-1]) == pytest.approx(list(g - jac.T @ np.array(PUSH)), abs=1e-9)
