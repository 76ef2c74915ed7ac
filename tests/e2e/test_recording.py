"""Tests of the MCAP session recorder: real writer processes, real files, no mocks.

Files are read back with ``mcap.reader.make_reader`` and the protobuf
``DecoderFactory``; faults are real (SIGKILL, SIGSTOP, a missing directory,
``/dev/full``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.egm import egm_pb2
from egm_dmp.errors import ConfigError
from egm_dmp.record.logschema import egm_dmp_log_pb2 as logpb
from egm_dmp.record.reader import read_session, recover
from egm_dmp.record.recorder import EventKind, Level, SessionRecorder

pytestmark = pytest.mark.timeout(60)


def robot_bytes(seqno: int, rng: np.random.Generator) -> bytes:
    """A realistic EgmRobot datagram (as the simulator builds it: ABB units)."""
    msg = egm_pb2.EgmRobot()
    msg.header.seqno = seqno
    msg.header.tm = 4 * seqno
    msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_DATA
    joints = rng.uniform(-90.0, 90.0, 7)
    msg.feedBack.joints.joints.extend(joints[:6].tolist())
    msg.feedBack.externalJoints.joints.append(float(joints[6]))
    pose = msg.feedBack.cartesian
    pose.pos.x, pose.pos.y, pose.pos.z = rng.uniform(-500.0, 500.0, 3).tolist()
    pose.orient.u0, pose.orient.u1, pose.orient.u2, pose.orient.u3 = 1.0, 0.0, 0.0, 0.0
    msg.feedBack.time.sec = seqno // 250
    msg.feedBack.time.usec = (seqno % 250) * 4000
    msg.planned.joints.joints.extend(joints[:6].tolist())
    msg.motorState.state = egm_pb2.EgmMotorState.MOTORS_ON
    msg.mciState.state = egm_pb2.EgmMCIState.MCI_RUNNING
    msg.rapidExecState.state = egm_pb2.EgmRapidCtrlExecState.RAPID_RUNNING
    data: bytes = msg.SerializeToString()
    return data


def sensor_bytes(seqno: int) -> bytes:
    msg = egm_pb2.EgmSensor()
    msg.header.seqno = seqno
    msg.header.mtype = egm_pb2.EgmHeader.MSGTYPE_CORRECTION
    msg.planned.joints.joints.extend([0.1 * seqno] * 6)
    data: bytes = msg.SerializeToString()
    return data


def telemetry(cycle: int, arm: int, rng: np.random.Generator) -> npt.NDArray[np.float64]:
    v = LAYOUT.new_buffer()
    v[:] = rng.normal(size=LAYOUT.size)
    v[LAYOUT.index("cycle")] = cycle
    v[LAYOUT.index("arm")] = arm
    v[LAYOUT.index("seqno")] = cycle
    v[LAYOUT.index("mode")] = Mode.RUNNING
    for name in ("q_a", "q_c"):
        q = rng.normal(size=4)
        v[LAYOUT.slice(name)] = q / np.linalg.norm(q)
    for name in ("contact", "saturated", "near_singular", "kernels_compiled"):
        v[LAYOUT.index(name)] = float(cycle % 2)
    for name in ("rejected_count", "late_count", "watchdog_count", "kernel_fallbacks"):
        v[LAYOUT.index(name)] = cycle
    v[LAYOUT.index("limit_bound")] = cycle % 3  # which limit binds: 0, 1 or 2
    return v


def test_layout_matches_the_log_schema() -> None:
    fields = logpb.CycleTelemetry.DESCRIPTOR.fields_by_name
    for f in LAYOUT.fields:
        assert f.name in fields, f"layout field {f.name} missing from egm_dmp_log.proto"
        assert fields[f.name].is_repeated == (f.size > 1), f.name
    assert len(LAYOUT.names) == len(fields)
    assert {m.name: int(m) for m in Mode} == {
        v.name.removeprefix("MODE_"): v.number for v in logpb.Mode.DESCRIPTOR.values
    }
    levels = logpb.Event.Level.DESCRIPTOR.values_by_name
    for level in Level:
        assert levels[f"LEVEL_{level.name}"].number == level
        assert int(Log.Level.Value(level.name)) == int(level)
    kinds = logpb.Event.Kind.DESCRIPTOR.values_by_name
    assert {k.name: int(k) for k in EventKind} == {
        n.removeprefix("KIND_"): v.number for n, v in kinds.items()
    }
    assert LAYOUT.size == sum(f.size for f in LAYOUT.fields) == LAYOUT.new_buffer().shape[0]


def test_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    path = tmp_path / "session.mcap"
    urdf = b"<robot name='yumi'/>" * 50
    n = 400
    rec = SessionRecorder(
        path,
        metadata={"config": '{"k_c": 10000}', "dmp": '{"tau": 3.0}'},
        attachments=[("yumi.urdf", "application/xml", urdf)],
        flush_interval=0.2,
    )
    sent: dict[int, list[tuple[bytes, bytes, npt.NDArray[np.float64]]]] = {0: [], 1: []}
    t0 = time.monotonic_ns()
    for i in range(n):
        for arm in (0, 1):
            item = (robot_bytes(i, rng), sensor_bytes(i) if i % 4 else b"", telemetry(i, arm, rng))
            assert rec.record_cycle(t0 + 4_000_000 * i, *item)
            sent[arm].append(item)
        if i % 100 == 0:
            assert rec.record_event(t0 + 4_000_000 * i, Level.INFO, f"ev {i} ü", arm=0)
        if i % 50 == 0:
            time.sleep(0.01)
    rec.record_event(
        t0 + 4_000_000 * n,
        Level.WARNING,
        "running -> converged",
        kind=EventKind.MODE_CHANGE,
        mode_from=Mode.RUNNING,
        mode_to=Mode.CONVERGED,
    )
    stats = rec.close()
    assert stats.finished and stats.writer_alive is False
    assert (stats.recorded, stats.written, stats.dropped, stats.lost) == (
        2 * n + 5,
        2 * n + 5,
        0,
        0,
    )
    assert stats.last_error == ""

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        schema_of = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert schema_of["/egm/right/robot"] == "abb.egm.EgmRobot"
        assert schema_of["/egm/left/sensor"] == "abb.egm.EgmSensor"
        assert schema_of["/right/telemetry"] == "egm_dmp.log.CycleTelemetry"
        assert schema_of["/right/tcp_pose"] == "foxglove.PoseInFrame"
        assert schema_of["/left/coupled_pose"] == "foxglove.PoseInFrame"
        assert schema_of["/tf"] == "foxglove.FrameTransforms"
        assert schema_of["/events"] == "egm_dmp.log.Event"
        assert schema_of["/log"] == "foxglove.Log"
        statistics = summary.statistics
        assert statistics is not None
        counts = {
            summary.channels[cid].topic: k for cid, k in statistics.channel_message_counts.items()
        }
        for side in ("right", "left"):
            assert counts[f"/egm/{side}/robot"] == n
            assert counts[f"/egm/{side}/sensor"] == n - n // 4
            assert counts[f"/{side}/telemetry"] == n
            assert counts[f"/{side}/tcp_pose"] == counts[f"/{side}/coupled_pose"] == n
        assert counts["/events"] == counts["/log"] == 5
        # /tf at 25 Hz over 1.6 s of log time: one per 40 ms
        assert 39 <= counts["/tf"] <= 42

        robot = [m.data for _, _, m in reader.iter_messages(topics=["/egm/right/robot"])]
        assert robot == [item[0] for item in sent[0]]
        poses = list(reader.iter_decoded_messages(topics=["/left/tcp_pose"]))
        for (_, _, message, pose), item in zip(poses, sent[1], strict=True):
            q = item[2][LAYOUT.slice("q_a")]
            o = pose.pose.orientation
            np.testing.assert_allclose([o.x, o.y, o.z, o.w], [q[1], q[2], q[3], q[0]])
            assert pose.frame_id == "yumi_base_link"
            assert message.log_time == pose.timestamp.ToNanoseconds()
        tele = [d for _, _, _, d in reader.iter_decoded_messages(topics=["/right/telemetry"])]
        assert [int(m.cycle) for m in tele] == list(range(n))
        assert tele[3].mode == logpb.MODE_RUNNING and tele[3].contact is True
        assert tele[7].watchdog_count == 7
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert metadata["session"]["config"] == '{"k_c": 10000}'
        assert metadata["versions"]["numpy"] == np.__version__
        attachments = list(reader.iter_attachments())
        assert [(a.name, a.media_type, a.data) for a in attachments] == [
            ("yumi.urdf", "application/xml", urdf)
        ]

    session = read_session(path)
    assert session.complete and session.tail_error == ""
    for arm, name in ((0, "right"), (1, "left")):
        expected = np.array([item[2] for item in sent[arm]])
        got = session.telemetry[name].data
        # float64 through protobuf doubles: exact, except the integer/bool fields
        for entry in LAYOUT.fields:
            s = LAYOUT.slice(entry.name)
            if entry.name in ("contact", "saturated", "near_singular", "kernels_compiled"):
                np.testing.assert_array_equal(got[:, s], expected[:, s] != 0)
            else:
                np.testing.assert_array_equal(got[:, s], expected[:, s], err_msg=entry.name)
    assert [e.text for e in session.events][:2] == ["ev 0 ü", "ev 100 ü"]
    last = session.events[-1]
    assert (last.kind, last.mode_from, last.mode_to) == (1, Mode.RUNNING, Mode.CONVERGED)
    assert session.recorder_stats is not None and session.recorder_stats["written"] == 2 * n + 5


def test_sigkill_of_the_writer_loses_at_most_the_last_flush(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    path = tmp_path / "killed.mcap"
    flush_interval = 0.5
    rec = SessionRecorder(path, flush_interval=flush_interval)
    pid = rec.writer_pid
    assert pid is not None
    wall: list[float] = []
    robot = robot_bytes(0, rng)
    start = time.monotonic()
    i = 0
    while time.monotonic() - start < 3.0:  # 250 Hz for 3 s
        assert rec.record_cycle(time.monotonic_ns(), robot, b"", telemetry(i, 0, rng))
        wall.append(time.monotonic())
        i += 1
        time.sleep(0.004)
    before = rec.stats()
    os.kill(pid, signal.SIGKILL)
    killed_at = time.monotonic()
    deadline = time.monotonic() + 5.0
    while rec.stats().writer_alive and time.monotonic() < deadline:
        time.sleep(0.01)
    after = rec.stats()
    assert not after.writer_alive and not after.finished
    assert "exit code -9" in after.last_error
    assert after.lost == after.recorded - after.written
    assert after.written >= before.written > 0
    # The loop keeps going: calls neither raise nor block, and losses keep counting.
    for k in range(3000):
        rec.record_cycle(time.monotonic_ns(), robot, b"", telemetry(i + k, 0, rng))
    final = rec.close(timeout=1.0)
    assert final.lost == final.recorded - final.written + (3000 - (final.recorded - i))

    fixed = tmp_path / "fixed.mcap"
    report = recover(path, fixed)
    assert not report.source_complete
    cycles = report.topic_counts.get("/right/telemetry", 0)
    assert cycles >= after.written  # every flushed record is recovered
    older = sum(1 for w in wall if w < killed_at - flush_interval - 0.5)
    assert cycles >= older  # loss bounded by one flush interval (+ margin)
    with open(fixed, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == report.messages
    session = read_session(fixed)
    assert session.complete
    np.testing.assert_array_equal(session.telemetry["right"].series("cycle"), np.arange(cycles))


@pytest.mark.parametrize("kind", ["missing_dir", "directory", "dev_full"])
def test_storage_failure_is_counted_not_raised(tmp_path: Path, kind: str) -> None:
    if kind == "dev_full" and not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    path = {
        "missing_dir": tmp_path / "no" / "such" / "dir" / "s.mcap",
        "directory": tmp_path,
        "dev_full": Path("/dev/full"),
    }[kind]
    rng = np.random.default_rng(3)
    rec = SessionRecorder(path, flush_interval=0.1)
    early = rec.stats()
    robot = robot_bytes(1, rng)
    for i in range(300):
        rec.record_cycle(time.monotonic_ns(), robot, b"", telemetry(i, 0, rng))
        rec.record_event(time.monotonic_ns(), Level.INFO, "still running")
        if i % 50 == 0:
            time.sleep(0.02)
    stats = rec.close()
    expected = {
        "missing_dir": "No such file",
        "directory": "Is a directory",
        "dev_full": "No space",
    }
    assert expected[kind] in early.last_error  # reported at start-up already
    assert expected[kind] in stats.last_error
    assert stats.recorded == 600 and stats.written == 0 and stats.dropped == 0
    assert stats.lost == 600  # every record is accounted for as lost


def test_full_ring_drops_and_counts_without_blocking(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    capacity = 2048
    rec = SessionRecorder(tmp_path / "overflow.mcap", capacity=capacity, flush_interval=0.05)
    pid = rec.writer_pid
    assert pid is not None
    robot, sensor = robot_bytes(5, rng), sensor_bytes(5)
    vectors = [telemetry(i, 0, rng) for i in range(2000 + 2500)]

    # 1. Writer draining: every call is accepted.
    normal = np.empty(2000)
    for i in range(2000):
        t = time.perf_counter_ns()
        assert rec.record_cycle(time.monotonic_ns(), robot, sensor, vectors[i])
        normal[i] = time.perf_counter_ns() - t
    deadline = time.monotonic() + 10.0
    while rec.stats().written < 2000 and time.monotonic() < deadline:
        time.sleep(0.01)

    # 2. Writer stopped (SIGSTOP): the ring fills, then records are dropped.
    os.kill(pid, signal.SIGSTOP)
    try:
        full = np.empty(2500)
        accepted = np.empty(2500, dtype=bool)
        for k in range(2500):
            t = time.perf_counter_ns()
            accepted[k] = rec.record_cycle(time.monotonic_ns(), robot, sensor, vectors[2000 + k])
            full[k] = time.perf_counter_ns() - t
    finally:
        os.kill(pid, signal.SIGCONT)
    assert accepted[:capacity].all() and not accepted[capacity:].any()
    stats = rec.close()
    assert stats.dropped == 2500 - capacity and stats.lost == 0
    assert stats.written == 2000 + capacity and stats.ring_high_water == capacity
    print(
        f"record_cycle accepted: median {np.median(normal) / 1e3:.2f} us, "
        f"max {normal.max() / 1e3:.1f} us; dropped: median "
        f"{np.median(full[capacity:]) / 1e3:.2f} us, max {full.max() / 1e3:.1f} us"
    )
    # Never blocks: with the writer stopped, a blocking call would hang here for good.
    # Generous bounds (a benchmark measures real latency): 99 % under 1 ms; the max
    # also covers preemption by other processes on a loaded 2-core CI machine.
    for durations in (normal, full):
        assert np.percentile(durations, 99) < 1e6
        assert durations.max() < 20e6
    cycles = read_session(tmp_path / "overflow.mcap").telemetry["right"].series("cycle")
    np.testing.assert_array_equal(cycles, np.arange(2000 + capacity))


def test_rejects_bad_input_and_closed_recorder(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    rec = SessionRecorder(tmp_path / "r.mcap", max_robot_bytes=512)
    v = telemetry(0, 0, rng)
    assert not rec.record_cycle(1, b"x" * 513, b"", v)
    assert not rec.record_cycle(2, b"", b"x" * 2000, v)
    assert not rec.record_cycle(3, b"", b"", v[:-1])
    assert rec.record_cycle(4, b"x" * 512, b"", v)
    stats = rec.close()
    assert (stats.rejected, stats.recorded, stats.written) == (3, 1, 1)
    assert not rec.record_cycle(5, b"", b"", v)
    assert not rec.record_event(5, Level.INFO, "after close")
    assert rec.close() == stats
    with pytest.raises(ConfigError):
        SessionRecorder(tmp_path / "x.mcap", flush_interval=0.0)
    with pytest.raises(ConfigError):
        SessionRecorder(tmp_path / "x.mcap", metadata={"config": 3})  # type: ignore[dict-item]


def test_writer_ignores_sigint_and_finishes_on_sigterm(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    path = tmp_path / "signals.mcap"
    rec = SessionRecorder(path)
    pid = rec.writer_pid
    assert pid is not None
    rec.record_cycle(time.monotonic_ns(), b"", b"", telemetry(0, 0, rng))
    os.kill(pid, signal.SIGINT)  # Ctrl-C reaches the whole process group
    time.sleep(0.3)
    assert rec.stats().writer_alive
    rec.record_cycle(time.monotonic_ns(), b"", b"", telemetry(1, 0, rng))
    time.sleep(0.1)
    os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + 10.0
    while rec.stats().writer_alive and time.monotonic() < deadline:
        time.sleep(0.02)
    stats = rec.close()
    assert stats.finished and stats.lost == 0 and stats.written == 2
    assert read_session(path).complete


_PARENT = """
import os, signal, sys, time
import numpy as np
from egm_dmp.record.recorder import SessionRecorder
from egm_dmp.control.telemetry import LAYOUT

