"""The daemon's command channel, driven cycle by cycle: an in-memory robot, the real
command socket on 127.0.0.1, the real control cycle and Pinocchio model.

Each test plays an ideal robot (it reports the joints it was last sent) on a
:class:`FakeTransport` and sends requests to the daemon's real
:class:`~egm_dmp.remote.server.ControlServer`; :meth:`Daemon.poll_once` serves both, so
a command takes effect exactly at a cycle boundary and the tests see which one.
"""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from hostile_robot import chain_from_sensor, robot_bytes, robot_message
from numpy.typing import NDArray
from test_daemon_loop import DT, FakeTransport

from egm_dmp.config import ArmChannelConfig, Config, load_config
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.daemon.loop import Daemon
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.egm import egm_pb2
from egm_dmp.offline.setups import bimanual_demo, bimanual_setup, mirror_demo
from egm_dmp.remote import control_pb2 as pb
from egm_dmp.remote import wire
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

FloatArray = NDArray[np.float64]
SETUP = bimanual_setup()
#: The demo's movements twice as fast (τ = 2 s): shorter tests, the same paths.
FAST = {arm: p.with_tau(2.0) for arm, p in SETUP.params.items()}
MODELS = {arm: ArmModel(arm) for arm in ("right", "left")}
HOME = {arm: np.array(HOME_CONFIGURATION[arm], dtype=np.float64) for arm in ("right", "left")}


def _config(arms: tuple[str, ...] = ("right",), **daemon: object) -> Config:
    return load_config(
        data={
            "control": {"address": "127.0.0.1:0"},
            "arms": {arm: {"port": 0} for arm in arms},
            # The test robot pauses while a request is served: no watchdog meanwhile.
            "daemon": {"hold_before_start": 0.02, "watchdog_timeout": 5.0, **daemon},
            "wrench": {"source": "none"},
            "realtime": {"gc_freeze": False},
        }
    )


class Bench:
    """A daemon, an ideal robot per arm and a command socket."""

    def __init__(self, arms: tuple[str, ...] = ("right",), **daemon: object) -> None:
        self.fakes: dict[str, FakeTransport] = {}

        def factory(name: str, _arm: ArmChannelConfig) -> FakeTransport:
            self.fakes[name] = FakeTransport(name)
            return self.fakes[name]

        library = {arm: {"reach": FAST[arm], "back": _back(arm)} for arm in arms}
        self.daemon = Daemon(
            _config(arms, **daemon),
            {},
            models={a: MODELS[a] for a in arms},
            transport_factory=factory,
            library=library,
        )
        self.q = {arm: HOME[arm].copy() for arm in arms}
        self.seqno = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.0)
        self.next_id = 1
        self.sent: dict[str, list[FloatArray]] = {arm: [] for arm in arms}

    def close(self) -> None:
        self.daemon.close()
        self.sock.close()

    def arm(self, name: str = "right") -> object:
        return next(a for a in self.daemon.arms if a.name == name)

    def mode(self, name: str = "right") -> Mode:
        return next(a.mode for a in self.daemon.arms if a.name == name)

    def cycle(self, n: int = 1) -> None:
        """``n`` robot messages per arm, each answered once; the robot follows."""
        for _ in range(n):
            for arm, fake in self.fakes.items():
                fake.queue(robot_bytes(self.seqno, self.q[arm], DT * self.seqno))
            self.daemon.poll_once()
            for arm, fake in self.fakes.items():
                self.q[arm] = chain_from_sensor(fake.sent[-1][0])
                self.sent[arm].append(self.q[arm])
            self.seqno += 1

    def ask(self, **command: object) -> pb.Response:
        """Send one request; the daemon serves it (and no robot message) until it answers."""
        arm = command.pop("arm", pb.ARM_RIGHT)
        request = pb.Request(id=self.next_id, arm=arm, **command)  # type: ignore[arg-type]
        self.next_id += 1
        return self.ask_raw(wire.encode(request, None))

    def ask_raw(self, data: bytes, expect_answer: bool = True) -> pb.Response:
        server = self.daemon.control_server
        assert server is not None
        self.sock.sendto(data, server.local_address)
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            self.daemon.poll_once(0.01)
            try:
                reply = self.sock.recv(65536)
            except BlockingIOError:
                if not expect_answer and time.monotonic() > deadline - 1.8:
                    break
                continue
            return wire.parse_response(wire.decode(reply, None))
        if expect_answer:
            raise AssertionError("no answer from the daemon")
        return pb.Response()

    def until(self, predicate: object, limit: int = 3000) -> int:
        for k in range(limit):
            if predicate():  # type: ignore[operator]
                return k
            self.cycle()
        raise AssertionError("condition not reached")


