"""The loop's hybrid wait: asleep until shortly before the robot's next datagram is due,
awake from then until a bounded time past it, asleep again for a late robot."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from hostile_robot import robot_bytes
from test_daemon_loop import DT, FakeTransport

from egm_dmp.config import ArmChannelConfig, load_config
from egm_dmp.daemon.loop import Daemon
from egm_dmp.daemon.wake import COMMANDS, Waiter, WakeSchedule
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
        assert arm.period.period_ns == 4_000_000  # the median: the late one left out
        assert arm.last_recv_ns == arm.period.last_ns == t0 + 39 * 4_000_000


def test_a_stream_that_starts_with_a_pause_is_learned_from_its_third_datagram() -> None:
    daemon, fake = _daemon()
    with daemon:
        arm = daemon.arms[0]
        t0 = time.perf_counter_ns()
        # The first message, a 62 ms pause (the robot's EGM start), then 250 Hz.
        times = [t0, t0 + 62_000_000] + [t0 + 62_000_000 + k * 4_000_000 for k in range(1, 30)]
        periods = []
        for k, recv in enumerate(times):
            fake.inbox.append(Datagram(robot_bytes(k, Q, DT * k), ("127.0.0.1", 50123), recv))
            daemon.poll_once()
            periods.append(arm.period.period_ns)
        assert periods[1] == 62_000_000  # one interval: all there is to go by
        assert periods[2:] == [4_000_000] * (len(times) - 2)


def test_a_new_session_learns_the_period_afresh() -> None:
    daemon, fake = _daemon()
    with daemon:
        arm = daemon.arms[0]
        t0 = time.perf_counter_ns()
        for k in range(20):  # a session at 12 ms
            recv = t0 + k * 12_000_000
            fake.inbox.append(Datagram(robot_bytes(k, Q, DT * k), ("127.0.0.1", 50123), recv))
            daemon.poll_once()
        assert arm.period.period_ns == 12_000_000 and arm.sessions == 1
        # The robot restarts its EGM session (seqno from 0) after 30 ms: a new session,
        # whose first interval is measured from its own first message.
        t1 = t0 + 19 * 12_000_000 + 30_000_000
        for k in range(3):
            recv = t1 + k * 4_000_000
            fake.inbox.append(Datagram(robot_bytes(k, Q, DT * k), ("127.0.0.1", 50123), recv))
            daemon.poll_once()
            if k == 0:
                assert arm.sessions == 2 and arm.period.period_ns == 0
        assert arm.period.period_ns == 4_000_000


def test_a_sleep_of_the_hybrid_wait_has_sub_millisecond_resolution() -> None:
    """epoll would sleep a whole millisecond for 0.3 ms; select(2) sleeps 0.3 ms."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as idle:
        idle.bind(("127.0.0.1", 0))
        waiter = Waiter()
        waiter.add(idle.fileno(), COMMANDS)
        spans = []
        for _ in range(20):
            t = time.perf_counter()
            assert waiter.select(0.0003) == []
            spans.append(time.perf_counter() - t)
        waiter.close()
        assert min(spans) >= 0.0003
        assert min(spans) < 0.0009


def test_sleep_then_awake_then_asleep_again_for_a_late_robot() -> None:
    daemon, _fake = _daemon(wake_early=0.0002, awake_limit=0.0005)
    with daemon:
        arm = daemon.arms[0]
        arm.period.period_ns = 4_000_000
        early, awake = 200_000, 500_000

        schedule = WakeSchedule(daemon.config.realtime, daemon.arms, 0.05)
        assert (early, awake) == (200_000, 500_000)

        def wait_after(ago_ns: int) -> float:
            """The wait when the last datagram came ``ago_ns`` ago."""
            now = time.perf_counter_ns()
            arm.period.due_ns = now - ago_ns + arm.period.period_ns
            return schedule.hybrid_timeout(now)

        # Just served: sleep until 0.2 ms before the next datagram (3.8 ms from now).
        assert wait_after(0) == pytest.approx(0.0038)
        # Within 0.2 ms of the due time, or past it by less than 0.5 ms: awake (0 s).
        assert wait_after(3_900_000) == 0.0
        assert wait_after(4_300_000) == 0.0
        # Later than that: the robot is late; sleep until it comes (the longest wait).
        assert wait_after(5_000_000) == 0.05
        # Without a known period: sleep until a datagram.
        arm.period.due_ns = 0
        assert schedule.hybrid_timeout(time.perf_counter_ns()) == 0.05


@pytest.mark.parametrize("value", [-0.001, 0.02, float("nan"), "0.1"])
def test_bad_wait_settings_are_refused(value: object) -> None:
    for key in ("wake_early", "awake_limit"):
        with pytest.raises(ConfigError) as info:
            load_config(data={"realtime": {key: value}})
        assert key in str(info.value)


def test_the_default_wait_wakes_0_15_ms_early_and_waits_awake_0_3_ms_past_the_due_time() -> None:
    """The defaults: awake from 0.15 ms before the datagram is due to 0.3 ms after it; a
    robot later than that is waited for asleep (its awake wait costs CPU every cycle)."""
    daemon, _fake = _daemon()
    with daemon:
        arm = daemon.arms[0]
        arm.period.period_ns = 4_000_000
        schedule = WakeSchedule(daemon.config.realtime, daemon.arms, 0.05)

        def wait_after(ago_ns: int) -> float:
            now = time.perf_counter_ns()
            arm.period.due_ns = now - ago_ns + arm.period.period_ns
            return schedule.hybrid_timeout(now)

        assert wait_after(0) == pytest.approx(0.00385)
        assert wait_after(3_800_000) == pytest.approx(0.00005)
        assert wait_after(3_850_000) == 0.0
        assert wait_after(4_300_000) == 0.0
        assert wait_after(4_300_001) == 0.05
