"""End to end: the paper's setups with each contact source, egm-sim and egm-dmp as two processes
over 127.0.0.1 UDP in lock-step (``egm-dmp demo``'s :func:`run_setup`).

The two sensor sources run against a simulated RobotWare 6 controller, which sends no
``torqueRef``: ``egm_force`` reads the sensor in ``measuredForce`` (V1.1 layout), ``netft``
over RDT from egm-sim's simulated sensor. The sensor sits 35 mm below the flange, turned 90°,
with a 0.25 kg tool, a bias and noise (:data:`~egm_dmp.offline.setups.DEMO_SENSOR`); the daemon
knows the mounting and the tool and tares the bias. The ``torque`` source with identified
friction is the subject of ``test_daemon_e2e.py`` (its three setups run through the same
:func:`run_setup`, which identifies the friction first); here it runs once more against a
plant whose friction is not the simulator's default, so that only identified values work.

Checks: every setup converges with the goal reached; in Setup 2 each push raises τ_a and the
first (15 N along −x) is seen in the telemetry's wrench.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from egm_dmp.commands.demo import (
    check_session,
    daemon_config_text,
    run_setup,
    sim_command,
)
from egm_dmp.config import load_config
from egm_dmp.offline.setups import DEMO_SENSOR, PUSHES, daemon_setup
from egm_dmp.record.reader import read_session
from sim_server import cli
from sim_server.config import PlantConfig

FRICTION_SCALE = 1.6


def _assert_setup2_pushes(log: Path, tau: float) -> None:
    arm = read_session(log).telemetry["right"]
    t_robot = arm.series("t_robot")
    t = t_robot - t_robot[0]
    tau_a = arm.series("tau_a")
    running = arm.series("mode") >= 2
    for push in PUSHES[2]:
        inside = (t >= push.start) & (t <= push.end + 0.3) & running
        onset = float(tau_a[np.flatnonzero(inside)[0]])
        assert tau_a[inside].max() > 1.5 * max(onset, tau), (push, tau_a[inside].max() / tau)
    plateau = (t > 1.85) & (t < 2.0)
    force = arm.series("wrench")[plateau, :3]
    assert np.all(force[:, 0] < -8.0), force[:, 0].max()
    assert np.all(np.abs(force[:, 1:]) < 2.0), force


@pytest.mark.e2e
@pytest.mark.timeout(120)
@pytest.mark.parametrize("number", [1, 2, 3])
@pytest.mark.parametrize("contact", ["egm_force", "netft"])
def test_each_setup_converges_with_a_sensor_on_robotware_6(
    contact: str, number: int, tmp_path: Path
) -> None:
    setup = daemon_setup(number)
    log, sim_rc, daemon_rc = run_setup(setup, tmp_path, lockstep=True, contact=contact)
    assert (sim_rc, daemon_rc) == (0, 0)
    check = check_session(log, setup.params)
    assert check.converged, check
    assert check.final_position_error <= 1e-3 and check.final_orientation_error <= 0.01
    if number == 2:
        _assert_setup2_pushes(log, setup.params.tau)
    if number == 3:
        assert check.max_rotation > 1.4 * math.pi


@pytest.mark.e2e
@pytest.mark.timeout(180)
def test_torque_source_uses_the_identified_friction(tmp_path: Path) -> None:
    """egm-sim's friction scaled by 1.6: the demo identifies it and Setup 2 converges with
    its pushes seen, on the identified values (within 10 % of the scaled plant's)."""
    setup = daemon_setup(2)
    extra = ("--friction-scale", str(FRICTION_SCALE))
    log, sim_rc, daemon_rc = run_setup(setup, tmp_path, lockstep=True, sim_extra=extra)
    assert (sim_rc, daemon_rc) == (0, 0)
    wrench = tomllib.loads((tmp_path / "daemon.toml").read_text())["wrench"]
    plant = PlantConfig()
    for key, default in (("friction_viscous", plant.viscous), ("friction_coulomb", plant.coulomb)):
        want = FRICTION_SCALE * np.array(default)
        assert np.all(np.abs(np.array(wrench[key]) - want) <= np.maximum(0.1 * want, 0.02)), key
    check = check_session(log, setup.params)
    assert check.converged, check
    _assert_setup2_pushes(log, setup.params.tau)


@pytest.mark.parametrize("contact", ["torque", "egm_force", "netft"])
def test_the_daemon_and_the_simulator_describe_the_same_sensor(contact: str) -> None:
    """What the demo tells egm-sim and what it tells the daemon agree: mounting, tool,
    counts, the sensor's address; egm-sim is RobotWare 6 for the sensor sources."""
    setup = daemon_setup(2)
    argv = sim_command(6512, q_start=setup.q_start, contact=contact, netft_port=50001)[3:]
    sim = cli.build_config(cli._parser().parse_args(argv))
    text = daemon_config_text(2, contact=contact, netft_port=50001)
    daemon = load_config(data=tomllib.loads(text))
    assert daemon.wrench.source == contact
    if contact == "torque":
        assert sim.robotware == 7 and sim.netft is None and not sim.egm_force
        return
    assert sim.robotware == 6
    assert sim.egm_force == (contact == "egm_force")
    assert daemon.wrench.sensor.pose == sim.sensor.pose == DEMO_SENSOR.pose
    assert daemon.wrench.sensor.tool_mass == sim.sensor.tool_mass == DEMO_SENSOR.tool_mass
    assert daemon.wrench.sensor.tool_com == sim.sensor.tool_com == DEMO_SENSOR.tool_com
    assert sim.sensor.bias == DEMO_SENSOR.bias  # the daemon tares it
    if contact == "netft":
        assert sim.netft is not None
        assert daemon.wrench.netft.address == f"{sim.netft.host}:{sim.netft.port}"
        assert daemon.wrench.netft.counts_per_force == sim.netft.counts_per_force == 10000.0
        assert daemon.wrench.netft.counts_per_torque == sim.netft.counts_per_torque == 100000.0
