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
    scaled = _run(arm_setup, "time_scale", 20.0, 12.0)
    clipped = _run(arm_setup, "clip", 20.0, 12.0)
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


def _drive_with_telemetry(limits: str, speed_scale: float) -> tuple[np.ndarray, np.ndarray, Any]:
    """One arm's cycle, hand-driven against an arm that follows every reference: the
    limit ratios and bound codes of the telemetry, and the speeds sent."""
    from egm_dmp.control.cycle import ControlCycle, Feedback
    from egm_dmp.control.telemetry import LAYOUT, Mode

    model = ArmModel("right")
    setup = setups.daemon_setup(2)
    config = load_config(
        data={"limits": {"joint_speed_scale": speed_scale}, "coupling": {"limits": limits}}
    )
    control = ControlCycle(model, config, setup.params)
    q = setup.q_start.copy()
    control.start_session(Feedback(q, 0.0, 0))
    ratios, bounds, speeds = [], [], []
    for tick in range(1, 1500):
        mode = Mode.HOLDING if tick < 50 else Mode.RUNNING
        res = control.cycle(Feedback(q, tick * 0.004, tick), mode)
        ratios.append(control.telemetry[LAYOUT.slice("limit_ratio")].copy())
        bounds.append(control.telemetry[LAYOUT.index("limit_bound")])
        speeds.append(res.qd_ref / control.limiter._vmax)
        q = res.q_ref
    return np.array(ratios), np.array(bounds), (np.array(speeds), control)


@pytest.mark.parametrize("limits", ["time_scale", "clip"])
def test_telemetry_carries_the_limit_ratios_and_the_binding_bound(limits: str) -> None:
    from egm_dmp.control.telemetry import LAYOUT
    from egm_dmp.record.reader import _TelemetryDecoder
    from egm_dmp.record.writer import TelemetryEncoder

    ratios, bounds, (speeds, control) = _drive_with_telemetry(limits, 0.05)
    # The IK's reference before the clamps: at least what was sent, equal when unclamped.
    sent = np.max(np.abs(speeds), axis=1)
    assert np.all(ratios[:, 0] >= sent - 1e-12)
    if limits == "time_scale":
        np.testing.assert_allclose(ratios[:, 0], sent, rtol=1e-12)
    else:
        assert np.max(ratios[:, 0]) > 1.0  # what the clamps cut
    assert np.all(ratios[:49] == 0.0) and np.all(bounds[:49] == 0.0)  # holding
    assert set(np.unique(bounds)) <= {0.0, 1.0, 2.0}
    assert np.any(bounds == 1.0)  # the speed limit binds at 0.05 of the URDF speeds
    # Through the session log's encoding and back.
    row = _TelemetryDecoder(LAYOUT).decode(TelemetryEncoder(LAYOUT).encode(control.telemetry))
    np.testing.assert_array_equal(row[LAYOUT.slice("limit_ratio")], ratios[-1])
    assert row[LAYOUT.index("limit_bound")] == bounds[-1]
    if limits == "time_scale":
        assert np.max(ratios[:, 0]) <= 1.0 + 1e-9
        # The clamps rarely act: the time scale keeps the reference within the limits.
        assert control.limiter_clamps < 20


@pytest.mark.parametrize("limits", ["time_scale", "clip"])
def test_every_duration_down_to_a_twentieth_ends_at_rest_at_the_goal(
    arm_setup, limits: str
) -> None:  # type: ignore[no-untyped-def]
    """From the demonstration's own speed down to 0.05 of its duration: however hard the
    limits bind, the arm comes to rest at the goal (no limit cycle)."""
    for speed_up in (1.0, 2.0, 5.0, 10.0, 20.0):
        series = _run(arm_setup, limits, speed_up, 12.0)
        final = np.linalg.norm(series.y_a[-1] - series.goal_position)
        assert final < 1e-6, (limits, speed_up, final)
        tail = np.linalg.norm(series.v_a[-250:], axis=1)
        assert np.max(tail) < 1e-6, (limits, speed_up)