def _back(arm: str) -> object:
    """The reach reversed: learned from its demonstration played backwards."""
    t, p, q = bimanual_demo()
    if arm == "left":
        t, p, q = mirror_demo(t, p, q)
    return dmp.learn(t, p[::-1].copy(), q[::-1].copy()).with_tau(2.0)


@pytest.fixture
def bench() -> object:
    b = Bench()
    yield b
    b.close()


def _status(response: pb.Response, arm: str = "right") -> pb.ArmStatus:
    return next(s for s in response.arms if s.arm == arm)


def test_status_and_list_before_the_robot_and_start_refused_without_it(bench: Bench) -> None:
    status = bench.ask(status=pb.Status())
    assert status.ok and _status(status).mode == "waiting"
    listing = bench.ask(list=pb.List())
    assert sorted(i.name for i in listing.library) == ["back", "reach"]
    refused = bench.ask(start=pb.Start(name="reach"))
    assert not refused.ok and refused.reason == wire.NO_ROBOT
    assert bench.arm().control.params is None  # nothing was begun


def test_list_names_each_arms_own_dmp_of_a_two_arm_movement() -> None:
    bench = Bench(("right", "left"))
    try:
        listing = bench.ask(list=pb.List())
    finally:
        bench.close()
    entries = {(i.arm, i.name): i for i in listing.library}
    assert sorted(entries) == [("left", "back"), ("left", "reach"), ("right", "back"),
                               ("right", "reach")]  # fmt: skip
    for arm in ("right", "left"):
        info, params = entries[(arm, "reach")], FAST[arm]
        assert info.tau == pytest.approx(params.tau)
        assert list(info.goal_position) == pytest.approx(params.goal_position.tolist())
        assert list(info.start_position) == pytest.approx(params.start_position.tolist())
    # The mirrored left reach ends on the other side of the base's x-z plane.
    right_y = entries[("right", "reach")].goal_position[1]
    assert entries[("left", "reach")].goal_position[1] == pytest.approx(-right_y)


@pytest.mark.parametrize(
    ("start", "reason"),
    [
        (pb.Start(name="nope"), wire.UNKNOWN_DMP),
        (pb.Start(name="reach", goal_position=[0.4, float("nan"), 0.3]), wire.BAD_VALUE),
        (pb.Start(name="reach", goal_position=[0.4, 0.3]), wire.BAD_VALUE),
        (pb.Start(name="reach", goal_orientation=[1.0, 1.0, 0.0, 0.0]), wire.BAD_ORIENTATION),
        (pb.Start(name="reach", goal_position=[2.5, 0.0, 0.3]), wire.UNREACHABLE),
        (pb.Start(name="reach", duration=-1.0), wire.BAD_VALUE),
    ],
)
def test_bad_starts_are_refused_with_their_reason_and_change_nothing(
    bench: Bench, start: pb.Start, reason: str
) -> None:
    bench.cycle(10)
    answer = bench.ask(start=start)
    assert not answer.ok and answer.reason == reason, answer
    assert answer.detail
    bench.cycle(5)
    assert bench.mode() is Mode.HOLDING and bench.arm().control.params is None
    assert np.array_equal(bench.q["right"], HOME["right"])  # the arm never moved


def test_wrong_arm_is_refused(bench: Bench) -> None:
    bench.cycle(5)
    answer = bench.ask(start=pb.Start(name="reach"), arm=pb.ARM_LEFT)
    assert not answer.ok and answer.reason == wire.WRONG_ARM


