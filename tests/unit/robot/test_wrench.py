"""Tests of egm_dmp.robot.wrench and egm_dmp.robot.momentum_observer against a Pinocchio plant.

The plant is built here directly from the bundled URDF (independent of
``egm_dmp.robot.kinematics``): the right arm, integrated with ``aba`` at 1 kHz (semi-implicit
Euler), held or driven by a PD-plus-gravity servo, with a scripted wrench on tool0 applied as
``Jᵀ F`` and optional friction.
The estimator runs at the EGM rate (4 ms) on the sampled state: a backward finite difference of
``q`` as the joint speed and the servo torque (plus seeded noise) as the measured torque.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray

import robot_description
from egm_dmp.errors import ConfigError
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel, joint_names
from egm_dmp.robot.wrench import (
    ContactEstimate,
    ContactEstimator,
    EstimateStatus,
    WrenchConfig,
    saturate_norm,
    soft_deadzone_norm,
)

FloatArray = NDArray[np.float64]
PLANT_DT = 0.001
SUBSTEPS = 4
EGM_DT = PLANT_DT * SUBSTEPS
PUSH = np.array([5.0, -3.0, 2.0, 0.3, 0.2, -0.1])
HOME = np.array(HOME_CONFIGURATION["right"])
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
Reference = Callable[[float], tuple[FloatArray, FloatArray]]
WrenchProfile = Callable[[float], FloatArray]


class Plant:
    """Right YuMi arm: aba at 1 kHz, PD + gravity servo, wrench on tool0, friction."""

    def __init__(
        self,
        q0: FloatArray,
        friction_viscous: FloatArray | None = None,
        friction_coulomb: FloatArray | None = None,
        friction_speed_scale: float = 0.01,
    ) -> None:
        full = pin.buildModelFromXML(robot_description.urdf_text())
        keep = set(joint_names("right"))
        locked = [full.getJointId(n) for n in full.names[1:] if n not in keep]
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full))
        assert [self.model.names[i] for i in range(1, 8)] == list(joint_names("right"))
        self.data = self.model.createData()
        self.frame = self.model.getFrameId("yumi_tool0_r")
        self.q = np.array(q0, dtype=np.float64)
        self.v = np.zeros(7)
        self.t = 0.0
        mass = pin.crba(self.model, self.data, self.q)
        self.kp = np.array([400.0, 400.0, 200.0, 200.0, 50.0, 50.0, 20.0])
        self.kd = 2.0 * np.sqrt(self.kp * np.diag(mass))
        self.fv = np.zeros(7) if friction_viscous is None else friction_viscous
        self.fc = np.zeros(7) if friction_coulomb is None else friction_coulomb
        self.vs = friction_speed_scale
        self.tau_servo = pin.computeGeneralizedGravity(self.model, self.data, self.q).copy()

    def step(self, q_des: FloatArray, v_des: FloatArray, wrench_on_robot: FloatArray) -> None:
        """Advance 1 ms."""
        m, d = self.model, self.data
        gravity = pin.computeGeneralizedGravity(m, d, self.q)
        self.tau_servo = self.kp * (q_des - self.q) + self.kd * (v_des - self.v) + gravity
        friction = self.fv * self.v + self.fc * np.tanh(self.v / self.vs)
        tau = self.tau_servo - friction
        if np.any(wrench_on_robot):
            jac = pin.computeFrameJacobian(m, d, self.q, self.frame, LWA)
            tau = tau + jac.T @ wrench_on_robot
        acc = pin.aba(m, d, self.q, self.v, tau)
        self.v = self.v + acc * PLANT_DT
        self.q = self.q + self.v * PLANT_DT
        self.t += PLANT_DT

    @property
    def tau_reported(self) -> FloatArray:
        """The servo torque of the last sub-step, as torqueRef would report it [N·m]."""
        return np.array(self.tau_servo)

    def tick(self, reference: Reference, wrench_on_robot: WrenchProfile) -> None:
        """Advance one EGM period (4 sub-steps)."""
        for _ in range(SUBSTEPS):
            q_des, v_des = reference(self.t)
            self.step(q_des, v_des, wrench_on_robot(self.t))


class SimPlant:
    """sim_server's dynamic plant (``ArmPlant``: its servo, friction, implicit integrator).

    ``interpolate=False`` steps it as the simulator does: one ``step`` per 4 ms tick with the
    end-of-tick reference held over the 4 sub-steps, reporting the last sub-step's ``τ_m``.
    ``interpolate=True`` steps it at 1 kHz with the reference sampled every millisecond, as a
    real servo interpolates it. With the held reference the stiff (15 Hz) servo's torque
    jumps by ``Kp·q̇·T`` at each tick and decays within it, so one torque sample per tick no
    longer represents ``∫τ dt`` (see the report of this test file's author).
    """

    def __init__(self, q0: FloatArray, interpolate: bool = False, **plant_config: object) -> None:
        from sim_server.config import PlantConfig
        from sim_server.plant import ArmPlant

        self.interpolate = interpolate
        if interpolate:
            plant_config["substeps"] = 1
        self.config = PlantConfig(**plant_config)  # type: ignore[arg-type]
        self.arm = ArmPlant("right", self.config, np.array(q0), ideal=False)
        self.t = 0.0

    @property
    def q(self) -> FloatArray:
        return np.array(self.arm.q)

    @property
    def v(self) -> FloatArray:
        return np.array(self.arm.v)

    @property
    def tau_reported(self) -> FloatArray:
        return np.array(self.arm.tau_m)

    def tick(self, reference: Reference, wrench_on_robot: WrenchProfile) -> None:
        if self.interpolate:
            for k in range(1, SUBSTEPS + 1):
                q_des, v_des = reference(self.t + k * PLANT_DT)
                self.arm.step(q_des, v_des, wrench_on_robot(self.t + (k - 1) * PLANT_DT), PLANT_DT)
        else:
            q_des, v_des = reference(self.t + EGM_DT)
            self.arm.step(q_des, v_des, wrench_on_robot(self.t), EGM_DT)
        self.t += EGM_DT


AnyPlant = Plant | SimPlant


def hold(t: float) -> tuple[FloatArray, FloatArray]:
    return HOME, np.zeros(7)


def sinusoid(t: float) -> tuple[FloatArray, FloatArray]:
    """Sines on all joints around HOME, faded in over 1 s (smoothstep) from rest."""
    amplitude = np.array([0.3, 0.25, 0.3, 0.3, 0.4, 0.4, 0.5])
    omega = 2.0 * np.pi * np.array([0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55])
    phase = np.linspace(0.0, 2.0, 7)
    offset = amplitude * np.sin(omega * t + phase)
    speed = amplitude * omega * np.cos(omega * t + phase)
    if t >= 1.0:
        return HOME + offset, speed
    fade, fade_rate = t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t)
    return HOME + fade * offset, fade * speed + fade_rate * offset


def step_push(start: float, end: float = math.inf) -> WrenchProfile:
    return lambda t: PUSH if start <= t < end else np.zeros(6)


def no_push(t: float) -> FloatArray:
    return np.zeros(6)


@dataclasses.dataclass
class Run:
    times: FloatArray
    wrench: FloatArray
    accel: FloatArray
    in_contact: NDArray[np.bool_]
    residual: FloatArray
    estimates: list[ContactEstimate]


def run(
    config: WrenchConfig,
    duration: float,
    reference: Reference = hold,
    wrench_on_robot: WrenchProfile = no_push,
    torque_noise: float = 0.0,
    plant: AnyPlant | None = None,
    skip_ticks: frozenset[int] = frozenset(),
    seed: int = 0,
) -> Run:
    """Closed-loop simulation, the estimator sampled every 4 ms (lock-step, offline)."""
    rng = np.random.default_rng(seed)
    q_start, _ = reference(0.0)
    plant = plant if plant is not None else Plant(q_start)
    estimator = ContactEstimator(ArmModel("right"), config)
    estimator.reset(plant.q, plant.v)
    q_prev, t_prev = plant.q.copy(), plant.t
    n_ticks = round(duration / EGM_DT)
    estimates: list[ContactEstimate] = []
    times = []
    for tick in range(1, n_ticks + 1):
        plant.tick(reference, wrench_on_robot)
        if tick in skip_ticks:
            continue
        dt = plant.t - t_prev
        qd_estimate = (plant.q - q_prev) / dt
        tau_measured = plant.tau_reported + torque_noise * rng.standard_normal(7)
        estimates.append(estimator.update(plant.q, qd_estimate, tau_measured, dt))
        times.append(plant.t)
        q_prev, t_prev = plant.q.copy(), plant.t
    return Run(
        times=np.array(times),
        wrench=np.array([e.wrench for e in estimates]),
        accel=np.array([e.accel_disturbance for e in estimates]),
        in_contact=np.array([e.in_contact for e in estimates]),
        residual=np.array([e.residual for e in estimates]),
        estimates=estimates,
    )


def assert_recovers_push(estimate: FloatArray) -> None:
    force_error = np.linalg.norm(estimate[:3] - PUSH[:3])
    moment_error = np.linalg.norm(estimate[3:] - PUSH[3:])
    assert force_error <= max(0.05 * float(np.linalg.norm(PUSH[:3])), 1.0), estimate
    assert moment_error <= max(0.05 * float(np.linalg.norm(PUSH[3:])), 0.1), estimate


# -- recovery of a static push ------------------------------------------------------------------


@pytest.mark.parametrize("torque_noise", [0.0, 0.05])
def test_static_push_is_recovered(torque_noise: float) -> None:
    result = run(WrenchConfig(), 1.0, wrench_on_robot=step_push(0.2), torque_noise=torque_noise)
    settled = result.times > 0.6
    assert_recovers_push(result.wrench[settled].mean(axis=0))
    for sample in result.wrench[settled]:
        assert_recovers_push(sample)
    assert result.in_contact[settled].all()
    # A contact at tool0 is explained by Jᵀ F; the fit residual is only the DLS bias and noise.
    assert result.residual[settled].max() < 0.01 + torque_noise


def test_push_away_from_tool0_shows_in_the_residual() -> None:
    """A torque on one joint only is not a tool0 wrench: ‖τ̂_ext − Jᵀ F̂‖ must reveal it."""
    model = ArmModel("right")
    elbow_push = np.zeros(7)
    elbow_push[1] = 2.0
    jac = model.jacobian(HOME)
    # Component of the joint torque outside range(Jᵀ): the floor of any 6-D fit.
    fit = np.linalg.lstsq(jac.T, elbow_push, rcond=None)[0]
    floor = np.linalg.norm(elbow_push - jac.T @ fit)
    assert floor > 0.05
    estimator = ContactEstimator(model, WrenchConfig())
    estimator.reset(HOME, np.zeros(7))
    # At rest g = τ_m + τ_ext: the servo holds against the push with τ_m = g − τ_ext.
    tau_measured = model.gravity(HOME) - elbow_push
    for _ in range(150):
        estimate = estimator.update(HOME, np.zeros(7), tau_measured, EGM_DT)
    assert np.allclose(estimate.tau_external, elbow_push, atol=1e-6)
    assert estimate.residual == pytest.approx(floor, rel=0.05)
    tool_push = model.gravity(HOME) - jac.T @ PUSH
    for _ in range(150):
        estimate = estimator.update(HOME, np.zeros(7), tool_push, EGM_DT)
    assert estimate.residual < 0.01 * floor


# -- observer dynamics ----------------------------------------------------------------------------


@pytest.mark.parametrize("gain", [25.0, 50.0, 100.0])
def test_step_response_reaches_63_percent_after_one_time_constant(gain: float) -> None:
    config = WrenchConfig(observer_gain=(gain,) * 7)
    start = 0.2
    result = run(config, start + 6.0 / gain, wrench_on_robot=step_push(start))
    along = result.wrench @ PUSH / (PUSH @ PUSH)
    after = result.times >= start
    t63 = result.times[after][np.argmax(along[after] >= 1.0 - math.exp(-1.0))] - start
    assert abs(t63 - 1.0 / gain) <= EGM_DT + 1e-9
    # First-order rise (K_O·T < 1). The few % of overshoot at K_O = 100 s⁻¹ come from the
    # finite-difference joint speed lagging the arm's recoil by T/2, not from the observer.
    assert along.max() < 1.05


def test_late_cycles_and_gaps() -> None:
    """Skipped samples (variable T, K_O·T capped at 1) keep the estimate; a long gap clears it."""
    skip = frozenset(range(150, 156)) | frozenset(range(200, 230))  # 28 ms and 124 ms gaps
    config = WrenchConfig()
    result = run(config, 1.2, wrench_on_robot=step_push(0.1), skip_ticks=skip)
    statuses = [e.status for e in result.estimates]
    gap_end = int(np.argmax(result.times > 230 * EGM_DT))
    assert statuses[gap_end] is EstimateStatus.RESYNCED
    assert not result.estimates[gap_end].in_contact
    assert np.all(result.estimates[gap_end].wrench == 0.0)
    assert statuses.count(EstimateStatus.RESYNCED) == 1
    after_short_gap = int(np.argmax(result.times > 156 * EGM_DT))
    for sample in result.wrench[after_short_gap : after_short_gap + 10]:
        assert_recovers_push(sample)
    assert_recovers_push(result.wrench[-1])


# -- free motion ----------------------------------------------------------------------------------


def test_free_motion_reads_as_no_contact() -> None:
    """60 s of sinusoidal motion of all joints, torque noise: never in contact, no disturbance."""
    result = run(WrenchConfig(), 60.0, reference=sinusoid, torque_noise=0.05, seed=7)
    assert not result.in_contact.any()
    assert np.all(result.accel == 0.0)
    # Margin: the raw estimate stays well inside the dead zones.
    assert np.linalg.norm(result.wrench[:, :3], axis=1).max() < 0.6 * WrenchConfig().force_deadzone
    assert np.linalg.norm(result.wrench[:, 3:], axis=1).max() < 0.6 * WrenchConfig().moment_deadzone


# Friction on the proximal joints only: with the wrist's tiny inertias (≈ 3e-4 kg·m²) a stiff
# tanh would make the explicit 1 kHz plant unstable.
PLANT_VISCOUS = np.array([0.5, 0.5, 0.3, 0.3, 0.0, 0.0, 0.0])
PLANT_COULOMB = np.array([0.3, 0.3, 0.2, 0.2, 0.0, 0.0, 0.0])


def friction_plant() -> Plant:
    return Plant(sinusoid(0.0)[0], PLANT_VISCOUS, PLANT_COULOMB, friction_speed_scale=0.01)


def test_friction_allowance_removes_modelled_friction() -> None:
    plain = run(WrenchConfig(), 4.0, reference=sinusoid, plant=friction_plant())
    compensated = run(
        WrenchConfig(
            friction_viscous=tuple(PLANT_VISCOUS),
            friction_coulomb=tuple(PLANT_COULOMB),
            friction_speed_scale=0.01,
        ),
        4.0,
        reference=sinusoid,
        plant=friction_plant(),
    )
    plain_peak = np.abs([e.tau_external for e in plain.estimates]).max()
    compensated_peak = np.abs([e.tau_external for e in compensated.estimates]).max()
    assert plain_peak > 0.3  # unmodelled friction looks like a contact torque
    assert compensated_peak < 0.15 * plain_peak
    assert not compensated.in_contact.any()


def test_joint_deadzone_hides_coulomb_uncertainty() -> None:
    """Unmodelled Coulomb friction is absorbed by a joint dead zone a bit above F_c."""
    config = WrenchConfig(friction_viscous=tuple(PLANT_VISCOUS), joint_deadzone=(0.35,) * 7)
    result = run(config, 4.0, reference=sinusoid, plant=friction_plant())
    assert np.abs([e.tau_external for e in result.estimates]).max() < 0.05
    assert not result.in_contact.any()


# -- against sim_server's plant and scripted wrench (its ground truth) ---------------------------


def sim_push(start: float) -> WrenchProfile:
    from sim_server.contact import WrenchEvent, wrench_at

    fx, fy, fz, mx, my, mz = (float(v) for v in PUSH)
    event = WrenchEvent(
        start=start, duration=None, wrench=(fx, fy, fz, mx, my, mz), ramp=0.1, time_base="sim"
    )
    return lambda t: wrench_at([event], "right", t, None)


@pytest.mark.parametrize("torque_noise", [0.0, 0.05])
def test_sim_server_static_push_is_recovered(torque_noise: float) -> None:
    """sim_server's plant, with its default friction (unmodelled here): at rest it vanishes."""
    truth = sim_push(0.2)
    result = run(
        WrenchConfig(), 1.2, wrench_on_robot=truth, plant=SimPlant(HOME), torque_noise=torque_noise
    )
    assert np.array_equal(truth(1.0), PUSH)
    settled = result.times > 0.8
    for sample in result.wrench[settled]:
        assert_recovers_push(sample)
    assert result.in_contact[settled].all()
    final = result.estimates[-1]
    direction = final.accel_disturbance[:3] @ PUSH[:3]
    assert direction / np.linalg.norm(final.accel_disturbance[:3]) / np.linalg.norm(PUSH[:3]) > 0.99


def test_sim_server_free_motion_with_uncertain_friction() -> None:
    """60 s on sim_server's plant with its friction; the estimator knows F_v, has F_c 50 % low
    and a joint dead zone equal to that Coulomb uncertainty: no false contact."""
    plant = SimPlant(HOME, interpolate=True)
    coulomb = np.array(plant.config.coulomb)
    config = WrenchConfig(
        friction_viscous=tuple(plant.config.viscous),
        friction_coulomb=tuple(0.5 * coulomb),
        friction_speed_scale=plant.config.coulomb_speed,
        joint_deadzone=tuple(0.5 * coulomb + 0.02),
    )
    result = run(config, 60.0, reference=sinusoid, plant=plant, torque_noise=0.05, seed=11)
    assert not result.in_contact.any()
    assert np.all(result.accel == 0.0)


# -- contact flag, disturbance ------------------------------------------------------------------


def test_contact_hysteresis() -> None:
    config = WrenchConfig()
    result = run(config, 1.0, wrench_on_robot=step_push(0.2, 0.5))
    force = np.linalg.norm(result.wrench[:, :3], axis=1)
    enter = int(np.argmax(result.in_contact))
    above = force > config.force_deadzone
    assert above[enter - 1] and above[enter]  # two consecutive cycles above
    assert not above[enter - 2]
    leave = enter + int(np.argmin(result.in_contact[enter:]))
    below = force < config.contact_release_ratio * config.force_deadzone
    first_below = enter + int(np.argmax(below[enter:]))
    assert leave - first_below == config.contact_exit_cycles - 1
    assert result.times[first_below] > 0.5


def test_accel_disturbance_follows_the_push_and_saturates() -> None:
    config = WrenchConfig(max_linear_accel=10.0, max_angular_accel=100.0)
    result = run(config, 0.8, wrench_on_robot=step_push(0.2))
    final = result.estimates[-1]
    force, moment = PUSH[:3], PUSH[3:]
    linear, angular = final.accel_disturbance[:3], final.accel_disturbance[3:]
    assert linear @ force / (np.linalg.norm(linear) * np.linalg.norm(force)) > 0.999
    assert angular @ moment / (np.linalg.norm(angular) * np.linalg.norm(moment)) > 0.99
    expected = (np.linalg.norm(force) - config.force_deadzone) / config.virtual_mass
    assert np.linalg.norm(linear) == pytest.approx(expected, rel=0.05)
    assert not final.saturated

    limited = WrenchConfig(max_linear_accel=0.5, max_angular_accel=0.2)
    result = run(limited, 0.8, wrench_on_robot=step_push(0.2))
    accel = result.accel
    assert np.linalg.norm(accel[:, :3], axis=1).max() <= 0.5 + 1e-12
    assert np.linalg.norm(accel[:, 3:], axis=1).max() <= 0.2 + 1e-12
    assert result.estimates[-1].saturated
    assert result.accel[-1, :3] @ force > 0.0


def test_axis_mask_and_lowpass() -> None:
    mask = (True, False, True, False, False, False)
    config = WrenchConfig(
        axis_mask=mask,
        lowpass_cutoff=5.0,
        force_deadzone=0.0,
        moment_deadzone=0.0,
        max_linear_accel=10.0,
    )
    result = run(config, 1.0, wrench_on_robot=step_push(0.2))
    assert np.all(result.accel[:, [1, 3, 4, 5]] == 0.0)
    assert result.accel[-1, 0] > 0.0 and result.accel[-1, 2] > 0.0
    # 5 Hz low-pass on top of the observer: slower than the bare observer's 20 ms.
    filtered = np.array([e.wrench_filtered for e in result.estimates])
    t63 = result.times[np.argmax(filtered @ PUSH / (PUSH @ PUSH) >= 0.63)] - 0.2
    assert t63 > 1.0 / 50.0 + 1.0 / (2.0 * math.pi * 5.0) - 2 * EGM_DT
    assert_recovers_push(filtered[-1])
    assert np.allclose(result.accel[-1, [0, 2]], filtered[-1, [0, 2]] / config.virtual_mass)


# -- robustness -----------------------------------------------------------------------------------


def test_bad_inputs_are_rejected_without_corrupting_state() -> None:
    model = ArmModel("right")
    clean, dirty = ContactEstimator(model, WrenchConfig()), ContactEstimator(model, WrenchConfig())
    rng = np.random.default_rng(3)
    q = HOME.copy()
    gravity = model.gravity(q)
    for est in (clean, dirty):
        est.reset(q, np.zeros(7))
    bad_inputs: list[tuple[object, object, object, object]] = [
        (np.full(7, np.nan), np.zeros(7), gravity, EGM_DT),
        (q, np.zeros(6), gravity, EGM_DT),
        (q, np.zeros(7), np.append(gravity, 0.0), EGM_DT),
        (q, np.zeros(7), np.where(np.arange(7) == 2, np.inf, gravity), EGM_DT),
        (q, np.zeros(7), gravity, 0.0),
        (q, np.zeros(7), gravity, -EGM_DT),
        (q, np.zeros(7), gravity, math.nan),
        (q, np.zeros(7), "torques", EGM_DT),
        (q, None, gravity, EGM_DT),
    ]
    jac = model.jacobian(q)
    for k in range(40):
        tau = gravity - jac.T @ PUSH + 0.01 * rng.standard_normal(7)
        good = clean.update(q, np.zeros(7), tau, EGM_DT)
        previous = dirty.last
        bad = dirty.update(*bad_inputs[k % len(bad_inputs)])  # type: ignore[arg-type]
        assert bad.status is EstimateStatus.REJECTED
        assert np.array_equal(bad.wrench, previous.wrench)
        assert bad.in_contact == previous.in_contact
        mirrored = dirty.update(q, np.zeros(7), tau, EGM_DT)
        assert mirrored.status is EstimateStatus.OK
        assert np.array_equal(mirrored.wrench, good.wrench)
        assert np.array_equal(mirrored.accel_disturbance, good.accel_disturbance)
        assert mirrored.in_contact == good.in_contact
    assert dirty.rejected_count == 40 and clean.rejected_count == 0
    assert_recovers_push(clean.last.wrench)


def test_first_update_without_reset_anchors_the_observer() -> None:
    model = ArmModel("right")
    est = ContactEstimator(model, WrenchConfig())
    first = est.update(HOME, np.zeros(7), model.gravity(HOME), EGM_DT)
    assert first.status is EstimateStatus.RESYNCED and np.all(first.wrench == 0.0)
    second = est.update(HOME, np.zeros(7), model.gravity(HOME), EGM_DT)
    assert second.status is EstimateStatus.OK and np.allclose(second.wrench, 0.0, atol=1e-9)
    with pytest.raises(ValueError):
        est.reset(np.zeros(6), np.zeros(7))


def test_estimate_arrays_are_read_only() -> None:
    model = ArmModel("right")
    est = ContactEstimator(model, WrenchConfig())
    est.reset(HOME, np.zeros(7))
    estimate = est.update(HOME, np.zeros(7), model.gravity(HOME), EGM_DT)
    with pytest.raises(ValueError):
        estimate.wrench[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        estimate.in_contact = True  # type: ignore[misc]


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"observer_gain": (250.0,) * 7}, "wrench.observer_gain"),
        ({"observer_gain": (50.0,) * 6}, "wrench.observer_gain"),
        ({"observer_gain": (50.0,) * 6 + (0.0,)}, "wrench.observer_gain"),
        ({"nominal_period": 0.0}, "wrench.nominal_period"),
        ({"nominal_period": 0.03}, "wrench.observer_gain"),  # 50 · 0.03 ≥ 1
        ({"max_gap": 0.001}, "wrench.max_gap"),
        ({"friction_coulomb": (-0.1,) * 7}, "wrench.friction_coulomb"),
        ({"joint_deadzone": (math.nan,) * 7}, "wrench.joint_deadzone"),
        ({"damping": -1e-3}, "wrench.damping"),
        ({"force_deadzone": math.inf}, "wrench.force_deadzone"),
        ({"virtual_mass": 0.0}, "wrench.virtual_mass"),
        ({"virtual_inertia": -1.0}, "wrench.virtual_inertia"),
        ({"max_linear_accel": math.nan}, "wrench.max_linear_accel"),
        ({"lowpass_cutoff": -5.0}, "wrench.lowpass_cutoff"),
        ({"contact_release_ratio": 1.5}, "wrench.contact_release_ratio"),
        ({"contact_exit_cycles": 0}, "wrench.contact_exit_cycles"),
        ({"axis_mask": (True,) * 5}, "wrench.axis_mask"),
        ({"axis_mask": (1, 1, 1, 1, 1, 1)}, "wrench.axis_mask"),
    ],
)
def test_config_is_validated(changes: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        WrenchConfig(**changes)  # type: ignore[arg-type]
    assert info.value.field == field


def test_estimator_rejects_a_foreign_config() -> None:
    with pytest.raises(ConfigError):
        ContactEstimator(ArmModel("right"), {"observer_gain": 50.0})  # type: ignore[arg-type]


# -- pure helpers ---------------------------------------------------------------------------------

vectors = st.lists(st.floats(-100.0, 100.0), min_size=3, max_size=3).map(np.array)


@given(vectors, st.floats(0.0, 50.0))
def test_soft_deadzone_shrinks_magnitude_and_keeps_direction(v: FloatArray, radius: float) -> None:
    out = soft_deadzone_norm(v, radius)
    norm = np.linalg.norm(v)
    assert np.linalg.norm(out) == pytest.approx(max(norm - radius, 0.0), abs=1e-9)
    if norm > radius:
        assert out @ v >= 0.0
        assert np.allclose(np.cross(out, v), 0.0, atol=1e-6 * norm**2)


@given(vectors, st.floats(1e-3, 50.0))
def test_saturation_bounds_norm_and_keeps_direction(v: FloatArray, limit: float) -> None:
    out, saturated = saturate_norm(v, limit)
    assert np.linalg.norm(out) <= limit * (1.0 + 1e-12)
    assert saturated == (np.linalg.norm(v) > limit)
    assert np.allclose(np.cross(out, v), 0.0, atol=1e-6 * max(float(np.linalg.norm(v)), 1.0) ** 2)
