"""The writer process's feed to the ROS 2 bridge: one datagram per record, and a bridge
that is absent or never reads costs the recording nothing."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import numpy as np
import pytest

from egm_dmp.control.telemetry import LAYOUT
from egm_dmp.record.reader import read_session
from egm_dmp.record.recorder import Level, SessionRecorder

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(60)]
N = 2000


def _record(path: Path, feed: tuple[str, int]) -> None:
    rec = SessionRecorder(path, ros_feed=feed, capacity=4096)
    t0 = time.monotonic_ns()
    v = LAYOUT.new_buffer()
    rec.record_event(t0, Level.INFO, "hello")
    for i in range(N):
        v[LAYOUT.index("cycle")] = i
        rec.record_cycle(t0 + 4_000_000 * i, b"", b"", v)
        if i % 500 == 0:
            time.sleep(0.01)
    stats = rec.close()
    assert stats.dropped == 0 and stats.lost == 0


def test_each_record_is_one_datagram_with_the_telemetry(tmp_path: Path) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sock.bind(("127.0.0.1", 0))
    _record(tmp_path / "s.mcap", sock.getsockname())
    sock.settimeout(0.5)
    cycles, events = [], []
    try:
        while True:
            data = sock.recv(65536)
            (cycles if data[:1] == b"C" else events).append(data)
    except TimeoutError:
        pass
    sock.close()
    assert len(events) == 1 and b"hello" in events[0]
    assert len(cycles) == N
    rows = np.array([np.frombuffer(c, dtype=np.float64, offset=1) for c in cycles])
    assert np.array_equal(rows[:, LAYOUT.index("cycle")], np.arange(N))


def test_an_absent_or_stuck_bridge_loses_nothing_of_the_log(tmp_path: Path) -> None:
    stuck = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # full at once, never read
    stuck.bind(("127.0.0.1", 0))
    absent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    absent.bind(("127.0.0.1", 0))
    gone = absent.getsockname()
    absent.close()  # nobody listens there
    for name, feed in (("stuck", stuck.getsockname()), ("absent", gone)):
        _record(tmp_path / f"{name}.mcap", feed)
        assert len(read_session(tmp_path / f"{name}.mcap").telemetry["right"]) == N
    stuck.close()
