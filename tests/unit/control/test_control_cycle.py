"""ControlCycle's DMP lifecycle, torque alignment, injected disturbance and ξ telemetry,
against an ideal joint robot in process (it reports exactly the joints it was sent).

The restart tolerance is tested on both sides of its exact boundary, the torque
alignment by an exact equivalence, so that a changed comparison, constant or averaging
fails.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from egm_dmp.config import load_config
from egm_dmp.control.cycle import ControlCycle
from egm_dmp.control.feedback import Feedback
from egm_dmp.control.telemetry import LAYOUT, XI_COMPONENTS, Mode
from egm_dmp.dmp import coupling
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline import setups
from egm_dmp.robot.ik import JointReference
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

DT = 0.004
MODEL = ArmModel("right")
HOME = np.array(HOME_CONFIGURATION["right"])
PARAMS = setups.get_setup(2).params


def _field(control: ControlCycle, name: str) -> np.ndarray:
    return np.array(control.telemetry[LAYOUT.slice(name)])


def _run(control: ControlCycle, q0: np.ndarray, t0: float, n: int, **cycle: Any) -> np.ndarray:
    """A session from q0 at robot time t0, as the daemon runs it: 50 cycles holding (the
    ramp-in's 0.2 s), then n running; the robot follows exactly. Returns the last joints
    sent."""
    q = np.array(q0)
    control.start_session(Feedback(q, t0, 0))
    for k in range(1, n + 51):
        mode = Mode.HOLDING if k <= 50 else Mode.RUNNING
        q = control.cycle(Feedback(q, t0 + k * DT, k), mode, **cycle).q_ref
    return np.array(q)


# -- resumed sessions: keep the DMP or restart it ----------------------------------------


@pytest.mark.parametrize("motion", ["translation", "rotation"])
def test_restart_tolerance_boundary(motion: str) -> None:
    """A session resumes with the arm moved (3 cm, or 0.05 rad about z). With
    ``daemon.restart_tolerance`` equal to the pose error the DMP state is kept; one ulp
    below it, the DMP restarts from the measured pose."""
    probe = ControlCycle(MODEL, load_config(), PARAMS)
    q_end = _run(probe, HOME, 0.0, 150)
    state = probe.loop_state
    assert state is not None and 0.0 < state.x < 1.0  # mid-motion
    twist = np.zeros(6)
    twist[:3] = [0.03, 0.0, 0.0] if motion == "translation" else 0.0
    twist[3:] = [0.0, 0.0, 0.05] if motion == "rotation" else 0.0
    q_new = q_end + np.linalg.pinv(MODEL.jacobian(q_end)) @ twist
    y, q_a = MODEL.pose_and_task_terms(q_new, np.zeros(7))[:2]
    pos_err = float(np.linalg.norm(y - state.y_c))
    ori_err = quat.so3_angle(q_a, state.q_c)
    if motion == "translation":
        assert pos_err > 0.02 > ori_err  # the position term decides
    else:
        assert ori_err > 0.04 > pos_err  # the orientation term decides
    error = max(pos_err, ori_err)
    tolerance = {"keep": error, "restart": float(np.nextafter(error, 0.0))}
    controls = {}
    for side, tol in tolerance.items():
        # The tolerance plays no part in the first session: it ends where the probe's did.
        control = ControlCycle(
            MODEL, load_config(data={"daemon": {"restart_tolerance": tol}}), PARAMS
        )
        np.testing.assert_array_equal(_run(control, HOME, 0.0, 150), q_end)
        assert control.loop_state is not None
        np.testing.assert_array_equal(control.loop_state.y_c, state.y_c)
        controls[side] = control
    for side, control in controls.items():
        before = control.run_params
        control.start_session(Feedback(q_new, 100.0, 0))
        control.cycle(Feedback(q_new, 100.0 + DT, 1), Mode.RUNNING)
        x = float(control.telemetry[LAYOUT.index("x")])
        if side == "keep":
            assert control.dmp_restarts == 1
            assert control.run_params is before
            assert x == state.x
            np.testing.assert_array_equal(_field(control, "y_c"), state.y_c)
        else:
            assert control.dmp_restarts == 2
            assert control.run_params is not None and control.run_params is not before
            np.testing.assert_array_equal(control.run_params.start_position, y)
            assert x == 1.0
            np.testing.assert_array_equal(_field(control, "y_c"), y)


def test_resumed_session_carries_the_dmp_state_over() -> None:
    """The same as above through start_session alone (no state copied by hand): within
    the default 0.05 tolerance the phase continues, beyond it the DMP restarts."""
    for offset, restarts in ((0.01, 1), (0.08, 2)):
        control = ControlCycle(MODEL, load_config(), PARAMS)
        q_end = _run(control, HOME, 0.0, 150)
        state = control.loop_state
        assert state is not None
        q_new = q_end + np.linalg.pinv(MODEL.jacobian(q_end)) @ np.array(
            [offset, 0.0, 0.0, 0.0, 0.0, 0.0]
        )
        control.start_session(Feedback(q_new, 50.0, 0))
        control.cycle(Feedback(q_new, 50.0 + DT, 1), Mode.RUNNING)
        assert control.dmp_restarts == restarts, offset
        x = float(control.telemetry[LAYOUT.index("x")])
        assert x == (state.x if restarts == 1 else 1.0), offset


# -- torque alignment through the cycle --------------------------------------------------


def _torques(q: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Gravity, a little noise, and a 15 N push on the TCP from tick 40 to 120."""
    tau = MODEL.gravity(q) + 0.05 * rng.standard_normal(7)
    if 40 <= k < 120:
        tau -= MODEL.jacobian(q).T @ np.array([0.0, 15.0, 0.0, 0.0, 0.0, 1.0])
    return tau


def test_tick_mean_cycle_equals_a_sample_cycle_fed_the_tick_means() -> None:
    """With "tick_mean" the contact estimator sees ½(τ_k + τ_{k−1}) (τ_1 first): a
    "sample" cycle fed exactly those means computes the same wrench and references,
    and one fed the raw readings does not."""
    tick_mean = ControlCycle(MODEL, load_config(), PARAMS)
    sample = {"daemon": {"torque_alignment": "sample"}}
    means = ControlCycle(MODEL, load_config(data=sample), PARAMS)
    raw = ControlCycle(MODEL, load_config(data=sample), PARAMS)
    assert tick_mean.config.daemon.torque_alignment == "tick_mean"  # the default
    rng = np.random.default_rng(7)
    q = {c: HOME.copy() for c in ("tick_mean", "means", "raw")}
    for name, control in (("tick_mean", tick_mean), ("means", means), ("raw", raw)):
        control.start_session(Feedback(q[name], 0.0, 0))
    prev: np.ndarray | None = None
    differs = 0
    peak = 0.0
    for k in range(1, 161):
        tau = _torques(q["tick_mean"], k, rng)
        mean = tau if prev is None else (tau + prev) * 0.5
        prev = tau
        res_t = tick_mean.cycle(Feedback(q["tick_mean"], k * DT, k, tau), Mode.RUNNING)
        res_m = means.cycle(Feedback(q["means"], k * DT, k, mean), Mode.RUNNING)
        res_r = raw.cycle(Feedback(q["raw"], k * DT, k, tau), Mode.RUNNING)
        np.testing.assert_array_equal(_field(tick_mean, "wrench"), _field(means, "wrench"))
        np.testing.assert_array_equal(res_t.q_ref, res_m.q_ref)
        differs += not np.array_equal(_field(tick_mean, "wrench"), _field(raw, "wrench"))
        peak = max(peak, float(np.abs(_field(tick_mean, "wrench")).max()))
        q = {"tick_mean": res_t.q_ref, "means": res_m.q_ref, "raw": res_r.q_ref}
    assert peak > 5.0  # the push was estimated: the comparison is not of zeros
    assert differs > 0


# -- injected disturbance ------------------------------------------------------------------


def test_injected_disturbance_is_added_to_the_reference_and_recorded() -> None:
    plain = ControlCycle(MODEL, load_config(), PARAMS)
    pushed = ControlCycle(MODEL, load_config(), PARAMS)
    q_p = _run(plain, HOME, 0.0, 60)
    q_d = _run(pushed, HOME, 0.0, 60)
    np.testing.assert_array_equal(q_p, q_d)
    push = np.array([0.0, 2.0, 0.0, 0.0, 0.0, 3.0])
    k = 111  # the next robot tick after _run's 50 + 60
    a = plain.cycle(Feedback(q_p, k * DT, k), Mode.RUNNING)
    b = pushed.cycle(Feedback(q_d, k * DT, k), Mode.RUNNING, disturbance=push)
    np.testing.assert_array_equal(_field(plain, "disturbance"), np.zeros(6))
    np.testing.assert_array_equal(_field(pushed, "disturbance"), push)
    # The DMP's own reference is the same; the joint reference carries the push.
    np.testing.assert_array_equal(_field(plain, "ydd_r"), _field(pushed, "ydd_r"))
    assert not np.array_equal(a.qd_ref, b.qd_ref)
    pushed.cycle(Feedback(b.q_ref, (k + 1) * DT, k + 1), Mode.RUNNING)
    np.testing.assert_array_equal(_field(pushed, "disturbance"), np.zeros(6))


# -- ξ in the telemetry --------------------------------------------------------------------


def test_telemetry_xi_is_the_papers_state_vector() -> None:
    """ξ written by the cycle equals coupling.state_vector at the step's incoming state,
    and the cycle's norms are those of the telemetry slices."""
    control = ControlCycle(MODEL, load_config(data={"coupling": {"limits": "clip"}}), PARAMS)
    _run(control, HOME, 0.0, 200, disturbance=np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.2]))
    trace = control.last_step
    assert trace is not None and control.run_params is not None
    sv = coupling.state_vector(control.run_params, trace.state, trace.measured, control.gains)
    for name in XI_COMPONENTS:
        expected = np.atleast_1d(np.asarray(getattr(sv, name), dtype=np.float64))
        np.testing.assert_allclose(_field(control, name), expected, rtol=0.0, atol=1e-12)
    from_slices = [float(np.linalg.norm(_field(control, n))) for n in XI_COMPONENTS]
    np.testing.assert_allclose(control.xi_norms, from_slices, rtol=1e-15, atol=0.0)
    assert min(from_slices[:5]) > 0.0  # a moving, disturbed arm: no vacuous zeros


