"""``python -m egm_dmp.ros.bridge``: the ROS 2 bridge, a process of its own.

Started by ``egm-dmp run --ros`` (:mod:`egm_dmp.ros.process`), which writes its settings
as JSON on the standard input. The session log's writer process sends it one UDP
datagram per recorded cycle (``b"C"`` + the telemetry vector, float64) and per event
(``b"E"`` + JSON) on 127.0.0.1; the bridge turns them into ROS 2 messages
(``docs/ros2.md`` lists the topics). Nothing of this runs in, or waits on, the control
loop: a bridge that falls behind loses datagrams, the loop and the log see nothing of it.

Commands (``/NS/ARM/stop``, ``/NS/ARM/set_goal``, ``/NS/ARM/start``) are sent through
the daemon's command channel with :class:`egm_dmp.remote.client.Client`, so they pass its
checks (and its key) exactly as ``egm-dmp ctl`` does; every answer is published on
``/NS/events``. The bridge itself only refuses a goal whose ``frame_id`` is not the
robot base (reason ``wrong_frame``): the command channel knows no frames.

The bridge exits on SIGTERM/SIGINT or when the process that started it is gone.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import FrameType
from typing import Any

import numpy as np

from egm_dmp.control.telemetry import TelemetryLayout
from egm_dmp.ros import convert
from egm_dmp.ros.naming import (
    BASE_FRAME,
    DIAGNOSTICS,
    JOINT_STATES,
    ROBOT_DESCRIPTION,
    ArmTopics,
    events_topic,
)

__all__ = ["BridgeSettings", "main", "ros_environment"]

WRONG_FRAME = "wrong_frame"
#: How often the bridge serves its ROS subscriptions and service [s].
SPIN_PERIOD = 0.01
#: Niceness increment of the bridge process (the log's writer runs at 10 as well).
NICE = 10


@dataclass(frozen=True)
class BridgeSettings:
    """What the bridge process needs (JSON on its standard input)."""

    feed_port: int
    parent_pid: int
    layout_json: str
    arms: tuple[str, ...]
    urdf: str
    namespace: str = "egm_dmp"
    domain_id: int = -1
    localhost_only: bool = True
    joint_states_rate: float = 250.0
    pose_rate: float = 50.0
    diagnostics_rate: float = 2.0
    contact_source: str = "none"
    control_address: str = ""
    control_key: str = ""

    def to_json(self) -> str:
        data = dict(self.__dict__)
        data["arms"] = list(self.arms)
        return json.dumps(data)

    @classmethod
    def from_json(cls, text: str) -> BridgeSettings:
        data = json.loads(text)
        data["arms"] = tuple(data["arms"])
        return cls(**data)


def ros_environment(domain_id: int, localhost_only: bool) -> dict[str, str]:
    """The environment variables the bridge's node runs with (set before rclpy starts)."""
    env: dict[str, str] = {}
    if domain_id >= 0:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    if localhost_only:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _decimation(rate: float) -> int:
    return max(1, round(250.0 / rate))


