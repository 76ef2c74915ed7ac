"""``egm-dmp record`` → ``egm-dmp learn`` → ``egm-dmp simulate``, over real UDP and MCAP.

A fake controller (:mod:`tests.lead_through_robot`, raw ``egm_pb2``) moves the
arm along a known joint trajectory, as a human would in lead-through, while
``egm-dmp record`` runs as a separate process; the demonstration read back
from the MCAP log is learned and the learned DMP must reproduce the path.
"""

from __future__ import annotations

import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
from lead_through_robot import lead_through, min_jerk
from processes import egm_dmp, free_udp_port, running

from egm_dmp.cli import main
from egm_dmp.control.telemetry import ARM_NAMES, LAYOUT, Mode
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.trajectory_io import read_columns_csv
from egm_dmp.errors import DemonstrationError
from egm_dmp.offline.demonstration import (
    LINEAR_SPEED_THRESHOLD,
    motion_span,
    read_demonstration_mcap,
)
from egm_dmp.record.reader import read_session
from egm_dmp.record.recorder import SessionRecorder
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

pytestmark = pytest.mark.timeout(60)

Q0 = np.array(HOME_CONFIGURATION["right"])
DQ = np.array([0.3, -0.2, 0.2, 0.3, 0.2, -0.3, 0.4])
REST, MOVE = 0.5, 2.0


def _fk_path(q: np.ndarray, arm: str = "right") -> tuple[np.ndarray, np.ndarray]:
    model = ArmModel(arm)  # type: ignore[arg-type]
    poses = [model.fk(qk) for qk in q]
    return np.array([p for p, _ in poses]), quat.make_continuous([o for _, o in poses])


def test_record_learn_simulate_round_trip(tmp_path: Path) -> None:
    demo = tmp_path / "demo.mcap"
    config = tmp_path / "record.toml"
    config.write_text("[recording]\nflush_interval = 0.2\n")
    port = free_udp_port()
    argv = egm_dmp("record", "--port", str(port), "-o", str(demo), "--quiet")
    with running([*argv, "--config", str(config)]) as recorder:
        recorder.wait_for_stderr("hold only")
        trajectory = min_jerk(Q0, Q0 + DQ, REST, MOVE)
        sent = lead_through(("127.0.0.1", port), trajectory, 2 * REST + MOVE, realtime=True)
        recorder.signal(signal.SIGINT)
        assert recorder.finish() == 0, recorder.stderr_lines

    # The daemon answered every message at once with a hold reference: the
    # measured joints at zero speed (nothing pushes or resists the human).
    assert all(r is not None for r in sent.replies)
    replies = [r for r in sent.replies if r is not None]
    assert [r[0] for r in replies] == list(range(len(replies)))
    q_sent = np.array(sent.q)
    q_ref = np.array([r[1] for r in replies])
    assert np.max(np.abs(q_ref - q_sent)) < 1e-9
    assert max(float(np.max(np.abs(r[2]))) for r in replies) == 0.0

    # A normal, finished session log: one row per message, holding, robot clock.
    data = read_session(demo)
    assert data.complete and data.tail_error == ""
    arm = data.telemetry["right"]
    assert len(arm) == len(q_sent)
    assert set(arm.series("mode")) == {float(Mode.HOLDING)}
    assert np.max(np.abs(arm.series("q_meas") - q_sent)) < 1e-9
    assert any(a.name == "yumi.urdf" for a in data.attachments)

    # The demonstration: robot time, rest trimmed, path = FK of the joints.
    t, positions, quaternions = read_demonstration_mcap(demo)
    assert np.allclose(np.diff(t), 0.004, atol=2e-6)  # the robot's clock, not the log's
    assert 1.6 < t[-1] < MOVE + 0.2 + 1e-9  # the move, less its slow ends, plus 2 x 0.1 s
    fk_p, _ = _fk_path(q_sent)
    assert np.linalg.norm(positions[0] - fk_p[0]) < 5e-4  # starts at rest at the start
    assert np.linalg.norm(positions[-1] - fk_p[-1]) < 5e-4  # and ends at rest at the goal
    assert np.all(np.sum(quaternions[1:] * quaternions[:-1], axis=1) > 0.0)

    # learn accepts the recording; the learned DMP reproduces the path.
    dmp_json = tmp_path / "dmp.json"
    assert main(["learn", str(demo), "-o", str(dmp_json)]) == 0
    out = tmp_path / "sim"
    code = main(["simulate", "--dmp", str(dmp_json), "--perturb", "none", "--out", str(out)])
    assert code == 0
    cols = read_columns_csv(out / "trajectory.csv")
    y_sim = np.column_stack([np.interp(t, cols["t"], cols[f"ya_{c}"]) for c in "xyz"])
    q_sim = np.column_stack([np.interp(t, cols["t"], cols[f"qa_{c}"]) for c in "wxyz"])
    q_sim /= np.linalg.norm(q_sim, axis=1)[:, None]
    pos_err = np.linalg.norm(y_sim - positions, axis=1)
    rot_err = [quat.so3_angle(a, b) for a, b in zip(q_sim, quaternions, strict=True)]
    assert float(pos_err.max()) < 3e-3, pos_err.max()
    assert max(rot_err) < 0.01

    # A log cut short by a crash is still a demonstration, a prefix of the full one.
    cut = tmp_path / "cut.mcap"
    shutil.copyfile(demo, cut)
    with open(cut, "r+b") as handle:
        handle.truncate(int(demo.stat().st_size * 0.6))
    cut_data = read_session(cut)
    assert not cut_data.complete
    rows = len(cut_data.telemetry["right"])
    assert 0 < rows < len(arm)
    t_cut, p_cut, _ = read_demonstration_mcap(cut)
    n = min(len(t_cut), len(t))
    assert n > 10
    assert np.allclose(p_cut[:n], positions[:n])


