"""The temporally coupled closed loop (egm_dmp.dmp.coupling) with the paper's ideal robot."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from demos import synthetic_demo

from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.coupling import (
    CouplingGains,
    LoopState,
    Measured,
    converged_state,
    initial_state,
    measured_at,
    state_vector,
    step,
    with_coupled_pose,
)
from egm_dmp.dmp.orientation_forms import left_jacobian, left_jacobian_rate
from egm_dmp.errors import ConfigError
from egm_dmp.offline import simulator as offline

UNCOUPLED = CouplingGains(k_c=0.0, k_c_o=0.0)


def learn(turns: float, form: dmp.OrientationForm = "log_linear") -> dmp.DmpParameters:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return dmp.learn(*synthetic_demo(turns * math.pi), orientation_form=form)


def push(t0: float, t1: float, lin: float, ang: float):  # type: ignore[no-untyped-def]
    def disturbance(t: float) -> tuple[np.ndarray, np.ndarray]:
        on = t0 <= t < t1
        return np.array([0.0, lin if on else 0.0, 0.0]), np.array([ang if on else 0.0, 0.0, 0.0])

    return disturbance


def reference_dmp(params: dmp.DmpParameters, h: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Independent RK4 of the uncoupled DMP (τ_a = τ) with the exact NumPy forcing terms."""
    tau, az, bz, ax = params.tau, params.alpha_z, params.beta_z, params.alpha_x
    qg = params.goal_orientation
    log_linear = params.orientation_form == "log_linear"

    def rhs(s: np.ndarray) -> np.ndarray:
        x, y, z, o, w = s[0], s[1:4], s[4:7], s[7:11], s[11:14]
        f_p, f_o = params.forcing(float(x))
        dy = z / tau
        dz = (az * (bz * (params.goal_position - y) - z) + f_p) / tau
        if log_linear:  # o[:3] = ε, w = η
            do = np.append(w / tau, 0.0)
            dw = (az * (-bz * o[:3] - w) + f_o) / tau
        else:  # o = q_c, w = ω_z
            do = 0.5 * quat.multiply(np.append(0.0, w / tau), o)
            dw = (az * (-bz * quat.difference(o, qg) - w) + f_o) / tau
        return np.concatenate([[-ax * x / tau], dy, dz, do, dw])

    o0 = (
        np.append(quat.difference(params.start_orientation, qg), 0.0)
        if log_linear
        else params.start_orientation
    )
    s = np.concatenate([[1.0], params.start_position, np.zeros(3), o0, np.zeros(3)])
    ys, qs = [], []
    for _ in range(n + 1):
        ys.append(s[1:4].copy())
        qs.append(quat.multiply(quat.exp_difference(s[7:10]), qg) if log_linear else s[7:11].copy())
        k1 = rhs(s)
        k2 = rhs(s + 0.5 * h * k1)
        k3 = rhs(s + 0.5 * h * k2)
        k4 = rhs(s + h * k3)
        s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        if not log_linear:
            s[7:11] /= np.linalg.norm(s[7:11])
    return np.array(ys), np.array(qs)


@pytest.mark.parametrize("form", ["log_linear", "paper"])
def test_uncoupled_loop_equals_reference_dmp(form: dmp.OrientationForm) -> None:
    params = learn(1.2, form)
    ref_y, ref_q = reference_dmp(params, 0.004, 500)
    # With k_c = 0 the robot cannot influence the DMP, even when it is pushed.
    run = offline.simulate(
        params, 2.0, gains=UNCOUPLED, substeps=1, integrator="rk4", disturbance=push(0.5, 0.7, 2, 5)
    )
    np.testing.assert_allclose(run.y_c, ref_y, atol=1e-9)
    assert float(np.max(np.abs(np.sum(run.q_c * ref_q, axis=1)) - 1.0)) < 1e-12
    assert float(np.max([quat.so3_angle(a, b) for a, b in zip(run.q_c, ref_q, strict=True)])) < 1e-7
    # With the default k_c and an ideal robot, τ_a/τ − 1 stays ~3e-4 (ZOH tracking
    # error of the robot), so the coupled path lags the reference by a few µm only.
    coupled = offline.simulate(params, 2.0, gains=CouplingGains(), substeps=1, integrator="rk4")
    np.testing.assert_allclose(coupled.y_c, ref_y, atol=5e-5)


