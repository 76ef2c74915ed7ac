"""Lifecycle of ``egm-dmp run`` against ``egm-sim`` (separate processes, real time, 250 Hz).

SIGINT and SIGTERM in the middle of a movement stop gracefully: the
reference is braked to rest within the acceleration limit and then held (the
simulator's ground truth shows the arm stopping where it was, without a jump),
the MCAP log is finalised, the exit code is 0. ``--seconds`` stops by itself;
the status line shows rate, latency, mode, ‖e‖ and τ_a unless ``--quiet``.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from lead_through_robot import sensor_joints
from mcap.reader import make_reader
from processes import egm_dmp, egm_sim, free_udp_port, running

from egm_dmp.config import DaemonConfig, LimitsConfig
from egm_dmp.control.telemetry import Mode
from egm_dmp.dmp import primitive as dmp
from egm_dmp.record.reader import read_session
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

pytestmark = pytest.mark.timeout(60)

MOVE_TIME = 2.0
STOP_HOLD = DaemonConfig().stop_hold_cycles
ACCEL_LIMIT = LimitsConfig().joint_accel_limit


@pytest.fixture(scope="module")
def dmp_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An 8 cm reach of the right arm from its home pose (re-anchored by the daemon anyway)."""
    y0, q0 = ArmModel("right").fk(np.array(HOME_CONFIGURATION["right"]))
    t = np.arange(0.0, MOVE_TIME + 1e-9, 0.004)
    s = np.clip(t / MOVE_TIME, 0.0, 1.0)
    blend = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
    positions = y0 + blend[:, None] * np.array([0.0, 0.08, 0.0])
    params = dmp.learn(t, positions, np.tile(q0, (len(t), 1)))
    path = tmp_path_factory.mktemp("dmp") / "reach.json"
    dmp.save(params, path)
    return path


def _truth(path: Path) -> dict[str, np.ndarray]:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if r["arm"] == "right"]
    return {k: np.array([r[k] for r in rows]) for k in ("t", "q", "q_ref", "position", "session")}


def _sensor_replies(log: Path) -> list[tuple[int, np.ndarray, np.ndarray]]:
    with open(log, "rb") as handle:
        reader = make_reader(handle)
        assert reader.get_summary() is not None  # finalised: summary and footer written
        return [
            sensor_joints(message.data)
            for _, _, message in reader.iter_messages(topics=["/egm/right/sensor"])
        ]


def _daemon_argv(port: int, dmp_file: Path, log: Path) -> list[str]:
    """``egm-dmp run`` of the right arm with the DMP, a log, the command channel on any port."""
    return egm_dmp(
        "run", "--arm", "right", "--port", str(port), "--dmp", str(dmp_file), "--log", str(log),
        "--control", "127.0.0.1:0",
    )  # fmt: skip


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_gracefully_braking_and_holding_the_arm(
    signum: signal.Signals, dmp_file: Path, tmp_path: Path
) -> None:
    port = free_udp_port()
    log, truth_log = tmp_path / "session.mcap", tmp_path / "truth.jsonl"
    daemon_argv = _daemon_argv(port, dmp_file, log)
    with running([*daemon_argv, "--quiet"]) as daemon:
        daemon.wait_for_stderr("DMP loaded")
        sim_argv = egm_sim("--sensor", f"127.0.0.1:{port}", "--seconds", "3.5")
        with running([*sim_argv, "--truth-log", str(truth_log)]) as sim:
            daemon.wait_for_stderr("session 1 started")
            time.sleep(0.2 + 0.4 * MOVE_TIME)  # hold_before_start, then mid-movement
            daemon.signal(signum)
            assert daemon.finish() == 0, daemon.stderr_lines
            assert sim.finish() == 0, sim.stderr_lines
    assert f"stopping: {signum.name}" in "\n".join(daemon.stderr_lines)
    assert not any(" Hz " in line for line in daemon.stderr_lines)  # --quiet: no status line

    # The log is finished; the last replies are hold references of the last command.
    replies = _sensor_replies(log)
    data = read_session(log)
    assert data.complete
    arm = data.telemetry["right"]
    mode = arm.series("mode")
    stopping = np.flatnonzero(mode == Mode.STOPPING)
    assert stopping[0] == len(arm) - len(stopping)
    assert mode[stopping[0] - 1] == Mode.RUNNING  # it was stopped mid-movement
    q_ref, qd_ref = arm.series("q_ref"), arm.series("qd_ref")
    qd_before = qd_ref[stopping[0] - 1]
    assert np.max(np.abs(qd_before)) > 1e-3  # the arm was moving
    # Braked to rest within the acceleration limit: the speed never rises, changes by
    # at most a_max dt per cycle, and reaches zero within the planned time to rest.
    at_rest = stopping[~qd_ref[stopping].any(axis=1)]
    assert at_rest.size and np.all(np.diff(at_rest) == 1) and at_rest[-1] == len(arm) - 1
    braking = np.arange(stopping[0] - 1, at_rest[0] + 1)
    # Each cycle integrates over the robot's own period (its time stamps, to 1 µs), which
    # a loaded simulator stretches now and then.
    dt = np.round(np.diff(arm.series("t_robot")[braking]) * 1e6) * 1e-6
    dt = np.where(dt > 0.0, dt, 0.004)  # no measured period: the nominal one
    step = np.abs(np.diff(qd_ref[braking], axis=0))
    assert np.all(step <= ACCEL_LIMIT * dt[:, None] * (1.0 + 1e-6) + 1e-12)
    assert np.all(np.abs(qd_ref[braking[1:]]) <= np.abs(qd_ref[braking[:-1]]) + 1e-12)
    time_to_rest = float(np.max(np.abs(qd_before))) / ACCEL_LIMIT
    assert len(braking) - 1 <= int(np.ceil(time_to_rest / float(dt.min()))) + 1
    # Then at least stop_hold_cycles hold replies at the rest pose (one more when the
    # last read was a batch of two).
    assert STOP_HOLD <= len(at_rest) <= STOP_HOLD + 2
    held = q_ref[at_rest[0]]
    assert np.allclose(q_ref[at_rest], held, atol=0.0)
    stop_distance = np.abs(held - q_ref[stopping[0] - 1])
    assert np.all(stop_distance <= np.abs(qd_before) * time_to_rest / 2 + 1e-9)
    assert len(replies) == len(arm)
    for _, q_wire, qd_wire in replies[-len(at_rest) :]:
        assert np.max(np.abs(q_wire - held)) < 1e-9 and not qd_wire.any()

    # The simulated arm comes to rest at the held reference, without a jump.
    truth = _truth(truth_log)
    holding = np.flatnonzero(np.all(np.abs(truth["q_ref"] - held) < 1e-9, axis=1))
    assert holding.size > 0
    first = int(holding[0])
    # Held until the session ends on egm-sim's CommTimeout (the next one, which egm-sim
    # opens for a daemon to come, starts from the measured joints).
    session = truth["session"][first:] == truth["session"][first]
    assert np.all(np.abs(truth["q_ref"][first:][session] - held) < 1e-9)
    steps = np.linalg.norm(np.diff(truth["position"], axis=0), axis=1)
    assert float(steps.max()) < 1e-3  # < 1 mm per 4 ms tick over the whole run
    drift = np.linalg.norm(truth["position"][first:] - truth["position"][first], axis=1)
    assert float(drift.max()) < 5e-3  # it stops where it was
    assert np.max(np.abs(truth["q"][-1] - held)) < 2e-3  # and settles on the reference


