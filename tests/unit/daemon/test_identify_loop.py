"""The identification loop over real UDP on 127.0.0.1, against robots in a thread.

* An ideal robot (it is at the reference it was sent, and reports the torque of the
  arm model plus a known friction) is identified exactly and ends where it started.
* A robot without ``torqueRef`` (RobotWare 6) is refused with a typed error, and the
  command exits 1 without writing a file; usage errors exit 2.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hostile_robot import chain_from_sensor, robot_message

from egm_dmp.cli import main
from egm_dmp.config import Config, load_config
from egm_dmp.daemon.identify import IdentifySettings, identify, record_excitation
from egm_dmp.egm import egm_pb2
from egm_dmp.egm.transport import UdpChannel
from egm_dmp.errors import IdentificationError
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel
from egm_dmp.tools.processes import free_udp_port

pytestmark = pytest.mark.timeout(60)

F_V = np.array([0.5, 0.5, 0.3, 0.3, 0.05, 0.05, 0.02])
F_C = np.array([0.4, 0.4, 0.3, 0.3, 0.05, 0.05, 0.02])
V_S = 0.01
PERIOD = 0.004


def _speed_ref(data: bytes) -> np.ndarray:
    msg = egm_pb2.EgmSensor()
    msg.ParseFromString(data)
    j = list(msg.speedRef.joints.joints)
    e = msg.speedRef.externalJoints.joints[0]
    return np.radians(np.array([j[0], j[1], e, j[2], j[3], j[4], j[5]]))


class Robot(threading.Thread):
    """Sends EgmRobot to ``port`` lock-step (the next one when the reply came).

    With ``ideal`` it moves to each reference at once and reports
    ``rnea(q, q̇, q̈) + F_v q̇ + F_c tanh(q̇ / v_s)``; without torques it sends none.
    """

    def __init__(self, port: int, *, torques: bool, max_messages: int = 20_000) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.torques = torques
        self.max_messages = max_messages
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.model = ArmModel("right")
        self.q = np.array(HOME_CONFIGURATION["right"])
        self.q_start = self.q.copy()
        self.replies: list[np.ndarray] = []
        self.stop = threading.Event()

    def run(self) -> None:
        qd = np.zeros(7)
        tau = self.model.gravity(self.q)
        seqno = 0
        while not self.stop.is_set() and seqno < self.max_messages:
            msg = robot_message(seqno, self.q, 100.0 + seqno * PERIOD, torques=False)
            if self.torques:
                wire = tau.tolist()
                msg.torqueRef.joints.extend(wire[:2] + wire[3:] + wire[2:3])
            self.sock.sendto(msg.SerializeToString(), ("127.0.0.1", self.port))
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue  # nobody there yet: send the same tick again
            seqno += 1
            q_ref = chain_from_sensor(data)
            self.replies.append(q_ref)
            qd_new = _speed_ref(data)
            qdd = (qd_new - qd) / PERIOD
            self.q, qd = q_ref, qd_new
            tau = self.model.rnea(self.q, qd, qdd) + F_V * qd + F_C * np.tanh(qd / V_S)
        self.sock.close()


@pytest.fixture
def port() -> int:
    return free_udp_port()


@pytest.fixture
def robot_factory() -> Iterator[list[Robot]]:
    robots: list[Robot] = []
    yield robots
    for robot in robots:
        robot.stop.set()
        robot.join(5.0)


def _config(port: int, alignment: str = "sample") -> Config:
    return load_config(
        data={
            "arms": {"right": {"port": port}},
            "daemon": {"torque_alignment": alignment},
            "wrench": {"friction_speed_scale": V_S},
        }
    )


def test_an_ideal_robot_is_identified_exactly_and_ends_where_it_started(
    port: int, robot_factory: list[Robot]
) -> None:
    channel = UdpChannel("right", "127.0.0.1", port, robot_host="127.0.0.1")
    robot = Robot(port, torques=True)
    robot_factory.append(robot)
    robot.start()
    result = identify(_config(port), "right", channel=channel)
    robot.stop.set()
    robot.join(5.0)
    assert result.fit.identified
    for j, joint in enumerate(result.fit.joints):
        assert joint.viscous == pytest.approx(F_V[j], abs=1e-6), j
        assert joint.coulomb == pytest.approx(F_C[j], abs=1e-6), j
        assert joint.offset == pytest.approx(0.0, abs=1e-6), j
    recording = result.recording
    # Back at the start (up to the wire's degree round trip).
    assert np.allclose(recording.q_final, robot.q_start, rtol=0.0, atol=1e-12)
    assert np.allclose(robot.q, robot.q_start, rtol=0.0, atol=1e-12)
    # Every message was answered and recorded (one sample per tick of the robot clock).
    assert len(robot.replies) == len(recording.t) == recording.datagrams
    assert recording.t[-1] >= recording.plan.duration
    assert recording.rejected == recording.not_current == recording.missing_torque == 0
    # The references the robot got stay inside the planned sweep.
    replies = np.array(robot.replies)
    assert (replies >= recording.plan.low - 1e-9).all()
    assert (replies <= recording.plan.high + 1e-9).all()


def test_a_robot_without_torque_ref_is_refused_and_not_moved(
    port: int, robot_factory: list[Robot]
) -> None:
    channel = UdpChannel("right", "127.0.0.1", port, robot_host="127.0.0.1")
    robot = Robot(port, torques=False)
    robot_factory.append(robot)
    robot.start()
    with pytest.raises(IdentificationError) as info:
        record_excitation(_config(port), "right", channel=channel)
    assert info.value.reason == "no_torque"
    assert "RobotWare 6" in str(info.value) and "Raw" in str(info.value)
    robot.stop.set()
    robot.join(5.0)
    # The one reply it got holds the measured joints.
    assert len(robot.replies) == 1
    assert np.allclose(robot.replies[0], robot.q_start, atol=1e-12)


def test_a_plan_longer_than_allowed_is_refused_before_moving(
    port: int, robot_factory: list[Robot]
) -> None:
    channel = UdpChannel("right", "127.0.0.1", port, robot_host="127.0.0.1")
    robot = Robot(port, torques=True)
    robot_factory.append(robot)
    robot.start()
    settings = IdentifySettings(max_duration=20.0)  # the default plan takes 35 s
    with pytest.raises(IdentificationError) as info:
        record_excitation(_config(port), "right", settings, channel=channel)
    assert info.value.reason == "too_long"
    robot.stop.set()
    robot.join(5.0)
    assert len(robot.replies) == 1
    assert np.allclose(robot.replies[0], robot.q_start, atol=1e-12)


def test_no_robot_is_a_typed_error(port: int) -> None:
    with pytest.raises(IdentificationError) as info:
        record_excitation(_config(port), "right", IdentifySettings(connect_timeout=0.2))
    assert info.value.reason == "no_robot"


def test_the_command_exits_1_without_torque_ref_and_writes_nothing(
    port: int, robot_factory: list[Robot], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    robot = Robot(port, torques=False)
    robot_factory.append(robot)
    robot.start()
    out = tmp_path / "friction.toml"
    code = main(["identify", "--port", str(port), "--arm", "right", "--quiet", "-o", str(out)])
    assert code == 1
    assert not out.exists()
    err = capsys.readouterr().err
    assert "identification failed" in err and "RobotWare 6" in err


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["-o", "/nonexistent-dir/f.toml"], "directory does not exist"),
        (["-o", "{tmp}/f.toml", "--speeds", "0.1,x"], "--speeds"),
        (["-o", "{tmp}/f.toml", "--amplitude", "-1"], "--amplitude"),
        (["-o", "{tmp}/f.toml", "--config", "{tmp}/two_arms.toml"], "--arm"),
    ],
)
def test_usage_errors_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], needle: str
) -> None:
    (tmp_path / "two_arms.toml").write_text(
        "[arms.right]\nport = 40001\n[arms.left]\nport = 40002\n"
    )
    args = [a.replace("{tmp}", str(tmp_path)) for a in extra]
    assert main(["identify", *args]) == 2
    assert needle in capsys.readouterr().err
