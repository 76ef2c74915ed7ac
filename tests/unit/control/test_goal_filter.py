"""GoalFilter (egm_dmp.control.goal): the filtered goal a moved DMP goal follows."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egm_dmp.control.goal import SETTLE_ANGLE, GoalFilter
from egm_dmp.dmp import quaternion as quat

DT = 0.004
Q0 = quat.from_axis_angle([0.3, -0.5, 0.8], 0.7)


def _filter(t: float = 0.1) -> GoalFilter:
    f = GoalFilter(t)
    f.reset([0.4, -0.2, 0.2], Q0)
    return f


def test_reset_is_at_rest_on_the_pose() -> None:
    f = _filter()
    assert not f.moving and not f.step(DT)
    assert np.array_equal(f.position, [0.4, -0.2, 0.2])
    assert np.array_equal(f.orientation, Q0)
    assert np.array_equal(f.target_orientation, Q0)


def test_position_is_the_exact_first_order_response() -> None:
    t_c = 0.1
    f = _filter(t_c)
    start = f.position
    target = start + np.array([0.05, -0.02, 0.03])
    f.set_target(target, None)
    assert f.moving
    for k in range(1, 101):
        f.step(DT)
        expected = target + (start - target) * math.exp(-k * DT / t_c)
        assert np.allclose(f.position, expected, atol=1e-14)
    # The orientation was not commanded: unchanged.
    assert np.array_equal(f.orientation, Q0)


def test_orientation_follows_the_geodesic_with_the_same_time_constant() -> None:
    t_c = 0.1
    f = _filter(t_c)
    axis = np.array([0.0, 0.6, 0.8])
    target = quat.multiply(quat.from_axis_angle(axis, 0.3), Q0)
    f.set_target(None, target)
    for k in range(1, 101):
        f.step(DT)
        remaining = 0.3 * math.exp(-k * DT / t_c)
        # On the great circle: the remaining rotation is about the same world axis.
        rot = quat.difference(target, f.orientation)
        assert np.linalg.norm(rot) == pytest.approx(remaining, rel=1e-9, abs=1e-12)
        assert np.allclose(rot / np.linalg.norm(rot), axis, atol=1e-9)
        assert np.linalg.norm(f.orientation) == pytest.approx(1.0, abs=1e-15)


def test_a_target_of_the_other_sign_takes_the_short_way() -> None:
    f = _filter()
    target = quat.multiply(quat.from_axis_angle([1.0, 0.0, 0.0], 0.2), Q0)
    f.set_target(None, -target)  # the same orientation as `target`
    assert float(f.target_orientation @ f.orientation) > 0.0
    previous = 0.2
    while f.step(DT):
        now = float(np.linalg.norm(quat.difference(f.orientation, f.target_orientation)))
        assert now < previous  # never the long way round (2π − 0.2)
        previous = now
    assert np.array_equal(f.orientation, f.target_orientation)
    assert quat.so3_angle(f.orientation, target) < 1e-7


def test_settles_exactly_on_the_target_and_stops_moving() -> None:
    f = _filter(0.05)
    p_t = np.array([0.45, -0.15, 0.25])
    q_t = quat.multiply(quat.from_axis_angle([0.0, 0.0, 1.0], -0.4), Q0)
    f.set_target(p_t, q_t)
    steps = 0
    while f.step(DT):
        steps += 1
        assert steps < 10_000
    # exp(-t/T) from 0.4 rad to 1e-9 rad: about ln(4e8) T.
    assert steps * DT == pytest.approx(math.log(0.4 / SETTLE_ANGLE) * 0.05, rel=0.05)
    assert not f.moving
    assert np.array_equal(f.position, p_t) and np.array_equal(f.position, f.target_position)
    assert np.array_equal(f.orientation, f.target_orientation)
    assert np.allclose(f.orientation, q_t, atol=1e-15)


def test_a_new_target_while_moving_continues_from_the_filtered_goal() -> None:
    f = _filter()
    f.set_target(f.position + np.array([0.1, 0.0, 0.0]), None)
    for _ in range(10):
        f.step(DT)
    here = f.position
    f.set_target(here - np.array([0.0, 0.05, 0.0]), None)
    f.step(DT)
    # No jump: one step moves the goal by a fraction a of the remaining error only.
    a = 1.0 - math.exp(-DT / 0.1)
    remaining = np.array([0.0, -0.05, 0.0])
    assert np.allclose(f.position - here, a * remaining, atol=1e-15)


def test_zero_time_constant_jumps_at_the_next_step() -> None:
    f = _filter(0.0)
    q_t = quat.from_axis_angle([1.0, 0.0, 0.0], 1.0)
    f.set_target([0.0, 0.0, 0.0], q_t)
    assert f.moving
    assert not f.step(DT)
    assert np.array_equal(f.position, np.zeros(3))
    assert np.allclose(f.orientation, q_t, atol=1e-15)


def test_bad_input_is_refused_and_leaves_the_target() -> None:
    with pytest.raises(ValueError):
        GoalFilter(-1.0)
    with pytest.raises(ValueError):
        GoalFilter(math.nan)
    f = _filter()
    with pytest.raises(ValueError):
        f.set_target([0.0, math.nan, 0.0], None)
    with pytest.raises(ValueError):
        f.set_target(None, [1.0, 1.0, 0.0, 0.0])
    assert not f.moving
    assert np.array_equal(f.target_position, [0.4, -0.2, 0.2])
    f.set_target([0.5, -0.2, 0.2], None)
    with pytest.raises(ValueError):
        f.step(0.0)


def test_a_fresh_filter_is_not_moving() -> None:
    f = GoalFilter(0.1)
    assert not f.moving and not f.step(DT)


def test_sign_alignment_uses_the_whole_dot_product() -> None:
    """Random pairs with all four components non-zero: the target keeps its sign when
    its dot product with the filtered goal is positive, and is negated when negative."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        q, target = (quat.normalize(rng.normal(size=4)) for _ in range(2))
        f = GoalFilter(0.1)
        f.reset([0.4, -0.2, 0.2], q)
        f.set_target(None, target)
        sign = 1.0 if float(q @ target) >= 0.0 else -1.0
        np.testing.assert_allclose(f.target_orientation, sign * target, rtol=0.0, atol=1e-15)
        assert float(f.target_orientation @ f.orientation) >= 0.0


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_position_step_along_any_axis_above_the_threshold_moves(axis: int) -> None:
    f = _filter()
    target = np.array([0.4, -0.2, 0.2])
    target[axis] += 3e-9  # three times the settle distance
    f.set_target(target, None)
    assert f.moving


@pytest.mark.parametrize("axis", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
def test_the_settle_angle_is_the_rotation_angle_from_any_pose(axis: list[float]) -> None:
    """Tiny rotations either side of the settle angle, from a pose whose quaternion has
    four equal components, so that every term of the angle's formula counts."""
    q0 = np.full(4, 0.5)
    for angle, moving in ((1.5 * SETTLE_ANGLE, True), (0.8 * SETTLE_ANGLE, False)):
        f = GoalFilter(0.1)
        f.reset([0.4, -0.2, 0.2], q0)
        f.set_target(None, quat.multiply(quat.from_axis_angle(axis, angle), q0))
        assert f.moving is moving, (axis, angle)
