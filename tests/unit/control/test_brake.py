"""Brake (egm_dmp.control.brake): a commanded stop within the command limiter's limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egm_dmp.config import LimitsConfig
from egm_dmp.control.brake import Brake
from egm_dmp.control.limiter import CommandLimiter
from egm_dmp.robot.ik import JointReference
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

DT = 0.004
LIMITS = LimitsConfig()
Q_HOME = np.array(HOME_CONFIGURATION["right"])
QD = np.array([0.9, -0.4, 0.2, 1.3, -0.05, 0.0, -0.7])  # joint 3 is the slowest to stop


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel("right")


def _run(brake: Brake, q0: np.ndarray, qd0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    brake.start(q0, qd0)
    qs, qds = [q0], [qd0]
    for _ in range(10_000):
        q, qd, done = brake.step(DT)
        qs.append(q)
        qds.append(qd)
        if done:
            return np.array(qs), np.array(qds)
    raise AssertionError("the brake never came to rest")


def test_time_to_rest_is_the_slowest_joints_stop_at_its_limit(model: ArmModel) -> None:
    brake = Brake(model, LIMITS)
    brake.start(Q_HOME, QD)
    expected = float(np.max(np.abs(QD))) / LIMITS.joint_accel_limit
    assert brake.time_to_rest == pytest.approx(expected, rel=1e-8)
    decel = brake.max_deceleration
    assert decel[3] == pytest.approx(LIMITS.joint_accel_limit, rel=1e-8)
    assert np.all(decel <= LIMITS.joint_accel_limit)
    # The others brake lower, in proportion to their speed.
    assert np.allclose(decel, np.abs(QD) / expected, rtol=1e-8)
    assert brake.synchronous and brake.within_limits
    _qs, qds = _run(brake, Q_HOME, QD)
    assert len(qds) - 1 == math.ceil(expected / DT - 1e-6)


def test_speed_falls_monotonically_to_zero_within_the_acceleration_limit(
    model: ArmModel,
) -> None:
    brake = Brake(model, LIMITS)
    _qs, qds = _run(brake, Q_HOME, QD)
    speeds = np.abs(qds)
    assert np.all(np.diff(speeds, axis=0) <= 0.0)
    assert np.array_equal(qds[-1], np.zeros(7))
    change = np.max(np.abs(np.diff(qds, axis=0)))
    assert change <= LIMITS.joint_accel_limit * DT
    assert change > 0.99 * LIMITS.joint_accel_limit * DT  # it does brake as hard as allowed


def test_the_command_limiter_passes_every_braking_cycle_unchanged(model: ArmModel) -> None:
    limiter = CommandLimiter(model, LIMITS)
    brake = Brake(model, LIMITS)
    qs, qds = _run(brake, Q_HOME, QD)
    prev = JointReference(qs[0], qds[0])
    for q, qd in zip(qs[1:], qds[1:], strict=True):
        ref = JointReference(q, qd)
        out, limited = limiter.limit(ref, prev, session_time=10.0, dt=DT)
        assert not limited and out is ref
        prev = ref


def test_joints_stop_on_the_line_with_trapezoidal_positions(model: ArmModel) -> None:
    brake = Brake(model, LIMITS)
    qs, qds = _run(brake, Q_HOME, QD)
    direction = QD / np.linalg.norm(QD)
    for q in qs:
        offset = q - Q_HOME
        assert np.allclose(offset, (offset @ direction) * direction, atol=1e-15)
    t_rest = brake.time_to_rest
    assert np.allclose(qs[-1], Q_HOME + 0.5 * QD * t_rest, atol=1e-15)
    assert np.array_equal(qs[-1], brake.stop_position)
    # Trapezoid on every cycle but the one that contains the stopping instant.
    steps = np.diff(qs, axis=0)
    trapezoid = 0.5 * (qds[1:] + qds[:-1]) * DT
    assert np.allclose(steps[:-1], trapezoid[:-1], rtol=0.0, atol=1e-15)
    # Further calls hold the rest.
    q, qd, done = brake.step(DT)
    assert done and np.array_equal(q, qs[-1]) and not qd.any()


def test_stops_inside_the_bound_when_the_joint_can(model: ArmModel) -> None:
    brake = Brake(model, LIMITS)
    upper = np.asarray(model.upper) - LIMITS.position_margin
    q0 = Q_HOME.copy()
    qd0 = QD.copy()
    qd0[0] = 1.2  # synchronous: 1.2 · 0.065 / 2 = 0.039 rad; alone at 20 rad/s²: 0.036 rad
    q0[0] = upper[0] - 0.037
    brake.start(q0, qd0)
    assert not brake.synchronous and brake.within_limits
    decel = brake.max_deceleration
    assert decel[0] <= LIMITS.joint_accel_limit
    assert decel[0] > np.abs(qd0[0]) / brake.time_to_rest  # harder than its synchronous share
    qs, qds = _run(brake, q0, qd0)
    assert np.all(qs[:, 0] <= upper[0])
    assert qs[-1, 0] == pytest.approx(upper[0], abs=1e-8)
    assert np.max(np.abs(np.diff(qds, axis=0))) <= LIMITS.joint_accel_limit * DT
    # The other joints are still on their common line.
    others = [1, 2, 3, 4, 6]
    ratio = (qs[-1, others] - q0[others]) / qd0[others]
    assert np.allclose(ratio, 0.5 * brake.time_to_rest, rtol=1e-12)


def test_reports_a_joint_that_cannot_stop_before_its_bound(model: ArmModel) -> None:
    brake = Brake(model, LIMITS)
    lower = np.asarray(model.lower) + LIMITS.position_margin
    q0 = Q_HOME.copy()
    q0[4] = lower[4] + 0.01
    qd0 = QD.copy()
    qd0[4] = -1.0  # needs 1/(2·20) = 0.025 rad at the limit: 0.015 rad too far
    brake.start(q0, qd0)
    assert not brake.within_limits
    assert brake.overshoot[4] == pytest.approx(0.015, rel=1e-6)
    assert np.count_nonzero(brake.overshoot) == 1
    assert np.all(brake.max_deceleration <= LIMITS.joint_accel_limit)  # never harder
    qs, _ = _run(brake, q0, qd0)
    assert qs[-1, 4] == pytest.approx(lower[4] - 0.015, rel=1e-6)


def test_at_rest_is_done_at_once_and_bad_input_is_refused(model: ArmModel) -> None:
    brake = Brake(model, LIMITS)
    with pytest.raises(RuntimeError):
        brake.step(DT)
    brake.start(Q_HOME, np.zeros(7))
    assert brake.time_to_rest == 0.0
    q, qd, done = brake.step(DT)
    assert done and np.array_equal(q, Q_HOME) and not qd.any()
    with pytest.raises(ValueError):
        brake.start(Q_HOME, np.full(7, math.nan))
    with pytest.raises(ValueError):
        brake.start(Q_HOME[:6], np.zeros(6))
    with pytest.raises(ValueError):
        brake.step(0.0)


def test_a_joint_whose_synchronous_stop_fits_keeps_the_common_line(model: ArmModel) -> None:
    """Near its bound, but the synchronous stop (0.9 · 0.065 / 2 = 0.029 rad) fits in the
    0.040 rad left: nothing changes for that joint."""
    brake = Brake(model, LIMITS)
    upper = np.asarray(model.upper) - LIMITS.position_margin
    q0 = Q_HOME.copy()
    q0[0] = upper[0] - 0.040
    brake.start(q0, QD)
    assert brake.synchronous and brake.within_limits
    qs, _ = _run(brake, q0, QD)
    np.testing.assert_allclose(qs[-1], q0 + 0.5 * QD * brake.time_to_rest, rtol=0, atol=1e-15)


def test_a_slow_joint_toward_its_upper_bound_stops_at_it(model: ArmModel) -> None:
    """0.6 rad/s toward the upper bound, 0.015 rad away: its synchronous stop (0.0195 rad)
    would cross it, its own limit needs 0.009 rad, so it stops at the bound."""
    brake = Brake(model, LIMITS)
    upper = np.asarray(model.upper) - LIMITS.position_margin
    q0, qd0 = Q_HOME.copy(), QD.copy()
    qd0[2] = 0.6
    q0[2] = upper[2] - 0.015
    brake.start(q0, qd0)
    assert not brake.synchronous and brake.within_limits
    qs, qds = _run(brake, q0, qd0)
    assert np.all(qs[:, 2] <= upper[2])
    assert qs[-1, 2] == pytest.approx(upper[2], abs=1e-8)
    assert np.max(np.abs(np.diff(qds, axis=0))) <= LIMITS.joint_accel_limit * DT


def test_the_overshoot_is_the_stopping_distance_at_the_limit_beyond_the_bound(
    model: ArmModel,
) -> None:
    """At 0.8 rad/s the joint needs 0.8² / (2 · 20) = 0.016 rad; 0.010 rad are left."""
    brake = Brake(model, LIMITS)
    lower = np.asarray(model.lower) + LIMITS.position_margin
    q0, qd0 = Q_HOME.copy(), QD.copy()
    q0[4], qd0[4] = lower[4] + 0.010, -0.8
    brake.start(q0, qd0)
    assert not brake.within_limits
    assert brake.overshoot[4] == pytest.approx(0.006, rel=1e-6)
    assert brake.max_deceleration[4] == pytest.approx(LIMITS.joint_accel_limit, rel=1e-6)
