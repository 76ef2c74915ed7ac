"""Fuzz soak of the robot-side input: ≥ 100 000 inputs through the codec and ≥ 100 000
through the socket of a running ``egm-dmp run``. Not a CI test.

Codec phase: random bytes, truncations, mutations (bit flips, byte overwrites,
insertions, deletions, splices), the structured hostile classes, sensor-side messages
and oversized datagrams go through :class:`RobotDecoder`. Only ProtocolError may come
out; each verdict must equal the independent oracle of ``tests/hostile_robot.py``;
every accepted message must be finite, unit-quaternion and equal to its wire values.

Socket phase: a hold-only daemon bound to 127.0.0.1 serves one robot (``--robot
127.0.0.1:PORT``). The robot sends ``--per-cycle`` garbage datagrams from its own
address before each valid message (250 Hz pacing is off: the next cycle starts when
the reply has arrived). Afterwards the daemon's summary must count every garbage
datagram as rejected (codec reason or transport ``oversized``), and the robot must
have received exactly one reply per valid message, holding that message's joints.

Usage::

    python scripts/fuzz_soak.py [--codec 100000] [--socket 100000] [--per-cycle 50]
                                [--seed 1]

Exit code 0 when every check holds, 1 otherwise; the counts are printed either way.
"""

from __future__ import annotations

import argparse
import random
import shlex
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "support"))

from hostile_robot import (
    Q_HOME,
    Q_POISON,
    RobotPeer,
    chain_from_sensor,
    free_port,
    garbage_stream,
    mutated,
    oracle_accepts,
    oversized,
    random_bytes,
    robot_bytes,
    start_daemon,
    stop_daemon,
    structured_hostile,
    truncated,
    wrong_message_types,
)

from egm_dmp.egm import egm_pb2
from egm_dmp.egm.codec import RobotDecoder, RobotMessage
from egm_dmp.errors import ProtocolError


def _accepted_ok(msg: RobotMessage, data: bytes) -> bool:
    raw = egm_pb2.EgmRobot()
    raw.ParseFromString(data)
    j = list(raw.feedBack.joints.joints)
    e = raw.feedBack.externalJoints.joints[0]
    expected = np.radians([j[0], j[1], e, j[2], j[3], j[4], j[5]])
    ok = bool(np.array_equal(msg.q, expected)) and msg.seqno == raw.header.seqno
    for arr in (msg.q_planned, msg.torques, msg.measured_force):
        ok &= arr is None or bool(np.isfinite(arr).all())
    for pose in (msg.pose, msg.pose_planned):
        if pose is not None:
            ok &= bool(np.isfinite(pose.position).all())
            ok &= abs(float(np.linalg.norm(pose.quaternion)) - 1.0) < 1e-12
    return ok


def codec_phase(n: int, seed: int) -> bool:
    """Feed ``n`` inputs to the decoder; print counts; True if every check held."""
    rng = random.Random(seed)
    decoder = RobotDecoder(7)
    kinds: Counter[str] = Counter()
    reasons: Counter[str] = Counter()
    failures: list[str] = []
    structured = [data for _, data in structured_hostile(1, 2.0)]
    wrong = wrong_message_types(rng)
    start = time.perf_counter()
    for i in range(n):
        valid = robot_bytes(rng.randrange(1 << 32), Q_HOME, rng.uniform(0, 1e5))
        pick = i % 10
        if pick < 2:
            kind, data = "random", random_bytes(rng, 600)
        elif pick < 3:
            kind, data = "truncated", truncated(rng, valid)
        elif pick < 8:
            kind, data = "mutated", mutated(rng, valid)
        elif pick < 9:
            kind, data = "structured", mutated(rng, rng.choice(structured))
        elif i % 100 == 99:
            kind, data = "oversized", oversized(rng, valid)
        else:
            kind, data = "wrong_message", rng.choice(wrong)
        kinds[kind] += 1
        try:
            msg = decoder.decode(data)
        except ProtocolError as exc:
            reasons[exc.reason] += 1
            if oracle_accepts(data):
                failures.append(f"rejected ({exc.reason}) but valid: {data.hex()}")
            continue
        except Exception as exc:  # the one thing that must never happen
            failures.append(f"{type(exc).__name__} escaped: {exc}: {data.hex()}")
            continue
        reasons["<accepted>"] += 1
        if not oracle_accepts(data):
            failures.append(f"accepted but invalid: {data.hex()}")
        elif not _accepted_ok(msg, data):
            failures.append(f"accepted with wrong values: {data.hex()}")
    elapsed = time.perf_counter() - start
    print(f"codec: {n} inputs in {elapsed:.1f} s ({n / elapsed:,.0f}/s), seed {seed}")
    print(f"  by kind:    {dict(sorted(kinds.items()))}")
    print(f"  by verdict: {dict(sorted(reasons.items()))}")
    print(f"  failures:   {len(failures)}")
    for line in failures[:10]:
        print(f"    {line[:300]}")
    return not failures