@pytest.mark.parametrize("turns", [0.5, 1.2, 1.9])
@pytest.mark.parametrize("form", ["log_linear", "paper"])
def test_feedforward_keeps_an_ideal_robot_on_the_coupled_path(
    turns: float, form: dmp.OrientationForm
) -> None:
    params = learn(turns, form)
    run = offline.simulate(params, 8.0, gains=CouplingGains(), substeps=1)
    assert float(np.max(np.linalg.norm(run.d_ac, axis=1))) <= 1e-3
    assert float(np.max(np.linalg.norm(run.y_a - run.y_c, axis=1))) <= 1e-4
    assert float(np.max(run.tau_a)) / params.tau <= 1.01


@pytest.mark.parametrize("form", ["log_linear", "paper"])
def test_analytic_feedforward_matches_finite_differences_under_a_push(
    form: dmp.OrientationForm,
) -> None:
    params = learn(1.2, form)
    dt = 0.001
    run = offline.simulate(
        params, 3.0, gains=CouplingGains(), dt=dt, substeps=1, disturbance=push(1.0, 1.2, 2.0, 5.0)
    )
    assert float(np.max(run.tau_a)) > 5.0 * params.tau  # the coupling is really active
    window = slice(900, 2900)
    for vel, acc, z in ((run.yd_c, run.ydd_c, None), (run.w_c, run.wd_c, None)):
        fd = (vel[2:] - vel[:-2]) / (2.0 * dt)
        err = np.max(np.abs(fd[window] - acc[1:-1][window]))
        assert err < 1e-3 * max(1.0, float(np.max(np.abs(acc[window]))))
        del z
    # The τ̇_a term matters: leaving it out is much further from the finite difference.
    tau_dot = np.gradient(run.tau_a, dt)
    without = run.ydd_c + run.yd_c * (tau_dot / run.tau_a)[:, None]
    fd = (run.yd_c[2:] - run.yd_c[:-2]) / (2.0 * dt)
    err_with = np.max(np.abs(fd[window] - run.ydd_c[1:-1][window]))
    err_without = np.max(np.abs(fd[window] - without[1:-1][window]))
    assert err_without > 20.0 * err_with


@pytest.mark.parametrize("form", ["log_linear", "paper"])
def test_state_vector_converges_after_a_push(form: dmp.OrientationForm) -> None:
    params = learn(1.5, form)
    gains = CouplingGains()
    run = offline.simulate(
        params, 4.0 * params.tau, gains=gains, substeps=1, disturbance=push(0.5, 0.7, 2.0, 5.0)
    )
    assert np.all(np.diff(run.x) <= 0.0)  # the phase is monotone
    xi = state_vector(params, run.final_state, run.final_robot.measured(), gains)
    assert max(xi.norms().values()) <= 1e-4
    assert float(run.final_state.q_c @ params.goal_orientation) > 0.0  # q_g, not −q_g


def test_sign_of_measured_orientation_does_not_matter() -> None:
    params = learn(1.5)
    state = initial_state(params)
    gains = CouplingGains()
    for _ in range(200):
        state = step(params, gains, state, measured_at(params, state, gains), 0.004).state
    q_a = quat.multiply(quat.from_axis_angle([0.3, 1.0, 0.0], 0.2), state.q_c)
    plus = Measured(state.y_c + 0.01, q_a, np.full(3, 0.1), np.array([0.2, -0.1, 0.3]))
    minus = Measured(plus.y_a, -q_a, plus.v_a, plus.w_a)
    a = step(params, gains, state, plus, 0.004)
    b = step(params, gains, state, minus, 0.004)
    for name in ("ydd_r", "wd_r", "d_ac", "ydd_c", "wd_c"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.state.e_o, b.state.e_o)
    assert float(np.linalg.norm(a.d_ac)) == pytest.approx(0.2, abs=1e-12)


