"""The simulator's contact sensing: the RDT sensor, measuredForce, RobotWare 6, obstacles, delay.

The tests run the simulator in lock-step on 127.0.0.1 with a real client: egm-dmp's
``NetFtClient`` for the RDT sensor, the test peer (``egm_pb2`` only) or egm-dmp's codec for
EGM. Expected readings are computed here from the definition (the wrench the tool side
transmits, sensor frame, about the sensor origin), not with the simulator's sensor model.
"""

from __future__ import annotations

import math
import select
import time
from collections.abc import Callable, Iterator

import numpy as np
import pinocchio as pin
import pytest
from egm_peer import EgmPeer, chain_joints, chain_torques

import robot_description
from egm_dmp.dmp.quaternion import to_matrix
from egm_dmp.egm import egm_pb2
from egm_dmp.egm.codec import RobotDecoder
from egm_dmp.robot.sensor_wrench import SensorWrench
from egm_dmp.sensors.netft import FtSample, NetFtClient
from egm_dmp.tools.processes import free_udp_port
from sim_server import ArmConfig, Scenario, SessionConfig, SimConfig, SimRobot, WrenchEvent
from sim_server.cli import build_config, main, parse_args
from sim_server.config import NetFtConfig, SensorConfig
from sim_server.obstacle import Obstacle, contact_force

