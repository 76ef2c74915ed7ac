"""First contact as the robot sees it: a stand-in robot that streams before the daemon exists.

A real controller may start its EGM stream before, during or after the daemon's start. This
stand-in sends a valid ``EgmRobot`` every 4 ms (an absolute schedule, from before the daemon
is started) to the daemon's port on 127.0.0.1, and measures:

* the time from the daemon's start to its first reply;
* each reply's latency once the daemon answers, matching replies to requests in order
  (the daemon answers every valid message exactly once, in order): p50, p99, max, and the
  requests never answered;
* while the kernels compile in the background (the daemon's ``ctl status`` is not needed:
  the session log, or the run summary, says which cycles ran which path).

Used by ``scripts/bench_startup.py`` (the figures: empty and warm cache, quiet and beside a
CPU-bound process) and by the end-to-end tests. The messages are built with the generated
``egm_pb2`` classes in ABB units, never with egm-dmp's codec.
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import selectors
import socket
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from egm_dmp.egm import egm_pb2
from egm_dmp.tools.processes import LOOPBACK

__all__ = ["FirstContact", "StandInRobot", "measure_first_contact", "robot_datagram"]

#: A valid right-arm configuration, chain order [rad].
Q_START = np.deg2rad([0.0, -130.0, 135.0, 30.0, 0.0, 40.0, 0.0])
PERIOD = 0.004


def robot_datagram(seqno: int, t: float, q: npt.ArrayLike = tuple(Q_START)) -> bytes:
    """A valid ``EgmRobot`` of a running robot at chain-order joints ``q`` [rad]."""
    msg = egm_pb2.EgmRobot()
    msg.header.seqno = seqno & 0xFFFFFFFF
    msg.header.tm = round(t * 1000.0) & 0xFFFFFFFF
    msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    d = np.degrees(np.asarray(q, dtype=np.float64)).tolist()
    for part in (msg.feedBack, msg.planned):
        part.joints.joints.extend([d[0], d[1], d[3], d[4], d[5], d[6]])
        part.externalJoints.joints.append(d[2])
        part.time.sec = math.floor(t)
        part.time.usec = min(999_999, round((t - math.floor(t)) * 1e6))
    msg.motorState.state = egm_pb2.EgmMotorState.MOTORS_ON
    msg.mciState.state = egm_pb2.EgmMCIState.MCI_RUNNING
    msg.rapidExecState.state = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
    msg.torqueRef.joints.extend([0.5, -1.0, 0.25, 0.1, -0.2, 0.05, 0.01])
    return msg.SerializeToString()


@dataclass
class FirstContact:
    """What the stand-in saw.

    Attributes:
        first_reply: Seconds from the daemon's start to its first reply (None: none).
        latencies: Reply latencies after the first reply's backlog [s], in order.
        sent: Requests sent after that backlog.
        unanswered: Of those, the ones never answered.
        replies: Every reply received.
    """

    first_reply: float | None = None
    latencies: list[float] = field(default_factory=list)
    sent: int = 0
    unanswered: int = 0
    replies: int = 0

    def figures(self) -> dict[str, float | int | None]:
        """p50, p99 and max latency [ms], counts, first reply [s]."""
        lat = np.asarray(self.latencies) * 1e3
        return {
            "first_reply_s": self.first_reply,
            "p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
            "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
            "max_ms": float(lat.max()) if lat.size else None,
            "late_over_6ms": int((lat > 6.0).sum()),
            "sent": self.sent,
            "unanswered": self.unanswered,
        }


class StandInRobot:
    """A robot on 127.0.0.1 that streams ``EgmRobot`` at 250 Hz to ``port``."""

    def __init__(self, port: int) -> None:
        self.target = (LOOPBACK, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.setblocking(False)
        self.seqno = 0
        self.t0 = time.monotonic()

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def stream(self, seconds: float, started: float, result: FirstContact) -> None:
        """Send for ``seconds`` on a 4 ms schedule and account for the replies.

        Args:
            seconds: How long to stream [s].
            started: ``time.monotonic()`` at the daemon's start (for the first reply).
            result: Filled in.
        """
        pending: collections.deque[float] = collections.deque()
        settle_until = math.inf
        next_send = time.monotonic()
        end = next_send + seconds
        with selectors.DefaultSelector() as sel:
            sel.register(self.sock, selectors.EVENT_READ)
            while True:
                now = time.monotonic()
                if now >= next_send:
                    if now >= end:
                        break
                    data = robot_datagram(self.seqno, now - self.t0)
                    self.seqno += 1
                    with contextlib.suppress(OSError):  # nothing bound there yet
                        self.sock.sendto(data, self.target)
                    if now >= settle_until:
                        pending.append(now)
                        result.sent += 1
                    next_send += PERIOD
                    continue
                for _ in sel.select(max(0.0, next_send - now)):
                    self._receive(pending, started, result)
                if result.first_reply is not None and settle_until == math.inf:
                    # The replies to what queued before the daemon read its socket come
                    # now; matching starts with the next request.
                    settle_until = time.monotonic() + 0.1
            drain_end = time.monotonic() + 0.2
            while time.monotonic() < drain_end:
                for _ in sel.select(0.02):
                    self._receive(pending, started, result)
        result.unanswered += len(pending)

    def _receive(
        self, pending: collections.deque[float], started: float, result: FirstContact
    ) -> None:
        while True:
            try:
                self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ECONNREFUSED of an earlier send
                continue
            t = time.monotonic()
            result.replies += 1
            if result.first_reply is None:
                result.first_reply = t - started
            if pending:
                result.latencies.append(t - pending.popleft())


def measure_first_contact(
    argv: Sequence[str],
    port: int,
    *,
    seconds: float,
    env: dict[str, str] | None = None,
    lead: float = 0.3,
) -> tuple[FirstContact, subprocess.Popen[str]]:
    """Stream to ``port`` from ``lead`` seconds before starting ``argv`` (the daemon).

    Returns:
        The figures, and the daemon's process (still running: the caller stops it and
        reads its output; its stderr is a pipe).
    """
    robot = StandInRobot(port)
    result = FirstContact()
    try:
        robot.stream(lead, time.monotonic(), FirstContact())
        started = time.monotonic()
        proc = subprocess.Popen(
            list(argv),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=dict(os.environ) if env is None else env,
        )
        robot.stream(seconds, started, result)
    finally:
        robot.close()
    return result, proc
