"""Blended queues through the daemon's command channel, cycle by cycle.

The bench is :class:`test_daemon_commands.Bench` (an ideal in-memory robot per arm, the real
command socket on 127.0.0.1, the real control cycle). ``queue ... --blend`` must hand over
before the movement converges, keep the joint reference within the acceleration limit, and
have a defined outcome for a bad radius, an unreachable goal, a start the next DMP cannot
take, a stop during the blend and a queue on the other arm.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from test_daemon_commands import FAST, Bench, _status
from test_daemon_loop import DT

from egm_dmp.control import blend as blending
from egm_dmp.control.telemetry import Mode
from egm_dmp.remote import control_pb2 as pb
from egm_dmp.remote import wire

ACCEL = 20.0  # limits.joint_accel_limit, the default


@pytest.fixture
def bench() -> Iterator[Bench]:
    b = Bench()
    try:
        yield b
    finally:
        b.close()


@pytest.fixture
def two() -> Iterator[Bench]:
    b = Bench(("right", "left"))
    try:
        yield b
    finally:
        b.close()


def _arm(bench: Bench, name: str = "right") -> object:
    return bench.arm(name)


def _run_queue(bench: Bench, blend: float | None) -> tuple[list[Mode], list[str], int]:
    """``queue back reach`` after a running ``reach``; modes and DMPs per cycle until done."""
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.cycle(5)
    queue = pb.Queue(names=["back", "reach"])
    if blend is not None:
        queue.blend = blend
    answer = bench.ask(queue=queue)
    assert answer.ok, answer
    arm = _arm(bench)
    modes, names = [], []
    for n in range(6000):
        bench.cycle()
        modes.append(arm.mode)  # type: ignore[attr-defined]
        names.append(arm.commands.dmp)  # type: ignore[attr-defined]
        if bench.daemon.commands is not None and bench.daemon.commands.idle(arm):  # type: ignore[arg-type]
            return modes, names, n
    raise AssertionError("the queue never finished")


def _speed_steps(bench: Bench) -> float:
    q = np.array(bench.sent["right"])
    qd = np.diff(q, axis=0) / DT
    return float(np.abs(np.diff(qd, axis=0)).max())


def test_a_blended_queue_hands_over_before_convergence(bench: Bench) -> None:
    modes, names, _ = _run_queue(bench, 0.005)
    switch = [i for i in range(1, len(names)) if names[i] != names[i - 1]]
    assert len(switch) == 2
    # Nothing converged before the last movement: no stop at either hand-over.
    assert Mode.CONVERGED not in modes[: switch[-1] + 1]
    arm = _arm(bench)
    assert arm.control.blends == 2  # type: ignore[attr-defined]
    assert arm.commands.started == 3  # type: ignore[attr-defined]
    # The joint reference's speed changes by at most the acceleration limit per cycle.
    assert _speed_steps(bench) <= ACCEL * DT * 1.001
    assert modes[-1] is Mode.CONVERGED


def test_without_blend_the_queue_stops_at_each_hand_over(bench: Bench) -> None:
    modes, names, _ = _run_queue(bench, None)
    switch = [i for i in range(1, len(names)) if names[i] != names[i - 1]]
    assert len(switch) == 2
    for s in switch:
        assert modes[s] is Mode.CONVERGED  # the cycle the next movement was begun after
    assert _arm(bench).control.blends == 0  # type: ignore[attr-defined]


def test_a_blended_queue_takes_less_time_than_stop_and_go() -> None:
    times = []
    for blend in (None, 0.005):
        b = Bench()
        try:
            times.append(_run_queue(b, blend)[2])
        finally:
            b.close()
    assert times[1] < 0.8 * times[0]


@pytest.mark.parametrize("radius", [-0.001, math.nan, math.inf, 0.5])
def test_a_bad_blend_radius_is_refused_as_bad_value(bench: Bench, radius: float) -> None:
    bench.cycle(10)
    answer = bench.ask(queue=pb.Queue(names=["reach", "back"], blend=radius))
    assert not answer.ok and answer.reason == wire.BAD_VALUE
    assert "blend radius" in answer.detail and "\n" not in answer.detail
    arm = _arm(bench)
    assert arm.control.params is None and arm.commands.queue == []  # type: ignore[attr-defined]


def test_a_blend_of_zero_takes_the_default_radius(bench: Bench) -> None:
    bench.cycle(10)
    answer = bench.ask(queue=pb.Queue(names=["reach", "back"], blend=0.0))
    assert answer.ok
    assert list(_status(answer).queue) == ["back"]
    assert _arm(bench).commands.blends == [blending.DEFAULT_RADIUS]  # type: ignore[attr-defined]


def test_a_blended_queue_with_an_unreachable_goal_is_refused(bench: Bench) -> None:
    bench.cycle(10)
    handler = bench.daemon.commands
    assert handler is not None
    handler.library["right"]["far"] = FAST["right"].with_goal([2.0, 0.0, 0.3])
    answer = bench.ask(queue=pb.Queue(names=["reach", "far"], blend=0.005))
    assert not answer.ok and answer.reason == wire.UNREACHABLE
    assert _arm(bench).control.params is None  # nothing started


def test_a_start_the_next_dmp_cannot_take_falls_back_to_stop_and_go(
    bench: Bench, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(blending, "MAX_OFFSET", (1e-9, 1e-9))  # no virtual goal is close enough
    modes, names, _ = _run_queue(bench, 0.005)
    switch = [i for i in range(1, len(names)) if names[i] != names[i - 1]]
    assert len(switch) == 2
    for s in switch:
        assert modes[s] is Mode.CONVERGED  # waited for convergence instead
    arm = _arm(bench)
    assert arm.control.blends == 0  # type: ignore[attr-defined]
    assert arm.commands.blend_fallbacks == {"start_infeasible": 2}  # type: ignore[attr-defined]
    summary = bench.daemon.commands.counters()  # type: ignore[union-attr]
    assert summary["blend_fallbacks"] == {"right": {"start_infeasible": 2}}


def test_a_stop_during_a_blend_brakes_within_the_limits(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(queue=pb.Queue(names=["reach", "back"], blend=0.01)).ok
    arm = _arm(bench)
    bench.until(lambda: arm.control.blending)  # type: ignore[attr-defined]
    bench.cycle(3)
    assert arm.control.blending  # type: ignore[attr-defined]
    first = len(bench.sent["right"])
    answer = bench.ask(stop=pb.Stop())
    assert answer.ok and _status(answer).mode == "braking"
    bench.until(lambda: arm.mode is Mode.HOLDING and not arm.control.braking)  # type: ignore[attr-defined]
    bench.cycle(5)
    q = np.array(bench.sent["right"][first - 2 :])
    qd = np.diff(q, axis=0) / DT
    assert float(np.abs(qd[0]).max()) > 0.01  # it was moving
    assert float(np.abs(np.diff(qd, axis=0)).max()) <= ACCEL * DT * 1.001
    assert float(np.abs(qd[-3:]).max()) < 1e-9  # at rest
    assert not arm.control.blending and arm.commands.queue == []  # type: ignore[attr-defined]
    assert bench.ask(wait=pb.Wait()).done


def test_a_blend_never_crosses_arms(two: Bench) -> None:
    two.cycle(10)
    assert two.ask(start=pb.Start(name="reach")).ok  # right arm
    two.cycle(5)
    answer = two.ask(queue=pb.Queue(names=["reach", "back"], blend=0.005), arm=pb.ARM_LEFT)
    assert answer.ok
    left, right = _arm(two, "left"), _arm(two, "right")
    # The left arm was idle: its first movement starts at once, whatever the right one does.
    assert left.control.params is not None and left.commands.queue == ["back"]  # type: ignore[attr-defined]
    two.until(lambda: left.commands.queue == [])  # type: ignore[attr-defined]
    assert left.control.blends == 1 and right.control.blends == 0  # type: ignore[attr-defined]
    assert right.commands.dmp == "reach" and right.commands.started == 1  # type: ignore[attr-defined]


def test_a_goal_moved_during_a_blend_is_reached(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(queue=pb.Queue(names=["reach", "back"], blend=0.01)).ok
    arm = _arm(bench)
    bench.until(lambda: arm.control.blending)  # type: ignore[attr-defined]
    control = arm.control  # type: ignore[attr-defined]
    target = np.array(control.goal[0]) + np.array([0.0, 0.02, 0.01])
    answer = bench.ask(goal=pb.Goal(position=target.tolist()))
    assert answer.ok, answer
    assert control.blending  # the virtual goal rides on the moved goal
    bench.until(lambda: bench.daemon.commands.idle(arm), limit=6000)  # type: ignore[union-attr, arg-type]
    assert not control.blending
    assert float(np.linalg.norm(control.loop_state.y_c - target)) < 1e-3
    assert _speed_steps(bench) <= ACCEL * DT * 1.001
