"""End to end: egm-sim and egm-dmp run as separate processes over 127.0.0.1 UDP.

The paper's three setups run against the DYNAMIC simulated arm (rigid-body plant,
friction, ABB-style reference handling, servo lag) in lock-step (simulated time),
with the scripted human pushes as TCP wrenches that the daemon has to estimate
from the joint torques. Setups 1 and 3, and Setup 2 once more, run on a plant that is
not the daemon's model (``egm-sim --model-error 0.1``: link masses, inertias, centres of
mass and friction off by up to ±10 %, seed 0), as ``egm-dmp demo --model-error 0.1`` runs
them: the friction is identified on that plant, the rest of the model stays the URDF.
The loopback run against ``egm-sim --ideal`` is compared sample by sample with the
offline simulation of the same ideal robot. One real-time 250 Hz smoke run checks the
clocked path.
"""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from egm_dmp.commands.demo import (
    check_session,
    daemon_command,
    daemon_config_text,
    model_error_flags,
    run_setup,
    sim_command,
)
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline import simulator as offline
from egm_dmp.offline.setups import PUSHES, DaemonSetup, daemon_setup
from egm_dmp.record.reader import SessionData, read_session
from egm_dmp.robot.kinematics import ArmModel
from egm_dmp.tools.processes import free_udp_port

pytestmark = pytest.mark.timeout(120)

#: Push windows of each setup in session time [s] (egm-sim scenarios setup1..setup3).
PUSH_WINDOWS = {n: tuple((p.start, p.end) for p in pushes) for n, pushes in PUSHES.items()}


#: The model error of the runs on a plant that is not the daemon's model.
MODEL_ERROR = 0.1


def _run_dynamic(
    number: int, tmp_path: Path, model_error: float = 0.0
) -> tuple[DaemonSetup, Path, SessionData]:
    setup = daemon_setup(number)
    extra = model_error_flags(model_error)
    log, sim_rc, daemon_rc = run_setup(setup, tmp_path, lockstep=True, sim_extra=extra)
    assert (sim_rc, daemon_rc) == (0, 0)
    return setup, log, read_session(log)


def _session_time(data: SessionData) -> np.ndarray:
    t = data.telemetry["right"].series("t_robot")
    return np.asarray(t - t[0])


def _assert_reached(setup: DaemonSetup, log: Path) -> None:
    check = check_session(log, setup.params)
    assert check.converged, check
    # The measured TCP (FK of the joints the robot reports), not the reference.
    assert check.final_position_error <= 1e-3
    assert check.final_orientation_error <= 0.01


def _assert_tau_rises(number: int, data: SessionData, tau: float) -> None:
    """τ_a inside each push window (plus the observer's settling) exceeds its value at
    the onset by at least 50 %."""
    arm = data.telemetry["right"]
    t = _session_time(data)
    tau_a = arm.series("tau_a")
    running = arm.series("mode") >= 2
    for start, end in PUSH_WINDOWS[number]:
        inside = (t >= start) & (t <= end + 0.3) & running
        onset = float(tau_a[np.flatnonzero(inside)[0]])
        peak = float(tau_a[inside].max())
        assert peak > 1.5 * max(onset, tau), (number, start, peak / tau, onset / tau)


def _assert_log_complete(log: Path, data: SessionData) -> None:
    """Every cycle is in the log: one telemetry row, one EgmRobot, one EgmSensor each."""
    assert data.complete
    n = len(data.telemetry["right"])
    seq = data.telemetry["right"].series("seqno")
    assert np.all(np.diff(seq) == 1), "a robot message is missing from the log"
    with log.open("rb") as handle:
        reader = make_reader(handle)
        counts: dict[str, int] = {}
        for _schema, channel, _message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts["/egm/right/robot"] == n
    assert counts["/egm/right/sensor"] == n


def test_setup1_converged_arm_pushed_away_returns(tmp_path: Path) -> None:
    setup, log, data = _run_dynamic(1, tmp_path, MODEL_ERROR)
    _assert_reached(setup, log)
    _assert_tau_rises(1, data, setup.params.tau)


@pytest.mark.parametrize("model_error", [0.0, MODEL_ERROR])
def test_setup2_reaching_with_two_pushes(tmp_path: Path, model_error: float) -> None:
    setup, log, data = _run_dynamic(2, tmp_path, model_error)
    _assert_reached(setup, log)
    _assert_tau_rises(2, data, setup.params.tau)
    _assert_log_complete(log, data)
    # The pushes are estimated from the torques: force of the first (15 N along -x).
    arm = data.telemetry["right"]
    t = _session_time(data)
    plateau = (t > 1.85) & (t < 2.0)
    force = arm.series("wrench")[plateau, :3]
    assert np.all(force[:, 0] < -8.0), force[:, 0].max()


