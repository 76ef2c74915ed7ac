"""The fused cycle (one compiled call after the model terms) against the readable cycle.

Three controllers answer the same feedback, session by session: the reference (the
Python/NumPy/Pinocchio code, ``jit.use_compiled`` False), the per-stage kernels
(``ControlCycle.fused`` False) and the fused cycle. The robot is a simple plant that
follows the reference controller's command one cycle late, with torques of gravity, noise
and ``Jᵀ F`` during pushes; it is blocked for a while (the tracking supervision holds the
arm); the goal is moved; a commanded stop brakes the arm; the next movement runs in a
resumed session; the daemon's stop ends it. With ``limits = "time_scale"`` the limits'
term of τ_a rides along (at 4x the demonstrated speed it binds). Every output — q_ref,
q̇_ref, the telemetry vector and the result's flags and values — is held to 1e-12,
relative to the signal's peak so far in the run (the largest absolute value of that output
of the reference up to this cycle; absolute below 1). The flags must be equal.

Why the peak and not the value of the cycle: the kernels agree with the reference to the
last bit or two per call, and the closed loop carries those bits on. After the fault hold
of the blocked arm, ω̇_r jumps to about 8 rad/s² and back within two cycles; its difference
(about 4e-12 rad/s², from the per-stage kernels already) is 5e-13 of that peak but 1e-11 of
the cycle after. The fused cycle runs the per-stage kernels' own helpers in their order and
takes NumPy's J q̇ for the twist, so it agrees with them to the bit: it is held to the
per-stage path at 1e-12, and the per-stage path to the reference.

With the time scaling the per-stage path is held to the reference at 3e-11 only (1x:
measured 3.3e-12). The time scaling's rate divides by the joint speed it brakes, and its
barrier ``γ ā²/max(1 − ā², γ ε)`` (Dahlin's, ε = 1e-3) has a slope up to
``1/(γ ε)² = 4e6`` near the limit; τ_a integrates that rate, so the kernels' last bits grow
there. Where the limits bind (4x) the time scaling also bounds the whole τ̇_a within the
cycle (``LimitTimeScale.bound_rate``), by bounds that divide by the joint speeds too, and
cuts the measured deviation's rise; with the torque source and the measured deviation,
after the blocked arm's catch-up, τ_a moves by hundreds per second there, and the
per-stage path is held to the reference at 3e-10 (measured 9.1e-11 on ÿ_r; 9e-12 before
the bound). Setup 2 at 2x with 2 and 4 cm pushes, where the bound cuts the measured
deviation's rise, stays at 3e-14 (held at 1e-12). The fused path equals the per-stage path
to the bit throughout.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from egm_dmp.config import load_config
from egm_dmp.control import compiled as control_compiled
from egm_dmp.control.cycle import NOMINAL_PERIOD, ControlCycle, CycleResult, Feedback
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.dmp import jit
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.offline.setups import setup2
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel, pose_of

TOLERANCE = 1e-12
#: The per-stage kernels against the reference with the time scaling (module docstring).
BARRIER_TOLERANCE = 3e-11
#: The same where the time scaling's rate bound cuts the measured deviation's rise hard
#: (module docstring).
BOUND_TOLERANCE = 3e-10
DT = NOMINAL_PERIOD
MODEL = ArmModel("right")
PLANT = ArmModel("right")
PARAMS = setup2().params
HOME = np.array(HOME_CONFIGURATION["right"])

pytestmark = pytest.mark.skipif(
    jit.reference_reason() is not None, reason="the compiled kernels are not available"
)


@dataclass
class Tick:
    """What happens in one cycle of the script."""

    mode: Mode
    push: np.ndarray | None = None  # F on the robot at tool0 [N, N·m]
    blocked: bool = False  # the robot does not move
    disturbance: np.ndarray | None = None  # injected into the reference
    bad_torque: bool = False  # a torque reading that is not finite (rejected)
    command: str = ""  # "goal", "brake", "begin", "session" before the cycle
    displace: np.ndarray | None = None  # the robot held this far off the command [m]


def script() -> Iterator[Tick]:
    push_a = np.array([0.0, 15.0, 0.0, 0.0, 0.0, 1.0])
    push_b = np.array([-8.0, 0.0, -10.0, 0.5, 0.0, 0.0])
    yield Tick(Mode.HOLDING, command="session")
    for _ in range(49):
        yield Tick(Mode.HOLDING)
    for k in range(900):
        push = push_a if 150 <= k < 200 else push_b if 450 <= k < 500 else None
        yield Tick(
            Mode.RUNNING,
            push=push,
            blocked=250 <= k < 330,
            disturbance=np.array([0.0, 0.0, 0.3, 0.0, 0.0, 0.0]) if 600 <= k < 610 else None,
            command="goal" if k == 650 else "",
            bad_torque=k == 550,
        )
    yield Tick(Mode.RUNNING, command="brake")
    for _ in range(150):
        yield Tick(Mode.RUNNING)
    yield Tick(Mode.HOLDING, command="session")
    for _ in range(49):
        yield Tick(Mode.HOLDING)
    yield Tick(Mode.RUNNING, command="begin")
    for k in range(400):
        yield Tick(Mode.RUNNING, push=push_a if 100 <= k < 130 else None)
    for _ in range(100):
        yield Tick(Mode.STOPPING)


class Plant:
    """The robot: follows a command one cycle late unless blocked; torques of gravity, noise
    and the pushes."""

    def __init__(self, seed: int) -> None:
        self.q = HOME.copy()
        self.t = 1000.0
        self.seqno = 0
        self.rng = np.random.default_rng(seed)

    def feedback(self, tick: Tick) -> Feedback:
        tau = PLANT.gravity(self.q) + 0.02 * self.rng.standard_normal(7)
        if tick.push is not None:
            tau -= PLANT.jacobian(self.q).T @ tick.push
        if tick.bad_torque:
            tau[3] = np.nan
        self.seqno += 1
        return Feedback(self.q.copy(), self.t, self.seqno, tau)

    def follow(self, result: CycleResult, tick: Tick) -> None:
        if not tick.blocked:
            self.q = np.array(result.q_ref)
            if tick.displace is not None:
                self.q += np.linalg.pinv(PLANT.jacobian(self.q)[:3]) @ tick.displace
        self.t += DT


class Peaks:
    """The largest absolute value of each output of the reference so far, and the share of
    it two paths may differ by."""

    def __init__(self, tolerance: float) -> None:
        self.peak: dict[str, float] = {}
        self.tolerance = tolerance

    def assert_close(self, what: str, key: str, fast: object, reference: object) -> None:
        fast_v = np.atleast_1d(np.asarray(fast, dtype=np.float64))
        ref_v = np.atleast_1d(np.asarray(reference, dtype=np.float64))
        assert fast_v.shape == ref_v.shape, what
        missing = np.isnan(ref_v)  # e.g. no torques reported: NaN in both, in the same places
        assert np.array_equal(np.isnan(fast_v), missing), what
        fast_v, ref_v = fast_v[~missing], ref_v[~missing]
        if ref_v.size == 0:
            return
        peak = max(self.peak.get(key, 1.0), float(np.max(np.abs(ref_v))))
        self.peak[key] = peak
        err = float(np.max(np.abs(fast_v - ref_v)))
        assert err <= self.tolerance * peak, (
            f"{what}: |compiled - reference| = {err:.3g}, peak {peak:.3g}"
        )


def _cycle(
    control: ControlCycle,
    compiled: bool,
    tick: Tick,
    feedback: Feedback,
    params: DmpParameters,
) -> CycleResult:
    saved = jit.use_compiled
    jit.use_compiled = compiled
    try:
        if tick.command == "session":
            control.start_session(feedback)
        elif tick.command == "goal":
            assert control.params is not None
            control.move_goal(control.params.goal_position + np.array([0.02, -0.03, 0.01]), None)
        elif tick.command == "brake":
            control.brake()
        elif tick.command == "begin":
            assert control.run_params is None  # the brake ended the movement
            control.begin(params)
        return control.cycle(feedback, tick.mode, disturbance=tick.disturbance)
    finally:
        jit.use_compiled = saved


def _compare(
    k: int,
    tick: Tick,
    pairs: tuple[
        tuple[ControlCycle, CycleResult, ControlCycle, CycleResult, Peaks],
        tuple[ControlCycle, CycleResult, ControlCycle, CycleResult, Peaks],
    ],
) -> None:
    """Cycle ``k``'s outputs of the per-stage path against the reference's and of the fused
    path against the per-stage path's: (path, its result, the base, its result, peaks)."""
    for path, (control, other, base, base_result, peaks) in zip(
        ("per-stage", "fused"), pairs, strict=True
    ):
        where = f"{path}, cycle {k} ({tick.mode.name})"
        for key, value, expected in (
            ("q_ref", other.q_ref, base_result.q_ref),
            ("qd_ref", other.qd_ref, base_result.qd_ref),
            ("pose_error", other.pose_error, base_result.pose_error),
            ("tau_a", other.tau_a, base_result.tau_a),
        ):
            peaks.assert_close(f"{key}, {where}", key, value, expected)
        flags = (other.converged, other.diverged, other.limited, other.held)
        expected_flags = (
            base_result.converged,
            base_result.diverged,
            base_result.limited,
            base_result.held,
        )
        assert flags == expected_flags, where
        for name in LAYOUT.names:
            sl = LAYOUT.slice(name)
            peaks.assert_close(
                f"telemetry {name}, {where}",
                name,
                control.telemetry[sl],
                base.telemetry[sl],
            )
        # What the cycle keeps for its callers, made from the fused arrays on demand.
        peaks.assert_close(
            f"errors, {where}", "error_sq", control.last_error_sq, base.last_error_sq
        )
        peaks.assert_close(f"xi, {where}", "xi", control.xi_norms, base.xi_norms)
        state, expected_state = control.loop_state, base.loop_state
        assert (state is None) == (expected_state is None), where
        if state is not None and expected_state is not None:
            assert state.t == expected_state.t, where
            for key in ("x", "y_c", "z", "q_c", "omega_z", "e_p", "e_o", "eps_c", "eta"):
                peaks.assert_close(
                    f"state {key}, {where}",
                    f"state {key}",
                    getattr(state, key),
                    getattr(expected_state, key),
                )
        if k % 25 == 0 and base.last_step is not None:
            trace, expected_trace = control.last_step, base.last_step
            assert trace is not None, where
            for key in ("ydd_r", "wd_r", "yd_c", "w_c", "d_ac", "d_cg", "tau_a"):
                peaks.assert_close(
                    f"step {key}, {where}",
                    key + " step",
                    getattr(trace.output, key),
                    getattr(expected_trace.output, key),
                )
            assert trace.output.state.t == expected_trace.output.state.t, where
            peaks.assert_close(
                f"measured, {where}", "v_a", trace.measured.v_a, expected_trace.measured.v_a
            )
        if control.estimator is not None:
            est, expected_est = control.estimator.last, base.estimator.last  # type: ignore[union-attr]
            peaks.assert_close(
                f"estimate, {where}",
                "estimate",
                est.wrench_filtered,
                expected_est.wrench_filtered,
            )
            assert est.in_contact == expected_est.in_contact, where
            # τ̂_ext too: the force dead zone can hide a different residual in the wrench.
            peaks.assert_close(
                f"external torque, {where}",
                "tau_external",
                est.tau_external,
                expected_est.tau_external,
            )


