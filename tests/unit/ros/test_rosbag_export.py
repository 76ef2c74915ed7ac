"""``egm-dmp export --rosbag2``: a real session log written by the recorder, exported with
``rosbags``, read back with a different stack (the ``mcap`` reader and ``rclpy``'s own
CDR deserializer) and compared value by value with the session log."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from egm_dmp.cli import main
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.dmp import quaternion as quat
from egm_dmp.record.reader import read_session
from egm_dmp.record.recorder import EventKind, Level, SessionRecorder
from egm_dmp.robot.kinematics import joint_names

pytest.importorskip("rosbags", reason="the ros extra is not installed (pip install -e '.[ros]')")
pytestmark = pytest.mark.timeout(120)

N = 300
Q_GOAL = quat.from_axis_angle([0.2, -0.3, 1.0], 1.1)


def _cycle(i: int, arm: int) -> npt.NDArray[np.float64]:
    v = LAYOUT.new_buffer()
    t = 100.0 + 0.004 * i
    v[LAYOUT.index("t_robot")] = t
    v[LAYOUT.index("arm")] = arm
    v[LAYOUT.index("mode")] = Mode.HOLDING if i < 50 else Mode.RUNNING
    v[LAYOUT.slice("q_meas")] = np.sin(0.01 * i + np.arange(7) + arm) * 0.5
    v[LAYOUT.slice("q_ref")] = np.cos(0.01 * i + np.arange(7)) * 0.5
    v[LAYOUT.slice("qd_ref")] = 0.1 * np.arange(7)
    q_c = quat.multiply(quat.from_axis_angle([1.0, 0.0, 0.0], 0.3), Q_GOAL)
    v[LAYOUT.slice("q_c")] = q_c
    v[LAYOUT.slice("q_a")] = q_c
    v[LAYOUT.slice("d_cg")] = quat.difference(q_c, Q_GOAL)
    v[LAYOUT.slice("y_c")] = [0.4, -0.1, 0.3]
    v[LAYOUT.slice("yc_minus_g")] = [0.05, 0.0, -0.02]
    v[LAYOUT.slice("y_a")] = [0.4, -0.1 + 1e-3 * i, 0.3]
    v[LAYOUT.slice("wrench")] = [5.0, -2.0, 1.0, 0.1, 0.0, -0.2]
    v[LAYOUT.index("tau_a")] = 3.0
    return v


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "session.mcap"
    config = json.dumps({"wrench": {"source": "torque"}})
    rec = SessionRecorder(path, metadata={"config": config})
    t0 = time.monotonic_ns()
    rec.record_event(t0, Level.INFO, "mode holding", kind=EventKind.MODE_CHANGE, arm=0,
                     mode_from=0, mode_to=int(Mode.HOLDING))  # fmt: skip
    for i in range(N):
        for arm in (0, 1):
            rec.record_cycle(t0 + 4_000_000 * i + arm, b"", b"", _cycle(i, arm))
        if i % 100 == 0:
            time.sleep(0.01)
    rec.close()
    return path


def _read_back(bag: Path) -> dict[str, list[tuple[int, bytes, str]]]:
    """Topic -> (log time, CDR bytes, type) with the plain ``mcap`` reader."""
    from mcap.reader import make_reader

    files = list(bag.glob("*.mcap"))
    assert len(files) == 1
    out: dict[str, list[tuple[int, bytes, str]]] = {}
    with open(files[0], "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            assert channel.message_encoding == "cdr"
            assert schema is not None and schema.encoding == "ros2msg"
            out.setdefault(channel.topic, []).append((message.log_time, message.data, schema.name))
    return out


def test_every_joint_value_survives_the_export(session: Path, tmp_path: Path) -> None:
    rclpy_serialization = pytest.importorskip(
        "rclpy.serialization", reason="rclpy (the ros extra) is not installed"
    )
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    bag = tmp_path / "bag"
    assert main(["export", "--rosbag2", str(session), "-o", str(bag)]) == 0
    assert (bag / "metadata.yaml").is_file()
    topics = _read_back(bag)
    log = read_session(session)
    for name in ("right", "left"):
        tel = log.telemetry[name]
        names = list(joint_names(name))  # type: ignore[arg-type]
        got = [
            rclpy_serialization.deserialize_message(data, JointState)
            for _t, data, _s in topics["/joint_states"]
        ]
        mine = [m for m in got if list(m.name) == names]
        assert len(mine) == len(tel) == N
        q = np.array([m.position for m in mine])
        assert np.array_equal(q, tel.series("q_meas"))  # bit for bit
        t = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in mine])
        assert np.allclose(t, tel.series("t_robot"), atol=1e-9)
        v = np.array([m.velocity for m in mine])
        expected_v = np.diff(tel.series("q_meas"), axis=0) / np.diff(tel.series("t_robot"))[:, None]
        assert np.allclose(v[1:], expected_v, rtol=1e-6)
        assert np.all(v[0] == 0.0)
        ref = [
            rclpy_serialization.deserialize_message(d, JointState)
            for _t, d, _s in topics[f"/egm_dmp/{name}/joint_reference"]
        ]
        assert np.array_equal(np.array([m.position for m in ref]), tel.series("q_ref"))
        goal = rclpy_serialization.deserialize_message(
            topics[f"/egm_dmp/{name}/goal_pose"][0][1], PoseStamped
        )
        assert goal.header.frame_id == "yumi_base_link"
        p = goal.pose.position
        assert np.allclose([p.x, p.y, p.z], [0.35, -0.1, 0.32])
        o = goal.pose.orientation
        assert abs(float(np.array([o.w, o.x, o.y, o.z]) @ Q_GOAL)) == pytest.approx(1.0, abs=1e-12)
    (_t, urdf, schema) = topics["/robot_description"][0]
    assert schema == "std_msgs/msg/String"
    text = rclpy_serialization.deserialize_message(urdf, String).data
    assert "yumi_joint_1_r" in text and text.lstrip().startswith("<?xml")
    assert topics["/egm_dmp/events"]
    assert 2 <= len(topics["/diagnostics"]) <= 2 * (N * 0.004 * 10 + 1)


def test_rosbags_reads_the_bag_with_its_metadata(session: Path, tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "bag"
    assert main(["export", "--rosbag2", str(session), "-o", str(bag)]) == 0
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/joint_states"] == 2 * N
        latched = next(c for c in reader.connections if c.topic == "/robot_description")
        assert "transient_local" in str(latched.ext.offered_qos_profiles).lower()
        diag = next(c for c in reader.connections if c.topic == "/diagnostics")
        _c, _t, raw = next(reader.messages(connections=[diag]))
        msg = reader.deserialize(raw, diag.msgtype)
        values = {kv.key: kv.value for kv in msg.status[0].values}
        assert values["contact_source"] == "torque" and values["mode"] == "holding"


def test_export_refuses_an_existing_output(session: Path, tmp_path: Path) -> None:
    assert main(["export", "--rosbag2", str(session), "-o", str(tmp_path)]) == 2