T = 0.004
GRAVITY = np.array([0.0, 0.0, -9.81])
#: The sensor 3 cm out along tool0's z, turned 90° about tool0's z (w, x, y, z).
MOUNT = (0.0, 0.0, 0.03, math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
NOWHERE = ("127.0.0.1", 9)  # a sensor address for runs that never start an EGM session


def _right_model() -> tuple[pin.Model, pin.Data, int]:
    full = pin.buildModelFromUrdf(str(robot_description.urdf_path()))
    lock = [full.getJointId(n) for n in full.names[1:] if not n.endswith("_r")]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    return model, model.createData(), model.getFrameId("yumi_tool0_r")


def _mount() -> tuple[np.ndarray, np.ndarray]:
    return np.array(MOUNT[:3]), to_matrix(np.array(MOUNT[3:]))


class RdtRun:
    """A lock-step simulator without EGM session and a NetFtClient, stepped together.

    The client's clock is the simulated time, so ``stale_after`` and the start retries act
    in simulated time.
    """

    def __init__(self, scenario: Scenario | None = None, **config: object) -> None:
        netft = config.pop("netft", NetFtConfig(port=0))
        self.sim = SimRobot(
            SimConfig(
                arms=(ArmConfig("right", NOWHERE, local_host="127.0.0.1"),),
                lockstep=True,
                session=SessionConfig(auto_start=False),
                netft=netft,  # type: ignore[arg-type]
                **config,  # type: ignore[arg-type]
            ),
            scenario=scenario,
        )
        assert self.sim.netft is not None
        self.server = self.sim.netft
        self.client = NetFtClient(
            "127.0.0.1",
            port=self.server.address[1],
            bind="127.0.0.1",
            counts_per_force=1e6,
            counts_per_torque=1e6,
        )
        self.client.start()

    def advance(self, ticks: int) -> FtSample | None:
        """Run ``ticks`` ticks, taking in every record after each; the newest valid sample."""
        for _ in range(ticks):
            self.sim.run_lockstep(1)
            deadline = time.monotonic() + 2.0
            while (
                self.client.counters["datagrams"] < self.server.counters["records"]
                and time.monotonic() < deadline
            ):
                select.select([self.client.fileno()], [], [], 0.01)
                self.client.poll(self.sim.time)
            self.client.poll(self.sim.time)
        return self.client.latest(self.sim.time)

    def rotation(self) -> np.ndarray:
        truth = self.sim.channel("right").truth
        assert truth is not None
        return to_matrix(truth.quaternion)

    def close(self) -> None:
        self.client.close()
        self.sim.close()


@pytest.fixture
def rdt() -> Iterator[Callable[..., RdtRun]]:
    runs: list[RdtRun] = []

    def make(scenario: Scenario | None = None, **config: object) -> RdtRun:
        runs.append(RdtRun(scenario, **config))
        return runs[-1]

    yield make
    for run in runs:
        run.close()


def test_rdt_reading_at_rest_is_the_tool_weight_plus_bias_and_the_tool_loads_the_arm(
    rdt: Callable[..., RdtRun],
) -> None:
    mass, com, bias = 0.8, np.array([0.01, -0.02, 0.05]), np.array([1.5, -2.0, 0.5, 0.1, 0.2, -0.3])
    run = rdt(
        sensor=SensorConfig(pose=MOUNT, tool_mass=mass, tool_com=tuple(com), bias=tuple(bias))
    )
    sample = run.advance(250)
    assert sample is not None
    p_0s, r_0s = _mount()
    r_b0 = run.rotation()
    r_bs = r_b0 @ r_0s
    weight_s = r_bs.T @ (mass * GRAVITY)
    expected = np.concatenate((weight_s, np.cross(com, weight_s))) + bias
    np.testing.assert_allclose(sample.wrench, expected, atol=2e-6)  # 1 count = 1e-6
    # egm-dmp's conversion, tared at this orientation, finds no contact.
    sw = SensorWrench(MOUNT, tool_mass=mass, tool_com=com, gravity=GRAVITY)
    sw.tare([sample.wrench], r_b0)
    np.testing.assert_allclose(sw.to_tool0_base(sample.wrench, r_b0), np.zeros(6), atol=1e-5)
    # The tool also loads the arm: at rest the motors hold arm and tool, g(q) − Jᵀ w_tool.
    truth = run.sim.channel("right").truth
    assert truth is not None
    model, data, tool = _right_model()
    jac = pin.computeFrameJacobian(model, data, truth.q, tool, pin.LOCAL_WORLD_ALIGNED)
    r_com = r_b0 @ (p_0s + r_0s @ com)
    tool_wrench = np.concatenate((mass * GRAVITY, np.cross(r_com, mass * GRAVITY)))
    expected_tau = pin.computeGeneralizedGravity(model, data, truth.q) - jac.T @ tool_wrench
    np.testing.assert_allclose(truth.tau, expected_tau, atol=2e-3)
    assert np.max(np.abs(jac.T @ tool_wrench)) > 1.0


def test_a_push_along_the_sensor_x_axis_reads_positive_x_and_converts_back_to_the_push(
    rdt: Callable[..., RdtRun],
) -> None:
    probe = rdt(sensor=SensorConfig(pose=MOUNT))
    probe.advance(1)
    x_axis = (probe.rotation() @ _mount()[1])[:, 0]  # the sensor's x axis in base
    push = (*(12.0 * x_axis), 0.3, -0.2, 0.1)
    event = WrenchEvent(0.0, None, push, ramp=0.0, time_base="sim")  # no session here
    scenario = Scenario("x", "", wrenches=(event,))
    run = rdt(scenario, sensor=SensorConfig(pose=MOUNT))
    sample = run.advance(100)
    assert sample is not None
    assert sample.wrench[0] == pytest.approx(12.0, abs=0.05)
    np.testing.assert_allclose(sample.wrench[1:3], 0.0, atol=0.05)
    # The moment about the sensor origin includes the force's lever arm from tool0; egm-dmp's
    # conversion moves it back and recovers the push at tool0 in base axes.
    sw = SensorWrench(MOUNT, gravity=GRAVITY)
    np.testing.assert_allclose(sw.to_tool0_base(sample.wrench, run.rotation()), push, atol=1e-3)


def test_rdt_stop_fault_silences_the_sensor_and_the_client_restarts_it_after_resume(
    rdt: Callable[..., RdtRun],
) -> None:
    run = rdt(netft=NetFtConfig(port=0, stop_at=0.2, resume_at=0.4))
    assert run.advance(40) is not None  # 0.16 s
    assert run.advance(25) is None, "stopped at 0.2 s: by 0.26 s the reading is stale"
    records = run.server.counters["records"]
    run.advance(15)  # to 0.32 s: still stopped, the client's start retries are ignored
    assert run.server.counters["records"] == records
    assert run.server.counters["ignored_while_muted"] >= 1
    sample = run.advance(50)  # to 0.52 s: back, and started again by the client
    assert sample is not None
    assert run.server.counters["starts"] >= 2
    assert run.server.counters["records"] > records


def _peer_run(
    config: dict[str, object],
    ticks: int,
    reference: Callable[[egm_pb2.EgmRobot, np.ndarray], np.ndarray] | None = None,
    scenario: Scenario | None = None,
) -> tuple[list[egm_pb2.EgmRobot], list[bytes], SimRobot]:
    """A lock-step run answered by the test peer; the messages, their raw bytes, the sim."""
    peer = EgmPeer()
    raw: list[bytes] = []
    cfg = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        lockstep=True,
        reply_timeout=0.5,
        epoch=1_000_000.0,
        **config,  # type: ignore[arg-type]
    )
    sim = SimRobot(cfg, scenario=scenario)
    msgs: list[egm_pb2.EgmRobot] = []
    try:
        thread = sim.start_background(lockstep_ticks=ticks)
        peer.sock.settimeout(0.05)
        home: np.ndarray | None = None
        deadline = time.monotonic() + 30.0
        while len(msgs) <= ticks and time.monotonic() < deadline:
            try:
                data, address = peer.sock.recvfrom(65536)
            except TimeoutError:
                if thread.is_alive():
                    continue
                break  # the run is over (a delay keeps its last messages)
            peer.robot = (str(address[0]), int(address[1]))
            msg = egm_pb2.EgmRobot.FromString(data)
            msgs.append(msg)
            raw.append(data)
            if home is None:
                home = chain_joints(msg)
            peer.send(home if reference is None else reference(msg, home))
        sim.stop()
    finally:
        peer.close()
        sim.close()
    return msgs, raw, sim


