"""The figures behind the design choices that comments in the code mention, in process.

Codec (``egm_dmp/egm/codec.py``), on a realistic ``EgmRobot`` of a YuMi arm (feedback
and planned joints and poses, clocks, states, a 7-value ``torqueRef``):

* ``fresh`` vs ``reused``: time per parse and resident-memory growth over the run,
  parsing each datagram into a new message (``EgmRobot.FromString``, what
  :class:`egm_dmp.egm.codec.RobotDecoder` does) or into one reused message
  (``ParseFromString``);
* ``decode``: one whole :meth:`RobotDecoder.decode` (parse, validate, convert);
* ``enum``: ``MotorState(value)`` against indexing a tuple of the members;
* ``record``: building the 18-field :class:`RobotMessage` named tuple against a frozen
  dataclass with the same fields;
* ``python backend``: the parse time with ``PROTOCOL_BUFFERS_PYTHON_IMPLEMENTATION=python``
  (measured in a child process, since the backend is fixed at import).

DMP and IK:

* ``forcing``: the six forcing-term averages A(x) from the 50 Gaussians with NumPy
  (``Basis.weighted_average`` twice) against the :class:`PhaseTable` interpolation;
* ``gram``: the ridge fit's Gram matrix ``Fᵀ (w F)`` for 1000 samples × 50 Gaussians with
  a strided ``features.T`` against a contiguous copy (what ``learn`` does);
* ``eigen``: σ_min and the damped solve of ``ik_step`` on a 6×6 Gram matrix through
  eigenpy against numpy.linalg (``eigvalsh`` + ``cholesky`` + two triangular solves
  via ``solve``);
* ``floats``: the integration, speed scaling and limit clamps of ``ik_step`` for seven
  joints on Python floats (as the code does) against the same with NumPy ufuncs.

Figures go to ``docs/benchmarks.md``. Usage::

    python scripts/bench_choices.py [--calls 200000]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import subprocess
import sys
import timeit

import eigenpy
import numpy as np

from egm_dmp.dmp.primitive import learn
from egm_dmp.egm import egm_pb2
from egm_dmp.egm.codec import MotorState, RobotDecoder, RobotMessage
from egm_dmp.offline.demos import synthetic_demo


def _rss_kib() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def _sample_bytes() -> bytes:
    msg = egm_pb2.EgmRobot()
    msg.header.seqno = 12345
    msg.header.tm = 678910
    msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    for part in (msg.feedBack, msg.planned):
        part.joints.joints.extend([10.0, -20.0, 30.0, 40.0, -50.0, 60.0])
        part.externalJoints.joints.append(-135.0)
        part.cartesian.pos.x, part.cartesian.pos.y, part.cartesian.pos.z = 400.0, -50.0, 300.0
        orient = part.cartesian.orient
        orient.u0, orient.u1, orient.u2, orient.u3 = 0.5, 0.5, 0.5, 0.5
        part.cartesian.euler.x, part.cartesian.euler.y, part.cartesian.euler.z = 90.0, 0.0, 90.0
        part.time.sec, part.time.usec = 1_700_000_000, 4000
    msg.motorState.state = egm_pb2.EgmMotorState.MOTORS_ON
    msg.mciState.state = egm_pb2.EgmMCIState.MCI_RUNNING
    msg.rapidExecState.state = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
    msg.mciConvergenceMet = False
    msg.utilizationRate = 12.5
    msg.torqueRef.joints.extend([0.5, -1.0, 0.25, 0.1, -0.2, 0.05, 0.01])
    return msg.SerializeToString()


def _per_call_us(stmt: object, calls: int) -> float:
    return min(timeit.repeat(stmt, number=calls, repeat=3)) / calls * 1e6  # type: ignore[arg-type]


def _python_backend_us(data: bytes, calls: int) -> float:
    # The codec refuses this backend; the child imports only the generated module.
    code = (
        "import timeit; from egm_dmp.egm import egm_pb2; "
        f"data = bytes.fromhex({data.hex()!r}); "
        f"print(min(timeit.repeat(lambda: egm_pb2.EgmRobot.FromString(data), number={calls}, "
        f"repeat=3)) / {calls} * 1e6)"
    )
    env = dict(os.environ, PROTOCOL_BUFFERS_PYTHON_IMPLEMENTATION="python")
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True
    )
    return float(out.stdout.strip())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200_000)
    args = parser.parse_args()
    calls: int = args.calls
    data = _sample_bytes()
    print(f"EgmRobot sample: {len(data)} bytes, {calls} calls per figure")

    before = _rss_kib()
    fresh_us = _per_call_us(lambda: egm_pb2.EgmRobot.FromString(data), calls)
    fresh_growth = _rss_kib() - before
    reused = egm_pb2.EgmRobot()
    before = _rss_kib()
    reused_us = _per_call_us(lambda: reused.ParseFromString(data), calls)
    reused_growth = _rss_kib() - before
    parses = 3 * calls  # timeit.repeat's three rounds
    for name, per_call, growth in (
        ("fresh ", fresh_us, fresh_growth),
        ("reused", reused_us, reused_growth),
    ):
        print(
            f"{name}  parse {per_call:7.2f} µs/call   RSS growth {growth / 1024:8.1f} MiB "
            f"({growth * 1024 / parses:6.0f} bytes per parse)"
        )

    decoder = RobotDecoder(7)
    print(f"decode        {_per_call_us(lambda: decoder.decode(data), calls):7.2f} µs/call")

    members = tuple(MotorState)
    enum_us = _per_call_us(lambda: MotorState(1), calls)
    index_us = _per_call_us(lambda: members[1], calls)
    print(f"enum    MotorState(1) {enum_us:5.3f} µs   tuple index {index_us:5.3f} µs")

    fields = RobotMessage._fields
    frozen = dataclasses.make_dataclass("FrozenMessage", fields, frozen=True, slots=True)
    values = decoder.decode(data)
    tuple_us = _per_call_us(lambda: RobotMessage(*values), calls)
    dataclass_us = _per_call_us(lambda: frozen(*values), calls)
    print(f"record  named tuple {tuple_us:5.3f} µs   frozen dataclass {dataclass_us:5.3f} µs")

    python_us = _python_backend_us(data, max(calls // 20, 1000))
    print(f"python backend parse {python_us:7.2f} µs/call ({python_us / fresh_us:.0f}× upb)")

    _dmp_and_ik(max(calls // 10, 1000))


def _dmp_and_ik(calls: int) -> None:
    params = learn(*synthetic_demo(1.2 * math.pi))
    basis, table, x = params.basis, params.phase_table, 0.3
    numpy_us = _per_call_us(
        lambda: (
            basis.weighted_average(x, params.weights_position),
            basis.weighted_average(x, params.weights_orientation),
        ),
        calls,
    )
    table_us = _per_call_us(lambda: table.evaluate(x), calls)
    print(f"forcing NumPy Gaussians {numpy_us:6.2f} µs   PhaseTable {table_us:6.2f} µs")

    rng = np.random.default_rng(0)
    features = rng.random((1000, 50))
    weighted = features * rng.random(1000)[:, None]
    strided_us = _per_call_us(lambda: features.T @ weighted, max(calls // 100, 10))
    contiguous_us = _per_call_us(
        lambda: np.ascontiguousarray(features.T) @ weighted, max(calls // 100, 10)
    )
    print(f"gram    strided {strided_us:8.1f} µs   contiguous {contiguous_us:8.1f} µs")

    jac = rng.standard_normal((6, 7))
    gram = jac @ jac.T
    rhs = rng.standard_normal(6)
    only_values = eigenpy.DecompositionOptions.EigenvaluesOnly

    def with_eigen() -> object:
        eigenpy.SelfAdjointEigenSolver(gram, only_values).eigenvalues()
        return eigenpy.LLT(gram).solve(rhs)

    def with_numpy() -> object:
        np.linalg.eigvalsh(gram)
        np.linalg.cholesky(gram)
        return np.linalg.solve(gram, rhs)

    eigen_us = _per_call_us(with_eigen, calls)
    linalg_us = _per_call_us(with_numpy, calls)
    print(f"eigen   eigenpy {eigen_us:6.2f} µs   numpy.linalg {linalg_us:6.2f} µs")

    qd, qdd, dt = rng.standard_normal(7), rng.standard_normal(7), 0.004
    q = rng.uniform(-1.0, 1.0, 7)
    lower, upper, limit = np.full(7, -1.0), np.full(7, 1.0), np.full(7, 3.0)
    margin = 0.01

    def on_floats() -> object:
        # The integration and clamps of ik_step, joint by joint.
        q_list, qd_list, qdd_list = q.tolist(), qd.tolist(), qdd.tolist()
        qd_new = [vel + acc * dt for vel, acc in zip(qd_list, qdd_list, strict=True)]
        ratio = max([abs(vel) / lim for vel, lim in zip(qd_new, limit.tolist(), strict=True)])
        if ratio > 1.0:
            qd_new = [vel / ratio for vel in qd_new]
        q_new = [pos + vel * dt for pos, vel in zip(q_list, qd_new, strict=True)]
        low, high = lower.tolist(), upper.tolist()
        for i in range(7):
            new, old = q_new[i], q_list[i]
            lo, hi = low[i] + margin, high[i] - margin
            if new < lo and new < old:
                q_new[i], qd_new[i] = (lo if lo < old else old), 0.0
            elif new > hi and new > old:
                q_new[i], qd_new[i] = (hi if hi > old else old), 0.0
        return np.array(q_new), np.array(qd_new)

    def on_arrays() -> object:
        # The same with NumPy ufuncs.
        qd_new = qd + qdd * dt
        ratio = float(np.max(np.abs(qd_new) / limit))
        if ratio > 1.0:
            qd_new = qd_new / ratio
        q_new = q + qd_new * dt
        lo = np.minimum(lower + margin, q)
        hi = np.maximum(upper - margin, q)
        clamped = np.clip(q_new, lo, hi)
        qd_new[clamped != q_new] = 0.0
        return clamped, qd_new

    floats_us = _per_call_us(on_floats, calls)
    arrays_us = _per_call_us(on_arrays, calls)
    print(f"floats  Python floats {floats_us:6.2f} µs   NumPy ufuncs {arrays_us:6.2f} µs")


if __name__ == "__main__":
    main()