def test_step_is_pure_and_outputs_are_read_only() -> None:
    params = learn(0.9)
    state = initial_state(params)
    before = {k: np.copy(getattr(state, k)) for k in ("y_c", "z", "q_c", "e_p", "eps_c")}
    out = step(params, CouplingGains(), state, measured_at(params, state), 0.004, substeps=3)
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(state, k), v)
    with pytest.raises(ValueError):
        out.ydd_r[0] = 1.0
    assert out.state.t == pytest.approx(0.004)


def test_substeps_agree() -> None:
    params = learn(1.5)
    one = offline.simulate(params, 4.0, gains=CouplingGains(), substeps=1)
    four = offline.simulate(params, 4.0, gains=CouplingGains(), substeps=4, integrator="rk4")
    np.testing.assert_allclose(one.y_c, four.y_c, atol=1e-5)
    assert float(np.max(np.abs(one.q_c - four.q_c))) < 5e-5


def test_converged_state_is_an_equilibrium() -> None:
    params = learn(1.5)
    state = converged_state(params)
    robot = Measured(params.goal_position, params.goal_orientation, np.zeros(3), np.zeros(3))
    out = step(params, CouplingGains(), state, robot, 0.004)
    for name in ("ydd_r", "wd_r", "yd_c", "w_c", "d_ac", "d_cg"):
        assert float(np.max(np.abs(getattr(out, name)))) < 1e-12
    np.testing.assert_allclose(out.state.q_c, params.goal_orientation, atol=1e-15)
    assert max(state_vector(params, state, robot).norms().values()) < 1e-12


def test_near_singular_is_flagged_close_to_two_pi() -> None:
    near = learn(1.95)
    far = learn(1.5)
    assert step(
        near, CouplingGains(), initial_state(near), measured_at(near, initial_state(near)), 0.004
    ).near_singular
    assert not step(
        far, CouplingGains(), initial_state(far), measured_at(far, initial_state(far)), 0.004
    ).near_singular


