"""Limit-aware time scaling: a DMP run far faster than the arm can follow keeps its path
and needs the joint-space clamps far less often than clipping alone, and still ends at
rest at its goal; with ``limits = "clip"`` it ends at rest at its goal too."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from egm_dmp.config import load_config
from egm_dmp.errors import ConfigError
from egm_dmp.offline import setups
from egm_dmp.offline import simulator as offline
from egm_dmp.robot.kinematics import ArmModel


@pytest.fixture(scope="module")
def arm_setup() -> tuple[Any, Any, np.ndarray]:
    model = ArmModel("right")
    setup = setups.daemon_setup(2)
    params = setup.params.with_start(*model.fk(setup.q_start))
    return model, params, setup.q_start


def _path_deviation(executed: np.ndarray, nominal: np.ndarray) -> float:
    """Largest distance from the executed positions to the nominal (densely sampled) ones."""
    gaps = np.linalg.norm(executed[:, None, :] - nominal[None, ::2, :], axis=2)
    return float(np.max(np.min(gaps, axis=1)))


def _run(arm_setup: Any, limits: str, speed_up: float, duration: float) -> Any:
    model, params, q0 = arm_setup
    config = load_config(data={"coupling": {"limits": limits}})
    return offline.simulate(
        params.with_tau(params.tau / speed_up),
        duration,
        substeps=1,
        arm=offline.JointArm(model, q0, config=config),
    )


def test_time_scaling_keeps_the_path_that_clipping_leaves(arm_setup) -> None:  # type: ignore[no-untyped-def]
    nominal = _run(arm_setup, "clip", 1.0, 8.0).y_c
    scaled = _run(arm_setup, "time_scale", 20.0, 6.0)
    clipped = _run(arm_setup, "clip", 20.0, 6.0)
    dev_scaled = _path_deviation(scaled.y_a, nominal)
    dev_clipped = _path_deviation(clipped.y_a, nominal)
    assert dev_scaled < 0.5 * dev_clipped
    for series in (scaled, clipped):  # both end at rest at the goal
        assert np.linalg.norm(series.y_a[-1] - series.goal_position) < 1e-6
        assert np.max(np.linalg.norm(series.v_a[-50:], axis=1)) < 1e-6
    assert scaled.tau_a[-1] == pytest.approx(scaled.tau, rel=1e-3)  # τ back to nominal


def test_limits_setting_is_validated() -> None:
    assert load_config(data={}).coupling.limits == "time_scale"
    assert load_config(data={"coupling": {"limits": "clip"}}).coupling.limits == "clip"
    with pytest.raises(ConfigError):
        load_config(data={"coupling": {"limits": "scale"}})
