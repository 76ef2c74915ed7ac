"""Hostile and malformed input on the daemon's port: `egm-dmp run` as a subprocess,
a robot on 127.0.0.1 that sends garbage from its own address between valid messages,
and a flood from a second process.

What is asserted: every hostile datagram is counted by reason (summary and
MCAP events) and rejected with a rate-limited line on stderr that names the reason; the
daemon survives and exits 0; no reply is ever computed from a bad datagram (each reply
holds exactly the joints of a valid message, never the poison joints the hostile ones
carry, and the reply count equals the valid count); valid traffic keeps one reply per
message.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hostile_robot import (
    EXPECTED_REASON,
    RobotPeer,
    drive,
    free_port,
    garbage_stream,
    start_daemon,
    stop_daemon,
)

from egm_dmp.record.reader import read_session

pytestmark = pytest.mark.timeout(90)

TESTS = Path(__file__).resolve().parents[1] / "support"
_REJECTION_KIND = 2
_LINE = re.compile(
    r"rejected datagram from [\d.]+:\d+ \((\d+) bytes\): (\w+): (.+) \[(\d+) so far\]"
)


def _rejection_lines(stderr: str) -> list[tuple[str, int]]:
    return [(m.group(2), int(m.group(4))) for m in _LINE.finditer(stderr)]


def test_every_hostile_class_is_counted_rejected_and_never_answered(tmp_path: Path) -> None:
    port = free_port()
    robot = RobotPeer()
    log = tmp_path / "hostile.mcap"
    daemon = start_daemon(port, f"127.0.0.1:{robot.address[1]}", str(log))
    seconds = 3.0
    try:
        traffic = drive(
            robot,
            ("127.0.0.1", port),
            seconds,
            garbage=garbage_stream(11),
            per_cycle=6,
            burst_every=10,
        )
    finally:
        rc, summary, stderr = stop_daemon(daemon)
        robot.close()
    assert rc == 0, stderr
    # One reply per valid message, each holding that message's joints (hold-only daemon).
    assert traffic.unanswered == 0
    assert traffic.replies == traffic.valid
    assert traffic.wrong_content == 0 and traffic.poison == 0
    rejections: dict[str, int] = summary["rejections"]["right"]
    transport: dict[str, int] = summary["transport"]["right"]
    assert summary["replies"]["right"] == traffic.valid

    # Counted by reason: every kind with a known reason is at least that often there,
    # and the total is exactly the hostile count (none slipped through, none lost).
    sent = traffic.hostile
    assert transport["oversized"] == sent["oversized"] > 0
    assert sum(rejections.values()) == sum(sent.values()) - sent["oversized"]
    for kind, count in sent.items():
        reason = EXPECTED_REASON[kind]
        if reason is not None and reason != "oversized":
            expected = sum(n for k, n in sent.items() if EXPECTED_REASON[k] == reason)
            assert rejections.get(reason, 0) >= expected >= count, (reason, rejections)
    assert set(rejections) >= {"parse", "wrong_type", "missing", "joint_count", "not_finite"}
    assert "bad_quaternion" in rejections

    # Rate-limited lines that say why: ≤ 1 per second per reason, each naming the reason
    # and a running count, at least one per reason seen.
    lines = _rejection_lines(stderr)
    per_reason = Counter(reason for reason, _ in lines)
    assert set(per_reason) == set(rejections)
    for reason, n in per_reason.items():
        assert n <= math.ceil(seconds) + 1, (reason, n)
    # The same events are in the MCAP log, with their times: ≥ 1 s apart per reason.
    events = [e for e in read_session(log).events if e.kind == _REJECTION_KIND]
    times: dict[str, list[int]] = {}
    for event in events:
        match = _LINE.search(event.text)
        if match:
            times.setdefault(match.group(2), []).append(event.log_time_ns)
    assert set(times) == set(rejections)
    for reason, stamps in times.items():
        gaps = np.diff(stamps) * 1e-9
        assert (gaps >= 0.999).all(), (reason, gaps)
    last_count = {reason: count for reason, count in lines}
    for reason, count in last_count.items():
        assert count <= rejections[reason]


def test_flood_of_garbage_does_not_cost_a_cycle(tmp_path: Path) -> None:
    """5 000 garbage datagrams per second from another process on the robot's IP while
    the robot runs at 250 Hz: every valid message answered, none of the garbage."""
    port = free_port()
    daemon = start_daemon(port, "127.0.0.1")  # IP filter only: the flood passes it
    robot = RobotPeer()
    count, rate = 12_500, 5000.0
    flood = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"import sys; sys.path.insert(0, {str(TESTS)!r}); "
            "from hostile_robot import flood_main; flood_main(sys.argv[1:])",
            str(port),
            str(count),
            str(rate),
            "3",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(0.2)
        traffic = drive(robot, ("127.0.0.1", port), 2.5)
        flood_out, _ = flood.communicate(timeout=30)
    finally:
        rc, summary, stderr = stop_daemon(daemon)
        robot.close()
        if flood.poll() is None:
            flood.kill()
    report = json.loads(flood_out)
    assert rc == 0, stderr
    assert report["sent"] == count and report["seconds"] < 4.0
    assert report["replies"] == 0
    assert traffic.unanswered == 0 and traffic.replies == traffic.valid
    assert traffic.wrong_content == 0 and traffic.poison == 0
    rejections: dict[str, int] = summary["rejections"]["right"]
    transport: dict[str, int] = summary["transport"]["right"]
    # Nothing is lost in the kernel at this rate: every garbage datagram was judged.
    assert sum(rejections.values()) + transport["oversized"] == count
    lat = np.array(traffic.latencies) * 1e3
    late = int((lat > 4.0).sum())
    print(
        f"flood {count} at {rate:.0f}/s: {traffic.valid} valid, latency p50 "
        f"{np.median(lat):.2f} ms p99 {np.percentile(lat, 99):.2f} max {lat.max():.2f}, "
        f"late {late}"
    )
    # "No missed cycle": every reply arrives before the robot's next 4 ms tick, bar
    # scheduling outliers of this shared 2-core VM (three processes on two cores).
    assert late <= max(2, traffic.valid // 100), lat.max()


_DROP_LINE = re.compile(r"dropped (\d+) datagram\(s\) \(foreign (\d+), oversized (\d+)")


def test_transport_drop_lines_are_rate_limited_too() -> None:
    """Oversized and foreign datagrams (dropped in the transport, before the codec) get
    the same ≤ 1 line per second as the codec's rejections."""
    port = free_port()
    robot = RobotPeer()
    intruder = RobotPeer()
    daemon = start_daemon(port, f"127.0.0.1:{robot.address[1]}")
    seconds = 3.0
    garbage = ((kind, data) for kind, data in garbage_stream(2, oversized_every=1))
    oversized_only = ((k, d) for k, d in garbage if k == "oversized")
    try:
        traffic = drive(
            robot,
            ("127.0.0.1", port),
            seconds,
            garbage=oversized_only,
            per_cycle=1,
            intruder=intruder,
        )
    finally:
        rc, summary, stderr = stop_daemon(daemon)
        robot.close()
        intruder.close()
    assert rc == 0 and traffic.unanswered == 0 and traffic.poison == 0
    transport = summary["transport"]["right"]
    assert transport["oversized"] == traffic.hostile["oversized"]
    assert transport["foreign"] == traffic.intruder_sent
    drops = _DROP_LINE.findall(stderr)
    assert drops, stderr
    assert len(drops) <= math.ceil(seconds) + 1, len(drops)