# -- the daemon's shutdown (STOPPING) ------------------------------------------------------


def test_stopping_brakes_a_moving_reference_then_holds_its_rest_pose() -> None:
    config = load_config()
    accel = config.limits.joint_accel_limit
    control = ControlCycle(MODEL, config, PARAMS)
    q = _run(control, HOME, 0.0, 150)
    speed = np.array(control.cycle(Feedback(q, 201 * DT, 201), Mode.RUNNING).qd_ref)
    assert np.abs(speed).max() > 2 * accel * DT  # mid-movement: a brake of several cycles
    speeds = [speed]
    for k in range(202, 260):
        result = control.cycle(Feedback(q, k * DT, k), Mode.STOPPING)
        speeds.append(np.array(result.qd_ref))
        q = np.array(result.q_ref)
    steps = np.abs(np.diff(np.array(speeds), axis=0))
    assert steps.max() <= accel * DT * (1.0 + 1e-9)
    moving = [k for k, s in enumerate(speeds) if s.any()]
    assert len(moving) == int(np.ceil(np.abs(speed).max() / accel / DT - 1e-9))
    rest = control.cycle(Feedback(q, 260 * DT, 260), Mode.STOPPING)
    np.testing.assert_array_equal(rest.q_ref, q)  # held where the brake ended
    assert not np.any(rest.qd_ref)


