"""The control cycle's feedback estimator and the plausibility check, on exact values.

Every expected number below is derived by hand (closed forms of the filter, the tick
mean of two readings), so that a changed constant, an off-by-one in the filter's
recursion or a different averaging fails.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from egm_dmp.config import load_config
from egm_dmp.control.feedback import NOMINAL_PERIOD, Feedback, FeedbackEstimator, make_feedback
from egm_dmp.control.limiter import RANGE_SLACK, CommandLimiter
from egm_dmp.errors import ProtocolError
from egm_dmp.robot.kinematics import ArmModel

DT = 0.004
ZERO = np.zeros(7)


def _joint0(value: float) -> np.ndarray:
    q = np.zeros(7)
    q[0] = value
    return q


# -- torque alignment ----------------------------------------------------------------------


def test_tick_mean_averages_each_reading_with_the_previous_one() -> None:
    est = FeedbackEstimator(torque_alignment="tick_mean")
    est.reset(Feedback(ZERO, 0.0))
    readings = [
        np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]),
        np.array([3.0, -2.0, 0.5, 8.0, 1.0, 0.0, -7.0]),
        np.array([-1.0, 4.0, 1.5, 0.0, 2.0, 6.0, 1.0]),
    ]
    out = [est.aligned_torque(tau).copy() for tau in readings]
    # The first reading of a session has no predecessor: used as it is.
    np.testing.assert_array_equal(out[0], [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    np.testing.assert_array_equal(out[1], [2.0, 0.0, 1.75, 6.0, 3.0, 3.0, 0.0])
    np.testing.assert_array_equal(out[2], [1.0, 1.0, 1.0, 4.0, 1.5, 3.0, -3.0])
    # A new session forgets the previous reading.
    est.reset(Feedback(ZERO, 1.0))
    np.testing.assert_array_equal(est.aligned_torque(readings[1]), readings[1])
    np.testing.assert_array_equal(
        est.aligned_torque(readings[0]), [2.0, 0.0, 1.75, 6.0, 3.0, 3.0, 0.0]
    )


def test_sample_alignment_uses_each_reading_as_it_is() -> None:
    est = FeedbackEstimator(torque_alignment="sample")
    est.reset(Feedback(ZERO, 0.0))
    for value in (1.0, -3.0, 8.0):
        tau = np.full(7, value)
        np.testing.assert_array_equal(est.aligned_torque(tau), tau)


# -- joint speed ---------------------------------------------------------------------------


def test_raw_finite_difference_without_a_cutoff() -> None:
    est = FeedbackEstimator(velocity_cutoff=0.0)
    est.reset(Feedback(ZERO, 0.0))
    q, qd, dt = est.measure(Feedback(_joint0(0.01), DT))
    assert qd[0] == 0.01 / (4000 * 1e-6) and not qd[1:].any()
    assert dt == 4000 * 1e-6
    np.testing.assert_array_equal(q, _joint0(0.01))


def test_velocity_lowpass_step_response() -> None:
    """A 0.01 rad step of joint 0 after the first sample: the raw difference is one pulse
    of 2.5 rad/s, and the first-order filter answers α·2.5, then decays by (1 − α) per
    tick, α = 1 − exp(−2π · 5 Hz · 4 ms)."""
    est = FeedbackEstimator(velocity_cutoff=5.0)
    est.reset(Feedback(ZERO, 0.0))
    alpha = 1.0 - math.exp(-2.0 * math.pi * 5.0 * DT)
    assert alpha == pytest.approx(0.11808862170182366, rel=1e-15)
    speeds = []
    for k in range(1, 11):
        _q, qd, _dt = est.measure(Feedback(_joint0(0.01), k * DT))
        speeds.append(float(qd[0]))
        assert not qd[1:].any()
    assert speeds[0] == pytest.approx(0.29522155425455915, rel=1e-12)
    assert speeds[9] == pytest.approx(0.09527359982754931, rel=1e-12)
    expected = [alpha * 2.5 * (1.0 - alpha) ** (k - 1) for k in range(1, 11)]
    np.testing.assert_allclose(speeds, expected, rtol=1e-12, atol=0.0)


def test_velocity_lowpass_ramp_response() -> None:
    """Joint 0 moving at 0.5 rad/s from the first sample on: the estimate rises as
    0.5 (1 − (1 − α)^k), α = 1 − exp(−2π · 20 Hz · 4 ms)."""
    est = FeedbackEstimator(velocity_cutoff=20.0)
    est.reset(Feedback(ZERO, 0.0))
    alpha = 1.0 - math.exp(-2.0 * math.pi * 20.0 * DT)
    speeds = []
    for k in range(1, 31):
        _q, qd, _dt = est.measure(Feedback(_joint0(0.5 * DT * k), k * DT))
        speeds.append(float(qd[0]))
    expected = [0.5 * (1.0 - (1.0 - alpha) ** k) for k in range(1, 31)]
    np.testing.assert_allclose(speeds, expected, rtol=1e-11, atol=0.0)
    assert speeds[0] == pytest.approx(0.5 * 0.3950774372357291, rel=1e-11)


def test_reset_restarts_the_filter_at_rest() -> None:
    est = FeedbackEstimator(velocity_cutoff=5.0)
    est.reset(Feedback(ZERO, 0.0))
    est.measure(Feedback(_joint0(0.01), DT))
    est.reset(Feedback(_joint0(0.01), 10.0))
    _q, qd, _dt = est.measure(Feedback(_joint0(0.01), 10.0 + DT))
    assert not qd.any()


def test_robot_clock_difference_is_snapped_to_microseconds() -> None:
    """EgmClock seconds since 1970 in a double: 4 ms apart reads as 4 ms ± 2.4e-7 s; the
    estimate divides by exactly 4000 µs."""
    est = FeedbackEstimator()
    t0 = 1.7e9 + 0.123456
    est.reset(Feedback(ZERO, t0))
    t1 = t0 + 0.004
    assert t1 - t0 != 0.004  # the rounding the snap removes
    _q, qd, dt = est.measure(Feedback(_joint0(0.01), t1))
    assert dt == 4000 * 1e-6
    assert qd[0] == 0.01 / (4000 * 1e-6)


def test_missing_or_implausible_clock_uses_the_nominal_period() -> None:
    for t_prev, t in ((None, None), (0.0, None), (0.0, 0.0), (1.0, 0.5), (0.0, 0.25)):
        est = FeedbackEstimator()
        est.reset(Feedback(ZERO, t_prev))
        _q, qd, dt = est.measure(Feedback(_joint0(0.01), t))
        assert dt == NOMINAL_PERIOD, (t_prev, t)
        assert qd[0] == 0.01 / NOMINAL_PERIOD, (t_prev, t)


def test_control_period_is_clamped_but_the_speed_uses_the_real_gap() -> None:
    """A 20 ms gap (four lost datagrams): q̇ over 20 ms, the DMP and IK step 8 ms."""
    est = FeedbackEstimator()
    est.reset(Feedback(ZERO, 0.0))
    _q, qd, dt = est.measure(Feedback(_joint0(0.01), 0.02))
    assert qd[0] == 0.01 / (20000 * 1e-6)
    assert dt == 2.0 * NOMINAL_PERIOD
    _q, _qd, dt = est.measure(Feedback(_joint0(0.01), 0.021))
    assert dt == 0.5 * NOMINAL_PERIOD


# -- plausibility of the measured joints ---------------------------------------------------


def test_measured_joints_beyond_the_range_slack_are_refused() -> None:
    model = ArmModel("right")
    limiter = CommandLimiter(model, load_config().limits)
    for i in range(7):
        for edge, sign in (
            (model.lower[i] - RANGE_SLACK, -1.0),
            (model.upper[i] + RANGE_SLACK, 1.0),
        ):
            q = 0.5 * (model.lower + model.upper)
            q[i] = edge - sign * 1e-9
            limiter.check_plausible(q)
            q[i] = edge + sign * 1e-9
            with pytest.raises(ProtocolError) as info:
                limiter.check_plausible(q)
            assert info.value.reason == "out_of_range"
    assert RANGE_SLACK == 0.05


def test_make_feedback_is_the_dataclass() -> None:
    q, tau, force = np.ones(7), np.full(7, 2.0), np.arange(6.0)
    made = make_feedback(q, 1.5, 9, tau, force)
    assert type(made) is Feedback
    assert made == Feedback(q=q, time_s=1.5, seqno=9, torques=tau, force=force)
    assert (made.q, made.time_s, made.seqno, made.torques, made.force) == (q, 1.5, 9, tau, force)
    with pytest.raises(AttributeError):
        made.seqno = 10  # type: ignore[misc]