@pytest.mark.parametrize("limits", ["time_scale", "clip"])
def test_a_goal_moved_beyond_the_limits_is_absorbed_by_slowing_down(limits: str) -> None:
    """A goal moved by 20 cm and 0.5 rad mid-movement under tight limits: with the time
    scaling the joint reference stays within them (1 % for the cycle the goal moved in, which
    the one-cycle-late law cannot foresee), with clipping it does not (725 clamps); both
    reach the moved goal."""
    from egm_dmp.control.cycle import ControlCycle, Feedback
    from egm_dmp.control.telemetry import LAYOUT, Mode
    from egm_dmp.dmp import quaternion as quat

    model = ArmModel("right")
    setup = setups.daemon_setup(2)
    config = load_config(
        data={
            "limits": {"joint_speed_scale": 0.1, "joint_accel_limit": 2.0},
            "coupling": {"limits": limits},
        }
    )
    control = ControlCycle(model, config, setup.params)
    q = setup.q_start.copy()
    control.start_session(Feedback(q, 0.0, 0))
    goal_p = setup.params.goal_position + np.array([0.0, 0.2, 0.0])
    goal_q = quat.multiply(
        quat.from_axis_angle([0.0, 0.0, 1.0], 0.5), setup.params.goal_orientation
    )
    peak = 0.0
    for tick in range(1, 6000):
        if tick == 300:
            control.move_goal(goal_p, goal_q)
        mode = Mode.HOLDING if tick < 50 else Mode.RUNNING
        res = control.cycle(Feedback(q, tick * 0.004, tick), mode)
        q = res.q_ref
        if tick > 300:
            peak = max(peak, float(control.telemetry[LAYOUT.slice("limit_ratio")].max()))
    y, q_tool = model.fk(q)
    assert np.linalg.norm(y - goal_p) < 1e-4
    assert quat.so3_angle(q_tool, goal_q) < 1e-3
    assert control.limiter_clamps == control.safety_events  # no fault hold
    if limits == "time_scale":
        assert peak <= 1.01
        assert control.limiter_clamps <= 2
    else:
        assert peak > 1.01 and control.limiter_clamps > 100


@pytest.mark.parametrize("speed_up", [4.0, 10.0])
def test_a_start_far_beyond_the_limits_slows_down_without_running_away(speed_up: float) -> None:
    """Setup 2 from the home pose at 4x and 10x its speed: the first cycles ask for 20 times
    the acceleration limit and more, the limiter ramps the command in, and the reference
    lags the DMP, so part of its speed is the PD's catch-up, which τ_a does not brake.
    Counting that part as the DMP's made the law see its own braking as acceleration still
    to come: τ_a's limits term ran to 3800 (4x) and 10500 (10x) within 0.1 s, and the arm
    came within 1 mm of the goal only after 8.7 s and 8.5 s (now 2.9 s and 2.8 s)."""
    from egm_dmp.control.cycle import ControlCycle, Feedback
    from egm_dmp.control.telemetry import Mode
    from egm_dmp.offline.setups import setup2
    from egm_dmp.robot.kinematics import HOME_CONFIGURATION

    model = ArmModel("right")
    params = setup2().params
    params = params.with_tau(params.tau / speed_up)
    control = ControlCycle(model, load_config(data={"coupling": {"limits": "time_scale"}}), params)
    q = np.array(HOME_CONFIGURATION["right"])
    control.start_session(Feedback(q, 0.0, 0))
    reached = None
    slowest = 0.0
    for tick in range(1, 5000):
        mode = Mode.HOLDING if tick < 50 else Mode.RUNNING
        res = control.cycle(Feedback(q, tick * 0.004, tick), mode)
        q = res.q_ref
        slowest = max(slowest, control.time_scale.term)
        y, _ = model.fk(q)
        if reached is None and tick > 50 and np.linalg.norm(y - params.goal_position) < 1e-3:
            reached = (tick - 50) * 0.004
    assert slowest > 1.0  # the limits bound and the DMP was slowed down
    assert reached is not None and reached < 4.0
    assert control.time_scale.term < 1e-4  # back to the nominal time
    assert np.linalg.norm(y - params.goal_position) < 1e-6
    assert np.max(np.abs(res.qd_ref)) < 1e-6  # at rest


