"""The daemon's loop driven cycle by cycle against an in-memory transport (no sockets).

Each test queues ``EgmRobot`` datagrams on a :class:`FakeTransport`, lets the daemon
serve them with :meth:`Daemon.poll_once` and checks the ``EgmSensor`` replies it
handed to the transport: what a robot would receive. The real UDP channel, the real
Pinocchio model and the real control cycle are used; only the wire is replaced.
"""

from __future__ import annotations

import logging
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hostile_robot import chain_from_sensor, free_port, robot_bytes, wire_joints
from numpy.typing import NDArray

from egm_dmp.config import ArmChannelConfig, Config, load_config
from egm_dmp.control.telemetry import Mode
from egm_dmp.daemon.loop import Daemon
from egm_dmp.egm import egm_pb2
from egm_dmp.egm.transport import Datagram, TransportCounters
from egm_dmp.offline.setups import get_setup
from egm_dmp.record.reader import read_session
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

FloatArray = NDArray[np.float64]
ROBOT = ("127.0.0.1", 50123)
DT = 0.004
PARAMS = get_setup(2).params  # its reach, re-anchored at the measured start
Q_START = np.array(HOME_CONFIGURATION["right"], dtype=np.float64)
#: Cycles after which the test DMP moves the arm fast enough for a brake of several cycles.
MOVING = 150
MODEL = ArmModel("right")


