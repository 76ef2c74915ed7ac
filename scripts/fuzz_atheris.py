"""Coverage-guided fuzzing of RobotDecoder.decode with atheris (libFuzzer).

The only property: whatever the bytes, ``decode`` returns a RobotMessage or raises
:class:`~egm_dmp.errors.ProtocolError` with a documented reason; an accepted message
is finite and its quaternions are unit. Any other exception is a crash that libFuzzer
reports with the input that caused it.

Usage (libFuzzer flags pass through; a seed corpus of valid messages is built in)::

    python scripts/fuzz_atheris.py -atheris_runs=200000
    python scripts/fuzz_atheris.py -max_total_time=60 CORPUS_DIR
"""

from __future__ import annotations

import math
import sys

import atheris
import numpy as np

with atheris.instrument_imports():
    from egm_dmp.egm import codec, egm_pb2
    from egm_dmp.errors import ProtocolError

DECODER = codec.RobotDecoder(7)
REASONS = codec.PROTOCOL_ERROR_REASONS


def _seed() -> bytes:
    """A complete, valid EgmRobot (feedBack and planned with poses, torques, states)."""
    msg = egm_pb2.EgmRobot()
    msg.header.seqno, msg.header.tm = 7, 28
    msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    for part in (msg.feedBack, msg.planned):
        part.joints.joints.extend([0.0, -130.0, 30.0, 0.0, 40.0, 0.0])
        part.externalJoints.joints.append(135.0)
        part.cartesian.pos.x, part.cartesian.pos.y, part.cartesian.pos.z = 300.0, -200.0, 250.0
        o = part.cartesian.orient
        o.u0, o.u1, o.u2, o.u3 = 0.0, 1.0, 0.0, 0.0
        part.cartesian.euler.x, part.cartesian.euler.y, part.cartesian.euler.z = 180.0, 0, 0
        part.time.sec, part.time.usec = 1, 2
    msg.motorState.state = egm_pb2.EgmMotorState.MOTORS_ON
    msg.mciState.state = egm_pb2.EgmMCIState.MCI_RUNNING
    msg.rapidExecState.state = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
    msg.torqueRef.joints.extend([0.1] * 7)
    msg.measuredForce.fcActive = False
    msg.measuredForce.force.extend([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    msg.utilizationRate = 10.0
    return msg.SerializeToString()


SEED = _seed()


def test_one_input(data: bytes) -> None:
    """libFuzzer entry: half the inputs are raw, half are the seed with a spliced tail."""
    if data[:1] == b"\x00":
        data = SEED[: len(data) % (len(SEED) + 1)] + data[1:]
    try:
        msg = DECODER.decode(data)
    except ProtocolError as exc:
        if exc.reason not in REASONS:
            raise AssertionError(f"undocumented reason {exc.reason!r}") from exc
        return
    if not np.isfinite(msg.q).all():
        raise AssertionError("accepted non-finite joints")
    for arr in (msg.q_planned, msg.torques, msg.measured_force):
        if arr is not None and not np.isfinite(arr).all():
            raise AssertionError("accepted a non-finite optional field")
    for pose in (msg.pose, msg.pose_planned):
        if pose is not None and abs(float(np.linalg.norm(pose.quaternion)) - 1.0) > 1e-12:
            raise AssertionError("accepted a non-unit quaternion")
    if msg.utilization_rate is not None and not math.isfinite(msg.utilization_rate):
        raise AssertionError("accepted a non-finite utilizationRate")


def main() -> None:
    atheris.Setup(sys.argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