def _write_log(path: Path, sessions: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> None:
    """A session log with given (robot time, joints) per arm, written by the recorder."""
    buf = LAYOUT.new_buffer()
    with SessionRecorder(path) as recorder:
        log_ns = 1_000_000_000
        for arm, segments in sessions.items():
            buf[LAYOUT.slice("arm")] = ARM_NAMES.index(arm)
            for t_robot, q in segments:
                for tk, qk in zip(t_robot, q, strict=True):
                    buf[LAYOUT.slice("t_robot")] = tk
                    buf[LAYOUT.slice("q_meas")] = qk
                    assert recorder.record_cycle(log_ns, b"", b"", buf)
                    log_ns += 4_000_000


def _move(
    q0: np.ndarray, dq: np.ndarray, t0: float, duration: float
) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, duration, 0.004)
    q = np.array([min_jerk(q0, q0 + dq, 0.3, duration - 0.6)(tk) for tk in t])
    return t0 + t, q


def test_any_session_log_longest_session_and_moving_arm(tmp_path: Path) -> None:
    log = tmp_path / "two.mcap"
    q_left = np.array(HOME_CONFIGURATION["left"])
    short = _move(Q0, 0.5 * DQ, 100.0, 1.0)
    main_move = _move(Q0 + DQ, -DQ, 5.0, 2.5)  # the robot clock restarted: a new session
    repeated = (
        np.repeat(main_move[0], 2),
        np.repeat(main_move[1], 2, axis=0),
    )  # batches: same time
    still = (np.arange(0.0, 2.0, 0.004), np.tile(q_left, (500, 1)))
    _write_log(log, {"right": [short, repeated], "left": [still]})

    t, positions, _ = read_demonstration_mcap(log)  # the arm that moved
    fk_p, _ = _fk_path(main_move[1])
    assert np.linalg.norm(positions[0] - fk_p[0]) < 5e-4
    assert np.linalg.norm(positions[-1] - fk_p[-1]) < 5e-4
    assert np.all(np.diff(t) > 0.0)
    assert 1.2 < t[-1] < 2.0
    with pytest.raises(DemonstrationError, match="never moves"):
        read_demonstration_mcap(log, arm="left")


def test_learn_refuses_a_recording_without_motion(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "still.mcap"
    q = Q0 + 1e-6 * np.sin(np.arange(400))[:, None]  # encoder noise, no movement
    _write_log(log, {"right": [(np.arange(400) * 0.004, q)]})
    assert main(["learn", str(log), "-o", str(tmp_path / "d.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "never moves" in err
    assert not (tmp_path / "d.json").exists()


def test_motion_span_thresholds() -> None:
    t = np.arange(0.0, 3.0, 0.004)
    speed = 2.0 * LINEAR_SPEED_THRESHOLD
    x = np.clip(t - 1.0, 0.0, 1.0) * speed  # moves from 1 s to 2 s at twice the threshold
    positions = np.column_stack([x, np.zeros_like(t), np.zeros_like(t)])
    quaternions = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    start, stop = motion_span(t, positions, quaternions, margin=0.1)
    assert abs(t[start] - 0.9) < 0.03 and abs(t[stop - 1] - 2.1) < 0.03
    slow = positions * 0.4  # below the threshold everywhere
    with pytest.raises(DemonstrationError, match="never moves"):
        motion_span(t, slow, quaternions)
    # Rotation alone counts as movement.
    angle = np.clip(t - 1.0, 0.0, 1.0) * 0.5
    turning = np.array([quat.from_axis_angle([0.0, 0.0, 1.0], a) for a in angle])
    start, stop = motion_span(t, np.zeros((len(t), 3)), turning, margin=0.0)
    assert abs(t[start] - 1.0) < 0.03 and abs(t[stop - 1] - 2.0) < 0.03


@pytest.mark.parametrize(
    ("flags", "field"),
    [
        (["-o", "demo.csv"], "-o"),
        (["-o", "no/such/dir/demo.mcap"], "-o"),
        (["-o", "demo.mcap", "--bind", "here"], "--bind"),
        (["-o", "demo.mcap", "--robot", "bad host!"], "--robot"),
        (["-o", "demo.mcap", "--port", "70000"], "arms.right.port"),
    ],
)
def test_record_bad_arguments_exit_2(
    flags: list[str], field: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = [f if not f.endswith((".mcap", ".csv")) else str(tmp_path / f) for f in flags]
    assert main(["record", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith(f"egm-dmp record: {field} ")


def test_recording_logs_the_measured_tcp_pose(tmp_path: Path) -> None:
    demo = tmp_path / "demo.mcap"
    port = free_udp_port()
    with running(egm_dmp("record", "--port", str(port), "-o", str(demo), "--quiet")) as recorder:
        recorder.wait_for_stderr("hold only")
        sent = lead_through(("127.0.0.1", port), min_jerk(Q0, Q0 + DQ, 0.1, 0.5), 0.7)
        recorder.signal(signal.SIGINT)
        assert recorder.finish() == 0
    data = read_session(demo)
    fk_p, fk_q = _fk_path(np.array(sent.q))
    arm = data.telemetry["right"]
    assert np.max(np.abs(arm.series("y_a") - fk_p)) < 1e-9
    assert np.max(np.abs(np.abs(np.sum(arm.series("q_a") * fk_q, axis=1)) - 1.0)) < 1e-9
    assert data.topic_counts.get("/right/tcp_pose", 0) == len(arm)  # Foxglove shows the arm
