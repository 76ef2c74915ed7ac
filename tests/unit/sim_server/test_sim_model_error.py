"""egm-sim's model error: the plant's links and friction differ from the daemon's model;
``egm-dmp demo --model-error`` hands it to egm-sim.

Real parts: the bundled URDF in Pinocchio for the plant (``sim_server.plant.ArmPlant``) and
for the daemon's model (``egm_dmp.robot.kinematics.ArmModel``); the command line as egm-sim
parses it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from egm_dmp.cli import main as egm_dmp_main
from egm_dmp.commands.demo import model_error_flags
from egm_dmp.errors import ConfigError
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel
from egm_dmp.tools.sim_session import sim_command
from sim_server import cli
from sim_server.config import PlantConfig
from sim_server.model_error import draw_factors
from sim_server.plant import ArmPlant, load_arm_model

Q0 = np.array(HOME_CONFIGURATION["right"])
#: A second pose, away from the first, so that gravity and inertia are not checked at one pose.
Q1 = Q0 + np.array([0.3, 0.2, -0.4, 0.3, 0.5, -0.3, 0.6])


def _plant(fraction: float, seed: int = 0) -> ArmPlant:
    return ArmPlant("right", PlantConfig(model_error=fraction), Q0, ideal=False, seed=seed)


def test_factors_lie_within_the_fraction_and_use_it() -> None:
    for fraction in (0.1, 0.5):
        factors = draw_factors(fraction, seed=4, arm="right")
        every = factors.all_factors()
        assert every.size == 7 + 7 + 21 + 7 + 7
        assert (every >= 1.0 - fraction).all() and (every <= 1.0 + fraction).all()
        # Spread over the range, not a constant: 49 uniform draws span most of it.
        assert every.max() - every.min() > 1.5 * fraction


def test_factors_are_reproducible_for_a_seed_and_differ_between_seeds_and_arms() -> None:
    a = draw_factors(0.1, seed=7, arm="right").all_factors()
    assert np.array_equal(a, draw_factors(0.1, seed=7, arm="right").all_factors())
    assert not np.allclose(a, draw_factors(0.1, seed=8, arm="right").all_factors())
    assert not np.allclose(a, draw_factors(0.1, seed=7, arm="left").all_factors())
    # The plant built twice from one seed is the same robot.
    assert np.array_equal(_plant(0.1, 7).gravity(Q1), _plant(0.1, 7).gravity(Q1))


def test_without_model_error_the_plant_is_the_daemons_model() -> None:
    plant = _plant(0.0)
    model = ArmModel("right")
    assert plant.model_error is None
    for q in (Q0, Q1):
        assert np.allclose(plant.gravity(q), model.gravity(q), rtol=0, atol=1e-12)
        assert np.allclose(plant._mass_matrix(q), model.mass_matrix(q), rtol=0, atol=1e-12)


def test_the_plants_dynamics_are_the_urdf_with_the_drawn_factors() -> None:
    """Mass matrix, gravity and friction of the plant equal those of a model built here from
    the URDF with the drawn factors, and differ from the daemon's model by about F."""
    fraction, seed = 0.1, 3
    plant = _plant(fraction, seed)
    factors = plant.model_error
    assert factors is not None
    assert np.array_equal(
        factors.all_factors(), draw_factors(fraction, seed, "right").all_factors()
    )
    expected, idx, _ = load_arm_model("right")
    for k in range(1, expected.njoints):
        link = expected.inertias[k]
        expected.inertias[k] = pin.Inertia(
            factors.mass[k - 1] * link.mass,
            factors.com[k - 1] * np.array(link.lever),
            factors.inertia[k - 1] * np.array(link.inertia),
        )
    data = expected.createData()
    model = ArmModel("right")
    for q in (Q0, Q1):
        qp = np.zeros(expected.nq)
        qp[idx] = q
        mass = np.array(pin.crba(expected, data, qp))[np.ix_(idx, idx)]
        mass = np.triu(mass) + np.triu(mass, 1).T
        gravity = np.array(pin.computeGeneralizedGravity(expected, data, qp))[idx]
        assert np.allclose(plant._mass_matrix(q), mass, rtol=1e-12, atol=1e-12)
        assert np.allclose(plant.gravity(q), gravity, rtol=1e-12, atol=1e-12)
        # Against the daemon's model: off by a few percent (factors within ±10 %; CoM
        # shifts enter quadratically), never by nothing nor by much more than F.
        nominal = model.mass_matrix(q)
        relative = np.abs(np.diag(plant._mass_matrix(q)) / np.diag(nominal) - 1.0)
        assert 0.01 < relative.max() < 3.0 * fraction, relative
        g_error = np.linalg.norm(plant.gravity(q) - model.gravity(q))
        assert 0.005 < g_error / np.linalg.norm(model.gravity(q)) < 3.0 * fraction
    # Friction: each joint's F_v and F_c scaled by its own factor (speeds where one term
    # dominates: the tanh is saturated at 1 rad/s, and 1 rad/s vs 2 rad/s separates them).
    base = PlantConfig()
    one, two = plant.friction(np.ones(7)), plant.friction(2.0 * np.ones(7))
    viscous, coulomb = two - one, 2.0 * one - two
    assert np.allclose(viscous, np.array(base.viscous) * factors.viscous, rtol=1e-9)
    assert np.allclose(coulomb, np.array(base.coulomb) * factors.coulomb, rtol=1e-9)
    assert not np.allclose(viscous, base.viscous, rtol=1e-3)


@pytest.mark.parametrize("value", ["1", "1.5", "-0.1", "nan", "inf"])
def test_a_bad_model_error_is_a_config_error(value: str) -> None:
    args = cli.parse_args(["--model-error", value])
    with pytest.raises(ConfigError, match="model_error"):
        cli.build_config(args)


def test_the_command_line_reaches_the_plant() -> None:
    config = cli.build_config(cli.parse_args(["--model-error", "0.25", "--seed", "5"]))
    assert config.plant.model_error == 0.25 and config.seed == 5
    assert cli.build_config(cli.parse_args([])).plant.model_error == 0.0


def test_demo_passes_the_model_error_to_egm_sim_and_refuses_a_bad_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    flags = model_error_flags(0.1)
    argv = sim_command(6512, extra=flags)
    assert argv[:3] == [sys.executable, "-m", "sim_server"]
    config = cli.build_config(cli.parse_args(argv[3:]))
    assert config.plant.model_error == 0.1 and config.seed == 0
    assert model_error_flags(0.0) == ()  # the demo's egm-sim argv as without the flag
    for bad in ("1", "-0.5", "nan"):
        assert egm_dmp_main(["demo", "--model-error", bad, "--out", str(tmp_path)]) == 2
        assert "--model-error" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # refused before anything ran