def test_stopping_without_a_sound_reference_holds_the_measured_joints() -> None:
    """Defensive: a last reference that is not finite is never braked from."""
    control = ControlCycle(MODEL, load_config(), PARAMS)
    q = _run(control, HOME, 0.0, 100)
    control._sent = JointReference(q, np.full(7, np.nan))
    result = control.cycle(Feedback(q + 1e-3, 151 * DT, 151), Mode.STOPPING)
    np.testing.assert_array_equal(result.q_ref, q + 1e-3)
    assert not np.any(result.qd_ref) and not control.braking


def test_begin_prepares_the_compiled_arrays_of_the_movement_between_cycles() -> None:
    """``begin`` runs between two cycles (a command, after the replies): the compiled
    kernel's arrays of the DMP's phase table are built there, and the first running
    cycle, which re-anchors a copy sharing that table, finds them ready."""
    from egm_dmp.dmp import compiled as dmp_compiled

    control = ControlCycle(MODEL, load_config(), None)
    fresh = PARAMS.with_start(PARAMS.start_position + 1e-3, PARAMS.start_orientation)
    table = fresh.step_constants.table
    dmp_compiled._NODE_CACHE.clear()  # as in a fresh process (other tests used the table)
    dmp_compiled._DMP_CACHE.clear()
    control.begin(fresh)
    assert dmp_compiled._NODE_CACHE[id(table)][0] is table
    anchored = fresh.with_start(fresh.start_position + 1e-3, fresh.start_orientation)
    assert anchored.step_constants.table is table  # what the first running cycle uses
