"""The live Foxglove view: a real WebSocket client against the writer process's server.

What the client receives is checked against the session log the same writer wrote in the
same run, message by message at the same log time: the poses and transforms of the log,
and the 3D robot, goal and wrench arrows built from the logged telemetry."""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
from websockets.exceptions import WebSocketException

import robot_description
from egm_dmp.control.telemetry import LAYOUT
from egm_dmp.record.live import (
    LIVE_STATS_TOPIC,
    ROBOT_DESCRIPTION_TOPIC,
    ROBOT_TF_TOPIC,
    SERVICES,
    URDF_URI,
    LiveSettings,
    wrench_topic,
)
from egm_dmp.record.reader import read_session
from egm_dmp.record.recorder import SessionRecorder
from egm_dmp.remote.server import ControlServer
from egm_dmp.robot.kinematics import HOME_CONFIGURATION
from egm_dmp.tools.live_probe import SUBPROTOCOLS, LiveProbe
from tests.support.control_responder import Responder

pytestmark = pytest.mark.timeout(120)

RATE = 250.0


def _telemetry() -> np.ndarray:
    tel = LAYOUT.new_buffer()
    tel[LAYOUT.slice("q_meas")] = HOME_CONFIGURATION["right"]
    tel[LAYOUT.slice("y_a")] = [0.4, -0.2, 0.2]
    tel[LAYOUT.slice("q_a")] = [0.0, 1.0, 0.0, 0.0]
    tel[LAYOUT.slice("y_c")] = [0.4, -0.2, 0.2]
    tel[LAYOUT.slice("q_c")] = [0.0, 1.0, 0.0, 0.0]
    tel[LAYOUT.slice("wrench")] = [0.0, 0.0, -5.0, 0.0, 0.1, 0.0]
    return tel


class _Loop:
    """Feeds the recorder at 250 Hz from a thread, like the daemon's loop."""

    def __init__(self, recorder: SessionRecorder) -> None:
        self.recorder = recorder
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        tel = _telemetry()
        period = int(1e9 / RATE)
        next_t = time.monotonic_ns()
        while not self._stop.is_set():
            tel[LAYOUT.index("cycle")] = self.sent
            self.recorder.record_cycle(time.monotonic_ns(), b"", b"", tel)
            self.sent += 1
            next_t += period
            time.sleep(max(0.0, (next_t - time.monotonic_ns()) * 1e-9))

    def stop(self) -> int:
        self._stop.set()
        self._thread.join(timeout=5)
        return self.sent


def _recorder(path: Path, control: str = "") -> SessionRecorder:
    live = LiveSettings(
        host="127.0.0.1",
        port=0,
        urdf=robot_description.urdf_text(),
        control_address=control,
        backlog=64,
    )
    return SessionRecorder(path, live=live, capacity=4096)