class _Bridge:
    def __init__(self, settings: BridgeSettings) -> None:
        import rclpy
        from builtin_interfaces.msg import Time
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
        from geometry_msgs.msg import PoseStamped, WrenchStamped
        from rclpy.qos import (
            DurabilityPolicy,
            HistoryPolicy,
            QoSProfile,
            ReliabilityPolicy,
            qos_profile_sensor_data,
        )
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        self.s = settings
        self.layout = TelemetryLayout.from_json(settings.layout_json)
        self.size = self.layout.size * 8 + 1
        self.Time, self.JointState, self.PoseStamped = Time, JointState, PoseStamped
        self.WrenchStamped, self.String = WrenchStamped, String
        self.DiagnosticArray, self.DiagnosticStatus, self.KeyValue = (
            DiagnosticArray,
            DiagnosticStatus,
            KeyValue,
        )
        from rclpy.signals import SignalHandlerOptions

        # The bridge handles SIGTERM/SIGINT itself (a clean stop, no traceback).
        rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
        self.rclpy = rclpy
        self.node = rclpy.create_node("egm_dmp_bridge")
        node = self.node
        latched = QoSProfile(
            depth=1,
            history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.joint_states = node.create_publisher(JointState, JOINT_STATES, qos_profile_sensor_data)
        self.description = node.create_publisher(String, ROBOT_DESCRIPTION, latched)
        self.diagnostics = node.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self.events = node.create_publisher(String, events_topic(settings.namespace), reliable)
        self.arm_pubs: dict[str, dict[str, Any]] = {}
        for arm in settings.arms:
            t = ArmTopics(settings.namespace, arm)
            self.arm_pubs[arm] = {
                "joint_reference": node.create_publisher(
                    JointState, t.joint_reference, qos_profile_sensor_data
                ),
                "tcp_pose": node.create_publisher(PoseStamped, t.tcp_pose, qos_profile_sensor_data),
                "goal_pose": node.create_publisher(
                    PoseStamped, t.goal_pose, qos_profile_sensor_data
                ),
                "wrench": node.create_publisher(WrenchStamped, t.wrench, qos_profile_sensor_data),
            }
            node.create_service(Trigger, t.stop, self._stop_handler(arm))
            node.create_subscription(PoseStamped, t.set_goal, self._goal_handler(arm), reliable)
            node.create_subscription(String, t.start, self._start_handler(arm), reliable)
        self.description.publish(String(data=settings.urdf))
        self.velocity = convert.VelocityEstimator()
        self.cycles: dict[str, int] = {}
        self.latest: dict[str, np.ndarray[Any, Any]] = {}
        self.js_every = _decimation(settings.joint_states_rate)
        self.pose_every = _decimation(settings.pose_rate)
        self.diag_period = 1.0 / settings.diagnostics_rate
        self.next_diag = time.monotonic() + self.diag_period
        self.client: Any = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", settings.feed_port))
        self.sock.setblocking(False)
        self.received = 0

    # --- publishing --------------------------------------------------------------------
    def stamp(self, t_robot: float) -> Any:
        sec, nsec = convert.stamp(t_robot)
        return self.Time(sec=sec, nanosec=nsec)

    def pose(self, stamp: Any, p: np.ndarray[Any, Any]) -> Any:
        msg = self.PoseStamped()
        msg.header.stamp, msg.header.frame_id = stamp, BASE_FRAME
        pos, o = msg.pose.position, msg.pose.orientation
        pos.x, pos.y, pos.z = float(p[0]), float(p[1]), float(p[2])
        o.x, o.y, o.z, o.w = float(p[3]), float(p[4]), float(p[5]), float(p[6])
        return msg

    def cycle(self, row: np.ndarray[Any, Any]) -> None:
        s = convert.sample(row, self.layout)
        pubs = self.arm_pubs.get(s.arm)
        if pubs is None:
            return
        n = self.cycles.get(s.arm, 0)
        self.cycles[s.arm] = n + 1
        self.latest[s.arm] = row
        stamp = self.stamp(s.t_robot)
        velocity = self.velocity(s)
        if n % self.js_every == 0:
            msg = self.JointState(name=list(s.names), position=s.q_meas.tolist(),
                                  velocity=velocity.tolist())  # fmt: skip
            msg.header.stamp = stamp
            self.joint_states.publish(msg)
        if n % self.pose_every != 0:
            return
        ref = self.JointState(name=list(s.names), position=s.q_ref.tolist(),
                              velocity=s.qd_ref.tolist())  # fmt: skip
        ref.header.stamp = stamp
        pubs["joint_reference"].publish(ref)
        if s.tcp is not None:
            pubs["tcp_pose"].publish(self.pose(stamp, s.tcp))
        if s.goal is not None:
            pubs["goal_pose"].publish(self.pose(stamp, s.goal))
        w = self.WrenchStamped()
        w.header.stamp, w.header.frame_id = stamp, BASE_FRAME
        f = [float(v) if np.isfinite(v) else 0.0 for v in s.wrench]
        w.wrench.force.x, w.wrench.force.y, w.wrench.force.z = f[0], f[1], f[2]
        w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z = f[3], f[4], f[5]
        pubs["wrench"].publish(w)

    def diagnose(self) -> None:
        msg = self.DiagnosticArray()
        for arm, row in self.latest.items():
            values = convert.diagnostic_values(row, self.layout, self.s.contact_source)
            status = self.DiagnosticStatus(
                level=self.DiagnosticStatus.OK,
                name=f"egm_dmp: {arm} arm",
                message=values["mode"],
                hardware_id=f"yumi/{arm}",
                values=[self.KeyValue(key=k, value=v) for k, v in values.items()],
            )
            msg.status.append(status)
            msg.header.stamp = self.stamp(float(row[self.layout.index("t_robot")]))
        if msg.status:
            self.diagnostics.publish(msg)

    def event(self, fields: dict[str, Any]) -> None:
        self.events.publish(self.String(data=convert.event_json(fields)))

    # --- commands ----------------------------------------------------------------------
    def command(self, what: str, arm: str, call: Callable[[Any], dict[str, Any]]) -> dict[str, Any]:
        """Send one command through the command channel; its answer, also on ``/NS/events``."""
        from egm_dmp.errors import EgmDmpError
        from egm_dmp.remote.client import Client, CommandRefused

        answer: dict[str, Any] = {"command": what, "arm": arm}
        try:
            if self.client is None:
                if not self.s.control_address:
                    raise CommandRefused("no_command_channel", "the daemon has no command channel")
                self.client = Client(self.s.control_address, self.s.control_key or None)
            result = call(self.client)
            answer.update(ok=True, done=bool(result.get("done")), detail=result.get("detail", ""))
        except CommandRefused as exc:
            answer.update(ok=False, reason=exc.reason, detail=exc.detail)
        except (EgmDmpError, OSError, ValueError) as exc:
            answer.update(ok=False, reason="no_answer", detail=str(exc))
        self.event(answer)
        return answer

    def _stop_handler(self, arm: str) -> Callable[[Any, Any], Any]:
        def handle(request: Any, response: Any) -> Any:
            answer = self.command("stop", arm, lambda c: c.stop(arm))
            response.success = bool(answer["ok"])
            response.message = convert.event_json(answer)
            return response

        return handle

    def _goal_handler(self, arm: str) -> Callable[[Any], None]:
        def handle(msg: Any) -> None:
            if msg.header.frame_id != BASE_FRAME:
                detail = f"frame_id {msg.header.frame_id!r} is not {BASE_FRAME}"
                self.event({"command": "goal", "arm": arm, "ok": False, "reason": WRONG_FRAME,
                            "detail": detail})  # fmt: skip
                return
            p, o = msg.pose.position, msg.pose.orientation
            self.command("goal", arm, lambda c: c.goal(
                arm=arm, position=[p.x, p.y, p.z], orientation=[o.w, o.x, o.y, o.z]))  # fmt: skip

        return handle

    def _start_handler(self, arm: str) -> Callable[[Any], None]:
        def handle(msg: Any) -> None:
            self.command("start", arm, lambda c: c.start(msg.data, arm=arm))

        return handle

    # --- main loop ---------------------------------------------------------------------
    def drain(self) -> None:
        for _ in range(64):
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                return
            self.received += 1
            if data[:1] == b"C" and len(data) == self.size:
                self.cycle(np.frombuffer(data, dtype=np.float64, offset=1))
            elif data[:1] == b"E":
                try:
                    self.event(json.loads(data[1:]))
                except ValueError:
                    continue

    def run(self, stop: dict[str, bool]) -> None:
        executor = self.rclpy.executors.SingleThreadedExecutor()
        executor.add_node(self.node)
        next_spin = 0.0
        while not stop["now"] and os.getppid() == self.s.parent_pid:
            # Woken by the feed's datagrams; the ROS side (commands, discovery) is served
            # every SPIN_PERIOD, not once per datagram: fewer wake-ups on a busy machine.
            ready, _, _ = select.select([self.sock], [], [], SPIN_PERIOD)
            if ready:
                self.drain()
            now = time.monotonic()
            if now >= next_spin:
                executor.spin_once(timeout_sec=0.0)
                next_spin = now + SPIN_PERIOD
            if now >= self.next_diag:
                self.next_diag = now + self.diag_period
                self.diagnose()

    def close(self) -> None:
        self.sock.close()
        if self.client is not None:
            self.client.close()
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def main() -> int:
    """Bridge process entry point: settings from stdin; exit 0, or 2 without rclpy."""
    settings = BridgeSettings.from_json(sys.stdin.read())
    os.environ.update(ros_environment(settings.domain_id, settings.localhost_only))
    stop = {"now": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop["now"] = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    # Below the loop like the log's writer (DDS's threads inherit it): on a machine with
    # few cores the bridge yields the CPU to the 250 Hz loop.
    with contextlib.suppress(OSError):
        os.nice(NICE)
    try:
        bridge = _Bridge(settings)
    except ImportError as exc:
        from egm_dmp.ros.naming import INSTALL_HINT

        print(f"egm-dmp ros bridge: {exc}; install the ros extra: {INSTALL_HINT}", file=sys.stderr)
        return 2
    print(f"egm-dmp: ROS 2 bridge up (feed 127.0.0.1:{settings.feed_port})", file=sys.stderr,
          flush=True)  # fmt: skip
    try:
        bridge.run(stop)
    finally:
        bridge.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