@pytest.mark.parametrize(
    ("limits", "speed"),
    [("clip", 1.0), ("time_scale", 1.0), ("time_scale", 4.0)],
)
@pytest.mark.parametrize(
    ("source", "deviation", "form"),
    [
        ("torque", True, "log_linear"),
        ("torque", False, "paper"),
        ("none", True, "paper"),
        ("none", False, "log_linear"),
    ],
)
def test_fused_cycle_equals_the_reference_through_whole_sessions(
    source: str, deviation: bool, form: str, limits: str, speed: float
) -> None:
    """``speed``: the DMP run that many times faster than demonstrated (at 4x the joint
    limits bind and the time scaling slows it down, ``limits = "time_scale"``)."""
    params = dataclasses.replace(PARAMS, orientation_form=form)
    params = params.with_tau(params.tau / speed)
    config = load_config(
        data={
            "wrench": {"source": source},
            "coupling": {"measured_deviation": deviation, "limits": limits},
            "limits": {"max_pose_error": 0.01},
        }
    )
    reference = ControlCycle(MODEL, config, params)
    staged = ControlCycle(MODEL, config, params)
    staged.fused = False
    fused = ControlCycle(MODEL, config, params)
    plant = Plant(seed=7)
    # The per-stage path against the reference; the fused path against the per-stage path.
    if limits == "clip":
        to_reference = Peaks(TOLERANCE)
    else:
        to_reference = Peaks(BARRIER_TOLERANCE if speed == 1.0 else BOUND_TOLERANCE)
    to_stages = Peaks(TOLERANCE)
    fused_cycles = held = limited = contact = bound = 0
    slowest = 0.0
    for k, tick in enumerate(script()):
        feedback = plant.feedback(tick)
        want = _cycle(reference, False, tick, feedback, params)
        stage = _cycle(staged, True, tick, feedback, params)
        got = _cycle(fused, True, tick, feedback, params)
        fused_cycles += fused._trace_fused and tick.mode is Mode.RUNNING
        _compare(k, tick, ((staged, stage, reference, want, to_reference),
                           (fused, got, staged, stage, to_stages)))  # fmt: skip
        held += want.held
        limited += want.limited
        contact += bool(reference.telemetry[LAYOUT.index("contact")])
        bound += reference.telemetry[LAYOUT.index("limit_bound")] != 0.0
        slowest = max(slowest, reference.time_scale.term)
        plant.follow(want, tick)
    # The script reached what it is for: fused cycles, holds, clamps, contact.
    assert fused_cycles > 1000
    # At 4x the time scaling leaves the clamps little (nothing without the torque source),
    # and slows the DMP so much that the blocked arm is not a tracking fault.
    assert held > 0 or speed > 1.0
    assert limited > 0 or speed > 1.0
    if limits == "time_scale":  # the time scaling acted, on the fused cycles too
        assert slowest > 0.05
        if speed > 1.0:
            assert bound > 0
    if source == "torque":
        assert contact > 20
        rejected = [c.estimator.rejected_count for c in (reference, staged, fused)]  # type: ignore[union-attr]
        assert rejected[0] > 0 and rejected[1:] == rejected[:1] * 2
    for a, b in ((fused, reference), (staged, reference)):
        assert a.time_scale.rate_cuts == b.time_scale.rate_cuts
        assert a.safety_events == b.safety_events and a.fault_holds == b.fault_holds
        assert a.limiter_clamps == b.limiter_clamps == b.safety_events - b.fault_holds
        assert a.dmp_restarts == b.dmp_restarts