def test_a_client_sees_the_channels_the_urdf_and_messages_at_the_loop_rate(
    tmp_path: Path,
) -> None:
    recorder = _recorder(tmp_path / "s.mcap")
    loop = _Loop(recorder)
    probe = LiveProbe(f"ws://127.0.0.1:{recorder.live_port}")
    try:
        assert probe.subprotocol in SUBPROTOCOLS
        assert probe.server_info["op"] == "serverInfo"
        assert "assets" in probe.server_info["capabilities"]
        wanted = [ROBOT_TF_TOPIC, "/right/telemetry", "/tf", ROBOT_DESCRIPTION_TOPIC]
        assert probe.wait_for(
            lambda: set(wanted) <= {c["topic"] for c in probe.channels.values()}, 10
        )
        schemas = {c["topic"]: c["schemaName"] for c in probe.channels.values()}
        assert schemas[ROBOT_TF_TOPIC] == "foxglove.FrameTransforms"
        assert schemas["/right/telemetry"] == "egm_dmp.log.CycleTelemetry"
        probe.subscribe(wanted)
        assert probe.wait_for(lambda: probe.counts.get(ROBOT_TF_TOPIC, 0) > 0, 10)
        start = dict(probe.counts)
        time.sleep(2.0)
        got = {t: probe.counts.get(t, 0) - start.get(t, 0) for t in wanted}
        probe.fetch_asset(URDF_URI, request_id=7)
        assert probe.wait_for(lambda: 7 in probe.assets, 10)
    finally:
        probe.close()
        loop.stop()
        stats = recorder.close()
    # 2 s at 250 Hz: 500 cycles; a loaded CI machine may fall behind a little.
    assert got[ROBOT_TF_TOPIC] > 0.8 * 2.0 * RATE
    assert got["/right/telemetry"] > 0.8 * 2.0 * RATE
    assert 0 < got["/tf"] < got["/right/telemetry"]  # /tf at 25 Hz
    assert json.loads(probe.first[ROBOT_DESCRIPTION_TOPIC])["data"] == robot_description.urdf_text()
    status, urdf = probe.assets[7]
    assert status == 0 and urdf.decode() == robot_description.urdf_text()
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    frames = {
        tf.child_frame_id
        for tf in FrameTransforms.FromString(probe.first[ROBOT_TF_TOPIC]).transforms
    }
    assert {"yumi_body", "yumi_link_1_r", "yumi_tool0_r", "right_goal"} <= frames
    assert stats.dropped == 0 and stats.lost == 0


def test_a_client_that_never_reads_does_not_stall_the_recording(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    recorder = _recorder(path)
    loop = _Loop(recorder)
    stuck = LiveProbe(f"ws://127.0.0.1:{recorder.live_port}", read=False)
    try:
        stuck.pump(1.0)  # the advertisements, then never again
        assert stuck.subscribe()  # every channel
        reader = LiveProbe(f"ws://127.0.0.1:{recorder.live_port}")
        assert reader.wait_for(lambda: "/right/telemetry" in reader.topics(), 10)
        reader.subscribe(["/right/telemetry", LIVE_STATS_TOPIC])

        def stuck_queue_full() -> bool:
            stats = json.loads(reader.last.get(LIVE_STATS_TOPIC, b"{}"))
            return bool(stats.get("outbox_full"))

        # Once the socket buffers are full the server's queue for the stuck client runs
        # full and it drops that client's messages; the other client still gets its own.
        assert reader.wait_for(stuck_queue_full, 60)
        before = reader.counts.get("/right/telemetry", 0)
        time.sleep(1.0)
        assert reader.counts.get("/right/telemetry", 0) - before > 0.8 * RATE
        reader.close()
    finally:
        sent = loop.stop()
        stats = recorder.close()
        stuck.ws.close_timeout = 1
        stuck.close()
    assert stats.dropped == 0 and stats.lost == 0 and stats.written == sent
    assert len(read_session(path).telemetry["right"]) == sent


def test_a_service_call_reaches_the_daemon_and_its_answer_comes_back(tmp_path: Path) -> None:
    responder = Responder(ControlServer("127.0.0.1", 0))
    recorder = _recorder(tmp_path / "s.mcap", control=responder.address)
    probe = LiveProbe(f"ws://127.0.0.1:{recorder.live_port}")
    try:
        assert probe.wait_for(
            lambda: {"status", "start", "goal", "stop"} <= set(probe.services), 10
        )
        probe.call_service("start", {"name": "reach", "arm": "right"}, call_id=1)
        probe.call_service("start", {"name": "nothing", "arm": "right"}, call_id=2)
        probe.call_service("status", {"arm": "both"}, call_id=3)
        assert probe.wait_for(lambda: {1, 2, 3} <= set(probe.answers), 10)
    finally:
        probe.close()
        recorder.close()
        responder.close()
    started = json.loads(probe.answers[1])
    refused = json.loads(probe.answers[2])
    status = json.loads(probe.answers[3])
    assert started["ok"] is True
    assert refused["ok"] is False and refused["error"] == "refused"
    assert set(status["answer"]["arms"]) == {"right", "left"}
    assert "start" in responder.commands()


def _free_tcp_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def test_replay_serves_a_recorded_session_and_ends_by_itself(tmp_path: Path) -> None:
    import subprocess
    import sys

    path = tmp_path / "s.mcap"
    with SessionRecorder(path) as recorder:
        tel = _telemetry()
        t0 = time.monotonic_ns()
        for k in range(500):  # 2 s of cycles
            tel[LAYOUT.index("cycle")] = k
            recorder.record_cycle(t0 + k * 4_000_000, b"", b"", tel)
    port = _free_tcp_port()
    argv = [sys.executable, "-m", "egm_dmp.cli", "replay", str(path)]
    argv += ["--live", f"127.0.0.1:{port}", "--speed", "0.25"]
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, text=True)
    probe = None
    try:
        deadline = time.monotonic() + 30
        while probe is None and time.monotonic() < deadline:
            try:
                probe = LiveProbe(f"ws://127.0.0.1:{port}", timeout=1.0)
            except (OSError, WebSocketException):  # not listening yet, or half up
                time.sleep(0.1)
        assert probe is not None
        assert probe.wait_for(lambda: ROBOT_TF_TOPIC in probe.topics(), 10)
        probe.wait_for(lambda: "/right/telemetry" in probe.topics(), 10)
        probe.subscribe([ROBOT_TF_TOPIC, "/right/telemetry"])
        assert probe.wait_for(lambda: probe.counts.get("/right/telemetry", 0) > 50, 10)
        assert probe.wait_for(lambda: probe.counts.get(ROBOT_TF_TOPIC, 0) > 50, 10)
        _out, err = proc.communicate(timeout=30)
    finally:
        if probe is not None:
            probe.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "messages served" in err