def test_start_runs_from_the_measured_pose_to_the_goal_and_wait_says_done(bench: Bench) -> None:
    bench.cycle(10)
    assert not bench.ask(wait=pb.Wait()).done or bench.mode() is Mode.HOLDING
    answer = bench.ask(start=pb.Start(name="reach"))
    assert answer.ok, answer
    bench.cycle()
    assert bench.mode() is Mode.RUNNING
    # A second start while it runs is refused: busy.
    busy = bench.ask(start=pb.Start(name="back"))
    assert not busy.ok and busy.reason == wire.BUSY
    assert not bench.ask(wait=pb.Wait()).done
    bench.until(lambda: bench.mode() is Mode.CONVERGED)
    status = bench.ask(wait=pb.Wait())
    assert status.done
    arm = _status(status)
    goal = SETUP.params["right"].goal_position
    assert np.linalg.norm(np.array(arm.position) - goal) < 1e-3
    assert list(arm.goal_position) == pytest.approx(goal.tolist())
    assert arm.dmp == "reach" and arm.converged


def test_a_moved_goal_is_reached_smoothly_within_the_limits(bench: Bench) -> None:
    bench.cycle(10)
    params = SETUP.params["right"]
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.cycle(250)  # 1 s into the movement
    new_p = params.goal_position + np.array([0.0, 0.05, 0.0])
    new_q = quat.multiply(
        quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.3), params.goal_orientation
    )
    answer = bench.ask(goal=pb.Goal(position=new_p.tolist(), orientation=new_q.tolist()))
    assert answer.ok, answer
    assert list(_status(answer).goal_position) == pytest.approx(new_p.tolist())
    bench.until(lambda: bench.mode() is Mode.CONVERGED)
    y, q = MODELS["right"].fk(bench.q["right"])
    assert np.linalg.norm(y - new_p) < 1e-3
    assert quat.so3_angle(q, new_q) < 0.01
    qs = np.array(bench.sent["right"])
    speed = np.diff(qs, axis=0) / DT
    accel = np.diff(speed, axis=0) / DT
    limits = bench.daemon.config.limits
    vmax = limits.joint_speed_scale * np.asarray(MODELS["right"].velocity_limit)
    assert (np.abs(speed) <= vmax * (1 + 1e-6)).all()
    assert np.abs(accel).max() <= limits.joint_accel_limit * (1 + 1e-3) + 1e-6


