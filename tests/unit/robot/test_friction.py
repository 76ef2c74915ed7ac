"""Friction identification, pure parts: the excitation's limits and the least-squares fit.

The fit is checked on synthetic readings made with the real arm model (Pinocchio inverse
dynamics), a known friction and offset, and Gaussian noise; the excitation's limits are
checked exactly, sample by sample.
"""

from __future__ import annotations

import dataclasses
import datetime
import re
import tomllib

import numpy as np
import pytest
from numpy.typing import NDArray

import robot_description
from egm_dmp.commands.identify import friction_toml
from egm_dmp.config import LimitsConfig, load_config
from egm_dmp.control.excitation import TICK, Excitation, ExcitationConfig, plan_excitation
from egm_dmp.daemon.identify import IdentifyRecording, IdentifyResult
from egm_dmp.errors import ConfigError, IdentificationError
from egm_dmp.robot.friction import (
    FrictionSamples,
    fit_friction,
    samples_from_stream,
)
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

FloatArray = NDArray[np.float64]

F_V = np.array([0.5, 0.5, 0.3, 0.3, 0.05, 0.05, 0.02])
F_C = np.array([0.4, 0.4, 0.3, 0.3, 0.05, 0.05, 0.02])
OFFSET = np.array([-0.1, 0.05, 0.0, 0.02, -0.01, 0.0, 0.03])
V_S = 0.01
SETTLE = 0.1


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel("right")


def _plan(model: ArmModel, q0: FloatArray | None = None, **changes: object) -> Excitation:
    limits = changes.pop("limits", LimitsConfig())
    assert isinstance(limits, LimitsConfig)
    config = dataclasses.replace(ExcitationConfig(), **changes)  # type: ignore[arg-type]
    start = HOME_CONFIGURATION["right"] if q0 is None else q0
    return plan_excitation(start, model.lower, model.upper, model.velocity_limit, limits, config)


def _arrays(plan: Excitation) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.int64]]:
    ticks = list(plan.ticks())
    t = np.array([k.t for k in ticks])
    q = np.array([k.q for k in ticks])
    qd = np.array([k.qd for k in ticks])
    window = np.array([k.window for k in ticks])
    return t, q, qd, window


def _labels(plan: Excitation, t: FloatArray, settle: float) -> NDArray[np.int64]:
    labels = np.full((len(t), 7), -1, dtype=np.int64)
    for w in plan.windows:
        rows = (t >= w.start + settle) & (t <= w.end)
        labels[np.ix_(rows, w.joints)] = w.index
    return labels


def _accel(plan: Excitation, t: float) -> FloatArray:
    """The excitation's acceleration at ``t`` (piecewise constant)."""
    for seg in plan.segments:
        if seg.start <= t < seg.end and seg.ramp > 0.0:
            s = t - seg.start
            if s < seg.ramp:
                return seg.speed / seg.ramp
            if s > seg.duration - seg.ramp:
                return -seg.speed / seg.ramp
    return np.zeros(7)


def _synthetic(
    model: ArmModel,
    plan: Excitation,
    *,
    viscous: FloatArray = F_V,
    coulomb: FloatArray = F_C,
    torque_noise: float = 0.0,
    joint_noise: float = 0.0,
    seed: int = 3,
) -> FrictionSamples:
    """An arm that follows the excitation exactly; torque = rnea + friction + offset + noise."""
    t, q, qd, _ = _arrays(plan)
    rng = np.random.default_rng(seed)
    qdd = np.array([_accel(plan, x) for x in t])
    tau = np.array([model.rnea(a, b, c) for a, b, c in zip(q, qd, qdd, strict=True)])
    tau += viscous * qd + coulomb * np.tanh(qd / V_S) + OFFSET
    tau += torque_noise * rng.standard_normal(tau.shape)
    q_meas = q + joint_noise * rng.standard_normal(q.shape)
    return samples_from_stream(t, q_meas, tau, _labels(plan, t, SETTLE), tick_mean=False)


