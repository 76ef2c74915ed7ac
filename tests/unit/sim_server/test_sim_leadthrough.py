"""egm-sim's demonstration recording: the lead-through path and the stream-only controller.

Real Pinocchio for the inverse and forward kinematics, real UDP on 127.0.0.1 between the
in-process simulator and a raw ``egm_pb2`` peer (``egm_peer``), real CSV files.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from egm_peer import EgmPeer, angle_deg, chain_joints
from numpy.typing import NDArray

from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.trajectory_io import DEMO_COLUMNS, write_demo_csv
from egm_dmp.egm import egm_pb2
from egm_dmp.errors import ConfigError
from egm_dmp.offline import setups
from egm_dmp.offline.demos import synthetic_demo
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel
from sim_server import ArmConfig, SessionConfig, SimConfig, SimRobot
from sim_server.cli import build_config, main, parse_args
from sim_server.leadthrough import JointPath, joint_path, load_lead_through

FloatArray = NDArray[np.float64]

pytestmark = pytest.mark.timeout(120)


def setup2_demo(n: int = 1000) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Setup 2's reaching demonstration: 4 s, 0.30 m, a quarter turn about the vertical."""
    return synthetic_demo(
        setups.SETUP2_ROTATION,
        n=n,
        duration=setups.DEMO_DURATION,
        origin=setups.WORKSPACE_ORIGIN,
        base_orientation=setups.GRIPPER_DOWN,
    )


def fk_errors(
    path: JointPath, t: FloatArray, positions: FloatArray, quaternions: FloatArray
) -> tuple[float, float]:
    """Largest tool0 position [m] and orientation [rad] error of the path at the CSV times."""
    model = ArmModel(path.arm)  # type: ignore[arg-type]
    worst_p = worst_r = 0.0
    for k in range(len(t)):
        q, _ = path.at(path.start + t[k] - t[0])
        p, o = model.fk(q)
        worst_p = max(worst_p, float(np.linalg.norm(p - positions[k])))
        worst_r = max(worst_r, quat.so3_angle(o, quaternions[k]))
    return worst_p, worst_r


def test_joint_path_reproduces_the_demonstrated_poses() -> None:
    t, positions, quaternions = setup2_demo()
    path = joint_path("right", t, positions, quaternions)
    worst_p, worst_r = fk_errors(path, t, positions, quaternions)
    assert worst_p < 1e-3 and worst_r < 5e-3
    # The arm really travels: 0.30 m and a quarter turn.
    model = ArmModel("right")
    p_end, o_end = model.fk(path.at(1e9)[0])
    assert np.linalg.norm(p_end - positions[0]) > 0.29
    assert quat.so3_angle(o_end, quaternions[0]) == pytest.approx(math.pi / 2, abs=0.01)


def test_a_sparse_csv_is_subdivided_and_its_rows_kept(tmp_path: Path) -> None:
    t, positions, quaternions = setup2_demo()
    rows = np.r_[0:1000:50, 999]
    csv = tmp_path / "sparse.csv"
    write_demo_csv(csv, t[rows], positions[rows], quaternions[rows])
    path = load_lead_through(csv, "right", start=0.5)
    assert path.start == 0.5 and path.duration == pytest.approx(4.0)
    # Rows 0.2 s apart are solved every 10 ms at most.
    assert float(np.max(np.diff(path.t))) <= 0.01 + 1e-9
    worst_p, worst_r = fk_errors(path, t[rows], positions[rows], quaternions[rows])
    assert worst_p < 1e-3 and worst_r < 5e-3
    # Between the rows the tool stays near the demonstrated (dense) path.
    worst_p, worst_r = fk_errors(path, t, positions, quaternions)
    assert worst_p < 5e-3 and worst_r < 0.02


def test_the_path_rests_at_its_ends_and_moves_in_between() -> None:
    t, positions, quaternions = setup2_demo(200)
    path = joint_path("right", t, positions, quaternions).starting_at(1.0)
    q0, v0 = path.at(0.0)
    assert np.array_equal(q0, path.q[0]) and not np.any(v0)
    q_mid, v_mid = path.at(3.0)
    assert angle_deg(q_mid, path.q[0]) > 1.0 and np.linalg.norm(v_mid) > 0.01
    q_end, v_end = path.at(60.0)
    assert np.array_equal(q_end, path.q[-1]) and not np.any(v_end)


