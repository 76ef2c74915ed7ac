"""A session log as a rosbag2: MCAP storage, ROS 2 (Kilted) message types, CDR.

``egm-dmp export --rosbag2 S.mcap -o DIR`` writes DIR/metadata.yaml and DIR/DIR.mcap
with the topics of the live bridge (see ``docs/ros2.md``), so that ``ros2 bag play DIR``
replays a session to RViz and a ``robot_state_publisher``:

* ``/joint_states`` (``sensor_msgs/JointState``): one message per recorded cycle and arm,
  that arm's seven URDF joints (measured position and velocity);
* ``/robot_description`` (``std_msgs/String``, offered transient local): the URDF stored
  in the log (the bundled one for a log without it), once at the start;
* ``/NS/ARM/joint_reference``, ``/NS/ARM/tcp_pose``, ``/NS/ARM/goal_pose``,
  ``/NS/ARM/wrench`` per cycle; ``/diagnostics`` at ``diagnostics_rate``;
  ``/NS/events`` (``std_msgs/String``, one JSON object per logged event).

Headers carry the robot's clock (``t_robot``); the bag's receive times are the log
times of the session, so playback keeps the session's timing.

The bag is written with ``rosbags`` (its Kilted type store and CDR serializer).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from egm_dmp.errors import SessionLogError
from egm_dmp.record.reader import read_session
from egm_dmp.record.recorder import EventKind
from egm_dmp.ros import convert
from egm_dmp.ros.naming import (
    BASE_FRAME,
    DIAGNOSTICS,
    JOINT_STATES,
    ROBOT_DESCRIPTION,
    ArmTopics,
    events_topic,
)

__all__ = ["ExportReport", "export_rosbag2"]


@dataclass(frozen=True)
class ExportReport:
    """What :func:`export_rosbag2` wrote: topic -> message count, and the bag directory."""

    directory: str
    topic_counts: dict[str, int]


def _contact_source(metadata: dict[str, dict[str, str]]) -> str:
    try:
        config = json.loads(metadata.get("session", {}).get("config", "{}"))
        return str(config.get("wrench", {}).get("source", "unknown"))
    except (ValueError, AttributeError):
        return "unknown"


def export_rosbag2(
    session_path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    namespace: str = "egm_dmp",
    diagnostics_rate: float = 10.0,
) -> ExportReport:
    """Write the session log ``session_path`` as a rosbag2 directory ``output``.

    Raises:
        SessionLogError: If the log cannot be read, or ``output`` already exists.
    """
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    out = Path(output)
    if out.exists():
        raise SessionLogError(str(out), "the output directory exists already")
    session = read_session(session_path)
    ts = get_typestore(Stores.ROS2_KILTED)
    T = ts.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    String = T["std_msgs/msg/String"]
    JointState = T["sensor_msgs/msg/JointState"]
    PoseStamped, Pose = T["geometry_msgs/msg/PoseStamped"], T["geometry_msgs/msg/Pose"]
    Point, Quaternion = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    WrenchStamped, Wrench = T["geometry_msgs/msg/WrenchStamped"], T["geometry_msgs/msg/Wrench"]
    Vector3 = T["geometry_msgs/msg/Vector3"]
    DiagnosticArray = T["diagnostic_msgs/msg/DiagnosticArray"]
    DiagnosticStatus, KeyValue = (
        T["diagnostic_msgs/msg/DiagnosticStatus"],
        T["diagnostic_msgs/msg/KeyValue"],
    )

    def header(t_robot: float, frame: str = "") -> Any:
        sec, nsec = convert.stamp(t_robot)
        return Header(stamp=Time(sec=sec, nanosec=nsec), frame_id=frame)

    def pose(t_robot: float, p: np.ndarray[Any, Any]) -> Any:
        return PoseStamped(
            header=header(t_robot, BASE_FRAME),
            pose=Pose(
                position=Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                orientation=Quaternion(x=float(p[3]), y=float(p[4]), z=float(p[5]), w=float(p[6])),
            ),
        )

    never = QosTime(0, 0)
    latched = Qos(
        QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
        never, never, QosLiveliness.AUTOMATIC, never, False,
    )  # fmt: skip
    counts: dict[str, int] = {}
    urdf = next((a.data.decode() for a in session.attachments if a.name == "yumi.urdf"), None)
    if urdf is None:
        import robot_description

        urdf = robot_description.urdf_text()
    contact_source = _contact_source(dict(session.metadata))  # type: ignore[arg-type]
    diag_period = int(1e9 / diagnostics_rate)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            connections: dict[str, Any] = {}

            def write(topic: str, msgtype: str, t_ns: int, msg: Any, qos: Any = None) -> None:
                conn = connections.get(topic)
                if conn is None:
                    conn = writer.add_connection(
                        topic, msgtype, typestore=ts, offered_qos_profiles=[qos] if qos else ()
                    )
                    connections[topic] = conn
                writer.write(conn, t_ns, ts.serialize_cdr(msg, msgtype))
                counts[topic] = counts.get(topic, 0) + 1

            write(ROBOT_DESCRIPTION, "std_msgs/msg/String", session.start_ns, String(data=urdf),
                  latched)  # fmt: skip
            rows = sorted(
                (int(t), arm, i)
                for arm, tel in session.telemetry.items()
                for i, t in enumerate(tel.log_time_ns)
            )
            events = sorted(session.events, key=lambda e: e.log_time_ns)
            velocity = convert.VelocityEstimator()
            next_diag: dict[str, int] = {}
            ev = 0
            ns_events = events_topic(namespace)
            for t_ns, arm, i in rows:
                while ev < len(events) and events[ev].log_time_ns <= t_ns:
                    write(ns_events, "std_msgs/msg/String", events[ev].log_time_ns,
                          String(data=_event_text(events[ev])))  # fmt: skip
                    ev += 1
                tel = session.telemetry[arm]
                row = tel.data[i]
                s = convert.sample(row, tel.layout)
                topics = ArmTopics(namespace, s.arm)
                write(JOINT_STATES, "sensor_msgs/msg/JointState", t_ns, JointState(
                    header=header(s.t_robot), name=list(s.names), position=s.q_meas,
                    velocity=velocity(s), effort=np.zeros(0)))  # fmt: skip
                write(topics.joint_reference, "sensor_msgs/msg/JointState", t_ns, JointState(
                    header=header(s.t_robot), name=list(s.names), position=s.q_ref,
                    velocity=s.qd_ref, effort=np.zeros(0)))  # fmt: skip
                if s.tcp is not None:
                    write(topics.tcp_pose, "geometry_msgs/msg/PoseStamped", t_ns,
                          pose(s.t_robot, s.tcp))  # fmt: skip
                if s.goal is not None:
                    write(topics.goal_pose, "geometry_msgs/msg/PoseStamped", t_ns,
                          pose(s.t_robot, s.goal))  # fmt: skip
                w = [float(v) if np.isfinite(v) else 0.0 for v in s.wrench]
                write(topics.wrench, "geometry_msgs/msg/WrenchStamped", t_ns, WrenchStamped(
                    header=header(s.t_robot, BASE_FRAME),
                    wrench=Wrench(force=Vector3(x=w[0], y=w[1], z=w[2]),
                                  torque=Vector3(x=w[3], y=w[4], z=w[5]))))  # fmt: skip
                if t_ns >= next_diag.get(s.arm, 0):
                    next_diag[s.arm] = t_ns + diag_period
                    values = convert.diagnostic_values(row, tel.layout, contact_source)
                    status = DiagnosticStatus(
                        level=0,
                        name=f"egm_dmp: {s.arm} arm",
                        message=values["mode"],
                        hardware_id=f"yumi/{s.arm}",
                        values=[KeyValue(key=k, value=v) for k, v in values.items()],
                    )
                    write(DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", t_ns,
                          DiagnosticArray(header=header(s.t_robot), status=[status]))  # fmt: skip
            for e in events[ev:]:
                write(ns_events, "std_msgs/msg/String", e.log_time_ns,
                      String(data=_event_text(e)))  # fmt: skip
    except OSError as exc:
        raise SessionLogError(str(out), exc.strerror or str(exc)) from exc
    return ExportReport(str(out), counts)


def _event_text(e: Any) -> str:
    try:
        kind = EventKind(e.kind).name.lower()
    except ValueError:
        kind = str(e.kind)
    return convert.event_json(
        {"t_ns": e.log_time_ns, "level": e.level, "kind": kind, "arm": e.arm, "text": e.text,
         "mode_from": e.mode_from, "mode_to": e.mode_to}
    )  # fmt: skip