def socket_phase(n: int, per_cycle: int, seed: int) -> bool:
    """Send ``n`` garbage datagrams to a running daemon; True if every check held."""
    port = free_port()
    robot = RobotPeer()
    daemon = start_daemon(port, f"127.0.0.1:{robot.address[1]}")
    garbage = garbage_stream(seed)
    target = ("127.0.0.1", port)
    kinds: Counter[str] = Counter()
    valid = replies = unanswered = wrong = poison = 0
    sent = 0
    latencies: list[float] = []
    start = time.perf_counter()
    try:
        k = 0
        while sent < n:
            for _ in range(min(per_cycle, n - sent)):
                kind, data = next(garbage)
                kinds[kind] += 1
                robot.send(data, target)
                sent += 1
            q = Q_HOME + 0.01 * np.sin(k / 40.0)
            robot.send(robot_bytes(k, q, 0.004 * k), target)
            t_sent = time.perf_counter()
            valid += 1
            k += 1
            reply = robot.receive(2.0)
            if reply is None:
                unanswered += 1
                continue
            latencies.append(time.perf_counter() - t_sent)
            replies += 1
            got = chain_from_sensor(reply)
            poison += bool(np.max(np.abs(got - Q_POISON)) < 1e-6)
            wrong += bool(np.max(np.abs(got - q)) > 1e-9)
        replies += len(robot.drain(0.3))
    finally:
        elapsed = time.perf_counter() - start
        rc, summary, stderr = stop_daemon(daemon)
        robot.close()
    rejections = summary.get("rejections", {}).get("right", {})
    transport = summary.get("transport", {}).get("right", {})
    judged = sum(rejections.values()) + transport.get("oversized", 0)
    lat = np.array(latencies) * 1e3
    lines = sum("rejected datagram" in line for line in stderr.splitlines())
    print(f"socket: {sent} garbage + {valid} valid datagrams in {elapsed:.1f} s, seed {seed}")
    print(f"  garbage by kind:      {dict(sorted(kinds.items()))}")
    print(f"  daemon rejections:    {dict(sorted(rejections.items()))}")
    print(f"  transport oversized:  {transport.get('oversized', 0)}")
    print(f"  judged / sent:        {judged} / {sent}")
    print(f"  replies / valid:      {replies} / {valid} (unanswered {unanswered})")
    print(f"  wrong content {wrong}, poison {poison}, daemon exit code {rc}")
    print(f"  rejection log lines:  {lines} over {elapsed:.1f} s")
    if len(lat):
        print(
            f"  reply latency ms:     p50 {np.median(lat):.2f} p99 {np.percentile(lat, 99):.2f}"
            f" max {lat.max():.2f}"
        )
    return (
        rc == 0
        and judged == sent
        and replies == valid
        and unanswered == 0
        and wrong == 0
        and poison == 0
        and summary.get("replies", {}).get("right") == valid
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--codec", type=int, default=100_000, help="inputs through the codec")
    parser.add_argument("--socket", type=int, default=100_000, help="garbage through the socket")
    parser.add_argument("--per-cycle", type=int, default=50, help="garbage per valid message")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    print("command:", shlex.join([sys.executable, *sys.argv]))
    ok = True
    if args.codec > 0:
        ok &= codec_phase(args.codec, args.seed)
    if args.socket > 0:
        ok &= socket_phase(args.socket, args.per_cycle, args.seed)
    print("result:", "PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