def write_rows(path: Path, header: str, rows: list[list[float]]) -> None:
    path.write_text(header + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")


@pytest.mark.parametrize(
    ("case", "needle"),
    [
        ("missing_column", "bad header"),
        ("nan", "non-finite"),
        ("unreachable", "cannot reach"),
        ("too_fast", "above its limit"),
        ("no_file", "no such file"),
    ],
)
def test_a_bad_csv_is_refused_with_its_reason(tmp_path: Path, case: str, needle: str) -> None:
    t, positions, quaternions = setup2_demo(50)
    csv = tmp_path / f"{case}.csv"
    rows = np.column_stack([t, positions, quaternions]).tolist()
    if case == "missing_column":
        write_rows(csv, ",".join(DEMO_COLUMNS[:-1]), [r[:-1] for r in rows])
    elif case == "nan":
        rows[7][2] = math.nan
        write_rows(csv, ",".join(DEMO_COLUMNS), rows)
    elif case == "unreachable":
        rows[30][1] += 1.0  # a metre further out than the rest
        write_rows(csv, ",".join(DEMO_COLUMNS), rows)
    elif case == "too_fast":
        write_rows(csv, ",".join(DEMO_COLUMNS), [[r[0] * 1e-3, *r[1:]] for r in rows])
    with pytest.raises(ConfigError, match=needle) as info:
        load_lead_through(csv, "right")
    assert info.value.field == "lead_through"
    if case == "unreachable":
        assert "line 32" in str(info.value)  # header + 0-based row 30


def test_cli_refuses_bad_lead_through_with_status_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    t, positions, quaternions = setup2_demo(50)
    good = tmp_path / "good.csv"
    write_demo_csv(good, t, positions, quaternions)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z\n0,0,0,0\n")
    assert main(["--lead-through", str(good), "--seconds", "0"]) == 2
    assert "needs --stream-only" in capsys.readouterr().err
    assert main(["--stream-only", "--lead-through", str(bad), "--seconds", "0"]) == 2
    assert "bad header" in capsys.readouterr().err
    assert main(["--stream-only", "--lead-through-arm", "left", "--seconds", "0"]) == 2
    assert "needs --lead-through" in capsys.readouterr().err
    argv = ["--stream-only", "--lead-through", str(good), "--lead-through-arm", "left"]
    assert main([*argv, "--seconds", "0"]) == 2  # the left arm is not simulated
    assert "not simulated" in capsys.readouterr().err


def test_cli_builds_the_lead_through_arm_at_the_first_pose(tmp_path: Path) -> None:
    t, positions, quaternions = setup2_demo(100)
    csv = tmp_path / "demo.csv"
    write_demo_csv(csv, t, positions, quaternions)
    args = parse_args(
        [
            "--sensor-right", "127.0.0.1:7001", "--sensor-left", "127.0.0.1:7002",
            "--stream-only", "--lead-through", str(csv), "--lead-through-start", "2",
        ]
    )  # fmt: skip
    config = build_config(args)
    assert config.stream_only
    right, left = config.arms
    assert left.lead_through is None
    assert right.lead_through is not None and right.lead_through.start == 2.0
    p, o = ArmModel("right").fk(right.lead_through.q_start)
    assert np.linalg.norm(p - positions[0]) < 1e-6 and quat.so3_angle(o, quaternions[0]) < 1e-6


def stream_only_run(
    config: SimConfig, ticks: int, offset: float
) -> tuple[list[egm_pb2.EgmRobot], SimRobot, EgmPeer]:
    """Lock-step run; the peer answers every EgmRobot with the measured joints + ``offset``."""
    peer = EgmPeer()
    arm = config.arms[0]
    config = SimConfig(
        arms=(ArmConfig(arm.arm, peer.address, local_host="127.0.0.1", **_lead(arm)),),
        lockstep=True,
        reply_timeout=0.5,
        stream_only=config.stream_only,
        ideal=config.ideal,
        session=config.session,
    )
    sim = SimRobot(config)
    sim.start_background(lockstep_ticks=ticks)
    first = peer.receive(5.0)
    assert first is not None
    peer.send(chain_joints(first) + offset)
    msgs = [first, *peer.serve(lambda m: chain_joints(m) + offset, count=ticks, timeout=5.0)]
    sim.stop()
    return msgs, sim, peer


def _lead(arm: ArmConfig) -> dict[str, JointPath]:
    return {} if arm.lead_through is None else {"lead_through": arm.lead_through}


def test_stream_only_ignores_replies_that_would_move_the_arm() -> None:
    home = np.asarray(HOME_CONFIGURATION["right"])
    offset = math.radians(5.0)
    base = SimConfig(arms=(ArmConfig("right", ("127.0.0.1", 9)),), stream_only=True)
    msgs, sim, peer = stream_only_run(base, 300, offset)
    stats = sim.stats()["right"]
    sim.close()
    peer.close()
    assert len(msgs) == 301
    # Every reply was read, counted and ignored; none was applied. (Lock-step waits for
    # the reply to each message but the last.)
    assert stats.received == stats.valid == stats.ignored == 300
    assert stats.applied == 0
    assert angle_deg(chain_joints(msgs[-1]), home) < 0.01
    last = msgs[-1]
    assert last.motorState.state == egm_pb2.EgmMotorState.MOTORS_ON
    assert last.rapidExecState.state == egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
    assert last.mciState.state == egm_pb2.EgmMCIState.MCI_STOPPED
    assert not last.mciConvergenceMet
    # The same replies drive the arm of a controller that runs EGMRunJoint.
    msgs, sim, peer = stream_only_run(SimConfig(arms=base.arms, stream_only=False), 300, offset)
    sim.close()
    peer.close()
    assert angle_deg(chain_joints(msgs[-1]), home) > 5.0


def test_stream_only_keeps_streaming_when_nobody_answers() -> None:
    peer = EgmPeer()
    config = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        lockstep=True,
        reply_timeout=0.002,
        stream_only=True,
        session=SessionConfig(comm_timeout=0.1),
    )
    with SimRobot(config) as sim:
        sim.run_lockstep(100)  # 0.4 s simulated, four times the comm timeout
        stats = sim.stats()["right"]
        assert sim.channel("right").streaming
    peer.close()
    assert stats.session_ends == () and stats.built == 101


