"""A minimal EGM sensor for the simulator tests: ``egm_pb2`` and one UDP socket, nothing else.

It does its own unit and axis-order conversions (chain order ``[1, 2, 7, 3, 4, 5, 6]``;
wire ``joints = [q0, q1, q3, q4, q5, q6]``, ``externalJoints = [q2]``, degrees), so the
tests do not depend on egm-dmp's codec or on the simulator's own helpers.
"""

from __future__ import annotations

import math
import socket
import threading
from collections.abc import Callable

import numpy as np
from google.protobuf.message import DecodeError
from numpy.typing import NDArray

from egm_dmp.egm import egm_pb2

FloatArray = NDArray[np.float64]
Address = tuple[str, int]


def chain_joints(msg: egm_pb2.EgmRobot, *, planned: bool = False) -> FloatArray:
    """Joint angles of an EgmRobot in chain order [rad]."""
    part = msg.planned if planned else msg.feedBack
    ax1, ax2, ax3, ax4, ax5, ax6 = part.joints.joints
    ax7 = part.externalJoints.joints[0]
    q = np.array([ax1, ax2, ax7, ax3, ax4, ax5, ax6], dtype=np.float64)
    return q * (math.pi / 180.0)


def chain_torques(msg: egm_pb2.EgmRobot) -> FloatArray:
    """torqueRef in chain order [N·m] (wire: axes 1-6, then axis 7)."""
    ax1, ax2, ax3, ax4, ax5, ax6, ax7 = msg.torqueRef.joints
    return np.array([ax1, ax2, ax7, ax3, ax4, ax5, ax6])


def sensor_bytes(seqno: int, q: FloatArray, v: FloatArray | None = None) -> bytes:
    """An EgmSensor joint reference from chain-order q [rad] (and v [rad/s])."""
    msg = egm_pb2.EgmSensor()
    msg.header.seqno = seqno
    msg.header.tm = 0
    msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    deg = np.degrees(np.asarray(q, dtype=np.float64))
    msg.planned.joints.joints.extend([deg[0], deg[1], deg[3], deg[4], deg[5], deg[6]])
    msg.planned.externalJoints.joints.append(deg[2])
    if v is not None:
        dv = np.degrees(np.asarray(v, dtype=np.float64))
        msg.speedRef.joints.joints.extend([dv[0], dv[1], dv[3], dv[4], dv[5], dv[6]])
        msg.speedRef.externalJoints.joints.append(dv[2])
    return msg.SerializeToString()


class EgmPeer:
    """A sensor bound to 127.0.0.1 that answers EgmRobot datagrams.

    Args:
        port: Port to bind (0 = ephemeral).
    """

    def __init__(self, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.seqno = 0
        self.undecodable = 0
        self.robot: Address | None = None

    @property
    def address(self) -> Address:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def receive(self, timeout: float = 1.0) -> egm_pb2.EgmRobot | None:
        """The next decodable EgmRobot, or None after ``timeout`` [s] of silence."""
        self.sock.settimeout(timeout)
        while True:
            try:
                data, address = self.sock.recvfrom(65536)
            except TimeoutError:
                return None
            self.robot = (str(address[0]), int(address[1]))
            msg = egm_pb2.EgmRobot()
            try:
                msg.ParseFromString(data)
            except DecodeError:
                self.undecodable += 1
                continue
            if not msg.HasField("header") or not msg.HasField("feedBack"):
                self.undecodable += 1
                continue
            return msg

    def send(self, q: FloatArray, v: FloatArray | None = None) -> None:
        """Reply with a joint reference (to the last robot address)."""
        assert self.robot is not None
        self.sock.sendto(sensor_bytes(self.seqno, q, v), self.robot)
        self.seqno += 1

    def send_raw(self, data: bytes) -> None:
        """Send arbitrary bytes to the robot."""
        assert self.robot is not None
        self.sock.sendto(data, self.robot)

    def serve(
        self,
        reference: Callable[[egm_pb2.EgmRobot], FloatArray | None],
        *,
        count: int | None = None,
        timeout: float = 1.0,
        until_done: threading.Thread | None = None,
    ) -> list[egm_pb2.EgmRobot]:
        """Receive and answer until ``count`` messages or ``timeout`` of silence.

        Args:
            reference: Maps a received EgmRobot to a reference q [rad] (None: no reply).
            count: Stop after this many messages.
            timeout: Stop after this much silence [s].
            until_done: If given, silence only ends the loop once this thread (the
                simulator's) has finished, so a slow machine cannot cut a run short.

        Returns:
            The received messages.
        """
        got: list[egm_pb2.EgmRobot] = []
        while count is None or len(got) < count:
            msg = self.receive(timeout if until_done is None else 0.05)
            if msg is None:
                if until_done is None or not until_done.is_alive():
                    break
                continue
            got.append(msg)
            q = reference(msg)
            if q is not None:
                self.send(q)
        return got

    def close(self) -> None:
        self.sock.close()


def angle_deg(q1: FloatArray, q2: FloatArray) -> float:
    """Largest absolute joint difference [deg]."""
    return float(np.max(np.abs(np.asarray(q1) - np.asarray(q2)))) * 180.0 / math.pi