def _pushed_setup2(limits: str, push: float, cycles: int = 2500) -> dict[str, Any]:
    """Setup 2 at 2x with limits that bind there (as the figures set them), against an arm
    that follows every reference except that two pushes displace it: ``push`` [m] along −x
    at 0.6-1.4 s and along +z at 1.6-2.4 s of the movement, each ramped over 0.1 s; felt
    through the measured deviation. The largest acceleration ratio of the IK's reference
    after the first 40 ms, τ_a/τ's peak, the clamps, the final error and speed."""
    from egm_dmp.control.cycle import ControlCycle, Feedback
    from egm_dmp.control.telemetry import LAYOUT, Mode
    from egm_dmp.tools.limit_figures import binding_limits

    model = ArmModel("right")
    setup = setups.daemon_setup(2)
    q0 = np.asarray(setup.q_start, dtype=np.float64)
    params = setup.params.with_start(*model.fk(q0))
    fast = params.with_tau(params.tau / 2.0)
    speed_scale, accel = binding_limits(fast, q0)
    config = load_config(
        data={
            "limits": {"joint_speed_scale": speed_scale, "joint_accel_limit": accel},
            "coupling": {"limits": limits},
        }
    )
    control = ControlCycle(model, config, fast)
    measured = q0.copy()
    control.start_session(Feedback(measured, 0.0, 0))
    pushes = ((0.6, np.array([-push, 0.0, 0.0])), (1.6, np.array([0.0, 0.0, push])))
    peak_accel = peak_tau = 0.0
    for tick in range(1, cycles):
        t = tick * 0.004
        mode = Mode.HOLDING if tick < 50 else Mode.RUNNING
        res = control.cycle(Feedback(measured, t, tick), mode)
        offset = np.zeros(3)
        for start, d in pushes:
            s = t - 0.2 - start
            if 0.0 <= s <= 0.8:
                offset += d * min(1.0, s / 0.1, (0.8 - s) / 0.1)
        measured = res.q_ref.copy()
        if offset.any():
            measured += np.linalg.pinv(model.jacobian(res.q_ref)[:3]) @ offset
        if tick > 60:
            peak_accel = max(peak_accel, float(control.telemetry[LAYOUT.slice("limit_ratio")][1]))
        peak_tau = max(peak_tau, res.tau_a / fast.tau)
    y, _ = model.fk(res.q_ref)
    return {
        "peak_accel": peak_accel,
        "peak_tau": peak_tau,
        "clamps": control.limiter_clamps,
        "cuts": control.time_scale.rate_cuts,
        "final": float(np.linalg.norm(y - fast.goal_position)),
        "speed": float(np.max(np.abs(res.qd_ref))),
    }


def test_a_hard_push_does_not_run_the_time_scaling_away() -> None:
    """2 cm pushes at 2x with the limits binding: the PD's answer to the push is no DMP
    acceleration, and slowing the DMP down does not reduce it. When it fed the barrier,
    τ_a/τ rose to 4.8e7 and the arm stayed 0.28 m short of its goal; now τ_a/τ peaks
    about where the paper's coupling and the measured deviation take it with clipping
    (about 400), and the arm ends at its goal."""
    scaled = _pushed_setup2("time_scale", 0.02)
    clipped = _pushed_setup2("clip", 0.02)
    assert scaled["peak_tau"] < 2.0 * clipped["peak_tau"]
    for run in (scaled, clipped):
        assert run["final"] < 1e-5
        assert run["speed"] < 1e-2


@pytest.mark.parametrize("push", [0.004, 0.005, 0.02])
def test_setup2_pushes_with_the_limits_binding_brake_within_the_acceleration_limit(
    push: float,
) -> None:
    """Pushes at 2x with the limits binding: the measured deviation raises τ_a while the
    DMP moves at its limits, and the coupling's feedforward −z τ̇_a/τ_a² brakes. The time
    scaling bounds the whole τ̇_a (the paper's coupling, the measured deviation, its own
    term) within the cycle, so that braking stays within the acceleration limit, without a
    clamp; clipping alone asks for 2.8 times the limit at 4 mm. Before that bound the
    deviation's rise went past it from about 4 mm on: 5 mm pushes reached 1.15 times the
    limit (7 clamps), 2 cm pushes 11 (66 clamps). The pushes must be felt (τ_a/τ above the
    push-free run's); pushes up to 2 mm are not (the measured deviation's dead band)."""
    quiet = _pushed_setup2("time_scale", 0.0)
    scaled = _pushed_setup2("time_scale", push)
    clipped = _pushed_setup2("clip", push)
    assert scaled["peak_tau"] > 1.3 * quiet["peak_tau"]  # the pushes slowed the DMP
    assert scaled["peak_accel"] <= 1.0
    assert scaled["clamps"] == 0
    if push > 0.004:
        assert scaled["cuts"] > 0  # the bound held the deviation's rise back
    assert clipped["peak_accel"] > 1.5 and clipped["clamps"] > 100
    for run in (scaled, clipped):
        assert run["final"] < 1e-5
        assert run["speed"] < (1e-3 if push < 0.01 else 1e-2)