@pytest.mark.parametrize("ideal", [True, False])
def test_lead_through_moves_the_arm_along_the_path_whatever_the_replies(ideal: bool) -> None:
    t, positions, quaternions = setup2_demo(250)
    path = joint_path("right", t, positions, quaternions).starting_at(0.2)
    arm = ArmConfig("right", ("127.0.0.1", 9), lead_through=path)
    config = SimConfig(arms=(arm,), stream_only=True, ideal=ideal)
    ticks = 1150  # 4.6 s: rest, 4 s of path, rest at the end
    msgs, sim, peer = stream_only_run(config, ticks, math.radians(-8.0))
    stats = sim.stats()["right"]
    sim.close()
    peer.close()
    assert len(msgs) == ticks + 1 and stats.applied == 0
    tolerance = 1e-9 if ideal else 0.2  # [deg]; the dynamic servo lags a little
    lag = [angle_deg(chain_joints(m), path.at(k * 0.004)[0]) for k, m in enumerate(msgs)]
    assert max(lag) < tolerance
    assert angle_deg(chain_joints(msgs[0]), path.q[0]) < 1e-9
    assert angle_deg(chain_joints(msgs[-1]), path.q[-1]) < (1e-9 if ideal else 0.05)
    # The reported tool0 pose is where the demonstration ends [mm].
    pos = msgs[-1].feedBack.cartesian.pos
    assert np.linalg.norm(np.array([pos.x, pos.y, pos.z]) * 1e-3 - positions[-1]) < 1e-3


def test_lead_through_needs_stream_only() -> None:
    t, positions, quaternions = setup2_demo(50)
    path = joint_path("right", t, positions, quaternions)
    arm = ArmConfig("right", ("127.0.0.1", 9), lead_through=path)
    with pytest.raises(ConfigError, match="stream_only"):
        SimConfig(arms=(arm,))
    with pytest.raises(ConfigError, match="other arm"):
        ArmConfig("left", ("127.0.0.1", 9), lead_through=path)