def test_setup3_rotates_beyond_pi_with_a_sideways_push(tmp_path: Path) -> None:
    setup, log, data = _run_dynamic(3, tmp_path, MODEL_ERROR)
    _assert_reached(setup, log)
    _assert_tau_rises(3, data, setup.params.tau)
    arm = data.telemetry["right"]
    t = _session_time(data)
    d_cg = np.linalg.norm(arm.series("d_cg"), axis=1)
    running = arm.series("mode") >= 2
    assert d_cg[running].max() > 1.4 * math.pi
    # The first push is sideways (a moment about world x) while more than π remains.
    sideways = (t >= 0.75) & (t <= 1.05)
    assert np.all(d_cg[sideways] > math.pi)
    moment = arm.series("wrench")[sideways, 3:]
    assert np.all(np.abs(moment[:, 0]) > 0.5), np.abs(moment[:, 0]).min()
    # The coupled orientation moves continuously on S³ (no sign flip, no jump).
    q_c = arm.series("q_c")[running]
    assert np.max(np.linalg.norm(np.diff(q_c, axis=0), axis=1)) < 0.01


def test_loopback_ideal_equals_offline_simulation(tmp_path: Path) -> None:
    """The loopback run against egm-sim --ideal and offline.simulate with the same ideal
    robot (joint-space IK integration from the same joints) agree on every sample.

    egm-sim runs with ``--epoch 0`` so that its EgmClock (integer microseconds) is the
    exact simulated time: with a wall-clock epoch the tick lengths are quantised to
    ±1 µs, which the daemon integrates faithfully and which moves the path by up to
    ~2e-7 m. What remains is the wire's degree/millimetre round trip (~1e-13)."""
    setup = dataclasses.replace(daemon_setup(3), scenario="hold", pushes=(), duration=8.0)
    port = free_udp_port()
    dmp_path = tmp_path / "dmp.json"
    dmp.save(setup.params, dmp_path)
    config = tmp_path / "ideal.toml"
    # No contact estimate: the offline simulation has none, and the ideal plant's torques
    # include a friction the daemon has not identified here.
    config.write_text(daemon_config_text(3, ideal=True, contact="none"))
    log = tmp_path / "ideal.mcap"
    daemon = subprocess.Popen(daemon_command(port, dmp_path, log, config=config))
    try:
        time.sleep(1.5)
        argv = sim_command(
            port, q_start=setup.q_start, seconds=setup.duration, lockstep=True, ideal=True
        )
        sim = subprocess.run([*argv, "--epoch", "0"], capture_output=True, text=True, timeout=60)
        daemon.send_signal(2)
        daemon.wait(timeout=30)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
    assert sim.returncode == 0, sim.stderr
    arm = read_session(log).telemetry["right"]
    running = np.flatnonzero(arm.series("mode") >= 2)
    assert np.all(np.diff(running) == 1)
    first = running[0]
    model = ArmModel("right")
    q0 = arm.series("q_meas")[first]
    params = setup.params.with_start(*model.fk(q0))
    series = offline.simulate(
        params, (len(running) - 1) * 0.004, substeps=1, arm=offline.JointArm(model, q0)
    )
    y_wire = arm.series("y_a")[running]
    q_wire = arm.series("q_a")[running]
    q_off = np.array([q if q @ w >= 0.0 else -q for q, w in zip(series.q_a, q_wire, strict=True)])
    assert np.max(np.linalg.norm(series.y_a - y_wire, axis=1)) < 1e-9
    assert np.max(np.linalg.norm(q_off - q_wire, axis=1)) < 1e-9
    assert np.max(np.abs(series.tau_a - arm.series("tau_a")[running])) < 1e-9
    assert np.max(np.linalg.norm(series.y_c - arm.series("y_c")[running], axis=1)) < 1e-9
    # ...and the run is the hand-over itself: more than π of rotation, goal reached.
    assert np.linalg.norm(series.d_cg[0]) > math.pi
    assert quat.so3_angle(q_wire[-1], params.goal_orientation) < 0.01


