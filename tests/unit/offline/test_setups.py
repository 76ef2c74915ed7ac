"""The paper's three setups: offline runs, and one definition of the pushes for every user."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline import setups
from egm_dmp.offline import simulator as offline
from egm_dmp.robot.kinematics import ArmModel
from egm_dmp.robot.wrench import WrenchConfig
from sim_server.contact import ramp_weight
from sim_server.scenarios import get_scenario

N_TRIALS = 100
BATCH = 25


@pytest.fixture(scope="module")
def setup1() -> list[setups.Setup]:
    return setups.setup1_trials(N_TRIALS, seed=0)


def _check_exponential_decay(series: offline.TimeSeries) -> None:
    t = series.t
    for name, norm in series.norms.items():
        peak = float(np.max(norm))
        if peak < 1e-12:
            continue  # the converged DMP's own states stay exactly at rest
        k_peak = int(np.argmax(norm))
        assert norm[-1] < 1e-3 * peak, name
        # Envelope: after its peak every component stays below C·peak·exp(−λ(t − t_peak)).
        after = t[k_peak:] - t[k_peak]
        bound = 3.0 * peak * np.exp(-2.5 * after)
        assert np.all(norm[k_peak:] <= bound), name
        # And the log-norm falls at more than 2.5 /s over the second half.
        half = t >= 0.5 * t[-1]
        slope = np.polyfit(t[half], np.log(norm[half]), 1)[0]
        assert slope < -2.5, (name, slope)


@pytest.mark.parametrize("batch", range(N_TRIALS // BATCH))
def test_setup1_every_release_decays_exponentially(setup1, batch: int) -> None:  # type: ignore[no-untyped-def]
    for trial in setup1[batch * BATCH : (batch + 1) * BATCH]:
        offset = np.linalg.norm(trial.robot.y - trial.params.goal_position)
        angle = np.linalg.norm(quat.difference(trial.robot.q, trial.params.goal_orientation))
        assert 0.0 < offset <= setups.SETUP1_MAX_OFFSET
        assert 0.0 < angle <= setups.SETUP1_MAX_ANGLE + 1e-12
        series = trial.run()
        assert series.norms["pos_error"][0] == pytest.approx(offset)
        assert series.norms["d_ac"][0] == pytest.approx(angle)
        _check_exponential_decay(series)
        for name in ("x", "yc_minus_g", "z", "omega_z", "d_cg"):
            assert np.max(series.norms[name]) < 1e-9


def test_setup1_offsets_are_seeded(setup1) -> None:  # type: ignore[no-untyped-def]
    again = setups.setup1_trials(3, seed=0)
    other = setups.setup1_trials(3, seed=1)
    np.testing.assert_array_equal(again[2].robot.y, setup1[2].robot.y)
    assert not np.allclose(other[2].robot.y, setup1[2].robot.y)


@pytest.fixture(scope="module")
def setup2_run() -> tuple[setups.Setup, offline.TimeSeries]:
    s = setups.setup2()
    return s, s.run()


def test_setup2_each_push_slows_the_movement(setup2_run) -> None:  # type: ignore[no-untyped-def]
    s, series = setup2_run
    assert len(s.disturbances) == 2
    first = s.disturbances[0].start
    assert np.max(series.tau_a[series.t < first]) / series.tau < 1.02
    for push in s.disturbances:
        window = (series.t >= push.start) & (series.t < push.start + push.duration)
        assert np.all(series.pushed[window] == 1.0)
        assert np.max(series.tau_a[window]) / series.tau > 1.5
        assert np.max(series.norms["pos_error"][window]) > 1e-3
        # The push acts during the motion, not after it.
        assert series.x[window][0] > 0.05


def test_setup2_reaches_the_goal_afterwards(setup2_run) -> None:  # type: ignore[no-untyped-def]
    s, series = setup2_run
    assert offline.converged(series, 1e-4)
    assert np.linalg.norm(series.y_a[-1] - s.params.goal_position) < 1e-4
    assert np.linalg.norm(quat.difference(series.q_a[-1], s.params.goal_orientation)) < 1e-4
    assert np.all(np.diff(series.x) <= 0.0)
    assert np.all(np.isfinite(series.tau_a))


@pytest.fixture(scope="module")
def setup3_run() -> tuple[setups.Setup, offline.TimeSeries]:
    s = setups.setup3()
    return s, s.run()


def test_setup3_rotates_more_than_pi(setup3_run) -> None:  # type: ignore[no-untyped-def]
    s, series = setup3_run
    assert series.norms["d_cg"][0] > math.pi
    # Both halves of S³ are used: the real part of q_c q̄_g changes sign.
    w_rel = [quat.multiply(q, quat.conjugate(s.params.goal_orientation))[0] for q in series.q_c]
    assert min(w_rel) < -0.5 and max(w_rel) > 0.99


def test_setup3_sideways_push_while_more_than_pi_remains(setup3_run) -> None:  # type: ignore[no-untyped-def]
    s, series = setup3_run
    axis = s.params.rotation_start_to_goal / np.linalg.norm(s.params.rotation_start_to_goal)
    sideways = s.disturbances[0]
    assert abs(float(sideways.angular @ axis)) < 1e-6 * np.linalg.norm(sideways.angular)
    window = (series.t >= sideways.start) & (series.t < sideways.start + sideways.duration)
    assert np.min(series.norms["d_cg"][window]) > math.pi
    assert np.max(series.norms["d_ac"][window]) > 0.01


def test_setup3_is_continuous_and_converges(setup3_run) -> None:  # type: ignore[no-untyped-def]
    s, series = setup3_run
    bound = 0.5 * 0.004 * float(np.max(np.linalg.norm(series.w_c, axis=1))) * 1.5
    assert series.max_qc_step() <= bound  # measured 4.4e-3
    assert offline.converged(series, 1e-4)
    assert np.linalg.norm(quat.difference(series.q_a[-1], s.params.goal_orientation)) < 1e-4


def test_setups_without_perturbation_converge() -> None:
    for number in (1, 3):
        series = setups.get_setup(number).run(perturb=False)
        assert offline.converged(series)
        # Unperturbed, the ideal robot tracks the coupled pose within 0.1 mm.
        assert np.max(series.norms["pos_error"]) < 1e-4


def test_unknown_setup_is_rejected() -> None:
    with pytest.raises(ValueError):
        setups.get_setup(4)


@pytest.mark.parametrize("number", setups.SETUP_NUMBERS)
def test_egm_sim_scenario_applies_the_setups_pushes(number: int) -> None:
    scenario = get_scenario(setups.scenario_name(number))
    pushes = setups.PUSHES[number]
    assert len(scenario.wrenches) == len(pushes) > 0
    for event, push in zip(scenario.wrenches, pushes, strict=True):
        assert (event.start, event.duration, event.ramp) == (push.start, push.duration, push.ramp)
        assert event.wrench == push.wrench
        assert event.arm == "right" and event.time_base == "session"


@pytest.mark.parametrize("number", setups.SETUP_NUMBERS)
def test_demo_runs_the_setups_scenario_from_its_dmp_start(number: int) -> None:
    loop = setups.daemon_setup(number)
    offline_setup = setups.get_setup(number)
    assert loop.scenario == setups.scenario_name(number)
    assert loop.pushes == offline_setup.pushes == setups.PUSHES[number]
    np.testing.assert_array_equal(
        loop.params.weights_position, offline_setup.params.weights_position
    )
    # The arm starts where the DMP starts (Setup 1: at the goal of the converged DMP).
    p, q = ArmModel("right").fk(loop.q_start)
    params = loop.params
    if number == 1:
        target = (params.goal_position, params.goal_orientation)
    else:
        target = (params.start_position, params.start_orientation)
    assert np.linalg.norm(p - target[0]) < 1e-9
    q = q if float(q @ target[1]) >= 0.0 else -q  # the same rotation either way
    assert np.linalg.norm(quat.difference(q, target[1])) < 1e-9


@pytest.mark.parametrize("number", (2, 3))
def test_offline_disturbances_are_the_pushes_seen_by_the_estimator(number: int) -> None:
    s = setups.get_setup(number)
    derived = [p.load_disturbance() for p in s.pushes]
    assert len(s.disturbances) == len(derived) == 2
    for d, e in zip(s.disturbances, derived, strict=True):
        assert (d.start, d.duration) == (e.start, e.duration)
        np.testing.assert_array_equal(d.linear, e.linear)
        np.testing.assert_array_equal(d.angular, e.angular)
    assert setups.get_setup(1).disturbances == ()  # Setup 1 starts offline at the release


def test_load_disturbance_is_wrench_over_virtual_mass_past_the_dead_zone() -> None:
    cfg = WrenchConfig()
    push = setups.Push(1.0, 0.5, (0.0, 0.0, -4.0), (0.0, 0.35, 0.0), ramp=0.1)
    d = push.load_disturbance(cfg)
    np.testing.assert_allclose(d.linear, [0.0, 0.0, -(4.0 - cfg.force_deadzone) / cfg.virtual_mass])
    np.testing.assert_allclose(
        d.angular, [0.0, (0.35 - cfg.moment_deadzone) / cfg.virtual_inertia, 0.0]
    )
    # Saturated like the estimator's output, direction kept.
    strong = setups.Push(0.0, 1.0, (30.0, 40.0, 0.0), (0.0, 0.0, 9.0)).load_disturbance(cfg)
    np.testing.assert_allclose(strong.linear, cfg.max_linear_accel * np.array([0.6, 0.8, 0.0]))
    np.testing.assert_allclose(strong.angular, [0.0, 0.0, cfg.max_angular_accel])
    # Inside the dead zones nothing is added.
    weak = setups.Push(0.0, 1.0, (2.0, 0.0, 0.0), (0.0, 0.2, 0.0)).load_disturbance(cfg)
    assert not weak.linear.any() and not weak.angular.any()


@pytest.mark.parametrize("push", [p for n in setups.SETUP_NUMBERS for p in setups.PUSHES[n]])
def test_offline_window_has_the_impulse_of_the_ramped_wrench(push: setups.Push) -> None:
    d = push.load_disturbance()
    t = np.linspace(push.start - 0.1, push.end + 0.1, 200_001)
    weight = np.array([ramp_weight(v, push.start, push.duration, push.ramp) for v in t])
    impulse = float(np.sum(weight) * (t[1] - t[0]))
    assert impulse == pytest.approx(d.duration, abs=1e-4)
    assert d.start + 0.5 * d.duration == pytest.approx(push.start + 0.5 * push.duration)


def test_scaled_pushes_follow_setup2_in_time_and_size() -> None:
    s2 = setups.setup2()
    same = setups.scaled_pushes(s2.params)
    assert [(d.start, d.duration) for d in same] == [(d.start, d.duration) for d in s2.disturbances]
    assert all(
        np.array_equal(a.linear, b.linear) and np.array_equal(a.angular, b.angular)
        for a, b in zip(same, s2.disturbances, strict=True)
    )


def test_a_malformed_push_is_rejected() -> None:
    with pytest.raises(ValueError):
        setups.Push(0.0, 0.4, (1.0, 0.0, 0.0), ramp=0.25)  # shorter than its two ramps
    with pytest.raises(ValueError):
        setups.Push(0.0, 1.0, (math.nan, 0.0, 0.0))