class FakeTransport:
    """A :class:`~egm_dmp.egm.transport.Transport` in memory.

    The test queues datagrams with :meth:`queue`; the daemon drains them and its
    replies land in :attr:`sent`. ``fileno()`` is None, so the daemon drains it on
    every step instead of waiting on a socket.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self.counters = TransportCounters()
        self.inbox: list[Datagram] = []
        self.sent: list[tuple[bytes, tuple[str, int]]] = []
        self.closed = False

    @property
    def local_address(self) -> tuple[str, int]:
        return ("127.0.0.1", 6512)

    @property
    def robot_filter(self) -> tuple[str | None, int | None]:
        return ("127.0.0.1", None)

    def fileno(self) -> int | None:
        return None

    def queue(self, data: bytes, *, age: float = 0.0) -> None:
        """Queue one datagram from the robot, received ``age`` seconds ago."""
        recv_ns = time.perf_counter_ns() - round(age * 1e9)
        self.inbox.append(Datagram(data, ROBOT, recv_ns))

    def drain(self) -> list[Datagram]:
        batch, self.inbox = self.inbox, []
        self.counters.received += len(batch)
        self.counters.accepted += len(batch)
        return batch

    def send(self, data: bytes, address: tuple[str, int]) -> bool:
        self.sent.append((data, address))
        self.counters.sent += 1
        return True

    def close(self) -> None:
        self.closed = True


def _daemon(config: Config, *, hold_only: bool = False) -> tuple[Daemon, dict[str, FakeTransport]]:
    made: dict[str, FakeTransport] = {}

    def factory(name: str, _arm: ArmChannelConfig) -> FakeTransport:
        made[name] = FakeTransport(name)
        return made[name]

    daemon = Daemon(
        config,
        {"right": PARAMS},
        hold_only=hold_only,
        models={"right": MODEL},
        transport_factory=factory,
    )
    return daemon, made


def _config(**daemon: object) -> Config:
    return load_config(
        data={"control": {"address": "127.0.0.1:0"}, "arms": {"right": {}}, "daemon": dict(daemon)}
    )


def _reply(data: bytes) -> egm_pb2.EgmSensor:
    msg = egm_pb2.EgmSensor()
    msg.ParseFromString(data)
    return msg


def _speed(msg: egm_pb2.EgmSensor) -> list[float]:
    return [*msg.speedRef.joints.joints, *msg.speedRef.externalJoints.joints]


def _step(daemon: Daemon, fake: FakeTransport, seqno: int, q: FloatArray) -> egm_pb2.EgmSensor:
    """One robot message at joints ``q``, exactly one reply."""
    fake.queue(robot_bytes(seqno, q, DT * seqno))
    assert daemon.poll_once() == 1
    return _reply(fake.sent[-1][0])


def _assert_holds(reply: egm_pb2.EgmSensor, q: FloatArray) -> None:
    """The reply commands exactly the measured joints ``q`` at zero speed."""
    joints, axis7 = wire_joints(q)
    assert list(reply.planned.joints.joints) == pytest.approx(joints, abs=1e-9)
    assert list(reply.planned.externalJoints.joints) == pytest.approx([axis7], abs=1e-9)
    assert _speed(reply) == [0.0] * 7


def test_first_reply_of_a_session_holds_the_measured_joints_at_zero_speed() -> None:
    daemon, fakes = _daemon(_config())
    fake = fakes["right"]
    with daemon:
        reply = _step(daemon, fake, 0, Q_START)
    assert fake.sent[0][1] == ROBOT  # answered to its source
    assert reply.header.seqno == 0
    assert reply.header.mtype == egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    _assert_holds(reply, Q_START)
    assert daemon.arms[0].mode is Mode.HOLDING
    assert fake.closed  # leaving the with block closes the transport


def test_a_restarted_session_holds_again_instead_of_continuing() -> None:
    """After 0.6 s of robot time the DMP moves the reference; a seqno 0 from another
    pose (the robot was restarted) is answered by holding that pose, with no jump."""
    daemon, fakes = _daemon(_config())
    fake = fakes["right"]
    q = Q_START.copy()
    with daemon:
        for k in range(150):
            reply = _step(daemon, fake, k, q)
            q = chain_from_sensor(fake.sent[-1][0])  # an ideal robot follows
        assert daemon.arms[0].mode is Mode.RUNNING
        assert np.abs(q - Q_START).max() > 1e-3  # the DMP did move the arm
        assert max(abs(v) for v in _speed(reply)) > 0.0
        q_new = Q_START + 0.01
        reply = _step(daemon, fake, 0, q_new)
        _assert_holds(reply, q_new)
        assert daemon.arms[0].mode is Mode.HOLDING
        summary = daemon.summary()
        assert summary.sessions == {"right": 2}
        # The limiter's clamps are counted apart from the fault holds, per arm.
        control = daemon.arms[0].control
        assert summary.limiter_clamps == {"right": control.limiter_clamps}
        assert control.limiter_clamps == control.safety_events - control.fault_holds
        assert '"limiter_clamps"' in summary.to_json()


def test_a_malformed_datagram_gets_no_reply_and_is_counted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    daemon, fakes = _daemon(_config())
    fake = fakes["right"]
    caplog.set_level(logging.INFO, logger="egm_dmp")
    with daemon:
        fake.queue(b"\x0a\xff\xff not protobuf")
        assert daemon.poll_once() == 0
        assert fake.sent == []
        # In one batch with a valid message: only the valid one is answered.
        fake.queue(b"\x00" * 10)
        fake.queue(robot_bytes(0, Q_START, 0.0))
        assert daemon.poll_once() == 1
        _assert_holds(_reply(fake.sent[0][0]), Q_START)
        summary = daemon.summary()
    assert sum(summary.rejections["right"].values()) == 2
    assert summary.replies == {"right": 1}
    rejected = [r for r in caplog.records if getattr(r, "kind", "") == "rejection"]
    assert rejected and rejected[0].levelno == logging.WARNING
    assert rejected[0].name == "egm_dmp.daemon"
    assert "right: rejected datagram from 127.0.0.1:50123" in rejected[0].getMessage()
    kinds = {getattr(r, "kind", "") for r in caplog.records}
    assert {"session", "mode"} <= kinds


def test_queued_messages_get_one_cycle_and_the_same_reference_each() -> None:
    daemon, fakes = _daemon(_config(hold_before_start=0.0))
    fake = fakes["right"]
    q = Q_START.copy()
    with daemon:
        for k in range(60):  # into RUNNING: the reference moves every cycle
            _step(daemon, fake, k, q)
            q = chain_from_sensor(fake.sent[-1][0])
        assert daemon.arms[0].mode is Mode.RUNNING
        cycles = daemon.summary().cycles["right"]
        sent = len(fake.sent)
        for k in (60, 61, 62):
            fake.queue(robot_bytes(k, q, DT * k))
        assert daemon.poll_once() == 3
        assert daemon.summary().cycles["right"] == cycles + 1
        replies = [_reply(data) for data, _ in fake.sent[sent:]]
        # Oldest first, each with its own seqno, all with one reference.
        seqnos = [r.header.seqno for r in replies]
        assert seqnos == [seqnos[0], seqnos[0] + 1, seqnos[0] + 2]
        assert replies[0].planned == replies[1].planned == replies[2].planned
        assert replies[0].speedRef == replies[2].speedRef
        assert replies[0].planned != _reply(fake.sent[sent - 1][0]).planned

        # A duplicate and a stale message: answered with the newest reference, no cycle;
        # their joints (here: somewhere else) are never used.
        elsewhere = q + 0.05
        fake.queue(robot_bytes(62, elsewhere, DT * 62))
        fake.queue(robot_bytes(61, elsewhere, DT * 61))
        assert daemon.poll_once() == 2
        assert daemon.summary().cycles["right"] == cycles + 1
        for data, _ in fake.sent[-2:]:
            assert _reply(data).planned == replies[-1].planned
        assert daemon.arms[0].stale == 2


def test_silence_trips_the_watchdog_and_the_robot_returns_in_a_new_session(
    caplog: pytest.LogCaptureFixture,
) -> None:
    daemon, fakes = _daemon(_config(watchdog_timeout=0.1))
    fake = fakes["right"]
    caplog.set_level(logging.INFO, logger="egm_dmp")
    with daemon:
        fake.queue(robot_bytes(0, Q_START, 0.0), age=1.0)  # received 1 s ago
        assert daemon.poll_once() == 1
        assert daemon.arms[0].mode is Mode.WAITING
        assert daemon.summary().watchdogs == {"right": 1}
        q_back = Q_START - 0.02
        reply = _step(daemon, fake, 1, q_back)
        _assert_holds(reply, q_back)
        summary = daemon.summary()
        assert summary.sessions == {"right": 2}
        # The limiter's clamps are counted apart from the fault holds, per arm.
        control = daemon.arms[0].control
        assert summary.limiter_clamps == {"right": control.limiter_clamps}
        assert control.limiter_clamps == control.safety_events - control.fault_holds
        assert '"limiter_clamps"' in summary.to_json()
    watchdog = [r for r in caplog.records if getattr(r, "kind", "") == "watchdog"]
    assert len(watchdog) == 1 and watchdog[0].levelno == logging.WARNING
    assert "robot silent for" in watchdog[0].getMessage()


def test_a_stop_request_sends_holds_and_run_returns() -> None:
    daemon, fakes = _daemon(_config(hold_before_start=0.0, stop_hold_cycles=3))
    fake = fakes["right"]
    q = Q_START.copy()
    with daemon:
        daemon.request_stop("test")  # before any motion: held at once
        reply = _step(daemon, fake, 0, q)
        assert daemon.arms[0].mode is Mode.STOPPING
        _assert_holds(reply, q)
        for k in (1, 2):
            _assert_holds(_step(daemon, fake, k, q), q)
        summary = daemon.run(seconds=5.0)  # three hold replies sent: returns at once
    assert summary.final_mode == {"right": "stopping"}
    assert summary.replies == {"right": 3}


def test_a_stop_request_mid_movement_brakes_within_the_limit_then_holds() -> None:
    config = _config(hold_before_start=0.0, stop_hold_cycles=3)
    accel = config.limits.joint_accel_limit
    daemon, fakes = _daemon(config)
    fake = fakes["right"]
    q = Q_START.copy()
    with daemon:
        for k in range(MOVING):
            _step(daemon, fake, k, q)
            q = chain_from_sensor(fake.sent[-1][0])  # an ideal robot follows
        speed = np.radians(_speed(_reply(fake.sent[-1][0])))  # the wire is in deg/s
        assert np.abs(speed).max() > 3 * accel * DT  # a brake of several cycles
        daemon.request_stop("test")
        speeds, k = [speed], MOVING
        while speeds[-1].any():
            reply = _step(daemon, fake, k, q)
            q, k = chain_from_sensor(fake.sent[-1][0]), k + 1
            speeds.append(np.radians(_speed(reply)))
            assert daemon.arms[0].mode is Mode.STOPPING
            assert k < MOVING + 100, "the brake never came to rest"
        rest = q.copy()
        assert daemon.summary().replies == {"right": k}
        for seqno in (k, k + 1, k + 2):  # then held at the rest pose
            _assert_holds(_step(daemon, fake, seqno, q), rest)
        summary = daemon.run(seconds=5.0)  # three hold replies after the brake: at once
        assert summary.replies == {"right": k + 3}
    change = np.abs(np.diff(np.array(speeds), axis=0))
    assert change.max() <= accel * DT * (1.0 + 1e-6)  # within the acceleration limit
    assert np.all(np.abs(np.array(speeds[1:])) <= np.abs(np.array(speeds[:-1])) + 1e-12)
    time_to_rest = np.abs(speed).max() / accel
    assert len(speeds) - 1 == int(np.ceil(time_to_rest / DT - 1e-9))


def test_run_stops_after_its_seconds_and_closes_the_udp_ports() -> None:
    port = free_port()
    config = load_config(
        data={"control": {"address": "127.0.0.1:0"}, "arms": {"right": {"port": port}}}
    )
    with Daemon(config, {"right": PARAMS}, models={"right": MODEL}) as daemon:
        assert daemon.local_address("right") == ("127.0.0.1", port)
        summary = daemon.run(seconds=0.1)
        assert summary.final_mode == {"right": "waiting"}
    # The port is free again.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))


def test_the_daemon_writes_its_own_session_log_with_the_dmp(tmp_path: Path) -> None:
    log = tmp_path / "session.mcap"
    daemon, fakes = _daemon(_config(log=str(log)))
    fake = fakes["right"]
    with daemon:
        for k in range(20):
            _step(daemon, fake, k, Q_START)
    assert daemon.log_stats is not None and daemon.log_stats.lost == 0
    data = read_session(log)
    assert len(data.telemetry["right"]) == 20
    assert list(data.telemetry["right"].series("seqno")) == list(range(20))
    assert "dmp_right.json" in {a.name for a in data.attachments}


_LIBRARY_SCRIPT = """
import logging, socket, sys
from egm_dmp import Daemon, load_config
if sys.argv[2] == "configured":
    logging.basicConfig(level=logging.INFO)
