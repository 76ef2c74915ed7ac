"""ControlCycle (egm_dmp.control.cycle) against an ideal joint robot in process, no sockets.

The robot reports exactly the joints it was last sent (egm-sim --ideal's model), so
every property below is a property of the control cycle alone: the hold at a
session start, the ramp-in and the clamps, the converged hold, and the shared τ_a.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from egm_dmp.config import load_config
from egm_dmp.control.cycle import ControlCycle, CycleResult
from egm_dmp.control.feedback import Feedback
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline.setups import daemon_setup
from egm_dmp.robot.kinematics import ArmModel

PERIOD = 0.004


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel("right")


@pytest.fixture(scope="module")
def setup2() -> Any:
    return daemon_setup(2)


def _message(q: np.ndarray, k: int) -> Feedback:
    return Feedback(q=np.array(q), time_s=1000.0 + k * PERIOD, seqno=k)


def _drive(
    control: ControlCycle, q0: np.ndarray, n: int, hold: int = 0, offset: Any = None
) -> tuple[list[CycleResult], np.ndarray]:
    """Run n cycles: ``hold`` cycles HOLDING, then RUNNING; the robot follows exactly.

    ``offset(k)`` may return a joint offset added to the reported joints (a push that
    moves the arm)."""
    q = np.array(q0)
    results = []
    qs = []
    for k in range(n):
        reported = q if offset is None else q + offset(k)
        msg = _message(reported, k)
        if k == 0:
            control.start_session(msg)
        res = control.cycle(msg, Mode.HOLDING if k < hold else Mode.RUNNING)
        results.append(res)
        qs.append(reported)
        q = res.q_ref.copy()
    return results, np.array(qs)


def test_first_message_is_answered_by_holding_the_measured_pose(model: ArmModel, setup2) -> None:
    control = ControlCycle(model, load_config(), setup2.params)
    q0 = setup2.q_start + 0.01  # anywhere: the hold must not pull towards the DMP
    results, _ = _drive(control, q0, 60, hold=50)
    first = results[0]
    assert np.array_equal(first.q_ref, q0) and not first.qd_ref.any()
    for res in results[:50]:
        assert np.array_equal(res.q_ref, q0)
    # The DMP starts at the measured pose: no jump, the reference accelerates smoothly.
    assert np.max(np.abs(results[50].q_ref - q0)) < 1e-5
    speeds = np.array([r.qd_ref for r in results[49:]])
    assert np.max(np.abs(np.diff(speeds, axis=0))) <= 20.0 * PERIOD


def test_ramp_in_bounds_the_acceleration_after_a_session_start(model: ArmModel, setup2) -> None:
    # Converged DMP, arm released 3 cm from the goal: the PD asks for ~0.75 m/s² at once.
    data = {"daemon": {"start_converged": True}, "limits": {"ramp_in_time": 0.2}}
    config = load_config(data=data)
    control = ControlCycle(model, config, setup2.params)
    q_goal = daemon_setup(1).q_start
    jac = model.jacobian(q_goal)
    q0 = q_goal + np.linalg.pinv(jac) @ np.array([0.03, 0.0, 0.0, 0.0, 0.0, 0.0])
    results, _ = _drive(control, q0, 100)
    limit = config.limits.joint_accel_limit
    prev = np.zeros(7)
    limited = 0
    for k, res in enumerate(results):
        ramp = min(1.0, max((k + 1) * PERIOD / 0.2, 0.05))
        assert np.max(np.abs(res.qd_ref - prev)) <= limit * ramp * PERIOD * (1 + 1e-9) + 1e-12
        limited += res.limited
        prev = res.qd_ref
    assert limited > 0, "the ramp-in never acted: the test does not exercise it"


def test_speed_and_position_clamps(model: ArmModel, setup2) -> None:
    config = load_config(
        data={"limits": {"joint_speed_scale": 0.05}, "coupling": {"limits": "clip"}}
    )
    control = ControlCycle(model, config, setup2.params)
    results, _qs = _drive(control, setup2.q_start, 500, hold=10)
    vmax = 0.05 * np.asarray(model.velocity_limit)
    speeds = np.array([r.qd_ref for r in results])
    assert np.all(np.abs(speeds) <= vmax * (1 + 1e-9))
    assert any(r.limited for r in results)
    lower = np.asarray(model.lower) + config.limits.position_margin
    upper = np.asarray(model.upper) - config.limits.position_margin
    refs = np.array([r.q_ref for r in results])
    assert np.all(refs >= lower - 1e-12) and np.all(refs <= upper + 1e-12)
    assert control.safety_events > 0


def test_time_scaling_keeps_the_reference_within_the_speed_limit(model: ArmModel, setup2) -> None:
    """The same tight speed limit with the time scaling: the DMP slows down instead, the
    clamps rarely act, and the reference stays within the limit."""
    clip = load_config(data={"limits": {"joint_speed_scale": 0.05}, "coupling": {"limits": "clip"}})
    clipped = ControlCycle(model, clip, setup2.params)
    _drive(clipped, setup2.q_start, 500, hold=10)
    config = load_config(data={"limits": {"joint_speed_scale": 0.05}})
    control = ControlCycle(model, config, setup2.params)
    results, _qs = _drive(control, setup2.q_start, 500, hold=10)
    assert control.time_scale is not None and control.time_scale.term > 0.0
    assert max(r.tau_a for r in results) > 1.5 * setup2.params.tau
    assert control.safety_events <= 0.1 * clipped.safety_events
    vmax = 0.05 * np.asarray(model.velocity_limit)
    speeds = np.array([r.qd_ref for r in results])
    assert np.all(np.abs(speeds) <= vmax * (1 + 1e-9))


def test_converged_hold_stays_at_the_goal(model: ArmModel) -> None:
    setup1 = daemon_setup(1)
    config = load_config(data={"daemon": {"start_converged": True}})
    control = ControlCycle(model, config, setup1.params)
    results, _qs = _drive(control, setup1.q_start, 200)
    assert all(r.converged for r in results)
    # The TCP holds the goal; the joints may only move in the null space (the IK's
    # posture and joint-range terms), slowly.
    params = setup1.params
    for r in results:
        y, q = model.fk(r.q_ref)
        assert np.linalg.norm(y - params.goal_position) < 1e-6
        assert quat.so3_angle(q, params.goal_orientation) < 1e-5
        assert np.max(np.abs(r.qd_ref)) < 0.1


def test_shared_tau_a_push_on_one_arm_slows_both(model: ArmModel, setup2) -> None:
    """Two arms with daemon.shared_tau: a push that deflects arm A raises arm B's τ_a
    and holds back its phase, through coupling.step's tau_extra hook."""
    config = load_config(data={"daemon": {"pd_state": "measured"}})
    jac = model.jacobian(setup2.q_start)
    push = np.linalg.pinv(jac) @ np.array([0.0, 0.02, 0.0, 0.0, 0.0, 0.0])

    def offset(k: int) -> np.ndarray:
        return push if 100 <= k < 200 else np.zeros(7)

    def run(shared: bool) -> tuple[list[float], list[float], float]:
        a = ControlCycle(model, config, setup2.params)
        b = ControlCycle(model, config, setup2.params)
        qa, qb = np.array(setup2.q_start), np.array(setup2.q_start)
        tau_b = []
        for k in range(300):
            ma, mb = _message(qa + offset(k), k), _message(qb, k)
            if k == 0:
                a.start_session(ma)
                b.start_session(mb)
            mode = Mode.HOLDING if k < 10 else Mode.RUNNING
            ra, rb = a.cycle(ma, mode), b.cycle(mb, mode)
            if shared:  # what Daemon._update_shared_tau does after each cycle
                ea, eb = a.last_error_sq, b.last_error_sq
                a.tau_extra = a.gains.k_c * eb[0] + a.gains.k_c_o * eb[1]
                b.tau_extra = b.gains.k_c * ea[0] + b.gains.k_c_o * ea[1]
            qa, qb = ra.q_ref.copy(), rb.q_ref.copy()
            tau_b.append(rb.tau_a)
        assert b.loop_state is not None
        return tau_b, [r for r in tau_b], b.loop_state.x

    tau_shared, _, x_shared = run(True)
    tau_alone, _, x_alone = run(False)
    tau = setup2.params.tau
    assert max(tau_alone) < 1.01 * tau  # B alone is not disturbed
    assert max(tau_shared[100:250]) > 2.0 * tau  # B feels A's push
    assert x_shared > x_alone + 1e-3  # and its phase is held back


def test_telemetry_records_the_measured_pose_and_the_reference(model: ArmModel, setup2) -> None:
    control = ControlCycle(model, load_config(), setup2.params)
    q0 = setup2.q_start
    _drive(control, q0, 30, hold=10)
    buf = control.telemetry
    q_meas = buf[LAYOUT.slice("q_meas")]
    y, _q = model.fk(q_meas)
    assert np.allclose(buf[LAYOUT.slice("y_a")], y, atol=1e-15)
    assert math.isclose(float(buf[LAYOUT.index("mode")]), float(Mode.RUNNING))
