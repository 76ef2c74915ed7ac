"""Moving the goal of a running DMP: DmpParameters.with_moved_goal and coupling.retarget."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from demos import synthetic_demo

from egm_dmp.control.goal import GoalFilter
from egm_dmp.dmp import coupling
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.orientation_forms import left_jacobian
from egm_dmp.offline.simulator import RobotState, advance_robot, robot_at

DT = 0.004
GAINS = coupling.CouplingGains()
FORMS = ("log_linear", "paper")


def learn(
    turns: float = 0.5, form: dmp.OrientationForm = "log_linear", scaling: dmp.Scaling = "scalar"
) -> dmp.DmpParameters:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return dmp.learn(*synthetic_demo(turns * math.pi), orientation_form=form, scaling=scaling)


def _run(
    params: dmp.DmpParameters,
    n: int,
    state: coupling.LoopState | None = None,
    robot: RobotState | None = None,
) -> tuple[coupling.LoopState, RobotState]:
    """n ticks of the coupled loop with the paper's ideal robot (a double integrator)."""
    state = coupling.initial_state(params) if state is None else state
    if robot is None:
        robot = robot_at(params.start_position, params.start_orientation)
    for _ in range(n):
        out = coupling.step(params, GAINS, state, robot.measured(), DT)
        robot = advance_robot(robot, out.ydd_r, out.wd_r, state.t, DT, 4)
        state = out.state
    return state, robot


def _moved_goal(params: dmp.DmpParameters) -> tuple[np.ndarray, np.ndarray]:
    """The goal moved by 5 cm and rotated by 0.3 rad."""
    position = params.goal_position + np.array([0.03, -0.04, 0.0])
    turn = quat.from_axis_angle([0.2, 0.9, -0.4], 0.3)
    return position, quat.multiply(turn, params.goal_orientation)


def _assert_same_state(a: coupling.LoopState, b: coupling.LoopState, atol: float) -> None:
    assert a.t == b.t and a.x == b.x
    for name in ("y_c", "z", "q_c", "omega_z", "e_p", "e_o", "eps_c", "eta"):
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=0.0, atol=atol), name


# -- the forcing-term scale ------------------------------------------------------------------


@pytest.mark.parametrize("scaling", ["scalar", "per_axis"])
def test_with_moved_goal_keeps_the_scale_and_with_goal_does_not(scaling: dmp.Scaling) -> None:
    params = learn(scaling=scaling)
    position, orientation = _moved_goal(params)
    moved = params.with_moved_goal(position, orientation)
    assert np.array_equal(moved.goal_position, position)
    assert quat.so3_angle(moved.goal_orientation, orientation) < 1e-7
    assert np.array_equal(moved.position_scale, params.position_scale)
    assert np.array_equal(moved.orientation_scale, params.orientation_scale)
    assert moved.step_constants.position_scale == params.step_constants.position_scale
    # Cheap enough for every cycle: the phase table is shared, not rebuilt.
    assert moved.phase_table is params.phase_table
    regoaled = params.with_goal(position, orientation)
    assert not np.allclose(regoaled.position_scale, params.position_scale, rtol=1e-3)
    assert not np.allclose(regoaled.orientation_scale, params.orientation_scale, rtol=1e-3)
    # The frozen scale survives re-timing and further moves; a new start recomputes it.
    assert np.array_equal(moved.with_tau(2.0 * moved.tau).position_scale, params.position_scale)
    again = moved.with_moved_goal(params.goal_position + 0.1, None)
    assert np.array_equal(again.orientation_scale, params.orientation_scale)
    restarted = moved.with_start(params.start_position, params.start_orientation)
    assert np.array_equal(restarted.position_scale, regoaled.position_scale)


def test_per_axis_forcing_keeps_its_sign_when_a_goal_component_crosses_zero() -> None:
    params = learn(scaling="per_axis")
    axis = int(np.argmax(np.abs(params.goal_position - params.start_position)))
    across = params.goal_position.copy()
    across[axis] = 2.0 * params.start_position[axis] - params.goal_position[axis]
    f_before, _ = params.forcing(0.5)
    f_moved, _ = params.with_moved_goal(across, None).forcing(0.5)
    f_regoaled, _ = params.with_goal(across, None).forcing(0.5)
    assert f_moved[axis] == f_before[axis]
    assert f_regoaled[axis] == pytest.approx(-f_before[axis])


def test_with_moved_goal_aligns_the_sign_of_the_goal() -> None:
    params = learn()
    moved = params.with_moved_goal(None, -params.goal_orientation)
    assert np.allclose(moved.goal_orientation, params.goal_orientation, atol=1e-15)
    assert np.array_equal(moved.goal_position, params.goal_position)


# -- the state -------------------------------------------------------------------------------