def test_seconds_stops_by_itself_with_a_status_line(dmp_file: Path, tmp_path: Path) -> None:
    port = free_udp_port()
    log = tmp_path / "session.mcap"
    daemon_argv = _daemon_argv(port, dmp_file, log)
    with running([*daemon_argv, "--seconds", "2.5"]) as daemon:
        daemon.wait_for_stderr("DMP loaded")
        with running(egm_sim("--sensor", f"127.0.0.1:{port}", "--seconds", "3.5")) as sim:
            assert daemon.finish(timeout=20.0) == 0, daemon.stderr_lines
            assert sim.finish() == 0
    text = "\n".join(daemon.stderr_lines)
    assert "stopping: run time of 2.5 s reached" in text
    status = [line for line in daemon.stderr_lines if " Hz " in line]
    assert len(status) >= 3, daemon.stderr_lines
    running_lines = [line for line in status if " running " in line]
    assert running_lines, status
    line = running_lines[-1]
    for part in ("[right]", "Hz", "lat p50", "max", "ms", "|e|", "mm", "tau_a/tau"):
        assert part in line, line
    rate = float(line.split("]")[1].split("Hz")[0])
    assert 200.0 < rate < 300.0, line  # the robot's 250 Hz
    data = read_session(log)
    assert data.complete
    assert Mode.RUNNING in set(data.telemetry["right"].series("mode"))


def test_egm_sim_started_first_serves_a_daemon_started_seconds_later(
    dmp_file: Path, tmp_path: Path
) -> None:
    """The order of examples/sim.toml's header: egm-sim first, the daemon 2+ s later. The
    simulator's first session ends on its CommTimeout before anybody listens; it opens
    new ones until the daemon answers, and the daemon then moves the arm."""
    port = free_udp_port()
    log, truth_log = tmp_path / "session.mcap", tmp_path / "truth.jsonl"
    sim_argv = egm_sim("--sensor", f"127.0.0.1:{port}", "--seconds", "20")
    with running([*sim_argv, "--truth-log", str(truth_log)]) as sim:
        sim.wait_for_stderr("session 1 ended: comm_timeout")
        time.sleep(1.2)  # the daemon starts more than 2 s after the simulator
        with running([*_daemon_argv(port, dmp_file, log), "--seconds", "8", "--quiet"]) as daemon:
            daemon.wait_for_stderr("session 1 started", timeout=30.0)
            assert daemon.finish(timeout=30.0) == 0, daemon.stderr_lines
        sim.signal(signal.SIGINT)
        assert sim.finish() == 0, sim.stderr_lines
    started = [line for line in sim.stderr_lines if "started (seqno 0)" in line]
    assert len(started) >= 2, sim.stderr_lines
    data = read_session(log)
    assert data.complete
    arm = data.telemetry["right"]
    assert Mode.RUNNING in set(arm.series("mode"))
    goal = dmp.load(dmp_file).goal_position
    y_a = arm.series("y_a")
    start = y_a[0]
    # The simulated arm itself made the 8 cm reach.
    truth = _truth(truth_log)
    assert np.linalg.norm(truth["position"][-1] - goal) < 3e-3
    assert np.linalg.norm(truth["position"][0] - start) < 1e-3