def test_realtime_smoke_250hz(tmp_path: Path) -> None:
    """Real-time 250 Hz for 3 s on the dynamic plant: every message answered."""
    setup = daemon_setup(2)
    port = free_udp_port()
    dmp_path = tmp_path / "dmp.json"
    dmp.save(setup.params, dmp_path)
    log = tmp_path / "rt.mcap"
    config = tmp_path / "daemon.toml"
    config.write_text(daemon_config_text(2))
    daemon = subprocess.Popen(
        daemon_command(port, dmp_path, log, config=config),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        time.sleep(1.5)  # imports and port binding of the daemon
        sim = subprocess.run(
            sim_command(port, q_start=setup.q_start, seconds=3.0),
            capture_output=True,
            text=True,
            timeout=60,
        )
        daemon.send_signal(2)
        daemon.communicate(timeout=30)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
    assert sim.returncode == 0, sim.stderr
    assert "missing replies 0" in sim.stdout, sim.stdout
    assert daemon.returncode == 0
    counts = re.search(r"sent (\d+), replies received (\d+)", sim.stdout)
    assert counts is not None, sim.stdout
    sent, received = int(counts.group(1)), int(counts.group(2))
    # One reply per EgmRobot; the reply to the very last tick may still be in flight
    # when the simulator stops reading.
    assert sent - 1 <= received <= sent
    assert sent >= 0.8 * 250 * 3.0  # the robot clock really ran at ~250 Hz
    arm = read_session(log).telemetry["right"]
    seqnos = arm.series("seqno").astype(int)
    # Every cycle is in the log: the robot's seqnos from 0, without a gap, at least
    # as many as the simulator counted (its summary may leave out the last tick).
    assert np.array_equal(seqnos, np.arange(len(seqnos)))
    assert len(seqnos) >= sent
    latency = arm.series("latency")
    # Latency figures belong to `egm-dmp bench-loop` (CI machines are noisy); here
    # only that every cycle recorded a sane one.
    assert np.all(np.isfinite(latency)) and np.all(latency > 0.0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))


def test_demo_friction_is_the_identified_one_and_so_is_the_example_configs() -> None:
    """The demo gives the estimator the friction of an ``egm-dmp identify`` file, as it is;
    examples/sim.toml carries friction identified against egm-sim: close to the plant's,
    not a copy of it, with the daemon's own v_s (which the identification does not fit)
    and half of each Coulomb friction as the joint dead zone, as the demo does."""
    from egm_dmp.config import load_config
    from sim_server.config import PlantConfig

    identified = {
        "friction_viscous": [0.51, 0.49, 0.31, 0.29, 0.052, 0.048, 0.021],
        "friction_coulomb": [0.41, 0.39, 0.31, 0.29, 0.051, 0.049, 0.019],
        "friction_speed_scale": 0.005,
    }
    text = daemon_config_text(2, friction=identified)
    wrench = load_config(data=tomllib.loads(text)).wrench
    assert wrench.source == "torque"
    assert wrench.friction_viscous == tuple(identified["friction_viscous"])
    assert wrench.friction_coulomb == tuple(identified["friction_coulomb"])
    assert wrench.friction_speed_scale == identified["friction_speed_scale"]
    # Half of each Coulomb friction is the joint dead zone: v_s is not identified.
    assert wrench.joint_deadzone == pytest.approx([0.5 * v for v in identified["friction_coulomb"]])
    plant = PlantConfig()
    example = load_config(Path(__file__).parents[2] / "examples" / "sim.toml").wrench
    for got, want in (
        (example.friction_viscous, plant.viscous),
        (example.friction_coulomb, plant.coulomb),
    ):
        error = np.abs(np.array(got) - np.array(want))
        assert (error <= 0.05 * np.array(want)).all(), got
        assert got != want  # identified, not the simulator's own values pasted
    assert example.friction_speed_scale == load_config().wrench.friction_speed_scale
    assert example.friction_speed_scale != plant.coulomb_speed
    half = [0.5 * v for v in example.friction_coulomb]
    assert example.joint_deadzone == pytest.approx(half, abs=1e-6)  # 6 decimals


def test_sim_cli_home_push_speed_deviation_epoch() -> None:
    """The egm-sim flags the demo relies on reach the simulator's configuration."""
    from egm_dmp.errors import ConfigError
    from sim_server import cli

    setup = daemon_setup(3)
    argv = sim_command(6512, q_start=setup.q_start, pushes=setup.pushes)[3:]
    args = cli._parser().parse_args([*argv, "--epoch", "0"])
    config = cli.build_config(args)
    assert config.arms[0].home == tuple(setup.q_start)  # repr round trip: exact
    assert config.servo.max_speed_deviation_deg_s == 90.0
    assert config.epoch == 0.0
    scenario = cli.build_scenario(args)
    assert [w.wrench for w in scenario.wrenches] == [p.wrench for p in setup.pushes]
    for bad in (["--home", "1,2,3"], ["--push", "0,1,2"], ["--push", "0,0.2,1,0,0,0,0,0,0.2"]):
        with pytest.raises(ConfigError):
            a = cli._parser().parse_args(bad)
            cli.build_config(a)
            cli.build_scenario(a)
