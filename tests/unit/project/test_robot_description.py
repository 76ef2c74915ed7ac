"""The bundled YuMi URDF: loadable, valid, and with the kinematics of the public YuMi model."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pinocchio as pin  # type: ignore[import-untyped]
import pytest
import yourdfpy  # type: ignore[import-untyped]

import robot_description
from robot_description import make_urdf

CHAIN = ("1", "2", "7", "3", "4", "5", "6")

# ABB's axis ranges and speed limits as in the OrebroUniversity/yumi description:
# (lower, upper, velocity) per chain joint [rad, rad/s].
LIMITS = {
    "1": (-2.94087978961, 2.94087978961, 3.14159265359),
    "2": (-2.50454747661, 0.759218224618, 3.14159265359),
    "7": (-2.94087978961, 2.94087978961, 3.14159265359),
    "3": (-2.15548162621, 1.3962634016, 3.14159265359),
    "4": (-5.06145483078, 5.06145483078, 6.98131700798),
    "5": (-1.53588974176, 2.40855436775, 6.98131700798),
    "6": (-3.99680398707, 3.99680398707, 6.98131700798),
}

# Frame origins at q = 0 in yumi_body [m], computed once with Pinocchio from the
# OrebroUniversity/yumi URDF plus ABB's tool0 (robot_description/README.md lists tool0).
ZERO_POSITIONS = {
    "yumi_link_7_r": (0.56446, 0.00153, 0.41839),
    "yumi_link_7_l": (0.56460, -0.00065, 0.41741),
    "yumi_tool0_r": (0.56846, 0.00587, 0.41462),
    "yumi_tool0_l": (0.56860, -0.00497, 0.41362),
}


@pytest.fixture(scope="module")
def model() -> pin.Model:
    return pin.buildModelFromXML(robot_description.urdf_text())


@pytest.fixture(scope="module")
def urdf() -> yourdfpy.URDF:
    return yourdfpy.URDF.load(
        str(robot_description.urdf_path()), build_scene_graph=True, load_meshes=False
    )


def test_resources_do_not_depend_on_cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    path = robot_description.urdf_path()
    assert path.is_absolute() and path.is_file()
    assert path.read_text(encoding="utf-8") == robot_description.urdf_text()
    assert os.getcwd() == str(tmp_path)


def test_urdf_is_what_the_generator_writes() -> None:
    # Guards against hand edits of yumi.urdf drifting from make_urdf.py.
    assert make_urdf.urdf_text() == robot_description.urdf_text()


def test_pinocchio_loads_file_and_text(model: pin.Model) -> None:
    from_file = pin.buildModelFromUrdf(str(robot_description.urdf_path()))
    assert model.nq == from_file.nq == 14
    for side in "rl":
        for j in CHAIN:
            assert model.existJointName(f"yumi_joint_{j}_{side}")
        for frame in ("yumi_body", f"yumi_link_7_{side}", f"yumi_tool0_{side}"):
            assert model.existFrame(frame)


def test_yourdfpy_validates(urdf: yourdfpy.URDF) -> None:
    assert urdf.validate()
    assert urdf.errors == []
    assert urdf.base_link == "yumi_base_link"
    assert len(urdf.actuated_joint_names) == 14


def test_zero_configuration_matches_reference(model: pin.Model) -> None:
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.zeros(model.nq))
    for frame, expected in ZERO_POSITIONS.items():
        got = data.oMf[model.getFrameId(frame)].translation
        np.testing.assert_allclose(got, expected, atol=1e-4, err_msg=frame)


def test_tool0_is_link7_plus_7mm_turned_by_pi(urdf: yourdfpy.URDF) -> None:
    for side in "rl":
        transform = urdf.get_transform(f"yumi_tool0_{side}", f"yumi_link_7_{side}")
        np.testing.assert_allclose(transform[:3, 3], [0.0, 0.0, 0.007], atol=1e-12)
        np.testing.assert_allclose(transform[:3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-12)


def test_yourdfpy_and_pinocchio_agree(model: pin.Model, urdf: yourdfpy.URDF) -> None:
    data = model.createData()
    rng = np.random.default_rng(7)
    names = urdf.actuated_joint_names
    for _ in range(15):
        cfg = {n: rng.uniform(*LIMITS[n.split("_")[2]][:2]) for n in names}
        urdf.update_cfg(cfg)
        q = np.zeros(model.nq)
        for n, value in cfg.items():
            q[model.joints[model.getJointId(n)].idx_q] = value
        pin.framesForwardKinematics(model, data, q)
        for side in "rl":
            frame = f"yumi_tool0_{side}"
            expected = urdf.get_transform(frame, "yumi_body")
            np.testing.assert_allclose(
                data.oMf[model.getFrameId(frame)].homogeneous, expected, atol=1e-12
            )


def test_limits_as_table(urdf: yourdfpy.URDF) -> None:
    for side in "rl":
        for j in CHAIN:
            limit = urdf.joint_map[f"yumi_joint_{j}_{side}"].limit
            assert (limit.lower, limit.upper, limit.velocity) == pytest.approx(LIMITS[j], abs=1e-11)
            assert 0.0 < limit.effort < 100.0


def test_masses_and_inertias_are_physical(model: pin.Model) -> None:
    masses = [inertia.mass for inertia in model.inertias]
    assert sum(masses) == pytest.approx(38.0, abs=0.5)
    for side in "rl":
        arm = [model.inertias[model.getJointId(f"yumi_joint_{j}_{side}")].mass for j in CHAIN]
        assert sum(arm) == pytest.approx(7.0, abs=1e-9)
    for inertia in list(model.inertias)[1:]:
        eig = np.linalg.eigvalsh(inertia.inertia)
        assert inertia.mass > 0.0 and (eig > 0.0).all()
        # Triangle inequality of principal moments (a real body).
        assert eig[0] + eig[1] >= eig[2] - 1e-12


def test_gravity_torques_below_effort_limits(model: pin.Model) -> None:
    data = model.createData()
    rng = np.random.default_rng(3)
    worst = np.zeros(model.nv)
    for _ in range(300):
        q = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit)
        worst = np.maximum(worst, np.abs(pin.computeGeneralizedGravity(model, data, q)))
    assert (worst < 0.6 * model.effortLimit).all()
    assert math.isclose(float(np.linalg.norm(model.gravity.linear)), 9.81)


def test_each_arm_link_is_drawn_as_a_cylinder_to_its_child_joint(urdf: yourdfpy.URDF) -> None:
    """The 3D view's stand-in for meshes: every arm link one cylinder whose two end faces
    are centred on the link origin and on the next joint's origin (tool0's for link 7)."""
    children = {j.parent: j for j in urdf.robot.joints}
    for side in "rl":
        for position in range(1, 8):
            link = urdf.link_map[f"yumi_link_{position}_{side}"]
            assert len(link.visuals) == 1, link.name
            visual = link.visuals[0]
            cylinder = visual.geometry.cylinder
            assert cylinder is not None and cylinder.radius == make_urdf.VISUAL_RADIUS
            half = visual.origin[:3, 2] * cylinder.length / 2.0  # its axis is its local z
            ends = (visual.origin[:3, 3] - half, visual.origin[:3, 3] + half)
            np.testing.assert_allclose(ends[0], 0.0, atol=1e-12)
            np.testing.assert_allclose(ends[1], children[link.name].origin[:3, 3], atol=1e-12)
            assert visual.material.color.rgba.tolist() == list(make_urdf.VISUAL_RGBA)
    body = urdf.link_map["yumi_body"].visuals[0]
    assert body.geometry.box.size.tolist() == list(make_urdf.BODY_BOX)


@pytest.mark.parametrize("vector", [(0.0, 0.0, 1.0), (0.0, 0.0, -2.0), (0.3, -0.2, 0.1)])
def test_axis_rpy_turns_z_onto_the_vector(vector: tuple[float, float, float]) -> None:
    v = np.array(vector)
    rotation = pin.rpy.rpyToMatrix(*make_urdf.axis_rpy(v))
    np.testing.assert_allclose(rotation[:, 2], v / np.linalg.norm(v), atol=1e-12)
