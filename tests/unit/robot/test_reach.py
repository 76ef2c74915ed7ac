"""check_reachable (egm_dmp.robot.reach): is a goal pose reachable within the joint limits?"""

from __future__ import annotations

import math

import numpy as np
import pytest

from egm_dmp.config import LimitsConfig
from egm_dmp.dmp import quaternion as quat
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel
from egm_dmp.robot.reach import check_reachable

LIMITS = LimitsConfig()
TOL_P, TOL_O = 1e-3, 1e-2


@pytest.fixture(scope="module", params=["right", "left"])
def model(request: pytest.FixtureRequest) -> ArmModel:
    return ArmModel(request.param)


def _bounds(model: ArmModel) -> tuple[np.ndarray, np.ndarray]:
    return model.lower + LIMITS.position_margin, model.upper - LIMITS.position_margin


def _assert_solves(model: ArmModel, result, position, orientation) -> None:  # type: ignore[no-untyped-def]
    assert result.ok and result.reason == "ok"
    assert result.q is not None
    lower, upper = _bounds(model)
    assert np.all(result.q >= lower) and np.all(result.q <= upper)
    p, o = model.fk(result.q)
    assert np.linalg.norm(p - position) <= TOL_P
    assert quat.so3_angle(o, orientation) <= TOL_O
    assert result.error_position == pytest.approx(np.linalg.norm(p - position), abs=1e-12)


def test_a_pose_of_the_arm_is_reachable_from_a_nearby_seed(model: ArmModel) -> None:
    rng = np.random.default_rng(7)
    lower, upper = _bounds(model)
    for _ in range(20):
        q = rng.uniform(lower, upper)  # anywhere in the range
        position, orientation = model.fk(q)
        seed = np.clip(q + rng.normal(scale=0.1, size=7), lower, upper)
        result = check_reachable(model, position, orientation, seed, LIMITS)
        _assert_solves(model, result, position, orientation)


def test_a_working_pose_is_reachable_from_the_home_pose(model: ArmModel) -> None:
    rng = np.random.default_rng(8)
    lower, upper = _bounds(model)
    home = np.array(HOME_CONFIGURATION[model.side])
    for _ in range(20):
        q = np.clip(home + rng.uniform(-0.8, 0.8, size=7), lower, upper)
        position, orientation = model.fk(q)
        result = check_reachable(model, position, -orientation, home, LIMITS)  # either sign
        _assert_solves(model, result, position, orientation)


def test_a_point_two_metres_away_is_unreachable(model: ArmModel) -> None:
    home = np.array(HOME_CONFIGURATION[model.side])
    position, orientation = model.fk(home)
    far = position + np.array([2.0, 0.0, 0.0])
    result = check_reachable(model, far, orientation, home, LIMITS)
    assert not result.ok and result.reason == "unreachable" and result.q is None
    # The best attempt is as far as an arm of about half a metre leaves it.
    assert 1.0 < result.error_position < 2.0


def test_a_pose_reachable_only_outside_the_limits_is_refused(model: ArmModel) -> None:
    # The elbow (chain joint 4, ABB axis 3) bent beyond its limit brings the wrist
    # closer to the shoulder than any elbow angle in the range does.
    home = np.array(HOME_CONFIGURATION[model.side])
    q = home.copy()
    q[3] = model.upper[3] + 0.6
    position, orientation = model.fk(q)
    result = check_reachable(model, position, orientation, home, LIMITS)
    assert not result.ok and result.reason == "joint_limits" and result.q is None
    assert result.error_position > TOL_P or result.error_orientation > TOL_O
    # From anywhere in the range: refused.
    rng = np.random.default_rng(9)
    lower, upper = _bounds(model)
    for _ in range(5):
        seed = rng.uniform(lower, upper)
        assert not check_reachable(model, position, orientation, seed, LIMITS).ok
    # The same elbow just inside the range: accepted.
    q[3] = model.upper[3] - LIMITS.position_margin - 0.01
    position, orientation = model.fk(q)
    _assert_solves(
        model, check_reachable(model, position, orientation, home, LIMITS), position, orientation
    )


def test_a_seed_outside_the_range_still_gives_a_solution_inside(model: ArmModel) -> None:
    home = np.array(HOME_CONFIGURATION[model.side])
    position, orientation = model.fk(home)
    seed = home.copy()
    seed[3] = model.upper[3] + 0.01  # measured joints may be a little beyond the margin
    result = check_reachable(model, position, orientation, seed, LIMITS)
    _assert_solves(model, result, position, orientation)


def test_bad_input_is_refused(model: ArmModel) -> None:
    home = np.array(HOME_CONFIGURATION[model.side])
    position, orientation = model.fk(home)
    with pytest.raises(ValueError):
        check_reachable(model, [0.0, math.nan, 0.0], orientation, home, LIMITS)
    with pytest.raises(ValueError):
        check_reachable(model, position, [1.0, 1.0, 0.0, 0.0], home, LIMITS)
    with pytest.raises(ValueError):
        check_reachable(model, position, orientation, home[:6], LIMITS)
