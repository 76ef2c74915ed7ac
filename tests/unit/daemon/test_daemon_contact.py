"""The daemon's contact sensing against real peers on 127.0.0.1: what the operator is told, and
what the arm does, for each ``wrench.source``.

* A robot that sends no ``torqueRef`` (RobotWare 6): the real daemon over loopback UDP, run by
  :meth:`Daemon.run` in a thread, says so once per session in a WARNING and on its status
  line, and never reports contact.
* A Net F/T sensor (the simulator's :class:`~sim_server.netft.SimNetFt`, on its own UDP
  port) that goes quiet: the arm holds with a warning naming the sensor and resumes the same
  movement when the sensor is back; a sensor that is unreachable at start-up holds the arm
  while the daemon keeps answering the robot and retrying.
* Hostile datagrams on the daemon's sensor socket: counted by reason, logged at most once per
  second per reason, never used, and the robot still gets one reply per message.

The robot is an ideal follower: it reports the joints of the previous reply.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
import time
from collections import Counter
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hostile_robot import RobotPeer, chain_from_sensor, free_port, robot_bytes, robot_message
from numpy.typing import NDArray
from test_daemon_loop import FakeTransport

from egm_dmp.config import ArmChannelConfig, Config, load_config
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.daemon.loop import Daemon
from egm_dmp.errors import ConfigError
from egm_dmp.offline.setups import get_setup
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel
from egm_dmp.sensors.rdt import encode_record
from sim_server.netft import SimNetFt

pytestmark = pytest.mark.timeout(60)

FloatArray = NDArray[np.float64]
DT = 0.004
PARAMS = get_setup(2).params
Q_START = np.array(HOME_CONFIGURATION["right"], dtype=np.float64)
MODEL = ArmModel("right")
#: What the simulated sensor reads with nothing touching it: its bias and a tool's weight.
RESTING = np.array([0.8, -1.2, 4.0, 0.02, 0.01, -0.03])


class Recorder:
    """The two calls the daemon makes on a session recorder, kept in memory."""

    def __init__(self) -> None:
        self.rows: list[FloatArray] = []
        self.events: list[tuple[int, str]] = []

    def record_cycle(self, _ns: int, _robot: bytes, _sensor: bytes, telemetry: Any) -> bool:
        self.rows.append(np.array(telemetry))
        return True

    def record_event(self, _ns: int, level: int, text: str, **_kw: int) -> bool:
        self.events.append((level, text))
        return True


def _config(wrench: dict[str, Any] | None = None, **daemon: Any) -> Config:
    return load_config(
        data={
            "control": {"address": "127.0.0.1:0"},
            "arms": {"right": {"port": 0}},
            "daemon": {"quiet": False, **daemon},
            "realtime": {"gc_freeze": False},
            "wrench": wrench or {},
        }
    )


def _netft(port: int, **sensor: Any) -> dict[str, Any]:
    return {
        "source": "netft",
        "netft": {"address": f"127.0.0.1:{port}"},
        "sensor": {"stale_after": 0.05, **sensor},
    }


def _contact_records(caplog: pytest.LogCaptureFixture, level: int) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if getattr(r, "kind", "") == "contact" and r.levelno == level
    ]


# -- a robot without torqueRef, over loopback ------------------------------------------------


class Served:
    """:meth:`Daemon.run` in a thread until :meth:`stop`."""

    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon
        self._stop = threading.Event()
        self.summary: Any = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        self.summary = self.daemon.run(seconds=30.0, should_stop=self._stop.is_set)

    def stop(self) -> Any:
        self._stop.set()
        self._thread.join(timeout=10.0)
        assert not self._thread.is_alive()
        return self.summary


def _robot_session(
    robot: RobotPeer, target: tuple[str, int], cycles: int, q: FloatArray, t0: float
) -> tuple[FloatArray, int]:
    """A 250 Hz session from seqno 0 without torqueRef; returns the last joints and the
    number of replies."""
    replies = 0
    next_send = time.monotonic()
    for k in range(cycles):
        robot.send(robot_bytes(k, q, t0 + k * DT, torques=False), target)
        reply = robot.receive(1.0)
        if reply is not None:
            replies += 1
            q = chain_from_sensor(reply)
        next_send += DT
        time.sleep(max(0.0, next_send - time.monotonic()))
    return q, replies


def test_missing_torque_ref_is_reported_once_per_session_and_contact_stays_false(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger="egm_dmp")
    recorder = Recorder()
    daemon = Daemon(
        _config(status_interval=0.1),
        {"right": PARAMS},
        recorder=recorder,
        models={"right": MODEL},
    )
    robot = RobotPeer()
    served = Served(daemon)
    try:
        target = daemon.local_address("right")
        q, first = _robot_session(robot, target, 150, Q_START, 0.0)
        time.sleep(0.15)  # the watchdog ends the session; seqno 0 starts the next
        _, second = _robot_session(robot, target, 100, q, 10.0)
    finally:
        summary = served.stop()
        daemon.close()
        robot.close()
    assert (first, second) == (150, 100)  # one reply per message
    warnings = _contact_records(caplog, logging.WARNING)
    assert len(warnings) == 2, warnings  # once per session
    for text in warnings:
        assert text.startswith("right: no torqueRef")
        assert "RobotWare 6" in text and "Raw" in text
    status = [r.getMessage() for r in caplog.records if r.name == "egm_dmp.daemon.status"]
    assert any("contact torque: no torqueRef (RobotWare 6" in line for line in status), status
    started = _contact_records(caplog, logging.INFO)
    assert started and "contact sensing: torque" in started[0]
    # The warnings are in the session log too, and no cycle reported a contact.
    assert sum("no torqueRef" in text for _, text in recorder.events) == 2
    rows = np.array(recorder.rows)
    assert len(rows) == 250
    assert not rows[:, LAYOUT.index("contact")].any()
    assert not rows[:, LAYOUT.slice("wrench")].any()
    assert (rows[:, LAYOUT.index("mode")] == int(Mode.RUNNING)).any()  # it moved regardless
    assert summary.contact["right"]["missing_sessions"] == 2
    assert summary.sessions == {"right": 2}


# -- a Net F/T sensor, the robot in memory -------------------------------------------------


def _fake_daemon(config: Config) -> tuple[Daemon, FakeTransport]:
    made: list[FakeTransport] = []

    def factory(name: str, _arm: ArmChannelConfig) -> FakeTransport:
        made.append(FakeTransport(name))
        return made[-1]

    daemon = Daemon(config, {"right": PARAMS}, models={"right": MODEL}, transport_factory=factory)
    return daemon, made[0]


class Clocked:
    """The robot (in memory) and the simulated sensor stepped at 250 Hz of wall clock.

    Wall clock, because staleness is: the daemon's client stamps samples with its own
    monotonic clock. The sensor's time is the seconds since this object was made.
    """

    def __init__(self, daemon: Daemon, fake: FakeTransport) -> None:
        self.daemon = daemon
        self.fake = fake
        self.sensor: SimNetFt | None = None
        self.q = Q_START.copy()
        self.k = 0
        self.t0 = time.monotonic()
        self.times: list[float] = []
        self.modes: list[Mode] = []
        self.wrench: list[FloatArray] = []

    def run(self, seconds: float) -> None:
        end = self.k + round(seconds / DT)
        while self.k < end:
            due = self.t0 + self.k * DT
            time.sleep(max(0.0, due - time.monotonic()))
            now = time.monotonic() - self.t0
            if self.sensor is not None:
                self.sensor.service(now)
            self.fake.queue(robot_bytes(self.k, self.q, self.k * DT, torques=False))
            assert self.daemon.poll_once() == 1  # one reply per message, whatever the sensor
            self.q = chain_from_sensor(self.fake.sent[-1][0])
            arm = self.daemon.arms[0]
            self.times.append(now)
            self.modes.append(arm.mode)
            self.wrench.append(np.array(arm.control.telemetry[LAYOUT.slice("wrench")]))
            self.k += 1


@pytest.fixture
def sensor_port() -> Iterator[int]:
    yield free_port()


def test_a_stale_sensor_holds_the_arm_and_the_movement_resumes(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger="egm_dmp")
    sensor = SimNetFt(lambda _t: RESTING, mute_from=0.8, mute_until=1.2)
    port = sensor.address[1]
    daemon, fake = _fake_daemon(_config(_netft(port)))
    clock = Clocked(daemon, fake)
    clock.sensor = sensor
    try:
        with daemon:
            clock.run(1.8)
            control = daemon.arms[0].control
            summary = daemon.summary()
    finally:
        sensor.close()
    t = np.array(clock.times)
    running = np.array([m is Mode.RUNNING for m in clock.modes])
    assert running[(t > 0.3) & (t < 0.8)].all()
    # Silent from 0.8 s: within stale_after (plus a cycle) the arm holds, until the sensor
    # is back at 1.2 s and its new stream has been started (the client retries every 0.1 s).
    assert not running[(t > 0.8 + 0.05 + 2 * DT) & (t < 1.2)].any()
    assert running[t > 1.5].all()
    assert control.dmp_restarts == 1  # the same movement went on
    warnings = _contact_records(caplog, logging.WARNING)
    assert len(warnings) == 1, warnings
    name = f"Net F/T sensor at 127.0.0.1:{port}"
    assert warnings[0].startswith(f"right: {name} is stale (no valid reading for 50 ms)")
    infos = _contact_records(caplog, logging.INFO)
    assert any("bias tared" in text for text in infos)
    assert any(f"{name}: valid readings again" in text for text in infos)
    # The resting reading (bias and tool) was tared away: no contact from it.
    assert np.abs(np.array(clock.wrench)).max() == 0.0
    contact = summary.contact["right"]
    assert contact["source"] == "netft" and contact["stale_episodes"] == 1
    assert contact["netft"]["start_requests"] >= 2  # the stream was restarted
    assert summary.replies["right"] == clock.k


def test_an_unreachable_sensor_holds_while_the_robot_is_answered_and_is_retried(
    caplog: pytest.LogCaptureFixture, sensor_port: int
) -> None:
    caplog.set_level(logging.INFO, logger="egm_dmp")
    daemon, fake = _fake_daemon(_config(_netft(sensor_port)))
    clock = Clocked(daemon, fake)
    with daemon:
        clock.run(0.6)
        assert set(clock.modes) == {Mode.HOLDING}
        warnings = _contact_records(caplog, logging.WARNING)
        assert len(warnings) == 1, warnings
        assert "is stale (no valid reading since the session started)" in warnings[0]
        assert f"127.0.0.1:{sensor_port}" in warnings[0]
        clock.sensor = SimNetFt(lambda _t: RESTING, port=sensor_port)
        try:
            clock.run(0.6)
        finally:
            clock.sensor.close()
        summary = daemon.summary()
    assert clock.modes[-1] is Mode.RUNNING
    assert summary.contact["right"]["netft"]["start_requests"] >= 5  # retried meanwhile
    assert summary.replies["right"] == clock.k


def test_netft_serves_one_arm() -> None:
    config = load_config(
        data={
            "control": {"address": "127.0.0.1:0"},
            "arms": {"right": {}, "left": {}},
            "wrench": {"source": "netft"},
        },
    )
    with pytest.raises(ConfigError) as info:
        Daemon(config, {}, models={"right": MODEL})
    assert info.value.field == "wrench.source"


# -- hostile datagrams on the sensor socket ---------------------------------------------


def _records(k: int, counts: tuple[int, ...]) -> bytes:
    return encode_record(k, k, 0, counts)  # type: ignore[arg-type]


def test_hostile_datagrams_on_the_sensor_socket_are_counted_and_never_used(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The sensor's own address sends valid records (a resting reading) between records
    of the wrong length, with a non-zero status and beyond the overload limit; another
    socket sends valid-looking records. The robot gets one reply per message, the arm moves,
    the estimate never sees a rejected record, and each reason is counted exactly and
    logged at most once per second."""
    caplog.set_level(logging.INFO, logger="egm_dmp")
    sensor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sensor.bind(("127.0.0.1", 0))
    foreign = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    foreign.bind(("127.0.0.1", 0))
    local_port = free_port()
    wrench = _netft(sensor.getsockname()[1])
    wrench["netft"]["local_port"] = local_port
    recorder = Recorder()
    daemon = Daemon(_config(wrench), {"right": PARAMS}, recorder=recorder, models={"right": MODEL})
    robot = RobotPeer()
    served = Served(daemon)
    sent: Counter[str] = Counter()
    target = ("127.0.0.1", local_port)
    resting = (1000, -2000, 3000, 10, 20, -30)  # counts: 1e-3 N ... (1e6 counts per unit)
    replies, seconds = 0, 2.2
    q = Q_START.copy()
    seq = 0
    try:
        egm = daemon.local_address("right")
        next_send = time.monotonic()
        for k in range(round(seconds / DT)):
            for _ in range(3):
                seq += 1
                sensor.sendto(_records(seq, resting), target)
            sensor.sendto(_records(seq + 1, resting)[:30], target)
            sent["length"] += 1
            seq += 1
            sensor.sendto(encode_record(seq, seq, 0x8000_0000, resting), target)
            sent["status"] += 1
            seq += 1
            sensor.sendto(_records(seq, (900_000_000, 0, 0, 0, 0, 0)), target)  # 900 N
            sent["overload"] += 1
            foreign.sendto(_records(seq + 1, (0, 0, 50_000_000, 0, 0, 0)), target)
            sent["foreign"] += 1
            robot.send(robot_bytes(k, q, k * DT, torques=False), egm)
            reply = robot.receive(1.0)
            if reply is not None:
                replies += 1
                q = chain_from_sensor(reply)
            next_send += DT
            time.sleep(max(0.0, next_send - time.monotonic()))
    finally:
        summary = served.stop()
        daemon.close()
        robot.close()
        sensor.close()
        foreign.close()
    n = round(seconds / DT)
    assert replies == n and summary.replies["right"] == n
    counters = summary.contact["right"]["netft"]
    for reason, count in sent.items():
        assert counters[reason] == count, (reason, counters)
    # A rejected record reached nothing: the wrench stayed the tared resting reading's zero,
    # and the arm moved (the valid records kept the sensor fresh).
    rows = np.array(recorder.rows)
    assert np.abs(rows[:, LAYOUT.slice("wrench")]).max() == 0.0
    assert (rows[:, LAYOUT.index("mode")] == int(Mode.RUNNING)).sum() > 0.5 * n
    lines = [
        r.getMessage()
        for r in caplog.records
        if getattr(r, "kind", "") == "rejection" and "Net F/T sensor" in r.getMessage()
    ]
    per_reason = Counter(
        reason for line in lines for reason in sent if f"rejected: {reason} [" in line
    )
    assert set(per_reason) == set(sent)
    for reason, count in per_reason.items():
        assert count <= math.ceil(seconds) + 1, (reason, count)