# -- the excitation ---------------------------------------------------------------------------


@pytest.mark.parametrize("simultaneous", [True, False])
def test_excitation_respects_every_limit_and_returns_to_the_start(
    model: ArmModel, simultaneous: bool
) -> None:
    limits = LimitsConfig()
    config = ExcitationConfig(simultaneous=simultaneous, repeats=1)
    q0 = HOME_CONFIGURATION["right"]
    plan = _plan(model, simultaneous=simultaneous, repeats=1)
    t, q, qd, _ = _arrays(plan)
    scale = np.array(config.joint_scale)
    speed_cap = np.minimum(
        scale * max(config.speeds), limits.joint_speed_scale * model.velocity_limit
    )
    accel = np.minimum(scale * config.max_accel, min(config.accel_limit, limits.joint_accel_limit))
    # The wrist sweeps three times as far and fast, within ABB's default
    # \MaxSpeedDeviation (1 deg/s per 4 ms tick, 4.36 rad/s²) at its ramps.
    assert scale.tolist() == [1, 1, 1, 1, 3, 3, 3] and accel.max() < 4.36
    eps = 1e-12
    assert (np.abs(q - q0) <= scale * config.amplitude + eps).all()
    # The sweep reaches it: ±0.15 rad for joints 1-4, ±0.45 rad for the wrist.
    assert np.abs(q - q0).max(axis=0) == pytest.approx(scale * config.amplitude, abs=1e-5)
    assert (q >= model.lower + limits.position_margin - eps).all()
    assert (q <= model.upper - limits.position_margin + eps).all()
    assert (np.abs(qd) <= speed_cap + eps).all()
    assert (np.abs(np.diff(qd, axis=0)) <= accel * TICK + eps).all()
    # q and q̇ are consistent: the position step is the trapezoid-rule integral of the speed,
    # up to the curvature of a kink inside one tick.
    step = np.diff(q, axis=0) / TICK
    assert (np.abs(step - 0.5 * (qd[1:] + qd[:-1])) <= accel * TICK / 4 + eps).all()
    # Starts and ends exactly at q0, at rest.
    assert np.array_equal(q[0], q0) and np.array_equal(q[-1], q0)
    assert not qd[0].any() and not qd[-1].any()
    assert t[-1] >= plan.duration
    if not simultaneous:
        assert (np.count_nonzero(qd, axis=1) <= 1).all()


def test_windows_are_exactly_constant_and_cover_both_directions(model: ArmModel) -> None:
    plan = _plan(model)
    t, _, qd, window = _arrays(plan)
    assert plan.windows and not plan.skipped_speeds
    for w in plan.windows:
        rows = window == w.index
        assert rows.sum() >= round(0.35 / TICK) - 1
        # Every tick inside the window has exactly the window's speed.
        assert (qd[rows] == w.speed).all()
        assert ((t[rows] >= w.start) & (t[rows] <= w.end)).all()
        assert w.joints.all()
    speeds = {(w.nominal_speed, bool(np.sign(w.speed[0]) > 0)) for w in plan.windows}
    assert speeds == {(v, d) for v in ExcitationConfig().speeds for d in (True, False)}
    # Faster passes are repeated: each speed gets about the same cruise time.
    cruise = {v: 0.0 for v in ExcitationConfig().speeds}
    for w in plan.windows:
        cruise[w.nominal_speed] += w.end - w.start
    assert max(cruise.values()) < 1.6 * min(cruise.values())
    # Outside the windows the label is -1.
    assert (window[~np.isin(window, [w.index for w in plan.windows])] == -1).all()


def test_sweep_is_clipped_at_a_position_limit(model: ArmModel) -> None:
    limits = LimitsConfig()
    q0 = np.array(HOME_CONFIGURATION["right"])
    q0[3] = model.lower[3] + limits.position_margin + 0.05
    plan = _plan(model, q0)
    _, q, _, _ = _arrays(plan)
    assert plan.low[3] == model.lower[3] + limits.position_margin
    assert q[:, 3].min() >= model.lower[3] + limits.position_margin - 1e-12
    assert plan.high[3] == q0[3] + 0.15
    assert plan.excited.all()


