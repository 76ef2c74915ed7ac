"""The real-time clock: absolute schedule, late and skipped ticks, ~250 messages per second."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from egm_peer import EgmPeer, chain_joints

from egm_dmp.egm import egm_pb2
from sim_server import ArmConfig, SimConfig, SimRobot, TickClock


class _FakeTime:
    """A clock whose sleeps advance time exactly, plus injected work durations."""

    def __init__(self) -> None:
        self.t = 100.0

    def now(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


def test_schedule_is_absolute_and_stalls_are_skipped_not_burst() -> None:
    fake = _FakeTime()
    clock = TickClock(0.004, 0.001, now=fake.now, sleep=fake.sleep)
    clock.start()
    starts = []
    for _k in range(1, 101):
        steps = clock.wait()
        starts.append(fake.t)
        assert steps == 1
        fake.t += 0.0031  # work shorter than T: no drift accumulates
    assert starts[-1] == pytest.approx(100.0 + 100 * 0.004, abs=1e-9)
    assert clock.stats().late == 0
    fake.t += 0.0021  # this cycle overran by 1.2 ms: the next tick is late, not skipped
    assert clock.wait() == 1
    assert clock.stats().late == 1
    fake.t += 0.0175  # a stall: the loop wakes at 100.4227 s, slots 102-104 are lost
    steps = clock.wait()
    stats = clock.stats()
    assert steps == 4 and stats.skipped == 3, "jumps to the current slot, no burst"
    assert clock.wait() == 1
    assert fake.t == pytest.approx(100.0 + clock.slot * 0.004, abs=1e-9), "back on schedule"


def test_real_time_run_sends_about_250_messages_per_second() -> None:
    peer = EgmPeer()
    cfg = SimConfig(arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),))
    got: list[egm_pb2.EgmRobot] = []

    def serve() -> None:
        got.extend(peer.serve(lambda m: chain_joints(m), timeout=0.5))

    thread = threading.Thread(target=serve)
    thread.start()
    with SimRobot(cfg) as sim:
        stats = sim.run(1.0)
        sent = sim.channel("right").stats()
    thread.join(5.0)
    peer.close()
    assert stats.ticks + stats.skipped == 250
    assert 240 <= sent.sent <= 251
    assert len(got) == sent.sent
    assert stats.late <= stats.ticks
    stamps = np.array([m.header.tm for m in got], dtype=float)
    assert np.all(np.diff(stamps) % 4 == 0), "tm advances in whole periods"
    assert sent.valid >= 0.9 * sent.sent, "the sensor's replies came back"
