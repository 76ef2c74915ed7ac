"""The offline closed-loop simulation (egm_dmp.offline.simulator) with the ideal robot."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from egm_dmp.dmp import coupling
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline import setups
from egm_dmp.offline import simulator as offline
from egm_dmp.offline.demos import resample_pose, synthetic_demo


@pytest.fixture(scope="module")
def reach() -> tuple[dmp.DmpParameters, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    demo = synthetic_demo(0.5 * math.pi)
    return dmp.learn(*demo), demo


def test_robot_integration_is_exact_for_constant_acceleration() -> None:
    robot = offline.RobotState(
        y=np.array([0.3, -0.2, 0.25]),
        v=np.array([0.1, 0.0, -0.05]),
        q=quat.from_axis_angle([0.0, 0.0, 1.0], 0.2),
        w=np.array([0.0, 0.0, 0.5]),
    )
    a = np.array([1.0, -2.0, 0.5])
    alpha = np.array([0.0, 0.0, 3.0])  # about the same axis as ω: the angle is analytic
    out = offline.advance_robot(robot, a, alpha, 0.0, 0.004, 4)
    h = 0.004
    np.testing.assert_allclose(out.y, robot.y + robot.v * h + 0.5 * a * h * h, atol=1e-15)
    np.testing.assert_allclose(out.v, robot.v + a * h, atol=1e-15)
    angle = 0.2 + 0.5 * h + 0.5 * 3.0 * h * h
    assert quat.so3_angle(out.q, quat.from_axis_angle([0.0, 0.0, 1.0], angle)) < 1e-12


def test_disturbance_acts_only_in_its_window() -> None:
    push = offline.LoadDisturbance(0.25, 0.5, np.array([2.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0]))
    assert not push.active(0.249) and push.active(0.25) and push.active(0.749)
    assert not push.active(0.75)
    robot = offline.robot_at([0.0, 0.0, 0.0], quat.IDENTITY)
    zero = np.zeros(3)
    before = offline.advance_robot(robot, zero, zero, 0.0, 0.004, 4, (push,))
    during = offline.advance_robot(robot, zero, zero, 0.5, 0.004, 4, (push,))
    assert np.all(before.v == 0.0)
    np.testing.assert_allclose(during.v, [2.0 * 0.004, 0.0, 0.0])
    with pytest.raises(ValueError):
        offline.LoadDisturbance(0.0, 0.0)


def test_bad_settings_are_rejected(reach) -> None:  # type: ignore[no-untyped-def]
    params, _ = reach
    for kwargs in ({"dt": 0.0}, {"substeps": 0}, {"robot_substeps": 0}):
        with pytest.raises(ValueError):
            offline.simulate(params, 1.0, **kwargs)
    with pytest.raises(ValueError):
        offline.simulate(params, -1.0)


def test_uncoupled_tracking_error_is_the_zero_order_hold_lag(reach) -> None:  # type: ignore[no-untyped-def]
    """With k_c = 0 the robot follows y_c up to the 4 ms hold: ≲ 0.05 mm, 0.3 mrad."""
    params, _ = reach
    gains = coupling.CouplingGains(k_c=0.0, k_c_o=0.0)
    series = offline.simulate(params, 4.0, gains=gains)
    assert np.max(series.norms["pos_error"]) < 5e-5
    assert np.max(series.norms["d_ac"]) < 3e-4
    assert np.all(series.tau_a == pytest.approx(params.tau))


def test_unperturbed_run_reproduces_the_demo_and_converges(reach) -> None:  # type: ignore[no-untyped-def]
    params, (t, p, q) = reach
    series = offline.simulate(params, 16.0)
    assert offline.converged(series, 1e-4)
    assert np.max(series.tau_a) / series.tau < 1.01
    mask = series.t <= t[-1]
    p_ref, q_ref = resample_pose(series.t[mask], t, p, q)
    pos = np.linalg.norm(series.y_a[mask] - p_ref, axis=1)
    rot = [quat.so3_angle(a, b) for a, b in zip(series.q_a[mask], q_ref, strict=True)]
    assert np.max(pos) < 1e-3  # measured 0.43 mm
    assert max(rot) < 5e-3  # measured 1.7e-3 rad
    assert np.all(np.diff(series.x) <= 0.0)


def test_series_is_finite_and_continuous_and_well_formed(reach) -> None:  # type: ignore[no-untyped-def]
    params, _ = reach
    push = offline.LoadDisturbance(0.5, 0.2, np.array([0.0, 2.0, 0.0]), np.array([0.0, 0.0, 5.0]))
    series = offline.simulate(params, 3.0, disturbances=(push,))
    n = round(3.0 / 0.004) + 1
    cols = series.columns()
    assert all(len(v) == n for v in cols.values())
    assert all(np.all(np.isfinite(v)) for v in cols.values())
    for key in ("t", "yc_x", "qc_w", "ya_z", "qa_z", "tau_a"):
        assert key in cols
    assert set(series.norms) == set(offline.XI_COMPONENTS)
    # ‖ω_c‖ dt / 2 bounds the per-tick change of q_c; a jump or sign flip would not fit.
    bound = 0.5 * 0.004 * float(np.max(np.linalg.norm(series.w_c, axis=1))) * 1.5 + 1e-9
    assert series.max_qc_step() <= bound
    pushed_t = series.t[series.pushed > 0.5]
    assert pushed_t[0] == pytest.approx(0.5) and pushed_t[-1] < 0.7
    assert not offline.converged(series)  # 3 s is too short after a push


def test_initial_sample_is_the_initial_condition(reach) -> None:  # type: ignore[no-untyped-def]
    params, _ = reach
    robot = offline.robot_at(
        params.start_position + np.array([0.01, 0.0, 0.0]), params.start_orientation
    )
    series = offline.simulate(params, 0.1, robot=robot)
    np.testing.assert_allclose(series.y_a[0], robot.y)
    np.testing.assert_allclose(series.y_c[0], params.start_position)
    assert series.norms["pos_error"][0] == pytest.approx(0.01)
    assert series.t[0] == 0.0 and series.x[0] == pytest.approx(1.0)


def test_unperturbed_large_rotation_keeps_tau_a_near_tau() -> None:
    params = dmp.learn(*synthetic_demo(1.5 * math.pi))
    series = offline.simulate(params, 4.0)
    assert np.max(series.tau_a) / series.tau < 1.01


def test_callable_disturbance_equals_the_same_window(reach) -> None:  # type: ignore[no-untyped-def]
    params, _ = reach
    lin, ang = np.array([0.0, 2.0, 0.0]), np.array([0.0, 0.0, 5.0])
    window = offline.LoadDisturbance(0.5, 0.2, lin, ang)

    def push(t: float) -> tuple[np.ndarray, np.ndarray]:
        on = 0.5 <= t < 0.7
        return (lin if on else np.zeros(3)), (ang if on else np.zeros(3))

    a = offline.simulate(params, 2.0, disturbances=(window,))
    b = offline.simulate(params, 2.0, disturbance=push)
    for key, values in a.as_mapping().items():
        np.testing.assert_array_equal(b.as_mapping()[key], values, err_msg=key)
    assert np.max(a.tau_a) > 1.5 * params.tau  # the push is really felt


def test_a_run_continues_from_its_final_state(reach) -> None:  # type: ignore[no-untyped-def]
    params, _ = reach
    whole = offline.simulate(params, 2.0)
    first = offline.simulate(params, 1.0)
    np.testing.assert_array_equal(first.final_state.y_c, first.y_c[-1])
    np.testing.assert_array_equal(first.final_robot.y, first.y_a[-1])
    np.testing.assert_array_equal(first.final_state.e_p, first.e_p[-1])
    # The robot may be handed over as the loop's Measured as well as a RobotState.
    rest = offline.simulate(
        params, 1.0, state=first.final_state, robot=first.final_robot.measured()
    )
    for key in ("y_c", "q_c", "y_a", "q_a", "tau_a", "ydd_r", "wd_r", "e_o"):
        np.testing.assert_array_equal(getattr(rest, key), getattr(whole, key)[250:], err_msg=key)
    np.testing.assert_allclose(rest.t, whole.t[250:] - whole.t[250], atol=1e-12)


def test_robot_substeps_change_only_the_rotation_at_third_order() -> None:
    """Position is exact for the held acceleration either way; the S³ mid-point rule is not
    exact when ω̇ is not parallel to ω, so one and four sub-steps differ by O(dt³)."""
    params = dmp.learn(*synthetic_demo(1.5 * math.pi))
    one = offline.simulate(params, 4.0, robot_substeps=1)
    four = offline.simulate(params, 4.0, robot_substeps=4)
    assert float(np.max(np.abs(one.y_a - four.y_a))) < 5e-7
    assert max(quat.so3_angle(a, b) for a, b in zip(one.q_a, four.q_a, strict=True)) < 1e-5
    # The recorded references are the ones the ideal robot integrated.
    np.testing.assert_allclose(np.diff(one.v_a, axis=0), 0.004 * one.ydd_r[:-1], atol=1e-14)
    np.testing.assert_allclose(np.diff(four.w_a, axis=0), 0.004 * four.wd_r[:-1], atol=1e-14)


# -- the joint-space arm: the daemon's control cycle ---------------------------------------


@pytest.fixture(scope="module")
def arm_setup() -> tuple[Any, Any, np.ndarray]:
    from egm_dmp.robot.kinematics import ArmModel

    model = ArmModel("right")
    setup = setups.daemon_setup(2)  # the arm at the DMP's start pose
    params = setup.params.with_start(*model.fk(setup.q_start))
    return model, params, setup.q_start


def test_joint_arm_runs_the_control_cycle_with_its_limits(arm_setup) -> None:  # type: ignore[no-untyped-def]
    """simulate(arm=...) is ControlCycle driven as the daemon drives it (a hold, then the
    run), clamps included: with a tight speed limit the run is the hand-driven cycle's,
    sample by sample, and not the unlimited one."""
    from egm_dmp.config import load_config
    from egm_dmp.control.cycle import ControlCycle, Feedback
    from egm_dmp.control.telemetry import Mode

    model, params, q0 = arm_setup
    config = load_config(
        data={"limits": {"joint_speed_scale": 0.1}, "coupling": {"limits": "clip"}}
    )
    series = offline.simulate(
        params, 3.0, substeps=1, arm=offline.JointArm(model, q0, config=config)
    )
    free = offline.simulate(params, 3.0, substeps=1, arm=offline.JointArm(model, q0))
    control = ControlCycle(model, config, params, substeps=1)
    q = q0.copy()
    control.start_session(Feedback(q, 0.0, 0))
    positions, limited = [], 0
    for tick in range(1, 50 + len(series.t) + 1):
        mode = Mode.HOLDING if control.session_time < 0.2 else Mode.RUNNING
        res = control.cycle(Feedback(q, tick * 0.004, tick), mode)
        if mode is Mode.RUNNING:
            trace = control.last_step
            assert trace is not None
            positions.append(trace.measured.y_a.copy())
            limited += res.limited
        q = res.q_ref
    assert limited > 0  # the speed clamp acted
    np.testing.assert_array_equal(series.y_a, np.array(positions[: len(series.t)]))
    assert float(np.max(np.linalg.norm(series.y_a - free.y_a, axis=1))) > 1e-3


def test_joint_arm_feels_a_push_and_converges(arm_setup) -> None:  # type: ignore[no-untyped-def]
    model, params, q0 = arm_setup
    push = offline.LoadDisturbance(1.0, 0.2, np.array([0.0, 2.0, 0.0]), np.array([0.0, 0.0, 3.0]))
    series = offline.simulate(
        params, 12.0, substeps=1, disturbances=(push,), arm=offline.JointArm(model, q0)
    )
    pushed_t = series.t[series.pushed > 0.5]
    assert pushed_t[0] == pytest.approx(1.0) and pushed_t[-1] < 1.2
    assert np.max(series.tau_a) > 1.5 * params.tau
    assert offline.converged(series)


def test_joint_arm_and_cartesian_integrator_differ_by_the_joint_integration(arm_setup) -> None:  # type: ignore[no-untyped-def]
    """The same DMP from the same pose: the two robot models part by less than a
    millimetre (the IK's joint-space integration) and meet again at the goal."""
    model, params, q0 = arm_setup
    joint = offline.simulate(params, 8.0, substeps=1, arm=offline.JointArm(model, q0))
    cart = offline.simulate(params, 8.0, substeps=1)
    gap = np.linalg.norm(joint.y_a - cart.y_a, axis=1)
    assert 1e-4 < float(np.max(gap)) < 1e-3
    assert gap[-1] < 1e-6


def test_joint_arm_rejects_what_the_cycle_cannot_do(arm_setup) -> None:  # type: ignore[no-untyped-def]
    model, params, q0 = arm_setup
    arm = offline.JointArm(model, q0)
    bad: list[dict[str, Any]] = [
        {"state": coupling.initial_state(params)},
        {"perturb": lambda _t, s: s},
        {"integrator": "rk4"},
        {"dt": 0.001},
        {"dt": 0.01},
        {"dt": 0.0040005},
    ]
    for kwargs in bad:
        with pytest.raises(ValueError):
            offline.simulate(params, 0.1, arm=arm, **kwargs)
    assert len(offline.simulate(params, 0.1, arm=arm, dt=0.005).t) == 21