@pytest.mark.parametrize("field", ["k_c", "k_v", "alpha_e"])
@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf")])
def test_bad_gains_are_rejected(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        CouplingGains(**{field: value})


@pytest.mark.parametrize("theta", [0.0, 1e-3, 0.5, 3.0, 5.9])
def test_log_exp_jacobian_matches_finite_differences(theta: float) -> None:
    rng = np.random.default_rng(int(theta * 10))
    axis = rng.normal(size=3)
    a = theta * axis / np.linalg.norm(axis)
    b, c = rng.normal(size=3), rng.normal(size=3)
    qg = quat.normalize(rng.normal(size=4))

    def eps(t: float) -> np.ndarray:
        return a + b * t + c * t * t

    def q(t: float) -> np.ndarray:
        return quat.multiply(quat.exp_difference(eps(t)), qg)

    h = 1e-5
    omega_fd = quat.difference(q(h), q(-h)) / (2 * h)
    omega = np.array(left_jacobian(tuple(a), tuple(b)))
    np.testing.assert_allclose(omega, omega_fd, atol=1e-7)

    def omega_at(t: float) -> np.ndarray:
        return np.array(left_jacobian(tuple(eps(t)), tuple(b + 2 * c * t)))

    w, wd = left_jacobian_rate(tuple(a), tuple(b), tuple(2 * c))
    np.testing.assert_allclose(w, omega, atol=1e-15)
    np.testing.assert_allclose(wd, (omega_at(h) - omega_at(-h)) / (2 * h), atol=1e-6)


def _max_growth_rate(remaining: float) -> float:
    """Frozen-state linearisation of the paper spring across the rotation axis (per t/τ)."""
    az, bz = 25.0, 6.25
    q = quat.from_axis_angle([0.0, 0.0, 1.0], remaining)
    jac = np.zeros((3, 3))
    h = 1e-6
    for i in range(3):
        dl = np.zeros(3)
        dl[i] = h
        up = quat.log_difference(quat.multiply(quat.exp_difference(dl), q))
        down = quat.log_difference(quat.multiply(quat.exp_difference(-dl), q))
        jac[:, i] = (up - down) / (2 * h)
    a = np.block([[np.zeros((3, 3)), np.eye(3)], [-az * bz * jac, -az * np.eye(3)]])
    return float(np.max(np.linalg.eigvals(a).real))


def test_paper_spring_linearisation_is_unstable_beyond_pi() -> None:
    """Stable below θ* and unstable above, θ* from cot(θ*/2) = θ*/8 for α_z = 4β_z
    (docs/coupled-loop.md): θ* = 0.8051π."""
    assert _max_growth_rate(0.5 * math.pi) < 0.0
    assert _max_growth_rate(0.80 * math.pi) < 0.0
    assert _max_growth_rate(0.81 * math.pi) > 0.0
    assert _max_growth_rate(1.0 * math.pi) > 1.0
    assert _max_growth_rate(1.5 * math.pi) > 10.0


@pytest.mark.parametrize("turns", [1.5, 1.9])
def test_sideways_push_of_q_c_beyond_pi(turns: float) -> None:
    """Perturb q_c by 0.05 rad across the rotation axis while > π remains to go."""
    deviations = {}
    for form in ("paper", "log_linear"):
        params = learn(turns, form)
        base = offline.simulate(params, 4.0 * params.tau, gains=UNCOUPLED, substeps=1)

        def tilt(t: float, s: LoopState, p: dmp.DmpParameters = params) -> LoopState:
            if abs(t - 0.3) < 1e-9:
                kick = quat.from_axis_angle([1.0, 0.0, 0.0], 0.05)
                return with_coupled_pose(p, s, q_c=quat.multiply(kick, s.q_c))
            return s

        run = offline.simulate(params, 4.0 * params.tau, gains=UNCOUPLED, substeps=1, perturb=tilt)
        assert float(np.linalg.norm(base.d_cg[75])) > math.pi  # > π remains at t = 0.3 s
        dev = 2 * np.arccos(np.minimum(1.0, np.abs(np.sum(run.q_c * base.q_c, axis=1))))
        deviations[form] = float(np.max(dev))
        assert float(np.linalg.norm(run.d_cg[-1])) < 1e-4  # both reach the goal eventually
    assert deviations["paper"] > 5.0 * 0.05  # the paper's spring amplifies the push
    assert deviations["log_linear"] < 1.5 * 0.05  # the log-linear spring does not


def test_tau_extra_adds_inside_the_coupling_and_its_rate_enters_the_feedforward() -> None:
    """τ_a = τ(1 + k_c eᵀe + c): with e = 0 a constant c is the same as τ(1 + c); ċ adds
    −z τ ċ / τ_a² to ÿ_c (the τ̇_a term of the feedforward)."""
    params = learn(0.5)
    gains = CouplingGains()
    state = initial_state(params)
    for _ in range(100):  # get moving (z != 0)
        state = step(params, gains, state, measured_at(params, state, gains), 0.004).state
    state = dataclasses.replace(state, e_p=np.zeros(3), e_o=np.zeros(3))
    c = 0.7
    meas = measured_at(params, state, gains)
    shared = step(params, gains, state, meas, 0.004, tau_extra=c)
    slower = step(params.with_tau(params.tau * (1.0 + c)), gains, state, meas, 0.004)
    assert shared.tau_a == pytest.approx(params.tau * (1.0 + c), rel=1e-14)
    assert np.allclose(shared.yd_c, slower.yd_c, rtol=0, atol=1e-15)
    assert abs(shared.state.x - slower.state.x) < 1e-15
    assert np.allclose(shared.state.y_c, slower.state.y_c, rtol=0, atol=1e-15)
    rate = 3.0
    moving = step(params, gains, state, meas, 0.004, tau_extra=c, tau_extra_rate=rate)
    expected = -np.asarray(state.z) * params.tau * rate / shared.tau_a**2
    assert np.allclose(moving.ydd_c - shared.ydd_c, expected, rtol=1e-12, atol=1e-15)
    assert np.linalg.norm(expected) > 1e-3


def test_derived_parameters_share_the_phase_table() -> None:
    """with_start / with_goal / with_tau keep the (basis, weights) table: no rebuild in a
    4 ms control cycle."""
    params = learn(0.5)
    table = params.phase_table
    moved = params.with_start(params.start_position + 0.01, params.start_orientation)
    assert moved.phase_table is table
    assert params.with_goal(params.goal_position - 0.01).phase_table is table
    assert params.with_tau(2.0 * params.tau).phase_table is table
    assert moved.step_constants.table is table