def test_egm_force_fills_measured_force_with_the_sensor_reading() -> None:
    push = (0.0, 0.0, -15.0, 0.0, 0.0, 0.0)
    scenario = Scenario("down", "", wrenches=(WrenchEvent(0.0, None, push, ramp=0.0),))
    bias = (0.5, 0.0, 0.0, 0.0, 0.0, 0.01)
    msgs, raw, _ = _peer_run(
        {"egm_force": True, "sensor": SensorConfig(pose=MOUNT, bias=bias)}, 100, scenario=scenario
    )
    last = msgs[-1]
    assert last.HasField("torqueRef") and last.measuredForce.fcActive is False
    o = last.feedBack.cartesian.orient
    r_bs = to_matrix(np.array([o.u0, o.u1, o.u2, o.u3])) @ _mount()[1]
    p_0s = _mount()[0]
    f = np.array(push[:3])
    r_s = to_matrix(np.array([o.u0, o.u1, o.u2, o.u3])) @ p_0s  # tool0 → sensor origin
    expected = np.concatenate((r_bs.T @ f, r_bs.T @ np.cross(-r_s, f))) + bias
    np.testing.assert_allclose(list(last.measuredForce.force), expected, atol=1e-3)
    # egm-dmp's codec decodes the same six values.
    decoded = RobotDecoder().decode(raw[-1])
    assert decoded.measured_force is not None and decoded.fc_active is False
    np.testing.assert_allclose(decoded.measured_force, list(last.measuredForce.force))


