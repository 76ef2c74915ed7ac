"""The command channel's answers as a user reads them: the status fields against the
daemon's real state, refusals with their reason and detail, and what each command does
to the arm (and to the other arm with ``both``).

The bench is :class:`test_daemon_commands.Bench`: an ideal in-memory robot per arm, the
real command socket on 127.0.0.1, the real control cycle and Pinocchio model, driven
cycle by cycle through ``Daemon.poll_once``.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hostile_robot import robot_bytes
from test_daemon_commands import FAST, HOME, MODELS, Bench, _status
from test_daemon_loop import DT

from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.daemon.commanding import CommandHandler
from egm_dmp.dmp import quaternion as quat
from egm_dmp.remote import control_pb2 as pb
from egm_dmp.remote import wire
from egm_dmp.robot.reach import check_reachable

#: The counters of each arm in a status answer (``egm-dmp ctl status --json`` prints them).
COUNTER_KEYS = {
    "cycles",
    "replies",
    "missed",
    "stale",
    "watchdogs",
    "sessions",
    "rejected",
    "safety_events",
    "limiter_clamps",
    "movements",
}
#: A point in front of the robot, between the arms, that both arms reach.
MIDDLE = [0.45, 0.0, 0.25]


@pytest.fixture
def bench() -> Iterator[Bench]:
    b = Bench()
    yield b
    b.close()


def _arm(bench: Bench, name: str = "right") -> Any:
    return bench.arm(name)


def _tau_a(arm: Any) -> float:
    return float(arm.control.telemetry[LAYOUT.index("tau_a")])


def _same_rotation(a: Any, b: Any) -> bool:
    """The same rotation (``q`` and ``-q`` are one), to rounding."""
    u, v = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return u.shape == (4,) and bool(np.allclose(u, v if u @ v >= 0 else -v, rtol=0, atol=1e-9))


def _converge(bench: Bench, name: str = "right") -> None:
    bench.until(lambda: bench.mode(name) is Mode.CONVERGED)


def _control_summary(bench: Bench) -> dict[str, Any]:
    return dict(bench.daemon.summary().control)


# -- status: the fields of a running, a converged and a resting arm ---------------------


def test_status_of_a_running_movement_is_the_daemons_own_state(bench: Bench) -> None:
    bench.cycle(10)
    started = bench.ask(start=pb.Start(name="reach", duration=0.8))
    assert started.ok, started
    # Taken, not yet run: at its start (x = 1) with the duration asked for, not slowed.
    taken = _status(started)
    assert taken.dmp == "reach" and taken.mode == "holding"
    assert (taken.phase, taken.tau, taken.tau_a, taken.tau_ratio) == (1.0, 0.8, 0.8, 1.0)
    assert list(taken.goal_position) == pytest.approx(FAST["right"].goal_position.tolist())
    bench.cycle(40)
    reported = bench.q["right"].copy()  # the joints the robot reports in the next cycle
    bench.cycle()
    arm = _arm(bench)
    status = _status(bench.ask(status=pb.Status()))
    state, run = arm.control.loop_state, arm.control.run_params
    assert status.mode == "running" and status.dmp == "reach" and not status.converged
    assert 0.0 < status.phase < 1.0
    assert status.phase == state.x
    assert status.tau == run.tau == 0.8  # the duration asked for
    assert status.tau_a == _tau_a(arm) >= 0.8
    assert status.tau_ratio == pytest.approx(status.tau_a / 0.8, rel=1e-12)
    y, q = MODELS["right"].fk(reported)
    assert list(status.position) == pytest.approx(y.tolist(), abs=1e-9)
    assert len(status.orientation) == 4 and _same_rotation(status.orientation, q)
    goal_p, goal_q = arm.control.goal
    assert list(status.goal_position) == pytest.approx(goal_p.tolist())
    assert list(status.goal_orientation) == pytest.approx(goal_q.tolist())
    assert _same_rotation(status.goal_orientation, FAST["right"].goal_orientation)
    assert list(status.wrench) == [0.0] * 6  # no contact input configured
    assert list(status.queue) == []
    assert status.session == arm.session.index == 1
    counters = dict(status.counters)
    assert set(counters) == COUNTER_KEYS
    # 51 messages of one session, each answered; nothing lost, rejected or unsafe.
    assert counters == {
        "cycles": 51,
        "replies": 51,
        "missed": 0,
        "stale": 0,
        "watchdogs": 0,
        "sessions": 1,
        "rejected": 0,
        "safety_events": 0,
        "limiter_clamps": 0,
        "movements": 1,
    }
    assert bench.seqno == arm.cycles == arm.replies == 51


def test_counters_count_rejected_robot_datagrams(bench: Bench) -> None:
    bench.cycle(5)
    bench.fakes["right"].queue(b"\x00not an egm message")
    bench.cycle(2)
    counters = dict(_status(bench.ask(status=pb.Status())).counters)
    assert counters["rejected"] == 1
    assert counters["cycles"] == 7 and counters["movements"] == 0


def test_a_resting_arm_reports_no_movement_fields(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach", duration=0.8)).ok
    _converge(bench)
    arm = _arm(bench)
    assert bench.ask(stop=pb.Stop()).ok
    bench.until(lambda: bench.mode() is Mode.HOLDING, limit=500)
    assert _tau_a(arm) > 0.0  # the last run's τ_a is still in the telemetry
    status = _status(bench.ask(status=pb.Status()))
    assert status.mode == "holding" and status.dmp == "" and not status.converged
    assert (status.phase, status.tau, status.tau_a, status.tau_ratio) == (0.0, 0.0, 0.0, 0.0)
    assert list(status.goal_position) == [] and list(status.goal_orientation) == []
    # The measured pose is still reported: where the arm rests.
    y, q = MODELS["right"].fk(bench.q["right"])
    assert list(status.position) == pytest.approx(y.tolist(), abs=1e-9)
    assert _same_rotation(status.orientation, q)
    assert dict(status.counters)["movements"] == 1


def test_status_before_any_movement(bench: Bench) -> None:
    bench.cycle(3)
    status = _status(bench.ask(status=pb.Status()))
    assert status.mode == "holding" and status.dmp == ""
    assert (status.phase, status.tau, status.tau_a, status.tau_ratio) == (0.0, 0.0, 0.0, 0.0)
    assert list(status.goal_position) == [] and list(status.goal_orientation) == []
    y, _ = MODELS["right"].fk(HOME["right"])
    assert list(status.position) == pytest.approx(y.tolist(), abs=1e-9)


def test_status_and_list_for_both_answer_for_every_arm_the_daemon_serves(bench: Bench) -> None:
    bench.cycle(3)
    status = bench.ask(status=pb.Status(), arm=pb.ARM_BOTH)
    assert status.ok, status
    assert [s.arm for s in status.arms] == ["right"]
    listing = bench.ask(list=pb.List(), arm=pb.ARM_BOTH)
    assert listing.ok and sorted(i.name for i in listing.library) == ["back", "reach"]
    # A command that moves an arm does need every arm it names.
    refused = bench.ask(stop=pb.Stop(), arm=pb.ARM_BOTH)
    assert not refused.ok and refused.reason == wire.WRONG_ARM


def test_list_gives_each_dmps_orientations(bench: Bench) -> None:
    listing = bench.ask(list=pb.List())
    info = next(i for i in listing.library if i.name == "reach")
    params = FAST["right"]
    assert info.arm == "right"
    assert list(info.start_orientation) == pytest.approx(params.start_orientation.tolist())
    assert list(info.goal_orientation) == pytest.approx(params.goal_orientation.tolist())


# -- convergence, stop and the commands around them --------------------------------------


def test_around_a_stop_after_convergence(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach", duration=0.8)).ok
    _converge(bench)
    for _ in range(20):  # a converged arm stays converged: nothing new was commanded
        bench.cycle()
        assert bench.mode() is Mode.CONVERGED
    assert bench.ask(wait=pb.Wait()).done
    assert _status(bench.ask(status=pb.Status())).converged
    stopped = bench.ask(stop=pb.Stop())
    assert stopped.ok and _status(stopped).mode == "braking"
    assert not _status(stopped).converged  # a braking arm is not at its goal any more
    # Until the brake has finished the arm is neither idle nor free for a start or a goal.
    assert not bench.ask(wait=pb.Wait()).done
    busy = bench.ask(start=pb.Start(name="back"))
    assert not busy.ok and busy.reason == wire.BUSY and "right" in busy.detail
    goal = bench.ask(goal=pb.Goal(position=MIDDLE))
    assert not goal.ok and goal.reason == wire.BUSY and "right" in goal.detail
    assert _arm(bench).control.params.goal_position.tolist() == pytest.approx(
        FAST["right"].goal_position.tolist()
    )
    bench.until(lambda: bench.mode() is Mode.HOLDING, limit=500)
    assert bench.ask(wait=pb.Wait()).done
    # A goal for a resting arm runs its last DMP (the library's, its own τ) to that goal.
    again = bench.ask(goal=pb.Goal(position=MIDDLE))
    assert again.ok, again
    status = _status(again)
    assert status.dmp == "reach" and list(status.goal_position) == pytest.approx(MIDDLE)
    assert dict(status.counters)["movements"] == 2
    bench.cycle(20)
    assert bench.mode() is Mode.RUNNING
    arm = _arm(bench)
    assert arm.control.run_params.tau == FAST["right"].tau
    assert arm.control.run_params.goal_position.tolist() == pytest.approx(MIDDLE)


def test_a_goal_after_convergence_keeps_the_movements_duration_and_takes_the_orientation(
    bench: Bench,
) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach", duration=0.8)).ok
    _converge(bench)
    params = FAST["right"]
    new_p = params.goal_position + np.array([-0.02, 0.0, 0.03])
    new_q = quat.multiply(
        quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.2), params.goal_orientation
    )
    answer = bench.ask(goal=pb.Goal(position=new_p.tolist(), orientation=new_q.tolist()))
    assert answer.ok, answer
    status = _status(answer)
    assert status.dmp == "reach"
    assert list(status.goal_position) == pytest.approx(new_p.tolist())
    assert _same_rotation(status.goal_orientation, new_q)
    assert dict(status.counters)["movements"] == 2
    bench.cycle()
    assert bench.mode() is Mode.RUNNING
    status = _status(bench.ask(status=pb.Status()))
    assert status.tau == 0.8  # the converged movement's duration, not the DMP's own 2 s
    assert _same_rotation(status.goal_orientation, new_q)


def test_a_start_after_convergence_runs_the_next_movement(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach", duration=0.8)).ok
    _converge(bench)
    answer = bench.ask(start=pb.Start(name="back"))
    assert answer.ok, answer
    status = _status(answer)
    assert status.dmp == "back" and dict(status.counters)["movements"] == 2
    assert list(status.goal_position) == pytest.approx(
        _arm(bench).control.params.goal_position.tolist()
    )
    bench.cycle()
    assert bench.mode() is Mode.RUNNING


# -- starts ------------------------------------------------------------------------------


def test_a_start_with_only_an_orientation_goes_to_that_orientation(bench: Bench) -> None:
    bench.cycle(10)
    params = FAST["right"]
    new_q = quat.multiply(
        quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.15), params.goal_orientation
    )
    answer = bench.ask(start=pb.Start(name="reach", goal_orientation=new_q.tolist()))
    assert answer.ok, answer
    status = _status(answer)
    assert list(status.goal_position) == pytest.approx(params.goal_position.tolist())
    assert _same_rotation(status.goal_orientation, new_q)
    bench.cycle()
    assert _same_rotation(_arm(bench).control.run_params.goal_orientation, new_q)


def test_a_second_start_before_the_first_ran_is_busy(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    busy = bench.ask(start=pb.Start(name="back"))  # no cycle in between
    assert not busy.ok and busy.reason == wire.BUSY and "right" in busy.detail
    bench.cycle()
    assert _arm(bench).commands.dmp == "reach" and _arm(bench).commands.started == 1


def test_without_the_robot_a_start_is_refused_saying_so(bench: Bench) -> None:
    answer = bench.ask(start=pb.Start(name="reach"))
    assert not answer.ok and answer.reason == wire.NO_ROBOT
    assert "right" in answer.detail and "waiting" in answer.detail
    # Nor is a waiting arm done.
    assert not bench.ask(wait=pb.Wait()).done


@pytest.mark.parametrize(
    ("command", "field"),
    [
        ({"start": pb.Start(name="reach", goal_position=[0.4, 0.3])}, "goal_position"),
        ({"start": pb.Start(name="reach", goal_orientation=[1.0, 0.0])}, "goal_orientation"),
        ({"goal": pb.Goal(position=[0.4, float("inf"), 0.3])}, "position"),
        ({"goal": pb.Goal(orientation=[1.0, 0.0, 0.0])}, "orientation"),
    ],
)
def test_a_bad_value_is_refused_naming_its_field(
    bench: Bench, command: dict[str, Any], field: str
) -> None:
    bench.cycle(3)
    answer = bench.ask(**command)
    assert not answer.ok and answer.reason == wire.BAD_VALUE
    assert answer.detail.split()[0] == field, answer.detail


def test_an_unreachable_goal_is_refused_with_the_goal_and_the_ik_error(bench: Bench) -> None:
    bench.cycle(3)
    goal = [2.51234567, 0.0, 0.3]
    answer = bench.ask(start=pb.Start(name="reach", goal_position=goal))
    assert not answer.ok and answer.reason == wire.UNREACHABLE
    orientation = FAST["right"].goal_orientation
    result = check_reachable(
        MODELS["right"],
        np.array(goal),
        orientation,
        HOME["right"],
        bench.daemon.config.limits,
    )
    assert not result.ok
    detail = answer.detail
    assert detail.startswith("right: ")
    assert str(np.round(np.array(goal), 4).tolist()) in detail
    assert str(np.round(orientation, 4).tolist()) in detail
    assert f"{result.error_position * 1e3:.1f} mm" in detail
    assert f"{result.error_orientation:.3f} rad" in detail


def test_an_unknown_dmp_is_refused_naming_the_library(bench: Bench) -> None:
    answer = bench.ask(start=pb.Start(name="wave"))
    assert not answer.ok and answer.reason == wire.UNKNOWN_DMP
    assert "'wave'" in answer.detail and "library: back, reach" in answer.detail


def test_a_handler_with_no_library_for_an_arm_lists_nothing_and_refuses_starts(
    bench: Bench,
) -> None:
    bench.cycle(3)
    handler = CommandHandler({}, bench.daemon.arms, lambda arm: 0)
    assert list(handler.handle(pb.Request(id=1, list=pb.List())).library) == []
    answer = handler.handle(pb.Request(id=2, start=pb.Start(name="reach")))
    assert not answer.ok and answer.reason == wire.UNKNOWN_DMP
    assert "library: none" in answer.detail


# -- goals -------------------------------------------------------------------------------


def test_a_goal_while_running_moves_only_what_it_names(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.cycle(100)
    arm = _arm(bench)
    x_before = arm.control.loop_state.x
    params = FAST["right"]
    new_p = params.goal_position + np.array([0.0, 0.03, 0.0])
    moved = bench.ask(goal=pb.Goal(position=new_p.tolist()))
    assert moved.ok, moved
    status = _status(moved)
    assert list(status.goal_position) == pytest.approx(new_p.tolist())
    assert _same_rotation(status.goal_orientation, params.goal_orientation)
    new_q = quat.multiply(
        quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.1), params.goal_orientation
    )
    turned = bench.ask(goal=pb.Goal(orientation=new_q.tolist()))
    assert turned.ok, turned
    status = _status(turned)
    assert list(status.goal_position) == pytest.approx(new_p.tolist())  # kept
    assert _same_rotation(status.goal_orientation, new_q)
    # The running movement continues toward the moved goal: not started again.
    assert dict(status.counters)["movements"] == 1
    bench.cycle()
    assert arm.control.dmp_restarts == 1
    assert arm.control.loop_state.x < x_before


def test_a_goal_with_neither_position_nor_orientation_is_refused(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.cycle(20)
    answer = bench.ask(goal=pb.Goal())
    assert not answer.ok and answer.reason == wire.BAD_VALUE and answer.detail


def test_a_goal_before_any_movement_is_refused(bench: Bench) -> None:
    bench.cycle(10)
    answer = bench.ask(goal=pb.Goal(position=MIDDLE))
    assert not answer.ok and answer.reason == wire.UNKNOWN_DMP
    assert "right" in answer.detail
    assert _arm(bench).control.params is None


def test_a_goal_for_both_moves_both_running_arms() -> None:
    bench = Bench(("right", "left"))
    try:
        bench.cycle(10)
        assert bench.ask(start=pb.Start(name="reach"), arm=pb.ARM_BOTH).ok
        bench.cycle(50)
        answer = bench.ask(goal=pb.Goal(position=MIDDLE), arm=pb.ARM_BOTH)
        assert answer.ok, answer
        for name in ("right", "left"):
            assert list(_status(answer, name).goal_position) == pytest.approx(MIDDLE)
            goal_p, goal_q = _arm(bench, name).control.goal
            assert goal_p.tolist() == pytest.approx(MIDDLE)
            assert _same_rotation(goal_q, FAST[name].goal_orientation)
    finally:
        bench.close()


def test_a_goal_for_both_while_one_arm_brakes_moves_neither() -> None:
    bench = Bench(("right", "left"))
    try:
        bench.cycle(10)
        assert bench.ask(start=pb.Start(name="reach"), arm=pb.ARM_BOTH).ok
        bench.cycle(50)
        assert bench.ask(stop=pb.Stop(), arm=pb.ARM_LEFT).ok
        answer = bench.ask(goal=pb.Goal(position=MIDDLE), arm=pb.ARM_BOTH)
        assert not answer.ok and answer.reason == wire.BUSY and "left" in answer.detail
        goal_p, _ = _arm(bench, "right").control.goal
        assert goal_p.tolist() == pytest.approx(FAST["right"].goal_position.tolist())
        assert bench.mode("right") is Mode.RUNNING
    finally:
        bench.close()


# -- stop and queue ----------------------------------------------------------------------


def test_stop_during_the_initial_hold_cancels_a_taken_start() -> None:
    bench = Bench(hold_before_start=0.2)
    try:
        bench.cycle(2)
        assert bench.ask(start=pb.Start(name="reach")).ok
        bench.cycle(2)  # taken by the loop, still holding
        assert bench.mode() is Mode.HOLDING and _arm(bench).control.params is not None
        assert bench.ask(stop=pb.Stop()).ok
        bench.cycle(100)
        assert bench.mode() is Mode.HOLDING and _arm(bench).control.params is None
        assert np.array_equal(bench.q["right"], HOME["right"])
    finally:
        bench.close()


def test_stop_before_the_first_cycle_leaves_the_arm_idle_at_once(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    assert bench.ask(stop=pb.Stop()).ok
    assert bench.ask(wait=pb.Wait()).done  # no cycle in between
    bench.cycle(20)
    assert np.array_equal(bench.q["right"], HOME["right"])


def test_a_queue_for_a_running_arm_waits_behind_the_movement(bench: Bench) -> None:
    bench.cycle(10)
    assert bench.ask(start=pb.Start(name="reach")).ok
    bench.cycle(20)
    answer = bench.ask(queue=pb.Queue(names=["back"]))
    assert answer.ok, answer
    status = _status(answer)
    assert status.dmp == "reach" and list(status.queue) == ["back"]
    assert dict(status.counters)["movements"] == 1
    assert _arm(bench).control.dmp_restarts == 1
    assert not bench.ask(wait=pb.Wait()).done


def test_an_empty_queue_is_refused(bench: Bench) -> None:
    bench.cycle(10)
    answer = bench.ask(queue=pb.Queue(names=[]))
    assert not answer.ok and answer.reason == wire.BAD_VALUE and answer.detail
    assert _arm(bench).control.params is None


# -- requests and their bookkeeping ------------------------------------------------------


def test_a_request_naming_no_command_is_refused_as_empty(bench: Bench) -> None:
    answer = bench.ask()
    assert not answer.ok and answer.reason == wire.EMPTY and answer.detail


def test_an_unknown_arm_code_is_refused(bench: Bench) -> None:
    answer = bench.ask(status=pb.Status(), arm=7)
    assert not answer.ok and answer.reason == wire.WRONG_ARM and "7" in answer.detail


def test_a_command_for_an_arm_the_daemon_does_not_serve_names_both(bench: Bench) -> None:
    answer = bench.ask(stop=pb.Stop(), arm=pb.ARM_LEFT)
    assert not answer.ok and answer.reason == wire.WRONG_ARM
    assert "serves right" in answer.detail and "left" in answer.detail


def test_the_handlers_answer_carries_the_request_id(bench: Bench) -> None:
    handler = bench.daemon.commands
    assert handler is not None
    ok = handler.handle(pb.Request(id=41, status=pb.Status()))
    assert ok.ok and ok.id == 41
    refused = handler.handle(pb.Request(id=42))
    assert not refused.ok and refused.id == 42 and refused.reason == wire.EMPTY


def test_answered_and_refused_commands_are_counted_by_kind_and_reason(bench: Bench) -> None:
    bench.ask(status=pb.Status())
    bench.ask(status=pb.Status())
    bench.ask(start=pb.Start(name="reach"))  # waiting: no_robot
    bench.ask(start=pb.Start(name="nope"))  # unknown_dmp
    bench.ask(queue=pb.Queue(names=["nope"]))  # unknown_dmp
    bench.ask()  # no command, twice
    bench.ask()
    control = _control_summary(bench)
    assert control["handled"] == {"status": 2, "start": 2, "queue": 1, "none": 2}
    assert control["refused"] == {wire.NO_ROBOT: 1, wire.UNKNOWN_DMP: 2, wire.EMPTY: 2}


def test_status_counters_count_what_happened_on_the_robot_channel(bench: Bench) -> None:
    """Each counter its own event: garbage, two lost datagrams, one stale duplicate."""
    fake = bench.fakes["right"]
    bench.cycle(10)  # seqno 0..9
    fake.queue(b"\x0a\xff not an EgmRobot")
    bench.daemon.poll_once()
    bench.seqno += 2  # 10 and 11 never arrive
    bench.cycle()  # seqno 12
    fake.queue(robot_bytes(5, bench.q["right"], DT * 5))  # an old one, answered, no cycle
    bench.daemon.poll_once()
    counters = dict(_status(bench.ask(status=pb.Status())).counters)
    assert counters == {
        "cycles": 11,
        "replies": 12,
        "missed": 2,
        "stale": 1,
        "watchdogs": 0,
        "sessions": 1,
        "rejected": 1,
        "safety_events": 0,
        "limiter_clamps": 0,
        "movements": 0,
    }
