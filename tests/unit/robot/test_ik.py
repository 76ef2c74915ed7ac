"""Acceleration-level IK: task realisation, bounded output near singularities, clamps."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from egm_dmp.dmp.quaternion import difference
from egm_dmp.errors import ConfigError, SafetyLimitExceeded
from egm_dmp.robot.ik import IkConfig, JointReference, ik_step
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

DT = 0.004
CONFIG = IkConfig()


@pytest.fixture(scope="module")
def arm() -> ArmModel:
    return ArmModel("right")


def scaled(x: np.ndarray, length: float = CONFIG.characteristic_length) -> np.ndarray:
    out = np.array(x, dtype=np.float64)
    out[3:] *= length
    return out


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("damping_max", 0.0),
        ("singular_threshold", -1.0),
        ("characteristic_length", math.nan),
        ("posture_gain", -0.1),
        ("limit_gain", math.inf),
        ("limit_margin", 0.6),
        ("speed_scale", 0.0),
        ("speed_scale", 1.5),
        ("posture_damping", "fast"),
    ],
)
def test_config_rejects_bad_values(field: str, value: object) -> None:
    with pytest.raises(ConfigError) as info:
        dataclasses.replace(CONFIG, **{field: value})  # type: ignore[arg-type]
    assert info.value.field == f"ik.{field}"


def test_task_acceleration_is_realised(arm: ArmModel) -> None:
    rng = np.random.default_rng(0)
    q_home = HOME_CONFIGURATION["right"]
    for _ in range(20):
        q = q_home + rng.uniform(-0.2, 0.2, 7)
        ref = JointReference(q, rng.uniform(-0.5, 0.5, 7))
        xdd = rng.uniform(-3.0, 3.0, 6)
        result = ik_step(arm, CONFIG, ref, xdd, DT, q_home + rng.uniform(-0.5, 0.5, 7))
        assert result.damping == 0.0 and result.sigma_min > CONFIG.singular_threshold
        jac, drift = arm.task_terms(ref.q, ref.qd)
        np.testing.assert_allclose(jac @ result.qdd + drift, xdd, atol=1e-9)


def test_null_space_does_not_disturb_task(arm: ArmModel) -> None:
    q_home = HOME_CONFIGURATION["right"]
    ref = JointReference(q_home + 0.1, np.full(7, 0.2))
    xdd = np.array([0.5, -0.2, 0.1, 0.3, 0.0, -0.4])
    no_posture = dataclasses.replace(CONFIG, posture_gain=0.0, posture_damping=0.0, limit_gain=0.0)
    strong = dataclasses.replace(CONFIG, posture_gain=50.0, posture_damping=10.0, limit_gain=500.0)
    a = ik_step(arm, no_posture, ref, xdd, DT, q_home).qdd
    b = ik_step(arm, strong, ref, xdd, DT, q_home - 0.5).qdd
    assert np.linalg.norm(a - b) > 1.0  # the null-space term is active...
    jac = arm.jacobian(ref.q)
    np.testing.assert_allclose(jac @ (a - b), 0.0, atol=1e-9)  # ...but invisible to the task


def self_motion(arm: ArmModel, q: np.ndarray, distance: float) -> np.ndarray:
    """Walk ``distance`` [rad] along the Jacobian null space: the TCP pose does not change."""
    direction = None
    for _ in range(100):
        null = np.linalg.svd(arm.jacobian(q))[2][-1]
        if direction is not None and null @ direction < 0.0:
            null = -null
        direction = null
        q = q + (distance / 100.0) * null
    return q


def test_null_space_moves_posture_while_tcp_holds(arm: ArmModel) -> None:
    q_pref = HOME_CONFIGURATION["right"]
    ref = JointReference.at_rest(self_motion(arm, q_pref, 0.5))
    position0, quat0 = arm.fk(ref.q)
    np.testing.assert_allclose(position0, arm.fk(q_pref)[0], atol=1e-3)
    config = dataclasses.replace(CONFIG, posture_gain=25.0, posture_damping=10.0)
    start = np.linalg.norm(ref.q - q_pref)
    for _ in range(500):
        # Cartesian hold: a stiff PD on the TCP pose keeps the integration drift out.
        position, quat = arm.fk(ref.q)
        linear, angular = arm.twist(ref.q, ref.qd)
        xdd = np.concatenate(
            [
                400.0 * (position0 - position) - 40.0 * linear,
                400.0 * difference(quat0, quat) - 40.0 * angular,
            ]
        )
        ref = ik_step(arm, config, ref, xdd, DT, q_pref).ref
    assert np.linalg.norm(ref.q - q_pref) < 0.1 * start
    assert np.linalg.norm(arm.fk(ref.q)[0] - position0) < 1e-3
    assert abs(float(arm.fk(ref.q)[1] @ quat0)) > math.cos(0.005)


def test_integrated_reference_follows_constant_acceleration(arm: ArmModel) -> None:
    ref = JointReference.at_rest(HOME_CONFIGURATION["right"])
    position0, _ = arm.fk(ref.q)
    acc = np.array([0.4, -0.3, 0.5])
    steps = 50
    for _ in range(steps):
        ref = ik_step(arm, CONFIG, ref, np.concatenate([acc, np.zeros(3)]), DT, ref.q).ref
    # Semi-implicit Euler from rest: Δx = a T² N (N + 1) / 2, up to O(T) kinematic error.
    expected = acc * DT**2 * steps * (steps + 1) / 2.0
    np.testing.assert_allclose(arm.fk(ref.q)[0] - position0, expected, rtol=0.02, atol=2e-5)
    linear, angular = arm.twist(ref.q, ref.qd)
    np.testing.assert_allclose(linear, acc * steps * DT, rtol=0.02, atol=1e-4)
    assert np.linalg.norm(angular) < 5e-3


def dls_gain_bound(config: IkConfig) -> float:
    """sup over σ of σ / (σ² + λ(σ)²) for the damping schedule of ik.py."""
    sigma = np.linspace(1e-9, 2.0 * config.singular_threshold, 20001)
    lam2 = np.where(
        sigma < config.singular_threshold,
        config.damping_max**2 * (1.0 - (sigma / config.singular_threshold) ** 2),
        0.0,
    )
    return float(np.max(sigma / (sigma**2 + lam2)))


def test_bounded_joint_acceleration_at_singularity(arm: ArmModel) -> None:
    config = dataclasses.replace(CONFIG, posture_gain=0.0, posture_damping=0.0, limit_gain=0.0)
    bound = dls_gain_bound(config)
    rng = np.random.default_rng(1)
    stretched = np.zeros(7)  # all zero: the arm is straight, σ_min = 0
    worst = 0.0
    for k in range(200):
        q = stretched + (rng.uniform(-1e-3, 1e-3, 7) if k else 0.0)
        ref = JointReference(q, rng.uniform(-0.2, 0.2, 7))
        xdd = rng.normal(size=6)
        xdd *= 10.0 / np.linalg.norm(xdd)
        result = ik_step(arm, config, ref, xdd, DT, q)
        assert result.sigma_min < 0.01 and result.damping > 0.0
        _, drift = arm.task_terms(ref.q, ref.qd)
        task = float(np.linalg.norm(scaled(xdd - drift, config.characteristic_length)))
        ratio = float(np.linalg.norm(result.qdd)) / task
        assert ratio <= bound * (1.0 + 1e-9)
        worst = max(worst, ratio)
    # An undamped pseudo-inverse would amplify by 1/σ_min > 100 here.
    assert worst < 25.0


def test_speed_clamp_keeps_direction(arm: ArmModel) -> None:
    ref = JointReference(HOME_CONFIGURATION["right"], 0.9 * arm.velocity_limit)
    xdd = np.array([200.0, -100.0, 50.0, 0.0, 0.0, 0.0])
    result = ik_step(arm, CONFIG, ref, xdd, DT, ref.q)
    unclamped = ref.qd + result.qdd * DT
    assert result.saturated
    ratios = np.abs(result.ref.qd) / arm.velocity_limit
    assert ratios.max() == pytest.approx(1.0)
    np.testing.assert_allclose(
        result.ref.qd / np.linalg.norm(result.ref.qd),
        unclamped / np.linalg.norm(unclamped),
        atol=1e-12,
    )


def test_position_clamp_stops_at_margin(arm: ArmModel) -> None:
    upper = arm.upper - CONFIG.limit_margin
    q = HOME_CONFIGURATION["right"].copy()
    q[3] = upper[3] - 1e-4
    qd = np.zeros(7)
    qd[3] = 1.0  # towards the limit
    result = ik_step(arm, CONFIG, JointReference(q, qd), np.zeros(6), DT, q)
    assert result.saturated
    assert result.ref.q[3] == pytest.approx(upper[3])
    assert result.ref.qd[3] == 0.0


def test_reference_outside_margin_does_not_jump(arm: ArmModel) -> None:
    q = HOME_CONFIGURATION["right"].copy()
    q[1] = arm.lower[1] + 0.01  # inside the hard limit, outside the margin
    ref = JointReference(q, np.zeros(7))
    result = ik_step(arm, CONFIG, ref, np.zeros(6), DT, q)
    assert abs(result.ref.q[1] - q[1]) <= arm.velocity_limit[1] * DT
    assert result.ref.q[1] >= q[1] - 1e-15


def test_rejects_non_finite_input_and_bad_dt(arm: ArmModel) -> None:
    ref = JointReference.at_rest(HOME_CONFIGURATION["right"])
    with pytest.raises(SafetyLimitExceeded):
        ik_step(arm, CONFIG, ref, np.array([np.nan, 0, 0, 0, 0, 0]), DT, ref.q)
    for dt in (0.0, -DT, math.inf, math.nan):
        with pytest.raises(ConfigError):
            ik_step(arm, CONFIG, ref, np.zeros(6), dt, ref.q)


finite = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(
    u_q=st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7),
    u_qd=st.lists(finite, min_size=7, max_size=7),
    u_x=st.lists(finite, min_size=6, max_size=6),
    magnitude=st.sampled_from([0.0, 1.0, 30.0, 1e3, 1e5]),
    dt=st.floats(0.001, 0.02),
    speed_scale=st.floats(0.1, 1.0),
)
def test_outputs_always_within_limits(
    arm: ArmModel,
    u_q: list[float],
    u_qd: list[float],
    u_x: list[float],
    magnitude: float,
    dt: float,
    speed_scale: float,
) -> None:
    config = dataclasses.replace(CONFIG, speed_scale=speed_scale)
    lo = arm.lower + config.limit_margin
    hi = arm.upper - config.limit_margin
    vmax = speed_scale * arm.velocity_limit
    ref = JointReference(lo + np.array(u_q) * (hi - lo), np.array(u_qd) * vmax)
    result = ik_step(arm, config, ref, np.array(u_x) * magnitude, dt, HOME_CONFIGURATION["right"])
    q, qd = result.ref.q, result.ref.qd
    assert np.isfinite(q).all() and np.isfinite(qd).all() and np.isfinite(result.qdd).all()
    assert (q >= lo - 1e-12).all() and (q <= hi + 1e-12).all()
    assert (np.abs(qd) <= vmax * (1.0 + 1e-12)).all()
    if not result.saturated:
        np.testing.assert_allclose(q, ref.q + qd * dt, atol=1e-15)
        np.testing.assert_allclose(qd, ref.qd + result.qdd * dt, atol=1e-12)