port = int(sys.argv[1])
data = {"control": {"address": "127.0.0.1:0"}, "arms": {"right": {"port": port}}}
with Daemon(load_config(data=data), {}) as daemon:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as robot:
        robot.sendto(b"not an EgmRobot", ("127.0.0.1", port))
        daemon.poll_once(5.0)
    assert sum(daemon.summary().rejections["right"].values()) == 1
print("served")
"""


@pytest.mark.parametrize("logging_configured", [False, True])
def test_a_library_caller_sees_log_lines_only_if_it_configures_logging(
    logging_configured: bool,
) -> None:
    argv = [sys.executable, "-c", _LIBRARY_SCRIPT]
    argv += [str(free_port()), "configured" if logging_configured else "silent"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "served\n"
    if logging_configured:
        assert "WARNING:egm_dmp.daemon:right: rejected datagram" in proc.stderr
    else:
        assert proc.stderr == ""


def test_import_is_cheap_and_every_public_name_resolves() -> None:
    code = (
        "import sys, egm_dmp\n"
        "heavy = {'numpy', 'pinocchio', 'mcap'} & set(sys.modules)\n"
        "assert not heavy, heavy\n"
        "assert set(egm_dmp.__all__) <= set(dir(egm_dmp))\n"
        "missing = [n for n in egm_dmp.__all__ if getattr(egm_dmp, n, None) is None]\n"
        "assert not missing, missing\n"
        "assert egm_dmp.load_dmp.__module__ == 'egm_dmp.dmp.primitive'\n"
        "assert issubclass(egm_dmp.ConfigError, egm_dmp.EgmDmpError)\n"
        "from egm_dmp.remote.client import WaitTimeout\n"
        "assert egm_dmp.WaitTimeout is WaitTimeout and 'WaitTimeout' in egm_dmp.__all__\n"
        "assert issubclass(egm_dmp.AddressError, egm_dmp.ConfigError)\n"
        "assert issubclass(egm_dmp.AddressError, OSError)\n"
        "print(egm_dmp.Daemon.__name__)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == "Daemon\n"


def test_an_unknown_name_is_an_attribute_error() -> None:
    import egm_dmp

    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        egm_dmp.nope  # noqa: B018


def test_an_address_that_cannot_be_bound_names_its_setting_and_stays_an_oserror() -> None:
    import errno
    import socket

    from egm_dmp.config import ArmChannelConfig, Config, ControlConfig
    from egm_dmp.daemon.loop import control_server, udp_transport
    from egm_dmp.errors import AddressError

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        busy = taken.getsockname()[1]
        with pytest.raises(AddressError) as arm_error:
            udp_transport("left", ArmChannelConfig(port=busy))
        with pytest.raises(OSError) as control_error:
            control_server(Config(control=ControlConfig(address=f"127.0.0.1:{busy}")))
    assert arm_error.value.field == "arms.left.port" and arm_error.value.value == busy
    assert arm_error.value.errno == errno.EADDRINUSE
    assert str(arm_error.value) == (
        f"arms.left.port = {busy}: cannot bind 127.0.0.1:{busy}: Address already in use "
        "(another program has this port)"
    )
    assert isinstance(control_error.value, AddressError)
    assert control_error.value.field == "control.address"
    with pytest.raises(AddressError, match=r"^arms\.right\.bind = '192\.0\.2\.1': ") as foreign:
        udp_transport("right", ArmChannelConfig(port=0, bind="192.0.2.1"))
    assert foreign.value.errno == errno.EADDRNOTAVAIL
