"""ArmModel: FK, Jacobians and dynamics of one arm against independent references."""

from __future__ import annotations

import numpy as np
import pytest
import yourdfpy  # type: ignore[import-untyped]

import robot_description
from egm_dmp.dmp.quaternion import from_matrix, log_difference, to_matrix
from egm_dmp.errors import ConfigError, ModelError
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel, joint_names

SIDES = ("right", "left")
SUFFIX = {"right": "r", "left": "l"}


@pytest.fixture(scope="module", params=SIDES)
def arm(request: pytest.FixtureRequest) -> ArmModel:
    return ArmModel(request.param)


@pytest.fixture(scope="module")
def urdf() -> yourdfpy.URDF:
    return yourdfpy.URDF.load(
        str(robot_description.urdf_path()), build_scene_graph=True, load_meshes=False
    )


def random_q(arm: ArmModel, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(arm.lower + 0.1, arm.upper - 0.1)


def test_joint_names_and_limits(arm: ArmModel) -> None:
    s = SUFFIX[arm.side]
    assert arm.joint_names == tuple(f"yumi_joint_{a}_{s}" for a in (1, 2, 7, 3, 4, 5, 6))
    assert arm.joint_names == joint_names(arm.side)
    # Chain index 2 is ABB axis 7 (±168.5°), index 3 is axis 3 (−123.5° … 80°).
    np.testing.assert_allclose(np.rad2deg([arm.lower[2], arm.upper[2]]), [-168.5, 168.5])
    np.testing.assert_allclose(np.rad2deg([arm.lower[3], arm.upper[3]]), [-123.5, 80.0])
    np.testing.assert_allclose(np.rad2deg(arm.velocity_limit), [180] * 4 + [400] * 3)
    assert arm.tool_frame == f"yumi_tool0_{s}"
    with pytest.raises(ValueError):
        arm.lower[0] = 0.0


def test_bad_inputs_raise_our_errors() -> None:
    with pytest.raises(ConfigError) as info:
        ArmModel("middle")  # type: ignore[arg-type]
    assert info.value.field == "arm"
    text = robot_description.urdf_text()
    with pytest.raises(ModelError, match="yumi_tool0_r"):
        ArmModel("right", text.replace("yumi_tool0_r", "flange_r"))
    with pytest.raises(ModelError, match="yumi_joint_5_l"):
        ArmModel("left", text.replace("yumi_joint_5_l", "wrist_l"))
    with pytest.raises(ModelError):
        ArmModel("right", "<robot name='broken'><link></robot>")
    arm = ArmModel("right")
    with pytest.raises(ModelError):
        arm.jacobian(np.zeros(6))
    with pytest.raises(ModelError):
        arm.fk(np.zeros(8))


def test_fk_matches_yourdfpy(arm: ArmModel, urdf: yourdfpy.URDF) -> None:
    rng = np.random.default_rng(1)
    for _ in range(10):
        q = random_q(arm, rng)
        urdf.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
        expected = urdf.get_transform(arm.tool_frame, "yumi_body")
        position, quat = arm.fk(q)
        np.testing.assert_allclose(position, expected[:3, 3], atol=1e-12)
        np.testing.assert_allclose(to_matrix(quat), expected[:3, :3], atol=1e-12)
        assert quat[0] >= 0.0
        assert abs(np.linalg.norm(quat) - 1.0) < 1e-12
        np.testing.assert_allclose(quat, from_matrix(expected[:3, :3]), atol=1e-9)


def test_zero_configuration_tool0(arm: ArmModel) -> None:
    expected = {"right": (0.56846, 0.00587, 0.41462), "left": (0.56860, -0.00497, 0.41362)}
    np.testing.assert_allclose(arm.fk(np.zeros(7))[0], expected[arm.side], atol=1e-4)


def test_jacobian_matches_finite_differences(arm: ArmModel) -> None:
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(5):
        q = random_q(arm, rng)
        jac = arm.jacobian(q)
        numeric = np.empty((6, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            p_plus, r_plus = arm.fk(q + dq)[0], arm.rotation(q + dq)
            p_minus, r_minus = arm.fk(q - dq)[0], arm.rotation(q - dq)
            numeric[:3, i] = (p_plus - p_minus) / (2 * h)
            # World-frame rotation difference R₊ R₋ᵀ, as an angle-axis vector.
            numeric[3:, i] = log_difference(from_matrix(r_plus @ r_minus.T)) / (2 * h)
        np.testing.assert_allclose(jac, numeric, atol=1e-7)


def test_jdot_qdot_matches_finite_differences(arm: ArmModel) -> None:
    rng = np.random.default_rng(3)
    h = 1e-6
    for _ in range(5):
        q = random_q(arm, rng)
        v = rng.uniform(-1.0, 1.0, 7) * arm.velocity_limit
        numeric = (arm.jacobian(q + v * h) - arm.jacobian(q - v * h)) @ v / (2 * h)
        np.testing.assert_allclose(arm.jdot_qdot(q, v), numeric, atol=1e-5)
        assert np.abs(numeric).max() > 1.0  # the drift is not trivially zero here


def test_twist_and_task_terms(arm: ArmModel) -> None:
    rng = np.random.default_rng(4)
    q = random_q(arm, rng)
    v = rng.uniform(-2.0, 2.0, 7)
    linear, angular = arm.twist(q, v)
    np.testing.assert_allclose(np.concatenate([linear, angular]), arm.jacobian(q) @ v, atol=1e-13)
    jac, drift = arm.task_terms(q, v)
    np.testing.assert_allclose(jac, arm.jacobian(q), atol=1e-14)
    np.testing.assert_allclose(drift, arm.jdot_qdot(q, v), atol=1e-13)
    jac[:] = 0.0  # results are owned by the caller, not views into pin.Data
    assert np.abs(arm.jacobian(q)).max() > 0.1


def test_dynamics_identities(arm: ArmModel) -> None:
    rng = np.random.default_rng(5)
    q = random_q(arm, rng)
    v = rng.uniform(-2.0, 2.0, 7)
    a = rng.uniform(-5.0, 5.0, 7)
    mass = arm.mass_matrix(q)
    np.testing.assert_allclose(mass, mass.T, atol=1e-14)
    assert np.linalg.eigvalsh(mass).min() > 0.0
    g = arm.gravity(q)
    np.testing.assert_allclose(arm.rnea(q, np.zeros(7), np.zeros(7)), g, atol=1e-12)
    coriolis = arm.coriolis_matrix(q, v)
    np.testing.assert_allclose(arm.rnea(q, v, a), mass @ a + coriolis @ v + g, atol=1e-10)
    np.testing.assert_allclose(arm.forward_dynamics(q, v, arm.rnea(q, v, a)), a, atol=1e-9)
    h = 1e-6
    mdot = (arm.mass_matrix(q + v * h) - arm.mass_matrix(q - v * h)) / (2 * h)
    np.testing.assert_allclose(mdot, coriolis + coriolis.T, atol=1e-7)
    assert np.linalg.norm(arm.gravity_vector) == pytest.approx(9.81)


def test_home_configuration(arm: ArmModel) -> None:
    q = HOME_CONFIGURATION[arm.side]
    margin = np.deg2rad(30.0)
    assert (q > arm.lower + margin).all() and (q < arm.upper - margin).all()
    jac = arm.jacobian(q)
    jac[3:] *= 0.2
    assert np.linalg.svd(jac, compute_uv=False).min() > 0.08
    position, _ = arm.fk(q)
    side_sign = -1.0 if arm.side == "right" else 1.0
    assert position[0] > 0.3 and side_sign * position[1] > 0.15 and position[2] > 0.1
    # Tool pointing down.
    assert arm.rotation(q)[2, 2] < -0.99