@pytest.mark.parametrize("form", FORMS)
def test_retarget_to_the_same_goal_is_the_identity(form: dmp.OrientationForm) -> None:
    params = learn(form=form)
    state, robot = _run(params, 300)
    assert state.x < 0.9 and np.linalg.norm(state.omega_z) > 0.01  # mid-movement
    same, restated = coupling.retarget(params, state, params.goal_position, None)
    _assert_same_state(restated, state, atol=1e-14)
    a = coupling.step(params, GAINS, state, robot.measured(), DT)
    b = coupling.step(same, GAINS, restated, robot.measured(), DT)
    _assert_same_state(b.state, a.state, atol=1e-13)
    assert np.allclose(b.ydd_r, a.ydd_r, atol=1e-11) and np.allclose(b.wd_r, a.wd_r, atol=1e-11)


@pytest.mark.parametrize(
    ("form", "turns"), [("log_linear", 0.5), ("paper", 0.5), ("log_linear", 1.5)]
)
def test_the_coupled_pose_and_twist_are_continuous_across_a_retarget(
    form: dmp.OrientationForm, turns: float
) -> None:
    params = learn(turns, form)
    state, robot = _run(params, 400)
    robot = RobotState(y=robot.y + 0.002, v=robot.v, q=robot.q, w=robot.w)  # e ≠ 0 too
    position, orientation = _moved_goal(params)
    moved, restated = coupling.retarget(params, state, position, orientation)
    assert np.array_equal(moved.goal_position, position)
    for name in ("y_c", "z", "e_p", "e_o"):
        assert np.array_equal(getattr(restated, name), getattr(state, name)), name
    assert restated.x == state.x and restated.t == state.t
    # Derived from ε_c, η in the log-linear form: equal to rounding.
    assert np.allclose(restated.q_c, state.q_c, rtol=0.0, atol=1e-14)
    assert np.allclose(restated.omega_z, state.omega_z, rtol=0.0, atol=1e-13)
    # The goal-relative orientation is re-expressed against the new goal.
    assert np.allclose(restated.eps_c, quat.difference(state.q_c, moved.goal_orientation))
    a = coupling.step(params, GAINS, state, robot.measured(), DT)
    b = coupling.step(moved, GAINS, restated, robot.measured(), DT)
    assert b.tau_a == a.tau_a
    for name in ("y_c", "q_c", "yd_c", "w_c", "d_ac"):
        assert np.allclose(getattr(b, name), getattr(a, name), rtol=0.0, atol=1e-12), name
    assert not np.allclose(b.ydd_c, a.ydd_c)  # the spring pulls toward the new goal


def test_the_inverse_left_jacobian_inverts_it() -> None:
    rng = np.random.default_rng(4)
    for theta in (0.0, 1e-6, 5e-3, 0.02, 1.0, math.pi, 1.5 * math.pi, 1.9 * math.pi):
        axis = rng.normal(size=3)
        eps = theta * axis / np.linalg.norm(axis)
        eta = rng.normal(size=3)
        omega = left_jacobian(tuple(eps), tuple(eta))  # type: ignore[arg-type]
        back = coupling._left_jacobian_inverse(tuple(eps), omega)  # type: ignore[arg-type]
        assert np.allclose(back, eta, rtol=0.0, atol=1e-12 * max(1.0, np.linalg.norm(omega)))


@pytest.mark.parametrize("form", FORMS)
def test_a_goal_moved_mid_movement_through_the_filter_is_reached(
    form: dmp.OrientationForm,
) -> None:
    params = learn(form=form)
    position, orientation = _moved_goal(params)
    state, robot = _run(params, round(0.5 * params.demo_duration / DT))
    goal = GoalFilter(0.2)
    goal.reset(params.goal_position, params.goal_orientation)
    goal.set_target(position, orientation)
    run = params
    previous = None
    worst_jerk = 0.0
    for _ in range(round(3.0 * params.demo_duration / DT)):
        if goal.moving:
            goal.step(DT)
            run, state = coupling.retarget(run, state, goal.position, goal.orientation)
        out = coupling.step(run, GAINS, state, robot.measured(), DT)
        if previous is not None:
            worst_jerk = max(worst_jerk, float(np.linalg.norm(out.ydd_r - previous)) / DT)
        previous = out.ydd_r
        robot = advance_robot(robot, out.ydd_r, out.wd_r, state.t, DT, 4)
        state = out.state
    assert not goal.moving
    assert np.array_equal(run.goal_position, position)
    assert np.array_equal(run.position_scale, params.position_scale)
    assert np.linalg.norm(state.y_c - position) < 1e-4
    assert np.linalg.norm(robot.y - position) < 1e-4
    assert quat.so3_angle(state.q_c, orientation) < 1e-3
    assert quat.so3_angle(robot.q, orientation) < 1e-3
    # Smoothly: the same goal change applied at once makes the reference jump.
    state0, robot0 = _run(params, round(0.5 * params.demo_duration / DT))
    a = coupling.step(params, GAINS, state0, robot0.measured(), DT)
    jumped, restated = coupling.retarget(params, state0, position, orientation)
    b = coupling.step(jumped, GAINS, restated, robot0.measured(), DT)
    jump = float(np.linalg.norm(b.ydd_r - a.ydd_r)) / DT
    assert worst_jerk < 0.2 * jump
