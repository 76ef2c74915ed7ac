"""Identities and edge cases of egm_dmp.dmp.quaternion (w-first, d = 2 Im log on H minus -1)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.orientation_forms import batch_continuous, batch_log_difference

finite = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
axes = st.tuples(finite, finite, finite).filter(lambda v: math.hypot(*v) > 1e-3)
quaternions = (
    st.tuples(finite, finite, finite, finite)
    .filter(lambda v: math.sqrt(sum(c * c for c in v)) > 1e-3)
    .map(lambda v: quat.normalize(np.array(v)))
)
# Rotation angles up to 2π − 1e-6 (the removed point −1 excluded), so > π is included.
angles = st.floats(min_value=0.0, max_value=2.0 * math.pi - 1e-6)


def close_modulo_sign(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return min(float(np.max(np.abs(a - b))), float(np.max(np.abs(a + b)))) <= tol


@given(quaternions, quaternions, quaternions)
def test_product_is_associative(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> None:
    left = quat.multiply(quat.multiply(a, b), c)
    right = quat.multiply(a, quat.multiply(b, c))
    np.testing.assert_allclose(left, right, atol=1e-14)


@given(quaternions)
def test_conjugate_is_inverse(q: np.ndarray) -> None:
    np.testing.assert_allclose(quat.multiply(q, quat.conjugate(q)), quat.IDENTITY, atol=1e-15)
    np.testing.assert_allclose(quat.multiply(quat.conjugate(q), q), quat.IDENTITY, atol=1e-15)


@given(axes, angles)
def test_difference_of_conjugate_is_negated(axis: tuple[float, ...], angle: float) -> None:
    q = quat.from_axis_angle(axis, angle)
    np.testing.assert_allclose(
        quat.log_difference(quat.conjugate(q)), -quat.log_difference(q), atol=1e-12
    )


@given(axes, angles)
def test_exp_inverts_log_beyond_pi(axis: tuple[float, ...], angle: float) -> None:
    q = quat.from_axis_angle(axis, angle)
    d = quat.log_difference(q)
    # The norm is the rotation angle along the S³ path, up to 2π (not wrapped at π).
    assert abs(float(np.linalg.norm(d)) - angle) < 1e-9
    np.testing.assert_allclose(quat.exp_difference(d), q, atol=1e-12)  # exact sign


@given(quaternions)
def test_difference_is_not_sign_invariant_but_so3_angle_is(q: np.ndarray) -> None:
    d_plus = float(np.linalg.norm(quat.log_difference(q)))
    d_minus = float(np.linalg.norm(quat.log_difference(-q)))
    assert abs(d_plus + d_minus - 2.0 * math.pi) < 1e-9
    assert abs(quat.so3_angle(q, quat.IDENTITY) - quat.so3_angle(-q, quat.IDENTITY)) < 1e-12


@given(quaternions)
def test_matrix_round_trip_modulo_sign(q: np.ndarray) -> None:
    r = quat.to_matrix(q)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    assert abs(np.linalg.det(r) - 1.0) < 1e-13
    back = quat.from_matrix(r)
    assert back[0] >= 0.0
    assert close_modulo_sign(back, q, 1e-12)


@given(quaternions, axes, st.floats(min_value=1e-4, max_value=1e-2))
def test_integration_matches_demo_velocity_formula(
    q: np.ndarray, axis: tuple[float, ...], h: float
) -> None:
    # Frame consistency: a constant world-frame ω, integrated forwards and backwards,
    # is recovered by the demo-velocity formula ω = d(q_{k+1} q̄_{k−1}) / (2h).
    omega = 3.0 * np.asarray(axis) / np.linalg.norm(axis)
    q_next = quat.integrate_angular_velocity(q, omega, h)
    q_prev = quat.integrate_angular_velocity(q, omega, -h)
    np.testing.assert_allclose(quat.difference(q_next, q_prev) / (2.0 * h), omega, atol=1e-8)
    # Left multiplication: the rotation is applied in the world frame.
    r_next = quat.to_matrix(q_next) @ quat.to_matrix(q).T
    np.testing.assert_allclose(r_next, quat.to_matrix(quat.exp_difference(omega * h)), atol=1e-12)


@given(axes, st.floats(min_value=1e-15, max_value=1e-5))
def test_near_identity(axis: tuple[float, ...], angle: float) -> None:
    q = quat.from_axis_angle(axis, angle)
    d = quat.log_difference(q)
    assert np.all(np.isfinite(d))
    assert abs(float(np.linalg.norm(d)) - angle) <= 1e-12 * max(1.0, angle)
    np.testing.assert_allclose(quat.exp_difference(d), q, atol=1e-15)
    np.testing.assert_array_equal(quat.log_difference(quat.IDENTITY), np.zeros(3))


@given(axes, st.floats(min_value=-1e-6, max_value=1e-6))
def test_near_pi_is_continuous(axis: tuple[float, ...], offset: float) -> None:
    q = quat.from_axis_angle(axis, math.pi + offset)
    d = quat.log_difference(q)
    a = np.asarray(axis) / np.linalg.norm(axis)
    np.testing.assert_allclose(d, (math.pi + offset) * a, atol=1e-9)


@settings(max_examples=200)
@given(axes, st.floats(min_value=0.0, max_value=1e-3))
def test_near_minus_one_is_finite_bounded_and_repelling(
    axis: tuple[float, ...], delta: float
) -> None:
    q = quat.from_axis_angle(axis, 2.0 * math.pi - delta) if delta > 0 else -quat.IDENTITY
    d = quat.log_difference(q)
    assert np.all(np.isfinite(d))
    assert float(np.linalg.norm(d)) <= 2.0 * math.pi
    # A spring −k d, integrated for one step, moves the state away from −1 (w grows).
    q_next = quat.integrate_angular_velocity(q, -10.0 * d, 1e-3)
    assert np.all(np.isfinite(q_next))
    assert q_next[0] > q[0]


def test_exactly_minus_one_uses_the_fallback_axis() -> None:
    d = quat.log_difference(-quat.IDENTITY, fallback_axis=np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(d, [0.0, 2.0 * math.pi, 0.0])
    np.testing.assert_allclose(batch_log_difference(-quat.IDENTITY[None, :]), [[2 * math.pi, 0, 0]])


@given(st.integers(min_value=0, max_value=2**31 - 1), st.floats(min_value=0.5, max_value=1.95))
def test_make_continuous_undoes_flips(seed: int, turns: float) -> None:
    rng = np.random.default_rng(seed)
    angles_ = np.linspace(0.0, turns * math.pi, 200)
    path = np.array([quat.from_axis_angle([0.2, -0.5, 1.0], a) for a in angles_])
    flipped = path * rng.choice([-1.0, 1.0], size=(200, 1))
    fixed = quat.make_continuous(flipped)
    sign = 1.0 if flipped[0] @ path[0] > 0 else -1.0
    np.testing.assert_allclose(fixed, sign * path, atol=1e-15)
    np.testing.assert_array_equal(batch_continuous(flipped), fixed)


@given(quaternions, quaternions)
def test_batch_log_difference_matches_scalar(a: np.ndarray, b: np.ndarray) -> None:
    q = np.vstack([a, b, quat.multiply(a, b)])
    expected = np.array([quat.log_difference(row) for row in q])
    np.testing.assert_allclose(batch_log_difference(q), expected, atol=1e-12)
