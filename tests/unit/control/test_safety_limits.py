"""Safety limits that always hold: property tests on ControlCycle and ik_step
with the real Pinocchio model, and one check of the reference stream over UDP.

Every reference: finite; inside the joint range minus the margin (or, for a joint the
arm already occupies beyond it, not further out); speed ≤ joint_speed_scale × the URDF
limit; change of speed per cycle ≤ joint_accel_limit × ramp × dt, where the ramp grows
from 5 % to 1 over ramp_in_time after the session start. Hold cycles send exactly the
measured joints. Inputs: random joints in range, random torques (so random contact
wrenches and disturbance accelerations), random DMP goals, rotations whose d_cg is near
2π (the quaternion point −1), and configurations at kinematic singularities.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hostile_robot import RobotPeer, chain_from_sensor, free_port, robot_bytes
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from egm_dmp.config import Config, load_config
from egm_dmp.control.cycle import ControlCycle, CycleResult
from egm_dmp.control.feedback import Feedback
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.daemon.loop import Daemon
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.offline import setups
from egm_dmp.offline.setups import daemon_setup
from egm_dmp.robot.ik import IkConfig, JointReference, ik_step
from egm_dmp.robot.kinematics import ArmModel

pytestmark = pytest.mark.timeout(120)

FloatArray = NDArray[np.float64]
DT = 0.004
MODEL = ArmModel("right")
CONFIG = load_config()
LIMITS = CONFIG.limits
LOWER = MODEL.lower + LIMITS.position_margin
UPPER = MODEL.upper - LIMITS.position_margin
VMAX = LIMITS.joint_speed_scale * MODEL.velocity_limit
SETUP2 = daemon_setup(2)
SETUP3 = setups.get_setup(3).params
PROPERTY = settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)


def message(q: FloatArray, k: int, torques: FloatArray | None = None) -> Feedback:
    """Feedback at joints q, tick k (robot clock k·4 ms)."""
    return Feedback(q=np.array(q, dtype=np.float64), time_s=DT * k, seqno=k, torques=torques)


@dataclasses.dataclass
class Checker:
    """Checks each reference against the limits and the previous reference."""

    prev: JointReference
    session_time: float = 0.0
    cycles: int = 0
    limited: int = 0

    def check(self, q_meas: FloatArray, mode: Mode, res: CycleResult) -> None:
        self.session_time += DT
        self.cycles += 1
        q, qd = res.q_ref, res.qd_ref
        assert np.isfinite(q).all() and np.isfinite(qd).all()
        if mode is Mode.HOLDING:
            assert np.array_equal(q, q_meas) and not qd.any()
        else:
            # Inside the range minus the margin, or no further out than arm and reference.
            lo = np.minimum(LOWER, np.minimum(self.prev.q, q_meas))
            hi = np.maximum(UPPER, np.maximum(self.prev.q, q_meas))
            assert (q >= lo - 1e-12).all() and (q <= hi + 1e-12).all(), (q, lo, hi)
            assert (np.abs(qd) <= VMAX * (1 + 1e-9)).all(), np.abs(qd) / VMAX
            ramp = min(1.0, max(self.session_time / LIMITS.ramp_in_time, 0.05))
            dv = float(np.max(np.abs(qd - self.prev.qd)))
            assert dv <= LIMITS.joint_accel_limit * ramp * DT * (1 + 1e-9) + 1e-12, (dv, ramp)
            # The position moves by at most the speed limit per cycle.
            assert (np.abs(q - self.prev.q) <= VMAX * DT * (1 + 1e-9) + 1e-12).all()
        self.limited += res.limited
        self.prev = JointReference(q, qd)


def run(
    control: ControlCycle,
    q0: FloatArray,
    n: int,
    *,
    hold: int = 0,
    torques: Iterator[FloatArray | None] | None = None,
    noise: Iterator[FloatArray] | None = None,
) -> Checker:
    """Drive ``control`` with an ideal robot (measured = last reference, plus ``noise``)."""
    control.start_session(message(q0, 0))
    checker = Checker(JointReference.at_rest(q0))
    q = q0.copy()
    for k in range(1, n + 1):
        mode = Mode.HOLDING if k <= hold else Mode.RUNNING
        tau = next(torques) if torques is not None else None
        res = control.cycle(message(q, k, tau), mode)
        checker.check(q, mode, res)
        q = res.q_ref.copy()
        if noise is not None:
            q = np.clip(q + next(noise), MODEL.lower, MODEL.upper)
    return checker


def joints_in_range(margin: float) -> st.SearchStrategy[FloatArray]:
    fractions = st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7)
    lo = MODEL.lower + margin
    span = MODEL.upper - margin - lo
    return fractions.map(lambda f: lo + np.array(f) * span)


def _goal_offset(params: DmpParameters, offset: list[float], axis: list[float]) -> DmpParameters:
    rot = quat.from_axis_angle(np.array(axis) + 1e-9, offset[3])
    return params.with_goal(
        params.goal_position + np.array(offset[:3]),
        quat.multiply(rot, params.goal_orientation),
    )


@PROPERTY
@given(
    joints_in_range(LIMITS.position_margin),
    st.lists(st.floats(-0.3, 0.3), min_size=4, max_size=4),
    st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
    st.integers(0, 2**31),
)
def test_random_states_torques_and_goals_keep_every_limit(
    q0: FloatArray, offset: list[float], axis: list[float], seed: int
) -> None:
    """From any start in range, towards any goal, with arbitrary torques (contact wrenches
    up to saturating the estimator) and measurement noise: no NaN, no limit violated."""
    offset[3] *= 10.0  # goal rotation up to ±3 rad
    params = _goal_offset(SETUP2.params, offset, axis)
    rng = np.random.default_rng(seed)
    control = ControlCycle(MODEL, CONFIG, params)

    def torques() -> Iterator[FloatArray | None]:
        while True:
            yield rng.uniform(-1, 1, 7) * MODEL.effort_limit * rng.choice([0.0, 0.1, 1.0])

    def noise() -> Iterator[FloatArray]:
        while True:
            yield rng.normal(0.0, 1e-4, 7)

    checker = run(control, q0, 60, hold=int(rng.integers(0, 3)), torques=torques(), noise=noise())
    assert checker.cycles == 60


@PROPERTY
@given(joints_in_range(0.0), st.integers(0, 2**31))
def test_arm_inside_the_margin_is_never_pushed_further_out(q0: FloatArray, seed: int) -> None:
    """Measured joints anywhere in the URDF range (margin band included)."""
    rng = np.random.default_rng(seed)
    offset = rng.uniform(-0.3, 0.3, 4).tolist()
    params = _goal_offset(SETUP2.params, offset, rng.normal(size=3).tolist())
    run(ControlCycle(MODEL, CONFIG, params), q0, 40)


def test_first_cycles_ramp_in_the_acceleration() -> None:
    """A session that runs at once (no hold) with a large disturbance: the change of
    speed per cycle is capped at 5 % of the limit at first, rising to 100 % at 0.2 s."""
    control = ControlCycle(MODEL, CONFIG, SETUP2.params)
    big = MODEL.effort_limit * 0.8
    torques = iter([big * (-1) ** (k // 5) for k in range(200)])
    checker = run(control, SETUP2.q_start, 100, torques=torques)
    assert checker.limited > 10  # the clamp did act: the bound is reached, not idle
    # The first cycle moved at most 5 % of full acceleration.
    control2 = ControlCycle(MODEL, CONFIG, SETUP2.params)
    control2.start_session(message(SETUP2.q_start, 0))
    first = control2.cycle(message(SETUP2.q_start, 1, big), Mode.RUNNING)
    assert np.max(np.abs(first.qd_ref)) <= 0.05 * LIMITS.joint_accel_limit * DT * (1 + 1e-9)


def _rotation_near_2pi(params: DmpParameters, q0: FloatArray, angle: float) -> DmpParameters:
    """``params`` started at fk(q0) with a goal rotated by ``angle`` (sign-continuous),
    so that d_cg starts at ``angle`` [rad]: angle → 2π is the quaternion point −1."""
    y0, q_a = MODEL.fk(q0)
    q_a = q_a if float(q_a @ params.start_orientation) >= 0 else -q_a
    goal = quat.multiply(quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), angle), q_a)
    return dataclasses.replace(
        params, start_position=y0, start_orientation=q_a, goal_orientation=goal
    )


@pytest.mark.parametrize("gap", [0.3, 1e-3, 1e-6, 1e-9, 0.0, -1e-6])
def test_rotation_near_the_quaternion_point_minus_one(gap: float) -> None:
    """Goal rotations of 2π − gap (d_cg near 2π): references stay finite and bounded."""
    q0 = SETUP2.q_start
    params = _rotation_near_2pi(SETUP3, q0, 2.0 * math.pi - gap)
    control = ControlCycle(MODEL, CONFIG, params)
    checker = run(control, q0, 150)
    assert checker.cycles == 150
    d_cg = control.telemetry[LAYOUT.slice("d_cg")]
    assert np.isfinite(d_cg).all()
    assert np.linalg.norm(d_cg) <= 2.0 * math.pi + 1e-9


SINGULAR = {
    # Every joint at 0: YuMi's arm stretched straight out.
    "stretched": np.zeros(7),
    # Elbow straight (axis 3) and wrist straight (axis 5), found by minimising σ_min.
    "elbow_and_wrist": np.deg2rad([28.2, -59.2, -102.4, 0.0, 84.1, 0.0, 30.2]),
    # Wrist singularity (axis 5 at 0) with a bent elbow and axis 7 at 0.
    "wrist": np.deg2rad([-19.7, -3.8, 0.0, 43.1, -87.2, 0.0, 124.9]),
}


@pytest.mark.parametrize("name", sorted(SINGULAR))
def test_ik_at_singularities_stays_finite_and_bounded(name: str) -> None:
    q = np.clip(SINGULAR[name], MODEL.lower + 0.05, MODEL.upper - 0.05)
    ik = IkConfig()
    ref = JointReference.at_rest(q)
    first = ik_step(MODEL, ik, ref, np.zeros(6), DT, q)
    rng = np.random.default_rng(len(name))
    vmax = ik.speed_scale * MODEL.velocity_limit
    for _ in range(200):
        xdd = rng.normal(0.0, 50.0, 6)  # large, arbitrary Cartesian accelerations
        out = ik_step(MODEL, ik, ref, xdd, DT, q)
        assert np.isfinite(out.ref.q).all() and np.isfinite(out.ref.qd).all()
        assert (np.abs(out.ref.qd) <= vmax * (1 + 1e-9)).all()
        lo = np.minimum(MODEL.lower + ik.limit_margin, ref.q)
        hi = np.maximum(MODEL.upper - ik.limit_margin, ref.q)
        assert (out.ref.q >= lo - 1e-12).all() and (out.ref.q <= hi + 1e-12).all()
        ref = out.ref
    assert first.sigma_min < 0.01 and first.damping > 0.0  # singular: damped inverse in use


@pytest.mark.parametrize("name", sorted(SINGULAR))
def test_control_cycle_through_a_singularity(name: str) -> None:
    """The DMP asks for motion starting exactly at a singular configuration."""
    q0 = np.clip(SINGULAR[name], LOWER, UPPER)
    y0, _ = MODEL.fk(q0)
    params = SETUP2.params.with_goal(y0 + np.array([0.05, -0.05, 0.05]))
    checker = run(ControlCycle(MODEL, CONFIG, params), q0, 150)
    assert checker.cycles == 150


# -- over UDP ---------------------------------------------------------------------------------


def test_planned_joints_never_jump_over_udp() -> None:
    """Daemon in a thread, a robot on 127.0.0.1 that is where it was told to be: the
    stream of planned.joints never moves more than speed limit × dt between replies."""
    config: Config = load_config(
        data={
            "control": {"address": "127.0.0.1:0"},
            "arms": {"right": {"port": free_port()}},
            "daemon": {"watchdog_timeout": 0.5},
        }
    )
    daemon = Daemon(config, {"right": SETUP2.params}, models={"right": MODEL})
    port = daemon.local_address("right")[1]
    stop = threading.Event()
    summary: list[object] = []
    thread = threading.Thread(target=lambda: summary.append(daemon.run(0, should_stop=stop.is_set)))
    thread.start()
    robot = RobotPeer()
    refs: list[FloatArray] = []
    try:
        q = SETUP2.q_start.copy()
        for k in range(750):  # 3 s of robot time: 0.2 s hold, then the reach
            robot.send(robot_bytes(k, q, DT * k), ("127.0.0.1", port))
            reply = robot.receive(2.0)
            assert reply is not None, f"no reply to message {k}"
            q = chain_from_sensor(reply)
            refs.append(q)
    finally:
        stop.set()
        thread.join(10)
        daemon.close()
        robot.close()
    assert summary, "the daemon thread died"
    steps = np.abs(np.diff(np.array(refs), axis=0))
    # Wire rounding: EGM carries degrees as doubles, the round trip is exact to ~1e-13.
    assert (steps <= VMAX * DT * (1 + 1e-9) + 1e-12).all(), float(np.max(steps / (VMAX * DT)))
    moved = np.linalg.norm(refs[-1] - refs[0])
    assert moved > 0.05  # the arm did move: the bound is not vacuous


def test_impossible_measured_joints_are_rejected_not_echoed() -> None:
    """A robot message with axis 1 at 10⁶ degrees (finite, so the codec accepts it) gets
    no reply, is counted as a rejection, and no reference ever leaves the joint range."""
    config: Config = load_config(
        data={
            "control": {"address": "127.0.0.1:0"},
            "arms": {"right": {"port": free_port()}},
            "daemon": {"hold_before_start": 0.02},
        }
    )
    daemon = Daemon(config, {"right": SETUP2.params}, models={"right": MODEL})
    port = daemon.local_address("right")[1]
    stop = threading.Event()
    summary: list[Any] = []
    thread = threading.Thread(target=lambda: summary.append(daemon.run(0, should_stop=stop.is_set)))
    thread.start()
    robot = RobotPeer()
    answered_bad = 0
    refs: list[FloatArray] = []
    try:
        q = SETUP2.q_start.copy()
        for k in range(200):
            bad = k >= 20 and k % 4 == 1
            sent = q.copy()
            if bad:
                sent[0] = math.radians(1e6)
            robot.send(robot_bytes(k, sent, DT * k), ("127.0.0.1", port))
            reply = robot.receive(0.05 if bad else 2.0)
            if reply is None:
                assert bad, f"no reply to valid message {k}"
                continue
            answered_bad += bad
            ref = chain_from_sensor(reply)
            refs.append(ref)
            if not bad:
                q = ref
    finally:
        stop.set()
        thread.join(10)
        daemon.close()
        robot.close()
    stream = np.array(refs)
    assert (stream >= MODEL.lower).all() and (stream <= MODEL.upper).all()
    assert answered_bad == 0
    assert sum(summary[0].rejections["right"].values()) == 45
