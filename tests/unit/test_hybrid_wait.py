"""The loop's hybrid wait: asleep until shortly before the robot's next datagram is due,
awake from then until a bounded time past it, asleep again for a late robot."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hostile_robot import robot_bytes
from test_daemon_loop import DT, FakeTransport

from egm_dmp.config import ArmChannelConfig, load_config
from egm_dmp.daemon.loop import Daemon
from egm_dmp.daemon.wake import WakeSchedule
from egm_dmp.egm.transport import Datagram
from egm_dmp.errors import ConfigError
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

MODEL = ArmModel("right")
Q = np.array(HOME_CONFIGURATION["right"])


def _daemon(**realtime: object) -> tuple[Daemon, FakeTransport]:
    made: list[FakeTransport] = []

    def factory(name: str, _arm: ArmChannelConfig) -> FakeTransport:
        made.append(FakeTransport(name))
        return made[-1]

    config = load_config(
        data={
            "control": {"address": "off"},
            "arms": {"right": {}},
            "realtime": {"gc_freeze": False, **realtime},
        }
    )
    daemon = Daemon(config, {}, models={"right": MODEL}, transport_factory=factory)
    return daemon, made[0]


def test_the_robot_period_is_learned_from_its_stream_and_gaps_are_left_out() -> None:
    daemon, fake = _daemon()
    with daemon:
        arm = daemon.arms[0]
        t0 = time.perf_counter_ns()
        for k in range(40):
            recv = t0 + k * 4_000_000 + (300_000 if k == 20 else 0)  # one late datagram
            fake.inbox.append(Datagram(robot_bytes(k, Q, DT * k), ("127.0.0.1", 50123), recv))
            daemon.poll_once()
        assert arm.period_ns == pytest.approx(4_000_000, rel=0.02)
        assert arm.last_recv_ns == t0 + 39 * 4_000_000


def test_sleep_then_awake_then_asleep_again_for_a_late_robot() -> None:
    daemon, _fake = _daemon(wake_early=0.0002, awake_limit=0.0005)
    with daemon:
        arm = daemon.arms[0]
        arm.period_ns = 4_000_000
        early, awake = 200_000, 500_000

        schedule = WakeSchedule(daemon.config.realtime, daemon.arms, 0.05)
        assert (early, awake) == (200_000, 500_000)

        def wait_after(ago_ns: int) -> float:
            """The wait when the last datagram came ``ago_ns`` ago."""
            now = time.perf_counter_ns()
            arm.last_recv_ns = now - ago_ns
            return schedule.hybrid_timeout(now)

        # Just served: sleep until 0.2 ms before the next datagram (3.8 ms from now).
        assert wait_after(0) == pytest.approx(0.0038)
        # Within 0.2 ms of the due time, or past it by less than 0.5 ms: awake (0 s).
        assert wait_after(3_900_000) == 0.0
        assert wait_after(4_300_000) == 0.0
        # Later than that: the robot is late; sleep until it comes (the longest wait).
        assert wait_after(5_000_000) == 0.05
        # Without a known period: sleep until a datagram.
        arm.period_ns = 0
        assert wait_after(0) == 0.05


@pytest.mark.parametrize("value", [-0.001, 0.02, float("nan"), "0.1"])
def test_bad_wait_settings_are_refused(value: object) -> None:
    for key in ("wake_early", "awake_limit"):
        with pytest.raises(ConfigError) as info:
            load_config(data={"realtime": {key: value}})
        assert key in str(info.value)
