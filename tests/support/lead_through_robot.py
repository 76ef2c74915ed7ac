"""A fake EGM robot for lead-through tests: raw ``egm_pb2`` on a real UDP socket.

It plays the controller's side of EGM while a "human" moves the arm along a
given joint trajectory: each tick it sends an ``EgmRobot`` whose feedback
joints are the trajectory's (chain order converted to ABB's wire order and
degrees here, independently of egm-dmp's codec), then waits for the sensor's
``EgmSensor`` reply (lock-step, simulated time), and keeps every reply so that
a test can check what the daemon answered. The references are ignored: the
human, not the reference, moves the arm.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from google.protobuf.message import DecodeError
from numpy.typing import NDArray

from egm_dmp.egm import egm_pb2

FloatArray = NDArray[np.float64]

#: EgmClock of simulated time 0 [s since 1970] (any fixed epoch works).
EPOCH = 1_700_000_000.0


def min_jerk(
    q0: FloatArray, q1: FloatArray, rest: float, move: float
) -> Callable[[float], FloatArray]:
    """Joint trajectory: ``rest`` s at q0, a minimum-jerk move over ``move`` s, rest at q1."""

    def q_of_t(t: float) -> FloatArray:
        s = min(max((t - rest) / move, 0.0), 1.0)
        blend = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
        return np.asarray(q0 + blend * (q1 - q0), dtype=np.float64)

    return q_of_t


def robot_bytes(seqno: int, t: float, q: FloatArray) -> bytes:
    """An EgmRobot with feedback (and planned) joints q (chain order [rad]) at time t [s]."""
    msg = egm_pb2.EgmRobot()
    msg.header.seqno = seqno & 0xFFFFFFFF
    msg.header.tm = round(t * 1000.0) & 0xFFFFFFFF
    msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    deg = np.degrees(np.asarray(q, dtype=np.float64))
    stamp = EPOCH + t
    sec = math.floor(stamp)
    for part in (msg.feedBack, msg.planned):
        part.joints.joints.extend([deg[0], deg[1], deg[3], deg[4], deg[5], deg[6]])
        part.externalJoints.joints.append(deg[2])
        part.time.sec = sec
        part.time.usec = min(999_999, round((stamp - sec) * 1e6))
    msg.motorState.state = egm_pb2.EgmMotorState.MOTORS_ON
    msg.mciState.state = egm_pb2.EgmMCIState.MCI_RUNNING
    msg.rapidExecState.state = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
    return msg.SerializeToString()


def sensor_joints(data: bytes) -> tuple[int, FloatArray, FloatArray]:
    """(seqno, q_ref, qd_ref) of an EgmSensor joint reference, chain order [rad], [rad/s]."""
    msg = egm_pb2.EgmSensor()
    msg.ParseFromString(data)

    def chain(joints: egm_pb2.EgmJoints, ext: egm_pb2.EgmJoints) -> FloatArray:
        j = list(joints.joints)
        e = list(ext.joints) or [0.0]
        values = np.array([j[0], j[1], e[0], j[2], j[3], j[4], j[5]], dtype=np.float64)
        return values * (math.pi / 180.0)

    q = chain(msg.planned.joints, msg.planned.externalJoints)
    if msg.speedRef.HasField("joints"):
        qd = chain(msg.speedRef.joints, msg.speedRef.externalJoints)
    else:
        qd = np.zeros(7)
    return int(msg.header.seqno), q, qd


@dataclass
class LeadThrough:
    """What a lead-through run sent and received.

    Attributes:
        t: Robot time of each tick [s].
        q: Joints sent as feedback, shape (n, 7) [rad].
        replies: Per tick, ``(seqno, q_ref, qd_ref)`` or None when no reply came.
    """

    t: list[float] = field(default_factory=list)
    q: list[FloatArray] = field(default_factory=list)
    replies: list[tuple[int, FloatArray, FloatArray] | None] = field(default_factory=list)


def lead_through(
    sensor: tuple[str, int],
    q_of_t: Callable[[float], FloatArray],
    duration: float,
    *,
    period: float = 0.004,
    reply_timeout: float = 0.5,
    first_reply_timeout: float = 15.0,
    realtime: bool = False,
) -> LeadThrough:
    """Stream the trajectory to ``sensor`` in lock-step and collect the replies.

    Start it once the sensor is listening: the first tick waits
    ``first_reply_timeout`` (the sensor's first cycle builds its model caches),
    every later tick ``reply_timeout``; a missing reply is recorded as None.
    With ``realtime`` the ticks follow the wall clock on an absolute schedule
    (250 Hz like a controller) instead of following the replies.
    """
    out = LeadThrough()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    try:
        n = round(duration / period) + 1
        start = time.monotonic()
        for k in range(n):
            t = k * period
            if realtime and k > 0:
                time.sleep(max(0.0, start + t - time.monotonic()))
            q = q_of_t(t)
            sock.sendto(robot_bytes(k, t, q), sensor)
            reply = _receive(sock, first_reply_timeout if k == 0 else reply_timeout)
            if k == 0:
                start = time.monotonic()  # the schedule starts once the sensor answers
            out.t.append(t)
            out.q.append(q)
            out.replies.append(reply)
    finally:
        sock.close()
    return out


def _receive(sock: socket.socket, timeout: float) -> tuple[int, FloatArray, FloatArray] | None:
    sock.settimeout(timeout)
    try:
        data, _ = sock.recvfrom(65536)
    except TimeoutError:
        return None
    try:
        return sensor_joints(data)
    except (DecodeError, IndexError):
        return None
