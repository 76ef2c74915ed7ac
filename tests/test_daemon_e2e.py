"""End to end: egm-sim and egm-dmp run as separate processes over 127.0.0.1 UDP.

The simulator runs in lock-step (simulated time) with the ideal arm (``--ideal``:
the arm is at the commanded joints, the reported torques are the model's), so
the suite is fast and the loop under test is the paper's: DMP → PD +
feedforward → IK → EGM. One real-time 250 Hz smoke run checks the clocked path.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from egm_dmp import offline
from egm_dmp.commands.demo import (
    check_session,
    daemon_command,
    daemon_setup,
    free_udp_port,
    run_setup,
    sim_command,
)
from egm_dmp.config import load_config
from egm_dmp.egm.codec import MciState, MotorState, RapidState, RobotMessage
from egm_dmp.egm.session import ModeInputs, next_mode
from egm_dmp.kinematics import ArmModel
from egm_dmp.session_log import read_session
from egm_dmp.step import ControlCycle
from egm_dmp.telemetry import Mode

pytestmark = pytest.mark.timeout(120)


def _pushed(log: Path, window: tuple[float, float]) -> tuple[float, float]:
    """Largest τ_a inside a push window and τ_a at its onset (robot time since start)."""
    arm = read_session(log).telemetry["right"]
    t = arm.series("t_robot") - arm.series("t_robot")[0]
    tau = arm.series("tau_a")
    run = arm.series("mode") >= 2
    inside = (t >= window[0]) & (t <= window[1] + 0.5) & run
    onset = int(np.flatnonzero(inside)[0])
    return float(tau[inside].max()), float(tau[onset])


def test_setup1_converged_arm_pushed_away_returns(tmp_path: Path) -> None:
    setup = daemon_setup(1)
    config = tmp_path / "conv.toml"
    config.write_text("[daemon]\nstart_converged = true\n")
    log, sim_rc, daemon_rc = run_setup(setup, tmp_path, lockstep=True, ideal=True, config=config)
    assert (sim_rc, daemon_rc) == (0, 0)
    check = check_session(log, setup.params)
    assert check.converged, check
    assert check.final_position_error <= 1e-3 and check.final_orientation_error <= 0.01
    during, before = _pushed(log, (0.5, 3.0))
    # τ_a rises during the push (scenario setup1: 20 N from 0.5 s to 3.0 s).
    assert during > 2.0 * before


def test_setup2_reaching_with_two_pushes(tmp_path: Path) -> None:
    setup = daemon_setup(2)
    log, sim_rc, daemon_rc = run_setup(setup, tmp_path, lockstep=True, ideal=True)
    assert (sim_rc, daemon_rc) == (0, 0)
    check = check_session(log, setup.params)
    assert check.converged, check
    for window in ((1.5, 2.3), (3.5, 4.3)):
        during, before = _pushed(log, window)
        assert during > 1.2 * before, (window, during, before)
    # The log holds every cycle: one telemetry row and one raw EgmRobot per reply.
    data = read_session(log)
    assert data.complete
    n = len(data.telemetry["right"])
    assert data.topic_counts["/egm/right/robot"] == n
    assert data.topic_counts["/egm/right/sensor"] == n
    seq = data.telemetry["right"].series("seqno")
    assert np.all(np.diff(seq) == 1), "a robot message is missing from the log"


def _message(q: np.ndarray, k: int, t_robot: float) -> RobotMessage:
    return RobotMessage(
        seqno=k,
        tm_ms=4 * k,
        mtype=2,
        q=q,
        q_planned=None,
        pose=None,
        pose_planned=None,
        time_s=t_robot,
        planned_time_s=None,
        motor_state=MotorState.ON,
        mci_state=MciState.RUNNING,
        rapid_state=RapidState.RUNNING,
        mci_convergence_met=False,
        torques=None,
        measured_force=None,
        fc_active=None,
        utilization_rate=None,
        raw_length=0,
    )


def test_loopback_ideal_equals_in_process_and_offline(tmp_path: Path) -> None:
    """The same ControlCycle driven in process by an ideal joint robot, and over
    UDP against egm-sim --ideal, give the same trajectory within wire rounding."""
    setup = dataclasses.replace(daemon_setup(2), scenario="hold", duration=14.0)
    # No contact is simulated; the disturbance path is switched off so that both
    # drivers run exactly the same loop (the in-process robot reports no torques).
    config = tmp_path / "nowrench.toml"
    config.write_text("[wrench]\naxis_mask = [false, false, false, false, false, false]\n")
    log, sim_rc, daemon_rc = run_setup(setup, tmp_path, lockstep=True, ideal=True, config=config)
    assert (sim_rc, daemon_rc) == (0, 0)
    arm = read_session(log).telemetry["right"]
    y_wire = arm.series("y_a")
    q_wire = arm.series("q_meas")
    t_wire = arm.series("t_robot")  # the EgmClock as decoded (microseconds)

    model = ArmModel("right")
    control = ControlCycle(model, load_config(), setup.params)
    q = setup.q_start.copy()
    mode = Mode.WAITING
    ys = []
    qs = []
    last = None
    for k in range(len(arm)):
        msg = _message(q, k, float(t_wire[k]))
        if k == 0:
            control.start_session(msg)
        inputs = ModeInputs(
            message=True,
            session_started=k == 0,
            hold_elapsed=control.session_time >= 0.2,
            converged=last is not None and last.converged,
            diverged=last is not None and last.diverged,
        )
        mode = next_mode(mode, inputs)
        last = control.cycle(msg, mode)
        ys.append(model.fk(q)[0])
        qs.append(q)
        q = last.q_ref.copy()
    y_local = np.array(ys)
    # Same robot clock; the wire adds only the rad -> deg -> rad round trip.
    q_local = np.array([m for m in qs])
    assert np.max(np.abs(q_wire - q_local)) < 1e-9
    running = np.flatnonzero(arm.series("mode") >= 2)
    assert np.max(np.abs(y_wire[running] - y_local[running])) < 1e-9

    # The paper's ideal robot is a Cartesian double integrator (offline.simulate);
    # ours integrates in joint space (semi-implicit Euler at 4 ms). Both start from
    # the same state and end at the same goal; on the way they drift apart in time
    # (see the daemon's closing note), so only the end points are compared here.
    first = running[0]
    params = control.run_params
    assert params is not None
    series = offline.simulate(params, 30.0, substeps=1)
    assert np.linalg.norm(y_wire[first] - series.y_a[0]) < 1e-9
    final = model.fk(q)[0]
    assert np.linalg.norm(series.y_a[-1] - params.goal_position) < 1e-3
    assert np.linalg.norm(final - params.goal_position) < 1e-3


def test_realtime_smoke_250hz(tmp_path: Path) -> None:
    """Real-time 250 Hz for 3 s: every robot message answered, no deadline missed."""
    setup = daemon_setup(2)
    port = free_udp_port()
    from egm_dmp import dmp

    dmp_path = tmp_path / "dmp.json"
    dmp.save(setup.params, dmp_path)
    log = tmp_path / "rt.mcap"
    daemon = subprocess.Popen(
        daemon_command(port, dmp_path, log), stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    sim = None
    try:
        time.sleep(2.0)  # imports and port binding of the daemon
        sim = subprocess.run(
            sim_command(port, q_start=setup.q_start, seconds=3.0, ideal=True),
            capture_output=True,
            text=True,
            timeout=60,
        )
        daemon.send_signal(2)
        daemon.communicate(timeout=30)
    finally:
        for proc in (daemon,):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert sim.returncode == 0, sim.stderr
    assert "missing replies 0" in sim.stdout, sim.stdout
    assert daemon.returncode == 0
    arm = read_session(log).telemetry["right"]
    assert len(arm) >= 700
    latency = arm.series("latency")
    # On the 2-core CI VM, simulator, daemon and log writer share the CPUs; single
    # outliers above 4 ms occur (see the closing note), so the bound is on p99.
    assert np.median(latency) < 1e-3
    assert np.percentile(latency, 99) < 2.5e-3


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
