"""``egm-dmp run --ros`` against egm-sim, with a real ROS 2 graph on localhost: a node in
another process (tests/support/ros_probe.py) checks what the bridge publishes against the
session log the same run wrote, and commands the arm through ROS only."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import robot_description
from egm_dmp.control.telemetry import Mode
from egm_dmp.record.reader import read_session
from egm_dmp.ros.process import missing_extra
from egm_dmp.tools.command_figures import library
from egm_dmp.tools.loopback import LoopbackSession

pytestmark = [
    pytest.mark.e2e,
    pytest.mark.timeout(240),
    pytest.mark.skipif(missing_extra() is not None, reason=str(missing_extra())),
]

PROBE = Path(__file__).resolve().parents[1] / "support" / "ros_probe.py"
DOMAIN = "87"  # this test's own ROS domain


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("ros")
    env = {**os.environ, "ROS_DOMAIN_ID": DOMAIN, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    saved = dict(os.environ)
    os.environ.update(env)
    try:
        session = LoopbackSession(
            out, library(2.0), config='[wrench]\nsource = "none"\n', daemon_args=["--ros"]
        )
        with session:
            probe = subprocess.run(
                [sys.executable, str(PROBE), str(out / "probe.json"), "egm_dmp"],
                env=env,
                capture_output=True,
                text=True,
                timeout=120,
            )
            time.sleep(1.0)  # the robot served on after the probe's node left the graph
    finally:
        os.environ.clear()
        os.environ.update(saved)
    assert probe.returncode == 0, probe.stderr
    seen = json.loads((out / "probe.json").read_text())
    return {
        "seen": seen,
        "log": read_session(session.log),
        "log_path": session.log,
        "stderr": session.daemon_stderr,
        "out": out,
    }


def _events(seen: dict[str, Any]) -> list[dict[str, Any]]:
    return [json.loads(text) for _t, text in seen["events"]]


def test_joint_states_are_the_logged_measurements_at_250_hz(run: dict[str, Any]) -> None:
    seen, log = run["seen"], run["log"]
    arm = log.telemetry["right"]
    names = [f"yumi_joint_{a}_r" for a in (1, 2, 7, 3, 4, 5, 6)]
    hold = [m for m in seen["joint_states"] if m[0] <= seen["marks"]["hold_end"]]
    assert len(hold) > 500
    assert all(m[2] == names for m in hold)
    t_log, q_log = arm.series("t_robot"), arm.series("q_meas")
    index = {round(t * 1e6): i for i, t in enumerate(t_log)}
    matched = 0
    for _rx, stamp, _names, q in seen["joint_states"]:
        i = index.get(round(stamp * 1e6))
        assert i is not None, f"stamp {stamp} is not a logged robot time"
        assert np.max(np.abs(np.asarray(q) - q_log[i])) <= 1e-9
        matched += 1
    assert matched == len(seen["joint_states"])
    # The cycles the robot served while the probe listened reached it (sensor-data QoS is
    # best effort: a loaded machine may lose a few), at the rate the robot served them:
    # 250 Hz when egm-sim keeps its clock (a loaded machine makes the simulator itself
    # late, and that shows in the log as well).
    stamps = np.array([m[1] for m in hold])
    # Best effort may also deliver out of order: the span is from the earliest to the
    # latest stamp received, not the first to the last message.
    span = (t_log >= stamps.min()) & (t_log <= stamps.max())
    assert np.count_nonzero(span) >= len(hold) >= 0.99 * np.count_nonzero(span)
    rx = np.array([m[0] for m in hold])
    rate = (len(rx) - 1) / (rx[-1] - rx[0])
    served = (np.count_nonzero(span) - 1) / (stamps.max() - stamps.min())
    assert rate == pytest.approx(served, rel=0.01), (rate, served)
    assert served == pytest.approx(250.0, rel=0.03), served


def test_the_urdf_is_on_robot_description(run: dict[str, Any]) -> None:
    assert run["seen"]["urdf"] == [robot_description.urdf_text()]


def test_commands_through_ros_start_move_the_goal_and_stop(run: dict[str, Any]) -> None:
    seen, log = run["seen"], run["log"]
    answers = {e["command"]: e for e in _events(seen) if "command" in e and e.get("ok")}
    assert {"start", "goal", "stop"} <= set(answers)
    assert seen["stop"][0] is True
    moved = np.asarray(seen["moved_goal"])
    after = [g for g in seen["goal_pose"] if seen["marks"]["goal"] < g[0] < seen["marks"]["stop"]]
    assert after and np.linalg.norm(np.asarray(after[-1][1:]) - moved) < 1e-3
    arm = log.telemetry["right"]
    mode = arm.series("mode")
    mode = mode[mode != Mode.STOPPING]  # the session's own end
    assert np.any(mode == Mode.RUNNING)
    assert mode[-1] == Mode.HOLDING  # stopped: braked to a hold, never converged
    assert not np.any(mode == Mode.CONVERGED)


def test_bad_commands_are_refused_with_their_reason_and_the_robot_holds(
    run: dict[str, Any],
) -> None:
    seen, log = run["seen"], run["log"]
    refused = [e for e in _events(seen) if e.get("ok") is False]
    assert sorted(e["reason"] for e in refused) == ["bad_value", "unknown_dmp", "wrong_frame"]
    arm = log.telemetry["right"]
    mode = arm.series("mode")
    # The log's times and the probe's are both this machine's monotonic clock.
    after = (arm.log_time_ns >= seen["marks"]["bad"] * 1e9) & (mode != Mode.STOPPING)
    assert np.count_nonzero(after) > 250
    held = arm.series("q_ref")[after]
    assert np.all(mode[after] == Mode.HOLDING)
    assert np.max(np.abs(held - held[0])) < 1e-6  # the refused commands moved nothing


def test_no_jump_when_the_bridge_starts_or_a_node_comes_and_goes(run: dict[str, Any]) -> None:
    seen, log = run["seen"], run["log"]
    arm = log.telemetry["right"]
    mode, q_ref, q_meas = arm.series("mode"), arm.series("q_ref"), arm.series("q_meas")
    first_run = int(np.argmax(mode == Mode.RUNNING))
    hold = slice(0, first_run)
    assert first_run > 250
    # From the first reference to the start command, through the probe's arrival: the
    # held measured pose, unchanged.
    assert np.max(np.abs(q_ref[hold] - q_ref[0])) < 1e-9
    assert np.max(np.abs(q_ref[0] - q_meas[0])) < 1e-6
    assert seen["joint_states"]
    # After the probe's node left (it exits a second before the session ends): still held.
    left = arm.log_time_ns >= seen["marks"]["left"] * 1e9
    left &= mode != Mode.STOPPING
    assert np.count_nonzero(left) > 100
    assert np.max(np.abs(q_ref[left] - q_ref[left][0])) < 1e-6


def test_the_session_exports_as_a_rosbag2_with_every_joint_value(run: dict[str, Any]) -> None:
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from egm_dmp.cli import main

    bag = run["out"] / "bag"
    assert main(["export", "--rosbag2", str(run["log_path"]), "-o", str(bag)]) == 0
    (path,) = bag.glob("*.mcap")
    with open(path, "rb") as f:
        got = [
            deserialize_message(m.data, JointState)
            for _s, _c, m in make_reader(f).iter_messages(topics=["/joint_states"])
        ]
    arm = run["log"].telemetry["right"]
    assert len(got) == len(arm)
    assert np.array_equal(np.array([m.position for m in got]), arm.series("q_meas"))


def test_the_bridge_starts_and_stops_cleanly(run: dict[str, Any]) -> None:
    assert "ROS 2 bridge up" in run["stderr"]
    assert "Traceback" not in run["stderr"] and "rcl" not in run["stderr"].lower(), run["stderr"]