if __name__ == "__main__":
    rec = SessionRecorder(sys.argv[1], flush_interval=0.5)
    v = LAYOUT.new_buffer()
    for i in range(500):
        v[LAYOUT.index("cycle")] = i
        rec.record_cycle(time.monotonic_ns(), b"robot", b"", v)
        time.sleep(0.002)
    print(rec.writer_pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
"""


def test_parent_sigkill_the_orphaned_writer_finishes_the_file(tmp_path: Path) -> None:
    path = tmp_path / "orphan.mcap"
    script = tmp_path / "parent.py"
    script.write_text(textwrap.dedent(_PARENT))
    proc = subprocess.run(
        [sys.executable, str(script), str(path)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert int(proc.stdout.split()[0]) > 0  # the writer had started
    deadline = time.monotonic() + 20.0
    while not read_session(path).complete and time.monotonic() < deadline:
        time.sleep(0.05)
    session = read_session(path)
    assert session.complete  # the writer saw its parent die and finished the file
    np.testing.assert_array_equal(session.telemetry["right"].series("cycle"), np.arange(500))


def test_a_logs_times_are_its_records_even_when_the_writer_flushed_before_the_first(
    tmp_path: Path,
) -> None:
    """The writer flushes several times before the loop's first record (the daemon waits
    for its robot): the log's start and duration are still those of its records, for
    ``read_session``, ``egm-dmp inspect`` and every message of the file."""
    from egm_dmp.commands.inspect import summarize

    rng = np.random.default_rng(5)
    path = tmp_path / "late.mcap"
    rec = SessionRecorder(path, flush_interval=0.02)
    deadline = time.monotonic() + 5.0
    while rec.stats().flushes < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rec.stats().flushes >= 3  # flushed before there was anything to write
    t0 = time.monotonic_ns()
    n, period = 50, 4_000_000
    for i in range(n):
        assert rec.record_cycle(t0 + i * period, robot_bytes(i, rng), b"", telemetry(i, 0, rng))
        time.sleep(0.004)  # let flushes fall between the records too
    assert rec.record_event(t0 + n * period, Level.INFO, "last")
    final = rec.close()
    assert final.finished and final.written == n + 1
    end = t0 + n * period
    session = read_session(path)
    assert (session.start_ns, session.end_ns) == (t0, end)
    assert session.duration == pytest.approx(n * period * 1e-9)
    assert session.recorder_stats is not None and session.recorder_stats["recorded"] == n + 1
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_start_time == t0
        assert summary.statistics.message_end_time == end
        stats_times = [m.log_time for _, _, m in reader.iter_messages(topics=["/recorder/stats"])]
    assert stats_times and all(t0 <= t <= end for t in stats_times)
    duration_line = next(line for line in summarize(session) if line.startswith("duration"))
    assert duration_line.split()[1] == f"{n * period * 1e-9:.3f}"


#: A user's script with no ``if __name__ == "__main__":`` guard: it notes each run in
#: ``runs.txt``, records 20 cycles and an event with the live view on, and says what it got.
UNGUARDED_SCRIPT = textwrap.dedent(
    """
    import time

    import robot_description
    from egm_dmp.control.telemetry import LAYOUT
    from egm_dmp.record.live import LiveSettings
    from egm_dmp.record.recorder import Level, SessionRecorder

    with open("runs.txt", "a") as runs:
        runs.write("ran\\n")
    print("script ran", flush=True)
    live = LiveSettings(host="127.0.0.1", port=0, urdf=robot_description.urdf_text())
    rec = SessionRecorder("session.mcap", live=live)
    deadline = time.monotonic() + 30.0
    while rec.live_port is None and time.monotonic() < deadline:
        time.sleep(0.01)
    t0 = time.monotonic_ns()
    for i in range(20):
        v = LAYOUT.new_buffer()
        v[LAYOUT.index("cycle")] = i
        rec.record_cycle(t0 + i * 4_000_000, b"", b"", v)
    rec.record_event(t0 + 80_000_000, Level.INFO, "done")
    final = rec.close()
    print(f"live port {rec.live_port}, written {final.written}, finished {final.finished}")
    """
)


@pytest.mark.parametrize("source", ["file", "stdin"])
def test_the_writer_never_runs_a_users_unguarded_script_again(tmp_path: Path, source: str) -> None:
    if source == "file":
        (tmp_path / "user.py").write_text(UNGUARDED_SCRIPT, encoding="utf-8")
        proc = subprocess.run(
            [sys.executable, "user.py"], cwd=tmp_path, capture_output=True, text=True, timeout=60
        )
    else:
        proc = subprocess.run(
            [sys.executable, "-"],
            input=UNGUARDED_SCRIPT,
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "runs.txt").read_text() == "ran\n"  # once, not again in the writer
    assert proc.stdout.count("script ran") == 1, proc.stdout
    port, written, finished = proc.stdout.splitlines()[-1].split(", ")
    assert int(port.removeprefix("live port ")) > 0  # the live view ran in the writer
    assert written == "written 21" and finished == "finished True"
    session = read_session(tmp_path / "session.mcap")
    assert session.complete and len(session.telemetry["right"]) == 20
    assert [e.text for e in session.events] == ["done"]
