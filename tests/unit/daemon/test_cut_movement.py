"""``[rws] cut_movement``, cycle by cycle: the daemon's real loop and command channel (the
bench of ``test_daemon_commands``), a new session started by the robot's seqno going back to
0 in the middle of a queued movement, and the policy applied at that session's first
message."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from test_daemon_commands import Bench

from egm_dmp.control.telemetry import Mode
from egm_dmp.daemon.arm import ArmRuntime
from egm_dmp.daemon.cut_movement import CutMovements
from egm_dmp.remote import control_pb2 as pb


@pytest.fixture
def rig(request: pytest.FixtureRequest) -> Iterator[tuple[Bench, CutMovements]]:
    bench = Bench()
    cut = CutMovements(request.param, bench.daemon.events)
    # What Daemon does with [rws] url set, without starting a supervisor process.
    bench.daemon._answerer._on_session_start = cut.on_session_start
    try:
        yield bench, cut
    finally:
        bench.close()


def _queued_and_cut(bench: Bench) -> None:
    """Holding, ``queue reach back``, halfway into reach, then a new session."""
    bench.cycle(10)
    assert bench.ask(queue=pb.Queue(names=["reach", "back"])).ok
    bench.until(lambda: bench.mode() is Mode.RUNNING)
    bench.cycle(100)
    assert bench.mode() is Mode.RUNNING
    bench.seqno = 0  # the controller's counter restarted: a new session
    bench.cycle(1)


def _arm(bench: Bench) -> ArmRuntime:
    return next(a for a in bench.daemon.arms if a.name == "right")


@pytest.mark.parametrize("rig", ["hold"], indirect=True)
def test_hold_keeps_the_arm_and_the_queue_still_until_a_start(
    rig: tuple[Bench, CutMovements],
) -> None:
    bench, cut = rig
    _queued_and_cut(bench)
    arm = _arm(bench)
    assert arm.control.params is None and arm.commands.held
    assert arm.commands.queue == ["back"]
    assert cut.snapshot() == {
        "policy": "hold", "dmp": "reach", "action": "held", "arms": ["right"], "session": 2,
    }  # fmt: skip
    bench.cycle(200)
    assert bench.mode() is Mode.HOLDING and arm.control.params is None  # nothing moved on
    assert arm.commands.queue == ["back"]
    assert bench.ask(wait=pb.Wait()).done  # nothing runs until the operator says so
    started = bench.ask(start=pb.Start(name="reach"))
    assert started.ok, started  # taken although a movement is queued; it follows
    assert not arm.commands.held
    bench.until(lambda: arm.commands.dmp == "back" and not arm.commands.queue)
    bench.until(lambda: bench.mode() is Mode.CONVERGED and arm.commands.dmp == "back")


@pytest.mark.parametrize("rig", ["restart"], indirect=True)
def test_restart_runs_the_cut_movement_again_from_the_measured_pose(
    rig: tuple[Bench, CutMovements],
) -> None:
    bench, cut = rig
    _queued_and_cut(bench)
    arm = _arm(bench)
    restarts = arm.control.dmp_restarts
    assert arm.control.params is not None and arm.control.run_params is None
    assert arm.commands.queue == ["back"] and not arm.commands.held
    assert cut.snapshot()["action"] == "restarted"
    bench.until(lambda: bench.mode() is Mode.RUNNING)
    bench.cycle(1)
    assert arm.control.dmp_restarts == restarts + 1
    assert arm.control.loop_state.x > 0.95  # the phase starts over
    bench.until(lambda: arm.commands.dmp == "back")  # the queue follows the restarted one


@pytest.mark.parametrize("rig", ["drop"], indirect=True)
def test_drop_forgets_the_movement_and_the_queue(rig: tuple[Bench, CutMovements]) -> None:
    bench, cut = rig
    _queued_and_cut(bench)
    arm = _arm(bench)
    assert arm.control.params is None and arm.commands.queue == []
    assert cut.snapshot()["action"] == "dropped"
    bench.cycle(100)
    assert bench.mode() is Mode.HOLDING and arm.control.params is None


@pytest.mark.parametrize("rig", ["restart"], indirect=True)
def test_a_converged_movement_is_not_cut_and_a_braked_one_is_dropped(
    rig: tuple[Bench, CutMovements],
) -> None:
    bench, cut = rig
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.until(lambda: bench.mode() is Mode.CONVERGED)
    bench.seqno = 0
    bench.cycle(1)
    assert cut.snapshot()["action"] == "none"  # at its goal: it regulates on
    assert _arm(bench).control.params is not None
    assert bench.ask(start=pb.Start(name="back")).ok
    bench.until(lambda: bench.mode() is Mode.RUNNING)
    bench.cycle(50)
    assert bench.ask(stop=pb.Stop()).ok
    assert _arm(bench).control.braking
    bench.seqno = 0  # the session ends while the stop brakes the movement
    bench.cycle(1)
    snap = cut.snapshot()
    assert (snap["dmp"], snap["action"]) == ("back", "dropped")  # never restarted
    bench.cycle(100)
    assert bench.mode() is Mode.HOLDING and _arm(bench).control.params is None


@pytest.mark.parametrize("rig", ["hold"], indirect=True)
def test_a_blended_queue_behind_a_held_one_keeps_its_radii_in_step(
    rig: tuple[Bench, CutMovements],
) -> None:
    bench, _cut = rig
    _queued_and_cut(bench)
    arm = _arm(bench)
    assert arm.commands.held and arm.commands.queue == ["back"]
    # Queued behind the held "back": "back" starts now, "reach" and "back" follow, each
    # handed over within 4 mm.
    assert bench.ask(queue=pb.Queue(names=["reach", "back"], blend=0.004)).ok
    cmd = arm.commands
    assert not cmd.held and cmd.dmp == "back"
    assert cmd.queue == ["reach", "back"] and cmd.blends == [0.004, 0.004]