def test_the_fused_kernel_is_warmed_up_and_its_cache_knows_its_helpers_files() -> None:
    """warm_up loads CYCLE like every kernel; numba's cache only checks the kernel's own
    file, so the files of the helpers it calls are hashed beside the cache's index and a
    change there compiles it anew (egm_dmp.dmp.jit.Kernel)."""
    control_compiled.warm_up(release=False)
    kernel = control_compiled.CYCLE
    assert kernel in control_compiled.KERNELS and kernel.compiled
    files = {Path(f).name for f in kernel.dependency_files()}
    assert {"compiled.py", "telemetry.py", "coupling.py"} <= files
    assert len([f for f in kernel.dependency_files() if f.endswith("compiled.py")]) == 2
    index = kernel.index_file()
    if index is not None:  # a writable cache
        stamp = Path(f"{index}.deps").read_text(encoding="ascii")
        assert stamp == jit._files_digest(kernel.dependency_files())


@pytest.mark.parametrize("dynamics", [True, False])
def test_cycle_terms_are_the_separate_calls_to_the_bit(dynamics: bool) -> None:
    """ArmModel.cycle_terms makes the separate methods' Pinocchio calls in one method."""
    rng = np.random.default_rng(3)
    q, qd = HOME + 0.2 * rng.standard_normal(7), rng.standard_normal(7)
    q_r, qd_r = HOME + 0.2 * rng.standard_normal(7), rng.standard_normal(7)
    pose_m, jac, mass, coriolis, gravity, pose_r, jac_r, drift = MODEL.cycle_terms(
        q, qd, q_r, qd_r, dynamics
    )
    y_a, q_a, jac_a, drift_a = MODEL.pose_and_task_terms(q_r, qd_r)
    for got, want in zip(pose_of(pose_r), (y_a, q_a), strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(jac_r, jac_a)
    np.testing.assert_array_equal(drift, drift_a)
    if dynamics:
        y_m, q_m, jac_m = MODEL.pose_and_jacobian(q)
        np.testing.assert_array_equal(jac, jac_m)
        np.testing.assert_array_equal(mass, MODEL.mass_matrix(q))
        np.testing.assert_array_equal(coriolis, MODEL.coriolis_matrix(q, qd))
        np.testing.assert_array_equal(gravity, MODEL.gravity(q))
    else:
        y_m, q_m = MODEL.fk(q)
        assert jac is None and mass is None and coriolis is None and gravity is None
    for got, want in zip(pose_of(pose_m), (y_m, q_m), strict=True):
        np.testing.assert_array_equal(got, want)


def push_script(push: float) -> Iterator[Tick]:
    """A session of Setup 2 whose robot two pushes displace by ``push`` [m]: along −x at
    0.6-1.4 s and along +z at 1.6-2.4 s of the movement, each ramped over 0.1 s."""
    pushes = ((0.6, np.array([-push, 0.0, 0.0])), (1.6, np.array([0.0, 0.0, push])))
    yield Tick(Mode.HOLDING, command="session")
    for _ in range(49):
        yield Tick(Mode.HOLDING)
    for k in range(900):
        t = (k + 1) * DT
        offset = np.zeros(3)
        for start, d in pushes:
            s = t - start
            if 0.0 <= s <= 0.8:
                offset += d * min(1.0, s / 0.1, (0.8 - s) / 0.1)
        yield Tick(Mode.RUNNING, displace=offset if offset.any() else None)


@pytest.mark.parametrize("push", [0.02, 0.04])
def test_fused_cycle_equals_the_reference_where_pushes_bind_the_rate_bound(push: float) -> None:
    """Setup 2 at 2x with limits that bind there (as the figures set them), its robot
    displaced by pushes the measured deviation feels: the time scaling bounds the sum of
    τ_a's added rates within the cycle (``LimitTimeScale.bound_rate``, in the fused kernel
    the same), and cuts the measured deviation's rise. The fused path equals the per-stage
    path and the per-stage path the reference (both at TOLERANCE), and the reference's
    acceleration stays within the limit (1.30 times it at 4 cm before the bound was held
    within ±MAX_RATE, where −ρ q̇ is no longer the braking)."""
    from egm_dmp.tools.limit_figures import binding_limits

    params = PARAMS.with_start(*MODEL.fk(HOME))
    params = params.with_tau(params.tau / 2.0)
    speed_scale, accel = binding_limits(params, HOME)
    config = load_config(
        data={
            "coupling": {"limits": "time_scale"},
            "limits": {"joint_speed_scale": speed_scale, "joint_accel_limit": accel},
        }
    )
    reference = ControlCycle(MODEL, config, params)
    staged = ControlCycle(MODEL, config, params)
    staged.fused = False
    fused = ControlCycle(MODEL, config, params)
    plant = Plant(seed=11)
    to_reference = Peaks(TOLERANCE)
    to_stages = Peaks(TOLERANCE)
    fused_cycles = 0
    peak_accel = 0.0
    for k, tick in enumerate(push_script(push)):
        feedback = plant.feedback(tick)
        want = _cycle(reference, False, tick, feedback, params)
        stage = _cycle(staged, True, tick, feedback, params)
        got = _cycle(fused, True, tick, feedback, params)
        fused_cycles += fused._trace_fused and tick.mode is Mode.RUNNING
        _compare(k, tick, ((staged, stage, reference, want, to_reference),
                           (fused, got, staged, stage, to_stages)))  # fmt: skip
        if k > 60:
            peak_accel = max(peak_accel, float(reference.telemetry[LAYOUT.slice("limit_ratio")][1]))
        plant.follow(want, tick)
    assert fused_cycles > 800
    cuts = [c.time_scale.rate_cuts for c in (reference, staged, fused)]
    assert cuts[0] > 0 and cuts[1:] == cuts[:1] * 2  # the bound cut, on every path alike
    assert peak_accel <= 1.01
    for a in (fused, staged):
        assert a.limiter_clamps == reference.limiter_clamps