def test_a_joint_without_room_is_not_moved(model: ArmModel) -> None:
    limits = LimitsConfig()
    q0 = np.array(HOME_CONFIGURATION["right"])
    q0[5] = model.upper[5] - limits.position_margin
    q0[6] = model.upper[6] - limits.position_margin - 0.02
    plan = _plan(model, q0, amplitude=0.04, speeds=(0.05, 0.08), joint_scale=(1.0,) * 7)
    _, q, _, _ = _arrays(plan)
    # Joint 6 sits at its limit: 0.04 rad of room, less than min_sweep (0.05 rad); joint 7
    # has 0.06 rad and sweeps them.
    assert not plan.excited[5] and plan.excited[6]
    assert (q[:, 5] == q0[5]).all()
    assert q[:, 6].max() == pytest.approx(q0[6] + 0.02) and q[:, 6].min() == q0[6] - 0.04
    assert not any(w.joints[5] for w in plan.windows)


def test_the_speed_limit_of_the_configuration_is_used(model: ArmModel) -> None:
    plan = _plan(model, limits=LimitsConfig(joint_speed_scale=0.05))
    _, _, qd, _ = _arrays(plan)
    cap = 0.05 * model.velocity_limit  # 0.157 rad/s for joints 1-4, 0.349 for 5-7
    assert (np.abs(qd) <= np.minimum(cap, [0.4] * 4 + [1.2] * 3) + 1e-12).all()
    # The wrist, three times as fast, reaches its cap first; joints 1-4 keep their passes in
    # step with it, at a third of its speed.
    assert np.abs(qd[:, 4:]).max() == pytest.approx(cap[4])
    assert np.abs(qd[:, :4]).max() == pytest.approx(cap[4] / 3.0)
    assert (np.abs(np.diff(qd, axis=0)) <= 4.0 * TICK + 1e-12).all()


def test_the_accel_limit_of_the_configuration_is_used(model: ArmModel) -> None:
    plan = _plan(model, limits=LimitsConfig(joint_accel_limit=0.5))
    _, _, qd, _ = _arrays(plan)
    assert (plan.accel == 0.5).all()
    assert (np.abs(np.diff(qd, axis=0)) <= 0.5 * TICK + 1e-12).all()
    # At 0.5 rad/s² the wrist's passes at 3 × 0.25 and 3 × 0.4 rad/s have no cruise of 0.35 s
    # within ±0.45 rad: those speeds are left out.
    assert plan.skipped_speeds == (0.25, 0.4)
    assert {w.nominal_speed for w in plan.windows} == {0.15}


def test_a_start_outside_the_limits_is_refused(model: ArmModel) -> None:
    q0 = np.array(HOME_CONFIGURATION["right"])
    q0[1] = model.upper[1] - 0.01  # inside the URDF range, inside the 0.02 rad margin
    with pytest.raises(IdentificationError) as info:
        _plan(model, q0)
    assert info.value.reason == "start_outside_limits"
    assert "joint 2" in str(info.value)


def test_bad_excitation_settings_are_config_errors() -> None:
    with pytest.raises(ConfigError, match=r"excitation\.speeds"):
        ExcitationConfig(speeds=(0.1, -0.2))
    with pytest.raises(ConfigError, match=r"excitation\.joints"):
        ExcitationConfig(joints=(0, 7))
    with pytest.raises(ConfigError, match=r"excitation\.amplitude"):
        ExcitationConfig(amplitude=float("nan"))
    for scale in ((1.0,) * 6, (1.0,) * 6 + (0.0,), (1.0,) * 6 + (float("inf"),)):
        with pytest.raises(ConfigError, match=r"excitation\.joint_scale"):
            ExcitationConfig(joint_scale=scale)
    with pytest.raises(ConfigError, match=r"excitation\.accel_limit"):
        ExcitationConfig(accel_limit=-1.0)