def test_a_service_call_reaches_the_real_daemon(tmp_path: Path) -> None:
    import subprocess
    import sys

    port = _free_tcp_port()
    argv = [sys.executable, "-m", "egm_dmp.cli", "run", "--arm", "right", "--port", "0"]
    argv += ["--log", str(tmp_path / "s.mcap"), "--seconds", "20", "--quiet"]
    # Port 0: the daemon binds its command socket before the writer starts, so the
    # view's services reach it on the port it picked.
    argv += ["--live", f"127.0.0.1:{port}", "--control", "127.0.0.1:0"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    probe = None
    try:
        deadline = time.monotonic() + 60
        while probe is None and time.monotonic() < deadline and proc.poll() is None:
            try:
                probe = LiveProbe(f"ws://127.0.0.1:{port}", timeout=1.0)
            except (OSError, WebSocketException):
                time.sleep(0.2)
        assert probe is not None, proc.stderr.read() if proc.stderr else ""
        assert probe.wait_for(lambda: "status" in probe.services, 10)
        # The daemon answers once its loop runs (after the kernels' warm-up): retry.
        answer: dict[str, object] = {}
        for call_id in range(1, 40):
            probe.call_service("status", {"arm": "right"}, call_id=call_id)
            assert probe.wait_for(lambda c=call_id: c in probe.answers, 10)
            answer = json.loads(probe.answers[call_id])
            if answer["ok"]:
                break
            time.sleep(0.25)
    finally:
        if probe is not None:
            probe.close()
        proc.send_signal(2)
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    assert answer["ok"] is True, answer
    arms = answer["answer"]["arms"]  # type: ignore[index]
    assert set(arms) == {"right"}


# --- what the view streams, against the session log of the same run ---------------------------

#: The goal of the synthetic movement, and its orientation (w, x, y, z).
_GOAL = np.array([0.45, -0.25, 0.30])
_GOAL_Q = np.array([0.1, 0.9, -0.3, 0.2]) / np.linalg.norm([0.1, 0.9, -0.3, 0.2])
#: Frames and topics the view must stream for the right arm (the base is the URDF's root).
_BASE = "yumi_base_link"
_TOOL = "yumi_tool0_r"
_STAMPED = ("/tf", "/right/tcp_pose", "/right/coupled_pose", ROBOT_TF_TOPIC, wrench_topic("right"))


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _qconj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def _rotation(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    """q and -q are the same rotation."""
    return bool(min(np.abs(a - b).max(), np.abs(a + b).max()) < tol)


def _moving_telemetry(n: int) -> list[np.ndarray]:
    """``n`` cycles of a moving arm: the measured joints swing, the tool pose is their forward
    kinematics, the coupled pose trails it, the goal is fixed and the wrench changes."""
    from egm_dmp.robot.kinematics import ArmModel

    model = ArmModel("right")
    rows = []
    for k in range(n):
        s = k / RATE
        tel = LAYOUT.new_buffer()
        tel[LAYOUT.index("cycle")] = k
        q = HOME_CONFIGURATION["right"] + 0.2 * np.sin(2 * np.pi * 0.5 * s + np.arange(7))
        y_a, q_a = model.fk(q)
        y_c = y_a + 0.01 * np.array([np.sin(3 * s), np.cos(3 * s), np.sin(5 * s)])
        q_c = q_a + 0.05 * np.array([0.0, np.sin(2 * s), np.cos(2 * s), 0.1])
        q_c /= np.linalg.norm(q_c)
        r = _qmul(q_c, _qconj(_GOAL_Q))  # d(q_c, q_g) = 2 log(q_c conj(q_g))
        v = r[1:]
        d_cg = 2.0 * np.arctan2(np.linalg.norm(v), r[0]) * v / np.linalg.norm(v)
        tel[LAYOUT.slice("q_meas")] = q
        tel[LAYOUT.slice("y_a")], tel[LAYOUT.slice("q_a")] = y_a, q_a
        tel[LAYOUT.slice("y_c")], tel[LAYOUT.slice("q_c")] = y_c, q_c
        tel[LAYOUT.slice("yc_minus_g")] = y_c - _GOAL
        tel[LAYOUT.slice("d_cg")] = d_cg
        force = [4.0 * np.sin(s), -3.0, 2.0 + np.cos(s)]
        moment = [0.2 * np.cos(2 * s), 0.1, -0.3 * np.sin(2 * s) - 0.4]
        tel[LAYOUT.slice("wrench")] = [*force, *moment]
        rows.append(tel)
    return rows


class _MovingLoop(_Loop):
    """The 250 Hz loop with the moving arm of :func:`_moving_telemetry`."""

    def __init__(self, recorder: SessionRecorder, rows: list[np.ndarray]) -> None:
        self.rows = rows
        super().__init__(recorder)

    def _run(self) -> None:
        period = int(1e9 / RATE)
        next_t = time.monotonic_ns()
        self.recorder.record_event(next_t, 20, "a moving arm")  # the events' topics
        while not self._stop.is_set():
            tel = self.rows[self.sent % len(self.rows)]
            self.recorder.record_cycle(time.monotonic_ns(), b"", b"", tel)
            self.sent += 1
            next_t += period
            time.sleep(max(0.0, (next_t - time.monotonic_ns()) * 1e-9))


class _LiveRun(NamedTuple):
    """One run of the live view with a client on the 3D channels, and its session log."""

    path: Path
    received: dict[str, list[tuple[int, bytes]]]
    topics: set[str]
    services: dict[str, dict[str, Any]]
    frames: set[str]


@pytest.fixture(scope="module")
def live_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[_LiveRun]:
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    rows = _moving_telemetry(int(4 * RATE))
    path = tmp_path_factory.mktemp("live") / "s.mcap"
    responder = Responder(ControlServer("127.0.0.1", 0))
    recorder = _recorder(path, control=responder.address)
    loop = _MovingLoop(recorder, rows)
    probe = LiveProbe(f"ws://127.0.0.1:{recorder.live_port}", keep=_STAMPED)
    try:
        assert probe.wait_for(lambda: set(_STAMPED) <= set(probe.topics()), 10)
        assert probe.wait_for(lambda: set(SERVICES) <= set(probe.services), 10)
        probe.subscribe(list(_STAMPED))
        assert probe.wait_for(lambda: probe.counts.get(ROBOT_TF_TOPIC, 0) > RATE, 15)
        time.sleep(2.0)
    finally:
        probe.close()
        loop.stop()
        stats = recorder.close()
        responder.close()
    assert stats.dropped == 0 and stats.lost == 0
    frames = set()
    for topic in ("/tf", ROBOT_TF_TOPIC):
        for _stamp, data in probe.received[topic]:
            for tf in FrameTransforms.FromString(data).transforms:
                frames |= {tf.parent_frame_id, tf.child_frame_id}
    yield _LiveRun(path, probe.received, set(probe.topics()), dict(probe.services), frames)


def _logged(path: Path, topics: list[str]) -> dict[str, dict[int, bytes]]:
    """The messages of ``topics`` in the MCAP file: topic -> log time -> bytes."""
    from mcap.reader import make_reader

    out: dict[str, dict[int, bytes]] = {topic: {} for topic in topics}
    with path.open("rb") as stream:
        for _schema, channel, message in make_reader(stream).iter_messages(topics=topics):
            out[channel.topic][message.log_time] = bytes(message.data)
    return out


def _telemetry_at(path: Path) -> dict[int, np.ndarray]:
    """The logged telemetry of the right arm by log time."""
    right = read_session(path).telemetry["right"]
    return {int(t): row for t, row in zip(right.log_time_ns, right.data, strict=True)}


def _vec(v: Any) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def _quat(q: Any) -> np.ndarray:
    return np.array([q.w, q.x, q.y, q.z])


def test_the_streamed_poses_and_transforms_are_the_logged_ones(live_run: _LiveRun) -> None:
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

    topics = ["/tf", "/right/tcp_pose", "/right/coupled_pose"]
    logged = _logged(live_run.path, topics)
    telemetry = _telemetry_at(live_run.path)
    y_a, q_a = LAYOUT.slice("y_a"), LAYOUT.slice("q_a")
    y_c, q_c = LAYOUT.slice("y_c"), LAYOUT.slice("q_c")
    for topic, pose in (("/right/tcp_pose", (y_a, q_a)), ("/right/coupled_pose", (y_c, q_c))):
        streamed = live_run.received[topic]
        assert len(streamed) > 1.5 * RATE, topic  # 2 s and more of a 250 Hz topic
        for stamp, data in streamed:
            assert stamp in logged[topic], (topic, stamp)
            sent, kept = PoseInFrame.FromString(data), PoseInFrame.FromString(logged[topic][stamp])
            assert sent.frame_id == kept.frame_id == _BASE
            assert sent.timestamp.ToNanoseconds() == stamp
            row = telemetry[stamp]
            for msg in (sent, kept):
                assert np.allclose(_vec(msg.pose.position), row[pose[0]], rtol=0, atol=1e-12)
                assert np.allclose(_quat(msg.pose.orientation), row[pose[1]], rtol=0, atol=1e-12)
    streamed = live_run.received["/tf"]
    # /tf at 25 Hz: one message per ten cycles of the 250 Hz poses.
    assert 0.05 < len(streamed) / len(live_run.received["/right/tcp_pose"]) < 0.2
    for stamp, data in streamed:
        assert stamp in logged["/tf"], stamp
        row = telemetry[stamp]
        for msg in (
            FrameTransforms.FromString(data),
            FrameTransforms.FromString(logged["/tf"][stamp]),
        ):
            frames = {tf.child_frame_id: tf for tf in msg.transforms}
            assert set(frames) == {"right_tcp", "right_coupled"}
            for child, (position, orientation) in (
                ("right_tcp", (y_a, q_a)),
                ("right_coupled", (y_c, q_c)),
            ):
                tf = frames[child]
                assert tf.parent_frame_id == _BASE and tf.timestamp.ToNanoseconds() == stamp
                assert np.allclose(_vec(tf.translation), row[position], rtol=0, atol=1e-12)
                assert np.allclose(_quat(tf.rotation), row[orientation], rtol=0, atol=1e-12)


def test_the_streamed_robot_is_the_logged_arm_and_goal(live_run: _LiveRun) -> None:
    """The link frames of /robot/tf, chained from the base to the tool, give the logged tool
    pose (the forward kinematics of the logged joints); the goal frame is the movement's."""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    telemetry = _telemetry_at(live_run.path)
    streamed = live_run.received[ROBOT_TF_TOPIC]
    assert len(streamed) > 1.5 * RATE
    for stamp, data in streamed:
        row = telemetry[stamp]  # each message is one logged cycle, at its log time
        parents: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}
        for tf in FrameTransforms.FromString(data).transforms:
            assert tf.timestamp.ToNanoseconds() == stamp
            parents[tf.child_frame_id] = (
                tf.parent_frame_id,
                _vec(tf.translation),
                _quat(tf.rotation),
            )
        frame, position, rotation = _TOOL, np.zeros(3), np.eye(3)
        while frame != _BASE:
            frame, p, q = parents[frame]
            position, rotation = _rotation(q) @ position + p, _rotation(q) @ rotation
        assert np.allclose(position, row[LAYOUT.slice("y_a")], rtol=0, atol=1e-9)
        assert np.allclose(rotation, _rotation(row[LAYOUT.slice("q_a")]), rtol=0, atol=1e-9)
        goal_parent, goal_position, goal_rotation = parents["right_goal"]
        assert goal_parent == _BASE
        assert np.allclose(goal_position, _GOAL, rtol=0, atol=1e-9)
        assert _same_rotation(goal_rotation, _GOAL_Q)


def test_the_streamed_wrench_arrows_are_the_logged_wrench_at_the_tool(live_run: _LiveRun) -> None:
    """Force red, 1 cm per N; moment blue, 10 cm per N m; both from the measured tool."""
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    telemetry = _telemetry_at(live_run.path)
    streamed = live_run.received[wrench_topic("right")]
    assert len(streamed) > 1.5 * RATE
    for stamp, data in streamed:
        row = telemetry[stamp]
        (entity,) = SceneUpdate.FromString(data).entities
        assert entity.frame_id == _BASE and entity.timestamp.ToNanoseconds() == stamp
        wrench = row[LAYOUT.slice("wrench")]
        assert len(entity.arrows) == 2
        for arrow, vector, per_unit, rgb in (
            (entity.arrows[0], wrench[:3], 0.01, (0.9, 0.1, 0.1)),
            (entity.arrows[1], wrench[3:], 0.1, (0.1, 0.3, 0.9)),
        ):
            assert np.allclose(_vec(arrow.pose.position), row[LAYOUT.slice("y_a")], atol=1e-12)
            direction = _rotation(_quat(arrow.pose.orientation))[:, 0]  # the arrow's x axis
            norm = np.linalg.norm(vector)
            assert np.allclose(direction, vector / norm, rtol=0, atol=1e-9)
            length = arrow.shaft_length + arrow.head_length
            assert length == pytest.approx(norm * per_unit, rel=1e-6)
            color = (arrow.color.r, arrow.color.g, arrow.color.b)
            assert color == pytest.approx(rgb) and arrow.color.a == 1.0


# --- the layout ----------------------------------------------------------------------------------

_LAYOUT_FILE = Path(__file__).resolve().parents[2] / "examples" / "egm-dmp.foxglove-layout.json"
#: Foxglove's built-in panel types: a panel id is ``<type>!<name>``.
_PANEL_TYPES = frozenset(
    {
        "3D", "Audio", "CallService", "DiagnosticStatusPanel", "DiagnosticSummary", "Gauge",
        "GlobalVariableSliderPanel", "Image", "Indicator", "Map", "NodePlayground", "Parameters",
        "PieChart", "PlaybackPerformance", "Plot", "Publish", "RawMessages", "RosOut",
        "SourceInfo", "StateTransitions", "Tab", "Table", "Teleop", "TopicGraph", "Watch",
    }
)  # fmt: skip
#: The top-level keys of an exported layout.
_LAYOUT_KEYS = frozenset(
    {
        "configById",
        "layout",
        "globalVariables",
        "userNodes",
        "linkedGlobalVariables",
        "playbackConfig",
    }
)


def _panels(node: Any) -> Iterator[str]:
    """The panel ids at the leaves of a layout tree (react-mosaic: a panel id, or a split of
    two subtrees along ``direction`` at ``splitPercentage``)."""
    if isinstance(node, str):
        yield node
        return
    assert isinstance(node, dict), node
    assert set(node) <= {"direction", "first", "second", "splitPercentage"}, node
    assert node["direction"] in ("row", "column")
    assert 0 < node.get("splitPercentage", 50) < 100
    yield from _panels(node["first"])
    yield from _panels(node["second"])


def _telemetry_path(path: str) -> None:
    """A Plot path into /<arm>/telemetry names a field of the record, and one element of a
    vector field (``[i]``) or all of them (``[:]``)."""
    match = re.fullmatch(r"(\w+)(?:\[(:|\d+)\])?", path)
    assert match, path
    name, index = match.groups()
    assert name in LAYOUT.names, path
    size = LAYOUT.slice(name).stop - LAYOUT.slice(name).start
    if size == 1:
        assert index is None, path
    else:
        assert index == ":" or (index is not None and int(index) < size), path


def test_the_layout_is_a_foxglove_layout_of_what_the_view_streams(live_run: _LiveRun) -> None:
    """Foxglove publishes no JSON schema of its layout files: this checks their documented
    structure, and that every topic, frame, field and service the panels name is one the live
    view offers (the left arm's topics as the right arm's)."""
    layout = json.loads(_LAYOUT_FILE.read_text(encoding="utf-8"))
    assert {"configById", "layout"} <= set(layout) <= _LAYOUT_KEYS
    configs = layout["configById"]
    panels = list(_panels(layout["layout"]))
    assert len(panels) == len(set(panels)) and set(panels) == set(configs)
    topics: set[str] = set()
    frames: set[str] = set()
    for panel, config in configs.items():
        kind, sep, _name = panel.partition("!")
        assert sep and kind in _PANEL_TYPES, panel
        if kind == "3D":
            topics |= set(config.get("topics", {}))
            for layer in config.get("layers", {}).values():
                if layer.get("sourceType") == "topic":
                    topics.add(layer["topic"])
                if "url" in layer:
                    assert layer["url"] == URDF_URI
            frames.add(config["followTf"])
            for key in config.get("transforms", {}):
                assert key.startswith("frame:"), key
                frames.add(key.removeprefix("frame:"))
        elif kind == "Plot":
            for series in config["paths"]:
                topic, _dot, path = series["value"].partition(".")
                topics.add(topic)
                if topic.endswith("/telemetry"):
                    _telemetry_path(path)
        elif kind == "RosOut":
            topics.add(config["topicToRender"])
        elif kind == "RawMessages":
            topics.add(config["topicPath"].partition(".")[0])
        elif kind == "CallService":
            service = live_run.services[config["serviceName"]]
            request = json.loads(config["requestPayload"])
            schema = json.loads(service["request"]["schema"])
            assert isinstance(request, dict) and set(request) <= set(schema["properties"])
    offered = {t.replace("/left/", "/right/") for t in topics} - live_run.topics
    assert not offered, f"the layout names topics the live view does not offer: {offered}"
    missing = frames - live_run.frames
    assert not missing, f"the layout names frames the live view does not stream: {missing}"
