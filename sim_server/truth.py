"""Ground truth of the simulation: what really happened at each tick, for tests and logs.

The :class:`TruthSample` of the latest tick is available in-process
(``SimRobot.channel(arm).truth``); with ``--truth-log PATH`` every tick of every arm is
also written as one JSON object per line (SI units, chain order, sign convention of
:mod:`sim_server.contact`)::

    {"t": 0.004, "arm": "right", "seqno": 1, "session": 1, "sent": true,
     "wrench": [6], "q": [7], "qd": [7], "tau": [7], "q_ref": [7],
     "position": [3], "quaternion": [4], "mci": "RUNNING", "motors_on": true,
     "rapid_running": true, "converged": false}

``seqno`` is that of the EgmRobot built for the tick (``null`` when not streaming);
``sent`` is false when fault injection swallowed it (with a transport delay: when no
datagram left during the tick). ``tau`` is the true motor torque
(without sensor noise); ``q`` the true joint angles.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import IO

import numpy as np
from numpy.typing import NDArray

__all__ = ["TruthLog", "TruthSample"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TruthSample:
    """The true state of one arm at the end of one tick (chain order, SI units).

    Attributes:
        t: Simulated time [s].
        arm: ``"right"`` or ``"left"``.
        seqno: Sequence number of this tick's EgmRobot, or ``None`` if not streaming.
        session: Session counter (1 for the first session, 0 before any).
        sent: The EgmRobot left the simulator (not dropped by fault injection).
        wrench: Contact wrench on the robot at tool0, world axes [N, N·m], shape (6,): the
            scripted pushes plus the obstacles' force at the end of the tick.
        q: Joint angles [rad], shape (7,).
        qd: Joint speeds [rad/s], shape (7,).
        tau: Motor torques [N·m], shape (7,).
        q_ref: Newest accepted sensor reference [rad], shape (7,).
        position: tool0 position in ``yumi_body`` [m], shape (3,).
        quaternion: tool0 orientation (w, x, y, z), shape (4,).
        mci: ``"RUNNING"``, ``"STOPPED"`` or ``"ERROR"``.
        motors_on: Motor state.
        rapid_running: RAPID execution state.
        converged: ``mciConvergenceMet``.
    """

    t: float
    arm: str
    seqno: int | None
    session: int
    sent: bool
    wrench: FloatArray
    q: FloatArray
    qd: FloatArray
    tau: FloatArray
    q_ref: FloatArray
    position: FloatArray
    quaternion: FloatArray
    mci: str
    motors_on: bool
    rapid_running: bool
    converged: bool


def _row(sample: TruthSample) -> dict[str, object]:
    return {
        "t": round(sample.t, 9),
        "arm": sample.arm,
        "seqno": sample.seqno,
        "session": sample.session,
        "sent": sample.sent,
        "wrench": sample.wrench.tolist(),
        "q": sample.q.tolist(),
        "qd": sample.qd.tolist(),
        "tau": sample.tau.tolist(),
        "q_ref": sample.q_ref.tolist(),
        "position": sample.position.tolist(),
        "quaternion": sample.quaternion.tolist(),
        "mci": sample.mci,
        "motors_on": sample.motors_on,
        "rapid_running": sample.rapid_running,
        "converged": sample.converged,
    }


class TruthLog:
    """JSON-lines writer of :class:`TruthSample` rows (buffered; flushed once a second).

    Args:
        path: Output file (overwritten).
    """

    def __init__(self, path: str) -> None:
        self._file: IO[str] = open(path, "w", encoding="utf-8")  # noqa: SIM115
        self._rows = 0

    def write(self, sample: TruthSample) -> None:
        """Append one row."""
        self._file.write(json.dumps(_row(sample)) + "\n")
        self._rows += 1
        if self._rows % 500 == 0:
            self._file.flush()

    def close(self) -> None:
        """Flush and close the file."""
        if not self._file.closed:
            self._file.close()