# -- the fit ----------------------------------------------------------------------------------


def test_fit_recovers_known_friction_and_offset_from_noisy_samples(model: ArmModel) -> None:
    plan = _plan(model)
    samples = _synthetic(model, plan, torque_noise=0.02, joint_noise=1e-5)
    fit = fit_friction(model, samples, V_S)
    assert fit.identified
    for j, joint in enumerate(fit.joints):
        assert abs(joint.viscous - F_V[j]) <= max(0.05 * F_V[j], 0.01), (j, joint)
        assert abs(joint.coulomb - F_C[j]) <= max(0.05 * F_C[j], 0.01), (j, joint)
        assert abs(joint.offset - OFFSET[j]) <= 0.01, (j, joint)
        # The residual is the torque noise (0.02 N·m), not a misfit.
        assert 0.018 <= joint.rms_residual <= 0.023, (j, joint)
        assert joint.windows == len(plan.windows)
        assert 0.0 < joint.uncertainty <= 0.01
        scale = ExcitationConfig().joint_scale[j]
        assert joint.speed_min == pytest.approx(0.15 * scale, abs=1e-3)
        assert joint.speed_max == pytest.approx(0.4 * scale, abs=1e-3)


def test_fit_is_exact_without_noise_and_ignores_the_ramps(model: ArmModel) -> None:
    """The ramps carry M q̈ of several N·m; only the constant-speed windows are fitted."""
    plan = _plan(model, repeats=1)
    fit = fit_friction(model, _synthetic(model, plan), V_S)
    for j, joint in enumerate(fit.joints):
        assert joint.viscous == pytest.approx(F_V[j], abs=1e-9)
        assert joint.coulomb == pytest.approx(F_C[j], abs=1e-9)
        assert joint.offset == pytest.approx(OFFSET[j], abs=1e-9)
        assert joint.rms_residual < 1e-9


def test_a_gravity_model_error_along_the_sweep_is_not_read_as_friction(
    model: ArmModel,
) -> None:
    """The robot's links are 10 % heavier than the model's (the bundled URDF with every mass
    scaled): its gravity torque differs from the model's by an amount that varies along the
    sweep. Each window starts 0.1 s late, so the samples of a pass towards +q lie higher in
    the sweep than those of the pass back; a fit without a position term would take part of
    that difference for viscous friction."""
    urdf = robot_description.urdf_path().read_text()
    heavier = re.sub(
        r'<mass value="([0-9.eE+-]+)"/>', lambda m: f'<mass value="{1.1 * float(m[1])!r}"/>', urdf
    )
    assert heavier != urdf
    robot = ArmModel("right", urdf_xml=heavier)
    plan = _plan(model, repeats=1)
    q0 = plan.q0
    gravity_error = np.abs(robot.gravity(q0) - model.gravity(q0))
    assert gravity_error.max() > 0.3  # N·m: far more than the friction of the wrist
    fit = fit_friction(model, _synthetic(robot, plan), V_S)
    for j, joint in enumerate(fit.joints):
        assert abs(joint.viscous - F_V[j]) <= 0.02 * F_V[j], (j, joint.viscous)
        assert abs(joint.coulomb - F_C[j]) <= 0.01 * F_C[j], (j, joint.coulomb)


def test_a_negative_fit_is_clamped_and_noted(model: ArmModel) -> None:
    plan = _plan(model, repeats=1)
    coulomb = F_C.copy()
    coulomb[6] = -0.01
    fit = fit_friction(model, _synthetic(model, plan, coulomb=coulomb), V_S)
    assert fit.joints[6].coulomb == pytest.approx(-0.01, abs=1e-9)
    viscous, clamped, notes = fit.clamped()
    assert clamped[6] == 0.0 and clamped[:6] == pytest.approx(tuple(F_C[:6]), abs=1e-9)
    assert viscous == pytest.approx(tuple(F_V), abs=1e-9)
    assert notes == ("joint 7 F_c -0.01 -> 0",)