def test_stop_decelerates_within_the_limits_then_holds(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.cycle(300)
    before = len(bench.sent["right"])
    answer = bench.ask(stop=pb.Stop())
    assert answer.ok and _status(answer).mode == "braking"
    k = bench.until(lambda: bench.mode() is Mode.HOLDING, limit=500)
    qs = np.array(bench.sent["right"][before - 2 :])
    speed = np.diff(qs, axis=0) / DT
    norms = np.abs(speed).max(axis=1)
    assert norms[1] > 0.05  # it was moving when the stop came
    assert np.all(np.diff(norms[1:]) <= 1e-9)  # the speed only falls
    decel = np.abs(np.diff(speed, axis=0)) / DT
    assert decel.max() <= bench.daemon.config.limits.joint_accel_limit * (1 + 1e-6)
    assert k * DT < 1.0
    status = _status(bench.ask(status=pb.Status()))
    assert status.mode == "holding" and status.dmp == ""
    assert bench.ask(wait=pb.Wait()).done


def test_queued_movements_run_in_order_without_a_step(bench: Bench) -> None:
    bench.cycle(10)
    answer = bench.ask(queue=pb.Queue(names=["reach", "back", "reach"]))
    assert answer.ok, answer
    assert list(_status(answer).queue) == ["back", "reach"]
    arm = bench.arm()
    handler = bench.daemon.commands
    assert handler is not None
    started, modes_at_start, order = 1, [], [arm.commands.dmp]
    for _ in range(6000):
        bench.cycle()
        if arm.commands.started != started:  # the next one begins after this cycle
            started = arm.commands.started
            modes_at_start.append(bench.mode())
            order.append(arm.commands.dmp)
        if handler.idle(arm):
            break
    assert order == ["reach", "back", "reach"]
    assert modes_at_start == [Mode.CONVERGED, Mode.CONVERGED]  # each one converged first
    assert bench.ask(wait=pb.Wait()).done
    qs = np.array(bench.sent["right"])
    accel = np.diff(qs, n=2, axis=0) / DT**2
    assert np.abs(accel).max() <= bench.daemon.config.limits.joint_accel_limit * (1 + 1e-3)
    y, _ = MODELS["right"].fk(bench.q["right"])
    assert np.linalg.norm(y - SETUP.params["right"].goal_position) < 1e-3


def test_a_goal_after_convergence_runs_the_last_movement_again(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.until(lambda: bench.mode() is Mode.CONVERGED)
    target = SETUP.params["right"].goal_position + np.array([-0.03, 0.0, 0.04])
    assert bench.ask(goal=pb.Goal(position=target.tolist())).ok
    bench.cycle()
    assert bench.mode() is Mode.RUNNING
    bench.until(lambda: bench.mode() is Mode.CONVERGED)
    y, _ = MODELS["right"].fk(bench.q["right"])
    assert np.linalg.norm(y - target) < 1e-3
    assert bench.arm().commands.started == 2


def test_hostile_requests_are_counted_and_the_robot_is_answered_throughout(bench: Bench) -> None:
    bench.cycle(10)
    rng = np.random.default_rng(1)
    valid = wire.encode(pb.Request(id=99, status=pb.Status()), None)
    for _ in range(20):
        bench.ask_raw(rng.bytes(int(rng.integers(1, 200))), expect_answer=False)
        bench.ask_raw(valid[: int(rng.integers(1, len(valid) - 1))], expect_answer=False)
        bench.cycle()
    server = bench.daemon.control_server
    assert server is not None
    assert server.rejections.get(wire.MALFORMED, 0) >= 30
    replies = bench.daemon.summary().replies["right"]
    assert replies == bench.seqno  # one reply per robot message, none lost
    assert bench.mode() is Mode.HOLDING and bench.arm().control.params is None


def test_both_arms_start_on_the_same_cycle() -> None:
    bench = Bench(("right", "left"), shared_tau=True)
    try:
        bench.cycle(10)
        answer = bench.ask(start=pb.Start(name="reach"), arm=pb.ARM_BOTH)
        assert answer.ok, answer
        assert {s.arm for s in answer.arms} == {"right", "left"}
        bench.cycle()
        assert bench.mode("right") is Mode.RUNNING and bench.mode("left") is Mode.RUNNING
        starts = [a.control.dmp_restarts for a in bench.daemon.arms]
        assert starts == [1, 1]
        bench.until(
            lambda: bench.mode("right") is Mode.CONVERGED and bench.mode("left") is Mode.CONVERGED
        )
        for arm in ("right", "left"):
            y, _ = MODELS[arm].fk(bench.q[arm])
            assert np.linalg.norm(y - SETUP.params[arm].goal_position) < 1e-3
        tau = [float(a.control.telemetry[LAYOUT.index("tau_a")]) for a in bench.daemon.arms]
        assert all(t > 0 for t in tau)
    finally:
        bench.close()


def test_the_command_channel_is_off_when_asked_and_on_a_free_port_otherwise() -> None:
    def factory(name: str, _arm: ArmChannelConfig) -> FakeTransport:
        return FakeTransport(name)

    models = {"right": MODELS["right"]}
    with Daemon(_config(), {}, models=models, transport_factory=factory) as on:
        assert on.control_server is not None
        assert on.control_server.local_address[1] > 0
    with Daemon(
        _config(), {}, models=models, transport_factory=factory, command_channel=False
    ) as off:
        assert off.control_server is None
    config = load_config(data={"control": {"address": "off"}, "arms": {"right": {"port": 0}}})
    with Daemon(config, {}, models=models, transport_factory=factory) as off:
        assert off.control_server is None


def test_stop_before_the_movement_began_cancels_it(bench: Bench) -> None:
    bench.cycle(1)  # the session's initial hold has not elapsed
    assert bench.ask(start=pb.Start(name="reach")).ok
    answer = bench.ask(stop=pb.Stop())  # before any cycle ran it
    assert answer.ok
    bench.cycle(50)
    assert bench.mode() is Mode.HOLDING and bench.arm().control.params is None
    assert np.array_equal(bench.q["right"], HOME["right"])  # it never moved
    assert bench.ask(wait=pb.Wait()).done


def test_a_start_for_both_arms_that_one_arm_cannot_do_starts_neither() -> None:
    bench = Bench(("right", "left"))
    try:
        bench.cycle(10)
        # Reachable by the right arm, far out on its side: out of the left arm's reach.
        goal = (FAST["right"].goal_position + np.array([0.0, -0.18, 0.0])).tolist()
        answer = bench.ask(start=pb.Start(name="reach", goal_position=goal), arm=pb.ARM_BOTH)
        assert not answer.ok and answer.reason == wire.UNREACHABLE, answer
        assert "left" in answer.detail
        bench.cycle(20)
        for arm in ("right", "left"):
            assert bench.arm(arm).control.params is None
            assert np.array_equal(bench.q[arm], HOME[arm])
    finally:
        bench.close()


def test_a_stop_right_after_a_goal_leaves_the_arm_idle_and_free_for_a_queue(
    bench: Bench,
) -> None:
    """``ctl goal`` then ``ctl stop``: once the brake has ended, ``wait`` is done and a
    ``queue`` runs, though the moved goal never reached the end of its filter."""
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.cycle(200)
    target = SETUP.params["right"].goal_position + np.array([-0.03, 0.0, 0.04])
    assert bench.ask(goal=pb.Goal(position=target.tolist())).ok
    bench.cycle(2)  # the filter has only begun to move the goal
    assert bench.ask(stop=pb.Stop()).ok
    bench.until(lambda: bench.mode() is Mode.HOLDING, limit=500)
    bench.cycle(5)
    assert bench.ask(wait=pb.Wait()).done
    answer = bench.ask(queue=pb.Queue(names=["back"]))
    assert answer.ok, answer
    assert _status(answer).dmp == "back" and list(_status(answer).queue) == []
    bench.cycle(5)
    assert bench.mode() is Mode.RUNNING and bench.arm().commands.started == 2
    bench.until(lambda: bench.mode() is Mode.CONVERGED)
    assert bench.ask(wait=pb.Wait()).done


def test_a_queue_sent_while_a_stop_brakes_runs_once_the_arm_is_at_rest(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.cycle(200)
    assert _status(bench.ask(stop=pb.Stop())).mode == "braking"
    queued = bench.ask(queue=pb.Queue(names=["back"]))
    assert queued.ok and list(_status(queued).queue) == ["back"]
    arm = bench.arm()
    bench.until(lambda: arm.commands.started == 2, limit=500)
    assert arm.commands.dmp == "back" and arm.commands.queue == []
    bench.until(lambda: bench.mode() is Mode.CONVERGED)


def _not_ready_cycles(bench: Bench, n: int) -> None:
    """``n`` cycles of a robot whose motors are off: the daemon holds it."""
    for _ in range(n):
        msg = robot_message(bench.seqno, bench.q["right"], DT * bench.seqno)
        msg.motorState.state = egm_pb2.EgmMotorState.MOTORS_OFF
        bench.fakes["right"].queue(msg.SerializeToString())
        bench.daemon.poll_once()
        bench.q["right"] = chain_from_sensor(bench.fakes["right"].sent[-1][0])
        bench.seqno += 1


def test_a_start_while_movements_are_queued_is_refused_and_keeps_the_queue(
    bench: Bench,
) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.cycle(50)
    assert bench.ask(queue=pb.Queue(names=["back"])).ok
    _not_ready_cycles(bench, 5)  # the movement pauses: a start is no longer busy by motion
    assert bench.mode() is Mode.HOLDING and bench.arm().control.params is not None
    refused = bench.ask(start=pb.Start(name="back"))
    assert not refused.ok and refused.reason == wire.BUSY
    assert "queued" in refused.detail and "back" in refused.detail and "stop" in refused.detail
    status = _status(bench.ask(status=pb.Status()))
    assert list(status.queue) == ["back"] and status.dmp == "reach"
    assert dict(status.counters)["movements"] == 1
    # After a stop (which clears the queue) the start is taken.
    assert bench.ask(stop=pb.Stop()).ok
    bench.cycle(5)
    assert bench.ask(start=pb.Start(name="back")).ok
