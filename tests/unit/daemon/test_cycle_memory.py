"""What the loop keeps per cycle: nothing. Over hundreds of cycles of a running DMP (an
in-memory robot that follows each reference a cycle late), the memory the daemon's own
code holds does not grow, and the garbage collector, off during the loop, finds no
garbage of cycles left to it."""

from __future__ import annotations

import gc
import time
import tracemalloc
from pathlib import Path

import numpy as np
from hostile_robot import chain_from_sensor, robot_bytes
from test_daemon_loop import DT, MODEL, PARAMS, ROBOT, FakeTransport

import egm_dmp
from egm_dmp.config import ArmChannelConfig, load_config
from egm_dmp.control.telemetry import Mode
from egm_dmp.daemon.loop import Daemon
from egm_dmp.egm.transport import Datagram
from egm_dmp.robot.kinematics import HOME_CONFIGURATION

PACKAGE = str(Path(egm_dmp.__file__).parent)


def _running() -> tuple[Daemon, FakeTransport]:
    made: list[FakeTransport] = []

    def factory(name: str, _arm: ArmChannelConfig) -> FakeTransport:
        made.append(FakeTransport(name))
        return made[-1]

    config = load_config(
        data={"control": {"address": "off"}, "arms": {"right": {}}, "daemon": {"log": ""}}
    )
    daemon = Daemon(config, {"right": PARAMS}, models={"right": MODEL}, transport_factory=factory)
    return daemon, made[0]


class _Robot:
    """Sends the next datagram at the joints of the last reference, 4 ms apart."""

    def __init__(self, fake: FakeTransport) -> None:
        self.fake = fake
        self.k = 0
        self.q = np.array(HOME_CONFIGURATION["right"], dtype=np.float64)
        self.t0 = time.perf_counter_ns()

    def step(self, daemon: Daemon) -> None:
        recv = self.t0 + self.k * 4_000_000
        self.fake.inbox.append(Datagram(robot_bytes(self.k, self.q, DT * self.k), ROBOT, recv))
        assert daemon.poll_once() == 1
        self.q = chain_from_sensor(self.fake.sent[-1][0])
        self.fake.sent.clear()
        self.k += 1


def _held_by_the_package(before: tracemalloc.Snapshot, after: tracemalloc.Snapshot) -> int:
    """Bytes more that the package's own lines hold in ``after`` than in ``before``."""
    only = [tracemalloc.Filter(True, f"{PACKAGE}/*")]
    diff = after.filter_traces(only).compare_to(before.filter_traces(only), "lineno")
    return sum(d.size_diff for d in diff)


def test_the_cycles_of_a_running_dmp_hold_no_more_memory_as_they_go() -> None:
    daemon, fake = _running()
    robot = _Robot(fake)
    with daemon:
        for _ in range(300):  # the session starts, holds, then runs
            robot.step(daemon)
        assert daemon.arms[0].mode is Mode.RUNNING
        tracemalloc.start()
        try:
            for _ in range(50):
                robot.step(daemon)
            before = tracemalloc.take_snapshot()
            for _ in range(500):
                robot.step(daemon)
            after = tracemalloc.take_snapshot()
        finally:
            tracemalloc.stop()
        assert daemon.arms[0].mode is Mode.RUNNING
    # A few hundred bytes move (285 when written: the last message and reply held); a
    # list that kept one float per cycle would hold 28 kB more.
    assert _held_by_the_package(before, after) < 4_000


def test_the_cycles_leave_no_garbage_for_the_collector() -> None:
    """The loop runs with automatic collection off (``realtime.gc_freeze``): whatever
    reference cycles it made would pile up until the robot pauses."""
    daemon, fake = _running()
    robot = _Robot(fake)
    with daemon:
        for _ in range(300):
            robot.step(daemon)
        gc.collect()
        gc.disable()
        try:
            for _ in range(300):
                robot.step(daemon)
            found = gc.collect()
        finally:
            gc.enable()
    assert found == 0