# -- EGM measuredForce, the robot in memory ----------------------------------------------


def _force_bytes(seqno: int, q: FloatArray, force: FloatArray | None) -> bytes:
    msg = robot_message(seqno, q, seqno * DT, torques=False)
    if force is not None:
        msg.measuredForce.fcActive = False
        msg.measuredForce.force.extend([float(v) for v in force])
    return msg.SerializeToString()


def test_egm_force_rejections_are_counted_logged_once_a_second_and_never_used(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Every other reading beyond max_force: counted, logged at most once a second, never
    used, and the arm keeps moving on the valid ones; then a stream without measuredForce
    is reported once, naming it, and the arm runs on without contact sensing."""
    caplog.set_level(logging.INFO, logger="egm_dmp")
    daemon, fake = _fake_daemon(_config({"source": "egm_force"}))
    overload = RESTING + np.array([0.0, 0.0, 500.0, 0.0, 0.0, 0.0])
    q = Q_START.copy()
    modes: list[Mode] = []
    wrench: list[FloatArray] = []
    with daemon:
        t0 = time.monotonic()
        for k in range(300):
            force: FloatArray | None = RESTING
            if 100 <= k < 200 and k % 2:
                force = overload
            elif k >= 200:
                force = None
            fake.queue(_force_bytes(k, q, force))
            assert daemon.poll_once() == 1
            q = chain_from_sensor(fake.sent[-1][0])
            arm = daemon.arms[0]
            modes.append(arm.mode)
            wrench.append(np.array(arm.control.telemetry[LAYOUT.slice("wrench")]))
        summary = daemon.summary()
        elapsed = time.monotonic() - t0
    assert all(m is Mode.RUNNING for m in modes[90:])
    assert np.abs(np.array(wrench)).max() == 0.0  # the overload never reached the estimate
    assert summary.contact["right"]["rejections"] == {"overload": 50}
    lines = [
        r.getMessage()
        for r in caplog.records
        if getattr(r, "kind", "") == "rejection" and "measuredForce" in r.getMessage()
    ]
    assert 1 <= len(lines) <= math.floor(elapsed) + 1, lines  # at most one a second
    assert "rejected: overload [1 so far]" in lines[0], lines
    warnings = _contact_records(caplog, logging.WARNING)
    assert len(warnings) == 1 and warnings[0].startswith("right: no measuredForce"), warnings
