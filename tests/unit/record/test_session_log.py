"""Tests of reading session logs back, recovery of truncated files, and the CLI commands.

A converging two-phase session (holding -> running -> converged, with a contact
push) is recorded once with the real recorder; the tests read it, cut it at
many byte offsets, recover it, plot it and inspect it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from mcap.reader import make_reader

from egm_dmp.cli import main
from egm_dmp.control.telemetry import LAYOUT, XI_COMPONENTS, Mode
from egm_dmp.dmp import quaternion as quat
from egm_dmp.errors import SessionLogError
from egm_dmp.record.reader import figure_series, iter_cycles, read_session, recover
from egm_dmp.record.recorder import EventKind, Level, SessionRecorder

pytestmark = pytest.mark.timeout(60)

Q_GOAL = quat.from_axis_angle([0.2, -0.3, 1.0], 1.1)
N_HOLD, N_RUN, N_DONE = 50, 500, 100


def synthetic_cycle(i: int) -> npt.NDArray[np.float64]:
    """Telemetry of cycle i of a converging run with a push during cycles 200-250."""
    v = LAYOUT.new_buffer()
    t = 0.004 * i
    mode = Mode.HOLDING if i < N_HOLD else Mode.RUNNING if i < N_HOLD + N_RUN else Mode.CONVERGED
    decay = np.exp(-max(0.0, t - 0.2) / 0.3)
    for name in XI_COMPONENTS:
        s = LAYOUT.slice(name)
        v[s] = decay * (1.0 + np.arange(s.stop - s.start)) * 1e-2
    angle = 1.0 * decay
    q_c = quat.multiply(quat.from_axis_angle([1.0, 0.0, 0.0], angle), Q_GOAL)
    q_a = quat.multiply(quat.from_axis_angle([0.0, 1.0, 0.0], 0.01 * decay), q_c)
    v[LAYOUT.slice("q_c")] = q_c
    v[LAYOUT.slice("q_a")] = q_a
    v[LAYOUT.slice("d_cg")] = quat.difference(q_c, Q_GOAL)
    v[LAYOUT.slice("y_c")] = [0.4, -0.1 * decay, 0.3]
    v[LAYOUT.slice("y_a")] = [0.4, -0.1 * decay + 1e-3 * decay, 0.3]
    contact = 200 <= i < 250
    v[LAYOUT.slice("wrench")] = [5.0, -2.0, 1.0, 0.1, 0.0, -0.2] if contact else 0.0
    v[LAYOUT.index("contact")] = float(contact)
    v[LAYOUT.index("tau_a")] = 3.0 * (1.0 + 50.0 * contact)
    v[LAYOUT.index("tau_ratio")] = 1.0 + 50.0 * contact
    v[LAYOUT.slice("limit_ratio")] = [0.95 * decay, 0.5 * decay]
    v[LAYOUT.index("limit_bound")] = 1.0 if 0.95 * decay > 0.9 else 0.0
    v[LAYOUT.index("mode")] = mode
    v[LAYOUT.index("cycle")] = i
    v[LAYOUT.index("latency")] = 2e-4 + 1e-6 * (i % 7)
    v[LAYOUT.index("compute_time")] = 1e-4
    return v


@pytest.fixture(scope="module")
def session_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("log") / "session.mcap"
    rec = SessionRecorder(
        path, metadata={"config": "{}"}, attachments=[("dmp.json", "application/json", b"{}")]
    )
    t0 = time.monotonic_ns()
    previous = None
    for i in range(N_HOLD + N_RUN + N_DONE):
        v = synthetic_cycle(i)
        mode = int(v[LAYOUT.index("mode")])
        if mode != previous:
            rec.record_event(
                t0 + 4_000_000 * i,
                Level.INFO,
                f"mode {Mode(mode).name.lower()}",
                kind=EventKind.MODE_CHANGE,
                arm=0,
                mode_from=previous or 0,
                mode_to=mode,
            )
            previous = mode
        rec.record_cycle(t0 + 4_000_000 * i, b"\x0a\x02\x08\x01", b"", v)
        if i % 100 == 0:
            time.sleep(0.01)
    stats = rec.close()
    assert stats.written == N_HOLD + N_RUN + N_DONE + 3
    return path


def test_read_session_gives_the_time_series(session_file: Path) -> None:
    session = read_session(session_file)
    arm = session.telemetry["right"]
    n = N_HOLD + N_RUN + N_DONE
    assert len(arm) == n and session.complete
    np.testing.assert_array_equal(arm.series("cycle"), np.arange(n))
    np.testing.assert_allclose(np.diff(arm.time()), 0.004, atol=1e-12)
    assert arm.series("q_c").shape == (n, 4)
    np.testing.assert_array_equal(arm.data[123], synthetic_cycle(123))
    assert [e.mode_to for e in session.events] == [Mode.HOLDING, Mode.RUNNING, Mode.CONVERGED]
    assert session.metadata["session"] == {"config": "{}"}
    assert session.attachments[0].name == "dmp.json"
    streamed = list(iter_cycles(session_file))
    assert len(streamed) == n and streamed[7][0] == "right"
    np.testing.assert_array_equal(streamed[7][2], arm.data[7])


def test_figure_series_starts_at_the_run_and_recovers_the_goal(session_file: Path) -> None:
    series = figure_series(read_session(session_file).telemetry["right"])
    assert len(series["t"]) == N_RUN + N_DONE and series["t"][0] == 0.0
    q_g = series["goal_orientation"]
    assert quat.so3_angle(q_g, Q_GOAL) < 1e-9
    expected = np.linalg.norm(synthetic_cycle(N_HOLD)[LAYOUT.slice("pos_error")])
    assert series["norm_pos_error"][0] == pytest.approx(expected)
    assert series["pushed"].sum() == 50


def test_figure_series_carries_the_time_scaling(session_file: Path) -> None:
    series = figure_series(read_session(session_file).telemetry["right"])
    expected = [synthetic_cycle(i) for i in range(N_HOLD, N_HOLD + N_RUN + N_DONE)]
    np.testing.assert_array_equal(
        series["tau_ratio"], [v[LAYOUT.index("tau_ratio")] for v in expected]
    )
    np.testing.assert_array_equal(
        series["limit_ratio"], [v[LAYOUT.slice("limit_ratio")] for v in expected]
    )
    assert np.any(series["limit_bound"] == 1.0) and np.any(series["limit_bound"] == 0.0)


def test_truncated_files_read_up_to_the_cut_and_recover(session_file: Path, tmp_path: Path) -> None:
    data = session_file.read_bytes()
    full = read_session(session_file).telemetry["right"]
    recovered_counts = []
    for fraction in (0.05, 0.3, 0.55, 0.8, 0.97, 0.999):
        cut = tmp_path / f"cut_{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        session = read_session(cut)  # never raises on a truncated tail
        assert not session.complete and session.tail_error
        got = session.telemetry.get("right")
        k = 0 if got is None else len(got)
        if got is not None:
            np.testing.assert_array_equal(got.data, full.data[:k])  # a clean prefix
        fixed = tmp_path / f"fixed_{fraction}.mcap"
        report = recover(cut, fixed)
        assert report.topic_counts.get("/right/telemetry", 0) == k
        with open(fixed, "rb") as f:
            summary = make_reader(f).get_summary()
            assert summary is not None and summary.statistics is not None
            assert summary.statistics.message_count == report.messages
        assert read_session(fixed).complete
        recovered_counts.append(k)
    assert recovered_counts == sorted(recovered_counts) and recovered_counts[-1] > 0


def test_recover_rejects_bad_input(session_file: Path, tmp_path: Path) -> None:
    with pytest.raises(SessionLogError):
        recover(session_file, session_file)
    with pytest.raises(SessionLogError):
        recover(tmp_path / "missing.mcap", tmp_path / "out.mcap")
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file at all")
    with pytest.raises(SessionLogError):
        read_session(garbage)
    report = recover(session_file, tmp_path / "copy.mcap")
    assert report.source_complete and report.topic_counts["/right/telemetry"] == 650


def test_inspect_prints_the_summary(session_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(session_file)]) == 0
    out = capsys.readouterr().out
    assert "arm right: 650 cycles" in out
    assert "0.00s holding -> 0.20s running -> 2.20s converged" in out
    assert "converged             yes" in out
    assert "latency rx->tx        median 0.203 ms" in out
    assert "dropped 0" in out and "lost 0" in out
    assert "/right/telemetry" in out and "foxglove.PoseInFrame" in out


def test_cli_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x00" * 100)
    for command in ("inspect", "plot"):
        extra = ["-o", str(tmp_path / "out")] if command == "plot" else []
        assert main([command, str(tmp_path / "missing.mcap"), *extra]) == 2
        assert main([command, str(garbage), *extra]) == 2
    assert main(["recover", str(garbage), "-o", str(tmp_path / "r.mcap")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 5 and all(line.startswith("egm-dmp ") for line in err)


def test_plot_writes_pngs(session_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "figures"
    assert main(["plot", str(session_file), "-o", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "right_limits.png",
        "right_quaternions.png",
        "right_state_norms.png",
        "right_timing.png",
        "right_wrench.png",
    ]
    for p in out.iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_recover_cli_prints_the_count(
    session_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = session_file.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["recover", str(cut), "-o", str(tmp_path / "fixed.mcap")]) == 0
    out = capsys.readouterr().out
    assert "truncated" in out and "recovered" in out
    count = read_session(tmp_path / "fixed.mcap").message_count
    assert f"recovered {count} messages" in out


def _log_with_early_stats(path: Path, t0: int, n: int, period: int) -> None:
    """A log as older writers wrote it: ``/recorder/stats`` at log time 0 (a flush before
    the first record), then ``n`` cycles from ``t0`` (the machine's uptime) and the last
    statistics at the last cycle."""
    from mcap.writer import Writer
    from mcap_protobuf.schema import register_schema

    from egm_dmp.record.logschema.egm_dmp_log_pb2 import CycleTelemetry, RecorderStats

    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="protobuf", library="test")
        telemetry_schema = register_schema(writer, CycleTelemetry)
        stats_schema = register_schema(writer, RecorderStats)
        stats = writer.register_channel("/recorder/stats", "protobuf", stats_schema)
        cycles = writer.register_channel("/right/telemetry", "protobuf", telemetry_schema)
        writer.add_message(stats, 0, RecorderStats(recorded=0).SerializeToString(), 0)
        for i in range(n):
            data = CycleTelemetry(cycle=i, mode=int(Mode.RUNNING)).SerializeToString()
            writer.add_message(cycles, t0 + i * period, data, t0 + i * period)
        end = t0 + (n - 1) * period
        writer.add_message(stats, end, RecorderStats(recorded=n).SerializeToString(), end)
        writer.finish()


def test_an_older_log_with_statistics_at_time_0_takes_its_times_from_its_records(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "older.mcap"
    t0, n, period = 5_186_000_000_000, 100, 4_000_000  # 86 min of uptime, then 0.4 s
    _log_with_early_stats(path, t0, n, period)
    session = read_session(path)
    assert session.start_ns == t0 and session.end_ns == t0 + (n - 1) * period
    assert session.duration == pytest.approx((n - 1) * period * 1e-9)
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "duration  0.396 s" in out
    # The replay paces from the first record: it takes the records' 0.4 s at 4x, not
    # the uptime before them.
    started = time.monotonic()
    assert main(["replay", str(path), "--live", "127.0.0.1:0", "--speed", "4"]) == 0
    assert time.monotonic() - started < 5.0
    assert "102 messages served" in capsys.readouterr().err  # 100 cycles, 2 statistics