def test_robotware_6_sends_no_torque_ref_and_the_v11_measured_force_layout() -> None:
    push = (10.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    scenario = Scenario("x", "", wrenches=(WrenchEvent(0.0, None, push, ramp=0.0),))
    msgs, raw, _ = _peer_run({"egm_force": True, "robotware": 6}, 20, scenario=scenario)
    assert not any(m.HasField("torqueRef") for m in msgs)
    last = msgs[-1]
    # Under the RobotWare 7 schema the V1.1 values are unknown fields: nothing decodes to them.
    assert not last.measuredForce.HasField("fcActive") and len(last.measuredForce.force) == 0
    decoded = RobotDecoder().decode(raw[-1])
    assert decoded.torques is None and decoded.fc_active is None
    assert decoded.measured_force is not None
    o = last.feedBack.cartesian.orient
    r_b0 = to_matrix(np.array([o.u0, o.u1, o.u2, o.u3]))
    np.testing.assert_allclose(decoded.measured_force[:3], r_b0.T @ push[:3], atol=1e-3)
    # Without --egm-force a RobotWare 6 message has no measuredForce either.
    plain, _, _ = _peer_run({"robotware": 6}, 2)
    assert not plain[-1].HasField("measuredForce") and not plain[-1].HasField("torqueRef")


def _positions(msgs: list[egm_pb2.EgmRobot]) -> np.ndarray:
    pos = [m.feedBack.cartesian.pos for m in msgs]
    return np.array([(p.x, p.y, p.z) for p in pos]) / 1000.0


def test_an_obstacle_blocks_the_tool_shows_in_every_sensor_and_releases_it_on_time() -> None:
    step = np.radians([0.0, 8.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    client: NetFtClient | None = None
    rdt: dict[int, np.ndarray] = {}  # tm [ms] -> the newest RDT reading then

    def reference(msg: egm_pb2.EgmRobot, home: np.ndarray) -> np.ndarray:
        if client is not None:
            now = msg.header.tm / 1000.0
            client.poll(now)
            sample = client.latest(now)
            if sample is not None:
                rdt[msg.header.tm] = sample.wrench
        return home + step

    free, _, _ = _peer_run({}, 300, reference)
    path = _positions(free)
    travel = path[-1] - path[0]
    normal = -travel / np.linalg.norm(travel)  # the free side faces the start
    wall = path[0] + 0.5 * travel  # half-way
    obstacle = Obstacle("plane", tuple(wall), tuple(normal), until=1.0)
    port = free_udp_port()
    client = NetFtClient(
        "127.0.0.1", port=port, bind="127.0.0.1", counts_per_force=1e6, counts_per_torque=1e6
    )
    client.start()
    try:
        msgs, _, _ = _peer_run(
            {"obstacles": (obstacle,), "egm_force": True, "netft": NetFtConfig(port=port)},
            400,
            reference,
        )
    finally:
        client.close()
    depth = -(_positions(msgs) - wall) @ normal  # > 0 inside the obstacle
    blocked = depth[100:250]  # 0.4-1.0 s: pressing on the wall
    assert np.all(blocked > 0.0) and np.all(blocked < 1e-3), "stopped within 1 mm"
    assert depth[-1] > 0.4 * np.linalg.norm(travel), "released at 1.0 s, it goes on"
    # At rest against the wall the contact is a force along the normal, in every output.
    rest = msgs[240]
    o = rest.feedBack.cartesian.orient
    r_b0 = to_matrix(np.array([o.u0, o.u1, o.u2, o.u3]))
    force = r_b0 @ np.array(rest.measuredForce.force[:3])
    assert float(force @ normal) > 10.0
    np.testing.assert_allclose(np.cross(force, normal), 0.0, atol=1e-6 * np.linalg.norm(force))
    # The RDT sensor reads the same contact: its records up to the tick's time leave before
    # the tick's EgmRobot, so the newest one is of the same instant (1 count = 1e-6).
    np.testing.assert_allclose(rdt[rest.header.tm], list(rest.measuredForce.force), atol=1e-6)
    model, data, tool = _right_model()
    q = chain_joints(rest)
    jac = pin.computeFrameJacobian(model, data, q, tool, pin.LOCAL_WORLD_ALIGNED)
    contact = jac[:3].T @ force
    assert np.max(np.abs(contact)) > 5.0
    # (The arm still creeps into the wall: torqueRef is the tick's mean, the force its end.)
    expected = pin.computeGeneralizedGravity(model, data, q) - contact
    np.testing.assert_allclose(chain_torques(rest), expected, atol=0.1)


def test_a_box_pushes_out_through_the_nearest_face_and_an_obstacle_never_pulls() -> None:
    box = Obstacle("box", (0.4, 0.0, 0.2), (0.05, 0.1, 0.02), stiffness=1e4, damping=100.0)
    at_rest = np.zeros(3)
    assert contact_force([box], np.array([0.4, 0.0, 0.23]), at_rest) is None  # above it
    inside = np.array([0.42, 0.05, 0.215])  # 5 mm below the top face, the nearest one
    touch = contact_force([box], inside, at_rest)
    assert touch is not None
    np.testing.assert_allclose(touch.force, [0.0, 0.0, 1e4 * 0.005])
    np.testing.assert_allclose(touch.stiffness, np.diag([0.0, 0.0, 1e4]))
    # Pressing in (moving down) adds damping; leaving faster than the spring pushes: no force.
    assert contact_force([box], inside, np.array([0.0, 0.0, -0.1])).force[2] == pytest.approx(60)
    assert contact_force([box], inside, np.array([0.0, 0.0, 0.6])) is None
    # Two obstacles add up; a removed one is gone.
    plane = Obstacle("plane", (0.0, 0.0, 0.22), (0.0, 0.0, 2.0), until=1.0)
    both = contact_force([box, plane], inside, at_rest)
    assert both is not None and both.force[2] == pytest.approx(50.0 + 1e5 * 0.005)
    assert plane.present(0.99, "right") and not plane.present(1.0, "right")


def test_transport_delay_adds_its_length_to_the_loop_lag() -> None:
    def lag(delay: float) -> float:
        kick = np.radians([3.0, 0, 0, 0, 0, 0, 0])
        sent_at: list[int] = []

        def reference(msg: egm_pb2.EgmRobot, home: np.ndarray) -> np.ndarray:
            if msg.header.tm >= 40 and not sent_at:
                sent_at.append(msg.header.tm)  # the peer answers this one with a step
            return home + kick if sent_at else home

        msgs, _, _ = _peer_run({"ideal": True, "transport_delay": delay}, 40, reference)
        home = chain_joints(msgs[0])
        moved = [m.header.tm for m in msgs if abs(chain_joints(m)[0] - home[0]) > 1e-6]
        return (moved[0] - sent_at[0]) / 1000.0

    base = lag(0.0)
    assert lag(0.012) - base == pytest.approx(0.012, abs=1e-9)
    assert lag(0.010) - base == pytest.approx(0.012, abs=1e-9), "rounded up to whole ticks"


def test_friction_scale_changes_the_torque_needed_to_move() -> None:
    speed = np.radians([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 20.0])  # the last wrist joint

    def torques(scale: str) -> np.ndarray:
        config = build_config(parse_args(["--ideal", "--friction-scale", scale]))

        def reference(msg: egm_pb2.EgmRobot, home: np.ndarray) -> np.ndarray:
            return home + speed * (msg.header.tm / 1000.0 + T)

        msgs, _, _ = _peer_run({"ideal": True, "plant": config.plant}, 50, reference)
        return np.array([chain_torques(m) for m in msgs[30:]])

    one, three = torques("1"), torques("3")
    extra = np.median(three - one, axis=0)
    # Twice the joint's friction at 20 deg/s: 2 (F_v q̇ + F_c tanh(q̇ / v_s)).
    expected = 2.0 * (0.02 * speed[6] + 0.02 * math.tanh(speed[6] / 0.05))
    assert extra[6] == pytest.approx(expected, rel=0.02)
    np.testing.assert_allclose(extra[:6], 0.0, atol=1e-6)


def test_cli_maps_the_sensor_obstacle_delay_and_friction_flags() -> None:
    args = parse_args(
        [
            "--netft", "127.0.0.1:0", "--netft-rate", "500", "--counts-per-force", "1e4",
            "--counts-per-torque", "1e5", "--netft-stop-at", "2", "--netft-resume-at", "3",
            "--sensor-pose", "0,0,0.05,1,0,0,0", "--tool-mass", "0.4", "--tool-com", "0,0,0.02",
            "--sensor-bias", "1,2,3,0.1,0.2,0.3", "--sensor-noise", "0.05,0.001",
            "--egm-force", "--robotware", "6", "--obstacle", "plane:0.4,0,0.2,0,0,1:2e4,50",
            "--obstacle", "box:0.3,-0.2,0.1,0.05,0.05,0.05", "--obstacle-until", "4",
            "--transport-delay", "0.012", "--friction-scale", "0",
        ]
    )  # fmt: skip
    cfg = build_config(args)
    assert cfg.netft == NetFtConfig("127.0.0.1", 0, None, 500.0, 1e4, 1e5, 2.0, 3.0)
    assert cfg.netft_arm == "right"
    assert cfg.sensor == SensorConfig(
        (0, 0, 0.05, 1, 0, 0, 0), 0.4, (0, 0, 0.02), (1, 2, 3, 0.1, 0.2, 0.3), 0.05, 0.001
    )
    assert cfg.egm_force and cfg.robotware == 6 and cfg.transport_delay == 0.012
    plane, box = cfg.obstacles
    assert (plane.shape, plane.stiffness, plane.damping, plane.until) == ("plane", 2e4, 50, 4)
    assert (box.shape, box.size, box.until) == ("box", (0.05, 0.05, 0.05), 4)
    assert not any(cfg.plant.viscous) and not any(cfg.plant.coulomb)


@pytest.mark.parametrize(
    "argv",
    [
        ["--netft-stop-at", "1"],  # without --netft
        ["--netft", "127.0.0.1:0", "--netft-resume-at", "1"],  # resume without stop
        ["--netft", "127.0.0.1:0", "--netft-stop-at", "2", "--netft-resume-at", "1"],
        ["--obstacle", "plane:0,0,0,0,0,0"],  # no normal
        ["--obstacle", "sphere:0,0,0,1,1,1"],
        ["--obstacle-until", "1"],  # nothing to remove
        ["--sensor-pose", "0,0,0,2,0,0,0"],  # not a unit quaternion
        ["--tool-mass", "-1"],
        ["--transport-delay", "-0.01"],
        ["--friction-scale", "-1"],
        ["--sensor-noise", "0.1"],
    ],
)
def test_bad_sensor_and_world_flags_exit_with_status_2(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*argv, "--seconds", "0"]) == 2
    assert "error" in capsys.readouterr().err