def test_too_much_noise_is_reported_as_not_identified(model: ArmModel) -> None:
    plan = _plan(model, repeats=1)
    fit = fit_friction(model, _synthetic(model, plan, torque_noise=2.0), V_S)
    assert not fit.identified
    assert all(not j.identified and j.reason.startswith("too noisy") for j in fit.joints)


def test_one_direction_is_not_enough(model: ArmModel) -> None:
    plan = _plan(model, repeats=1)
    samples = _synthetic(model, plan)
    positive = samples.window.copy()
    for w in plan.windows:
        if w.speed[0] < 0.0:
            positive[positive == w.index] = -1
    fit = fit_friction(model, dataclasses.replace(samples, window=positive), V_S)
    assert not any(j.identified for j in fit.joints)
    assert "both directions" in fit.joints[0].reason


def test_samples_pair_a_tick_mean_torque_with_the_mid_tick_position() -> None:
    t = np.array([0.0, 0.004, 0.008])
    q = np.outer([0.0, 0.001, 0.003], np.ones(7))
    tau = np.outer([1.0, 2.0, 3.0], np.ones(7))
    window = np.zeros((3, 7), dtype=np.int64)
    mean = samples_from_stream(t, q, tau, window, tick_mean=True)
    end = samples_from_stream(t, q, tau, window, tick_mean=False)
    assert np.allclose(mean.qd[:, 0], [0.25, 0.5])
    assert np.allclose(mean.q[:, 0], [0.0005, 0.002]) and np.allclose(end.q[:, 0], [0.001, 0.003])
    assert np.array_equal(mean.tau[:, 0], [2.0, 3.0])
    with pytest.raises(ConfigError):
        samples_from_stream(t[::-1], q, tau, window, tick_mean=True)


def test_friction_file_loads_as_the_wrench_section(model: ArmModel, tmp_path: object) -> None:
    plan = _plan(model, repeats=1)
    coulomb = F_C.copy()
    coulomb[2] = -0.02
    samples = _synthetic(model, plan, coulomb=coulomb)
    fit = fit_friction(model, samples, V_S)
    n = len(samples.q)
    recording = IdentifyRecording(
        arm="right",
        plan=plan,
        t=np.zeros(n),
        q=samples.q,
        tau=samples.tau,
        q_ref=samples.q,
        window=samples.window,
        q_final=plan.q0.copy(),
        datagrams=n,
        rejected=0,
        not_current=0,
        missing_torque=0,
        no_clock=0,
        wall_time=1.0,
    )
    when = datetime.datetime(2025, 1, 2, 3, 4, 5, tzinfo=datetime.UTC)
    text = friction_toml(IdentifyResult(recording, fit), "right", when)
    data = tomllib.loads(text)
    assert set(data) == {"wrench"}
    user = {"limits": {"joint_speed_scale": 0.3}, "wrench": {"force_deadzone": 4.0}}
    merged = {**user, "wrench": {**user["wrench"], **data["wrench"]}}
    config = load_config(data=merged)
    assert config.wrench.force_deadzone == 4.0
    assert config.wrench.friction_coulomb[2] == 0.0
    assert config.wrench.friction_coulomb[0] == pytest.approx(F_C[0], abs=1e-6)
    assert config.wrench.friction_viscous == pytest.approx(tuple(F_V), abs=1e-6)
    assert config.wrench.friction_speed_scale == V_S
    assert "clamped to 0" in text and "joint 3 F_c -0.02 -> 0" in text
    assert "2025-01-02 03:04:05 UTC" in text
    # One comment line per joint with its offset.
    rows = [line for line in text.splitlines() if line.startswith("#     ")]
    assert len(rows) == 7
    assert float(rows[0].split()[5]) == pytest.approx(OFFSET[0], abs=1e-4)
