"""Faults end to end: egm-sim and egm-dmp run as processes over 127.0.0.1, and things go wrong.

Each test starts a real ``egm-dmp run`` and a real ``egm-sim`` (the dynamic plant),
injects one kind of fault and checks what a user of the arm needs:

* the DMP still reaches its goal (the simulator's ground truth, not the daemon's
  belief), within 1.5x the time of the same run without faults;
* no reference on the wire is non-finite or moves any joint faster than the daemon's
  speed limit ``joint_speed_scale * URDF limit`` over the robot time between the
  messages it answers (the EgmSensor messages of the session log, decoded here);
* the daemon reports the fault (stderr line, MCAP event, counters) and recovers.

The motion is Setup 2's DMP (0.3 m reach, tau = 4 s) without pushes. The contact
estimator is switched off (``[wrench] axis_mask`` all false): with it the dynamic
plant's accelerations still read as contact (an open problem owned by another part of
the project), and these tests are about the transport, not about contact.

Timing: lock-step (simulated time) where the fault is about the data; real time
(250 Hz) where it is about wall-clock time (silence, a dead daemon, the log's flush
interval). Every process is reaped, every run stops by itself.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from numpy.typing import NDArray

from egm_dmp.commands.demo import daemon_command
from egm_dmp.config import DaemonConfig, LimitsConfig
from egm_dmp.dmp import primitive as dmp
from egm_dmp.egm import egm_pb2
from egm_dmp.offline.setups import DaemonSetup, daemon_setup
from egm_dmp.record.reader import SessionData, read_session
from egm_dmp.robot.kinematics import ArmModel
from egm_dmp.tools.processes import StartupError, free_udp_port, wait_for_bind
from sim_server import ArmConfig, SessionConfig, SimConfig, SimRobot
from sim_server.config import ServoConfig
from sim_server.scenarios import Scenario, StateEvent

pytestmark = pytest.mark.timeout(60)

FloatArray = NDArray[np.float64]

#: Tick of the simulator [s].
PERIOD = 0.004
#: The network faults the daemon must survive, in both directions.
NETWORK_FAULTS = "drop=0.05,duplicate=0.01,reorder=0.01,delay_prob=0.01,delay=0.02"
#: egm-sim's plant: False = dynamic (servo, inertia); True = ``--ideal``.
IDEAL = False
#: Convergence tolerance of the daemon [m, rad]: arrival is within it for good.
TOLERANCE = DaemonConfig().convergence_tolerance
DAEMON_CONFIG = """\
[wrench]
axis_mask = [false, false, false, false, false, false]
"""
#: Starts egm-sim with the arm at a given configuration and its socket on 127.0.0.1
#: (egm-sim has no --home or --bind flag): argv[1] is the home as JSON, the rest is
#: egm-sim's own command line.
SIM_LAUNCHER = """
import dataclasses, json, sys
from sim_server import cli
home = tuple(json.loads(sys.argv[1]))
build = cli.build_config
def local(args):
    cfg = build(args)
    arms = tuple(dataclasses.replace(a, home=home, local_host="127.0.0.1") for a in cfg.arms)
    return dataclasses.replace(cfg, arms=arms)
cli.build_config = local
sys.exit(cli.main(sys.argv[2:]))
"""


@dataclass
class Truth:
    """The simulator's ground truth (``--truth-log``), one row per tick."""

    t: FloatArray
    seqno: FloatArray  # NaN while not streaming
    session: FloatArray
    q: FloatArray
    qd: FloatArray
    q_ref: FloatArray
    position: FloatArray
    quaternion: FloatArray

    @classmethod
    def read(cls, path: Path) -> Truth:
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        rows = [r for r in rows if r["arm"] == "right"]

        def col(key: str) -> FloatArray:
            return np.array([np.nan if r[key] is None else r[key] for r in rows], dtype=float)

        return cls(
            t=col("t"),
            seqno=col("seqno"),
            session=col("session"),
            q=col("q"),
            qd=col("qd"),
            q_ref=col("q_ref"),
            position=col("position"),
            quaternion=col("quaternion"),
        )

    def pose_error(self, params: dmp.DmpParameters) -> FloatArray:
        """max(‖p − g‖ [m], angle(q, q_g) [rad]) per tick."""
        pos = np.linalg.norm(self.position - params.goal_position, axis=1)
        dot = np.abs(self.quaternion @ params.goal_orientation)
        ang = 2.0 * np.arccos(np.minimum(dot, 1.0))
        return np.asarray(np.maximum(pos, ang), dtype=np.float64)


def arrival_time(truth: Truth, params: dmp.DmpParameters, t0: float = 0.0) -> float:
    """First time [s since t0] from which the pose error stays below the tolerance."""
    err = truth.pose_error(params)
    above = np.flatnonzero(err >= TOLERANCE)
    if len(above) == 0:
        return float(truth.t[0] - t0)
    if above[-1] + 1 >= len(err):
        return math.inf
    return float(truth.t[above[-1] + 1] - t0)


def _chain(part: egm_pb2.EgmJoints, external: egm_pb2.EgmJoints) -> FloatArray:
    """Wire joints (ABB axes 1,2,3..6 and the external axis 7) -> chain order [rad]."""
    j = list(part.joints)
    e = list(external.joints)
    if len(j) != 6 or len(e) != 1:
        return np.full(7, np.nan)
    return np.radians([j[0], j[1], e[0], j[2], j[3], j[4], j[5]])


def _topic_payloads(path: Path, topic: str) -> list[bytes]:
    """Message payloads of one topic in file order, up to a truncated tail (if any)."""
    channels: set[int] = set()
    payloads: list[tuple[int, bytes]] = []
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, record_size_limit=1 << 30).records:
                if isinstance(record, Channel) and record.topic == topic:
                    channels.add(record.id)
                elif isinstance(record, Message) and record.channel_id in channels:
                    payloads.append((record.log_time, record.data))
        except Exception:  # a cut-off tail (SIGKILL): keep the complete records
            pass
    # read_session orders the telemetry by log time (stable); do the same.
    payloads.sort(key=lambda item: item[0])
    return [data for _t, data in payloads]


@dataclass
class WireLog:
    """What the daemon sent, from its session log: one row per reply."""

    data: SessionData
    t_robot: FloatArray  # robot time of the message the reference was computed from [s]
    mode: FloatArray
    q_sent: FloatArray  # decoded EgmSensor planned joints [rad], chain order
    qd_sent: FloatArray  # decoded EgmSensor speedRef [rad/s]
    q_meas: FloatArray  # measured joints of the computed cycle [rad]

    @classmethod
    def read(cls, path: Path) -> WireLog:
        data = read_session(path)
        arm = data.telemetry["right"]
        q_sent, qd_sent = [], []
        for payload in _topic_payloads(path, "/egm/right/sensor"):
            msg = egm_pb2.EgmSensor.FromString(payload)
            q_sent.append(_chain(msg.planned.joints, msg.planned.externalJoints))
            qd_sent.append(_chain(msg.speedRef.joints, msg.speedRef.externalJoints))
        return cls(
            data,
            arm.series("t_robot"),
            arm.series("mode"),
            np.array(q_sent),
            np.array(qd_sent),
            arm.series("q_meas"),
        )

    def check_references(self) -> float:
        """Assert finite references within the speed limit; return max |Δq|/(v_max Δt)."""
        assert len(self.q_sent) == len(self.t_robot), "one telemetry row per reply"
        assert np.isfinite(self.q_sent).all() and np.isfinite(self.qd_sent).all(), "NaN sent"
        telemetry = self.data.telemetry["right"]
        assert np.isfinite(telemetry.data).all(), "NaN in the telemetry"
        # What went on the wire is what the daemon computed (degrees round trip only).
        assert np.max(np.abs(self.q_sent - telemetry.series("q_ref"))) < 1e-9
        vmax = LimitsConfig().joint_speed_scale * np.asarray(ArmModel("right").velocity_limit)
        # Replies to duplicate or late messages repeat the last reference: keep one per
        # computed cycle (robot time strictly increasing).
        keep = np.concatenate(([True], np.diff(self.t_robot) > 0.0))
        t, q = self.t_robot[keep], self.q_sent[keep]
        dt = np.diff(t)
        assert dt.min() > 0.0
        ratio = np.abs(np.diff(q, axis=0)) / (vmax * dt[:, None])
        worst = float(ratio.max())
        assert worst <= 1.0 + 1e-3, f"reference step {worst:.3f} x the speed limit"
        return worst

    def session_starts(self) -> list[int]:
        """Row indices where the daemon held after a (re)start: mode HOLDING after another."""
        mode = self.mode
        return [i for i in range(len(mode)) if mode[i] == 1 and (i == 0 or mode[i - 1] != 1)]


@dataclass
class Proc:
    """A child process with its output in files (no pipe can fill up)."""

    popen: subprocess.Popen[bytes]
    out: Path
    err: Path
    group: bool = False

    @classmethod
    def start(cls, argv: list[str], out: Path, *, group: bool = False) -> Proc:
        stdout = open(out.with_suffix(".out"), "wb")  # noqa: SIM115 - kept by the child
        stderr = open(out.with_suffix(".err"), "wb")  # noqa: SIM115
        popen = subprocess.Popen(
            argv,
            stdout=stdout,
            stderr=stderr,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=group,
        )
        stdout.close()
        stderr.close()
        return cls(popen, out.with_suffix(".out"), out.with_suffix(".err"), group)

    @property
    def stdout(self) -> str:
        return self.out.read_text(errors="replace")

    @property
    def stderr(self) -> str:
        return self.err.read_text(errors="replace")

    def wait_for(self, needle: str, timeout: float = 30.0, *, stream: str = "out") -> None:
        """Wait until ``needle`` appears in the child's stdout (or stderr)."""
        deadline = time.monotonic() + timeout
        path = self.out if stream == "out" else self.err
        while time.monotonic() < deadline:
            if needle in path.read_text(errors="replace"):
                return
            if self.popen.poll() is not None:
                break
            time.sleep(0.02)
        raise AssertionError(f"{needle!r} not seen: {self.stdout}\n{self.stderr}")

    def reap(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
        self.popen.wait(10)


@dataclass
class Harness:
    """Start the daemon and the simulator for one test and always reap them."""

    tmp: Path
    setup: DaemonSetup
    port: int
    procs: list[Proc] = field(default_factory=list)

    def daemon(self, name: str, log: Path | str, *, group: bool = False) -> Proc:
        config = self.tmp / "daemon.toml"
        config.write_text(DAEMON_CONFIG)
        dmp_path = self.tmp / "setup2.json"
        if not dmp_path.exists():
            dmp.save(self.setup.params, dmp_path)
        argv = daemon_command(self.port, dmp_path, Path(log), config=config)
        proc = Proc.start(argv, self.tmp / name, group=group)
        self.procs.append(proc)
        _wait_bound(self.port, proc)
        return proc

    def sim(self, name: str, seconds: float, *, lockstep: bool, args: tuple[str, ...]) -> Proc:
        argv = [sys.executable, "-c", SIM_LAUNCHER, json.dumps(self.setup.q_start.tolist())]
        argv += ["--sensor", f"127.0.0.1:{self.port}", "--seconds", f"{seconds:g}"]
        argv += ["--truth-log", str(self.tmp / f"{name}.jsonl")]
        if lockstep:
            argv += ["--lockstep", "--reply-timeout", "0.5"]
        if IDEAL:
            argv.append("--ideal")
        argv += args
        proc = Proc.start(argv, self.tmp / name)
        self.procs.append(proc)
        return proc

    def truth(self, name: str) -> Truth:
        return Truth.read(self.tmp / f"{name}.jsonl")

    def reap(self) -> None:
        for proc in self.procs:
            if proc.group:
                # The daemon and its log writer, started in their own process group.
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.popen.pid, signal.SIGKILL)
            proc.reap()


def _wait_bound(port: int, proc: Proc, timeout: float = 30.0) -> None:
    """Wait until the daemon has bound its UDP port (its stderr is in a file)."""
    try:
        wait_for_bind(proc.popen, [port], timeout)
    except StartupError as exc:
        raise AssertionError(f"{exc}: {proc.stderr}") from None


def _stop(proc: Proc, timeout: float = 30.0) -> int:
    """SIGINT (graceful stop, log finalised) and wait."""
    proc.popen.send_signal(signal.SIGINT)
    return proc.popen.wait(timeout)


@pytest.fixture
def harness(tmp_path: Path) -> Iterator[Harness]:
    h = Harness(tmp_path, daemon_setup(2), free_udp_port())
    try:
        yield h
    finally:
        h.reap()


def _lockstep_run(h: Harness, name: str, seconds: float, args: tuple[str, ...]) -> WireLog:
    """One complete lock-step session; returns the daemon's log."""
    log = h.tmp / f"{name}.mcap"
    daemon = h.daemon(f"{name}-daemon", log)
    sim = h.sim(name, seconds, lockstep=True, args=args)
    assert sim.popen.wait(60) == 0, sim.stderr
    assert _stop(daemon) == 0, daemon.stderr
    return WireLog.read(log)


def _sim_count(sim: Proc, key: str) -> int:
    """A counter from the simulator's summary line, e.g. ``"replies received"``."""
    text = sim.stdout
    start = text.rindex(key) + len(key)
    return int(text[start:].split()[0].strip(",()"))


# --- packet loss, duplication, reordering, delay --------------------------------------------


def test_lossy_network_still_converges_in_time(harness: Harness) -> None:
    """5 % loss, 1 % duplicates, 1 % reordering, 1 % delay spikes of 20 ms, both ways."""
    h = harness
    params = h.setup.params
    nominal_log = _lockstep_run(h, "nominal", 8.0, ())
    faulty_log = _lockstep_run(h, "faulty", 8.0, ("--faults", NETWORK_FAULTS, "--seed", "5"))
    nominal = arrival_time(h.truth("nominal"), params)
    faulty = arrival_time(h.truth("faulty"), params)
    sim_out = (h.tmp / "faulty.out").read_text()
    # The faults did happen, in both directions.
    for kind in ("out.drop", "out.duplicate", "out.reorder", "out.delay", "in.drop"):
        assert f"'{kind}'" in sim_out, (kind, sim_out)
    assert math.isfinite(nominal) and nominal > 1.0
    assert faulty <= 1.5 * nominal, (faulty, nominal)
    assert h.truth("faulty").pose_error(params)[-1] < TOLERANCE
    worst_nominal = nominal_log.check_references()
    worst_faulty = faulty_log.check_references()
    # The daemon saw the faults as gaps, duplicates and late messages.
    transport = faulty_log.data.telemetry["right"].series("late_count")[-1]
    assert transport > 0
    print(
        f"arrival nominal {nominal:.3f} s, faulty {faulty:.3f} s "
        f"(ratio {faulty / nominal:.3f}); max step / limit {worst_nominal:.3f} / "
        f"{worst_faulty:.3f}"
    )


# --- silent robot ---------------------------------------------------------------------------


def test_silent_robot_watchdog_and_clean_resume(harness: Harness) -> None:
    """The robot stops sending for 0.6 s mid-motion (real time): watchdog, then resume."""
    h = harness
    params = h.setup.params
    log = h.tmp / "silent.mcap"
    daemon = h.daemon("silent-daemon", log)
    silence = (2.0, 2.6)
    sim = h.sim(
        "silent",
        10.0,
        lockstep=False,
        args=(
            "--faults",
            f"silence={silence[0]}-{silence[1]},direction=out",
            "--comm-timeout",
            "2",
        ),
    )
    assert sim.popen.wait(60) == 0, sim.stderr
    assert _stop(daemon) == 0, daemon.stderr
    wire = WireLog.read(log)
    # Reported: a stderr line and an MCAP event.
    assert "robot silent for" in daemon.stderr and "(watchdog)" in daemon.stderr
    events = wire.data.events
    # The silence is the gap in robot time between two consecutive replies.
    gaps = np.diff(wire.t_robot)
    first = int(np.argmax(gaps)) + 1
    width = silence[1] - silence[0]
    assert width - 0.02 <= gaps[first - 1] <= width + 0.02, gaps[first - 1]
    times = wire.data.telemetry["right"].log_time_ns
    last_before, first_after = int(times[first - 1]), int(times[first])
    # Exactly one watchdog inside the silence (a loaded machine may add others elsewhere).
    watchdog = [e for e in events if e.kind == 3 and last_before < e.log_time_ns < first_after]
    assert len(watchdog) == 1, [e.text for e in events]
    # Watchdog latency: from the last reply before the silence to the event.
    latency = (watchdog[0].log_time_ns - last_before) * 1e-9
    timeout = DaemonConfig().watchdog_timeout
    assert timeout <= latency <= timeout + 0.1, latency
    # Resumed: a new session after the silence, started by holding the measured joints.
    # Its event line is written once that cycle's reply is out, before the next cycle.
    next_cycle = int(times[first + 1])
    restarts = [
        e
        for e in events
        if "after_silence" in e.text and watchdog[0].log_time_ns < e.log_time_ns < next_cycle
    ]
    assert restarts, [e.text for e in events]
    assert wire.mode[first] == 1, "the first reply after the silence must hold"
    assert np.max(np.abs(wire.q_sent[first] - wire.q_meas[first])) < 1e-9
    worst = wire.check_references()
    truth = h.truth("silent")
    assert truth.pose_error(params)[-1] < TOLERANCE, "the movement did not complete"
    print(
        f"watchdog latency {latency * 1e3:.1f} ms (timeout {timeout * 1e3:.0f} ms); "
        f"max step / limit {worst:.3f}; final error {truth.pose_error(params)[-1] * 1e3:.3f} mm"
    )


# --- robot restart --------------------------------------------------------------------------


def _seqno_reset_run(h: Harness, seconds: float) -> WireLog:
    """In-process simulator whose session restarts (seqno 0) at 2 s while streaming."""
    log = h.tmp / "reset.mcap"
    daemon = h.daemon("reset-daemon", log)
    config = SimConfig(
        arms=(
            ArmConfig(
                "right",
                ("127.0.0.1", h.port),
                home=tuple(h.setup.q_start.tolist()),
                local_host="127.0.0.1",
            ),
        ),
        lockstep=True,
        reply_timeout=0.5,
        ideal=IDEAL,
        truth_log=str(h.tmp / "reset.jsonl"),
        session=SessionConfig(comm_timeout=5.0),
    )
    scenario = Scenario(
        "seqno-reset",
        "A new session (seqno 0) at 2 s without a pause in the stream.",
        events=(StateEvent(2.0, "start_session", time_base="sim"),),
    )
    with SimRobot(config, scenario) as sim:
        sim.run_lockstep(round(seconds / PERIOD))
        assert sim.stats()["right"].sessions_started == 2
    assert _stop(daemon) == 0, daemon.stderr
    return WireLog.read(log)


@pytest.mark.parametrize("how", ["seqno-reset", "scenario-restart"])
def test_robot_restart_reanchors_without_jump(harness: Harness, how: str) -> None:
    """A new robot session (seqno from 0) mid-motion: hold the measured pose, then go on.

    ``seqno-reset``: the counter restarts at 2 s while the stream goes on (API
    ``start_session``). ``scenario-restart``: egm-sim scenario ``restart``, the session
    ends at 1 s (mciState STOPPED) and a new one starts at 2 s.
    """
    h = harness
    params = h.setup.params
    if how == "seqno-reset":
        wire = _seqno_reset_run(h, 9.0)
        name = "reset"
        reasons: tuple[str, ...] = ("seqno_zero",)
    else:
        name = "restart"
        wire = _lockstep_run(h, name, 9.0, ("--scenario", "restart", "--comm-timeout", "5"))
        # Lock-step compresses the 1 s pause; whether the watchdog fires first depends on
        # the machine's speed, so either reason is right.
        reasons = ("seqno_zero", "after_silence")
    events = [e.text for e in wire.data.events]
    started = [text for text in events if "session 2 started" in text]
    assert len(started) == 1 and any(r in started[0] for r in reasons), events
    starts = wire.session_starts()
    assert len(starts) >= 2, starts
    first = starts[-1]
    # The new session's first reply holds the measured joints: no jump.
    hold_error = float(np.max(np.abs(wire.q_sent[first] - wire.q_meas[first])))
    assert hold_error < 1e-9
    worst = wire.check_references()
    truth = h.truth(name)
    new_session = np.flatnonzero(truth.session == 2)
    k = int(new_session[0])
    # On the robot: the first reference of the new session is where the arm was.
    applied = np.flatnonzero(np.any(np.diff(truth.q_ref[k:], axis=0) != 0.0, axis=1))
    k_ref = k + int(applied[0]) + 1
    jump = float(np.max(np.abs(truth.q_ref[k_ref] - truth.q[k_ref - 1])))
    assert jump < 1e-3, jump
    final = float(truth.pose_error(params)[-1])
    assert final < TOLERANCE
    print(
        f"{how}: new session at t={truth.t[k]:.3f} s ({started[0].split('(')[1].split(',')[0]}); "
        f"first reference - arm {jump:.2e} rad; max step / limit {worst:.3f}; "
        f"final error {final * 1e3:.3f} mm"
    )


# --- daemon restart -------------------------------------------------------------------------


def test_daemon_killed_mid_motion_new_daemon_completes(harness: Harness) -> None:
    """SIGKILL the daemon mid-motion (real time); the robot holds; a new daemon finishes."""
    h = harness
    params = h.setup.params
    daemon1 = h.daemon("first-daemon", h.tmp / "first.mcap", group=True)
    sim = h.sim("dkill", 10.0, lockstep=False, args=("--comm-timeout", "10"))
    sim.wait_for("egm-sim: right arm")
    time.sleep(2.5)
    daemon1.popen.send_signal(signal.SIGKILL)  # the daemon only; its log writer finishes
    daemon1.popen.wait(10)
    killed_at = time.monotonic()
    daemon2 = h.daemon("second-daemon", h.tmp / "second.mcap")
    restart_wall = time.monotonic() - killed_at
    assert sim.popen.wait(60) == 0, sim.stderr
    assert _stop(daemon2) == 0, daemon2.stderr
    truth = h.truth("dkill")
    # The gap: ticks whose reference did not change between the two daemons' replies.
    err = truth.pose_error(params)
    changed = np.flatnonzero(np.any(np.diff(truth.q_ref, axis=0) != 0.0, axis=1)) + 1
    steps = np.diff(changed)
    longest = int(np.argmax(steps))
    last_old, first_new = changed[longest], changed[longest + 1]
    gap = truth.t[first_new] - truth.t[last_old]
    # The robot really went without a daemon: many ticks (a new daemon needs ~0.5 s
    # to import and bind, less on a fast machine).
    assert gap > 0.1, gap
    # Mid-motion: the arm had covered part of the way when the daemon died.
    moved = err[last_old] / err[0]
    assert 0.1 < moved < 0.9, moved
    # The robot held the last reference. EGM keeps applying the last speed
    # feed-forward too (v = k (q_ref - q) + v_ref), so the arm settles v_ref / k beyond
    # the last position reference: bounded, and at rest.
    first_wire = WireLog.read(h.tmp / "first.mcap")
    v_last = np.abs(first_wire.qd_sent[-1])
    k_servo = ServoConfig().k * ServoConfig().pos_corr_gain
    held = slice(last_old, first_new)
    offset = np.max(np.abs(truth.q[held] - truth.q_ref[last_old]), axis=0)
    overshoot = float(np.max(offset - v_last / k_servo))
    assert overshoot < 0.005, (offset, v_last / k_servo)
    speed_at_kill = float(np.max(np.abs(truth.qd[last_old])))
    speed_at_restart = float(np.max(np.abs(truth.qd[first_new - 1])))
    assert speed_at_restart < 0.25 * speed_at_kill, (speed_at_kill, speed_at_restart)
    # The new daemon starts by holding the measured joints, then completes the motion.
    wire = WireLog.read(h.tmp / "second.mcap")
    assert np.max(np.abs(wire.q_sent[0] - wire.q_meas[0])) < 1e-9
    worst = wire.check_references()
    # On the robot: the new daemon's first reference is where the arm is (at rest).
    jump = float(np.max(np.abs(truth.q_ref[first_new] - truth.q[first_new - 1])))
    assert jump < 1e-3, jump
    assert err[-1] < TOLERANCE, err[-1]
    print(
        f"daemon killed at {1 - moved:.0%} of the way, arm at {speed_at_kill:.2f} rad/s; "
        f"robot held {gap:.2f} s (new daemon bound its port {restart_wall:.2f} s after the "
        f"kill); settled {math.degrees(float(offset.max())):.2f} deg past the last reference "
        f"(v_ref/k {math.degrees(float(np.max(v_last / k_servo))):.2f} deg), "
        f"{speed_at_restart:.3f} rad/s at the restart; first new reference - arm "
        f"{jump:.2e} rad; max step / limit {worst:.3f}; final error {err[-1] * 1e3:.3f} mm"
    )


# --- log storage fails ----------------------------------------------------------------------


def test_log_storage_failure_does_not_stop_control(harness: Harness) -> None:
    """The log's storage fails while the daemon runs (every write to /dev/full fails):
    control goes on, and every record is counted as lost or dropped. (A log in a
    directory that does not exist is refused at start: tests/e2e/test_cli_errors.py.)"""
    h = harness
    params = h.setup.params
    where = "disk-full"
    path = "/dev/full"
    daemon = h.daemon(f"{where}-daemon", path)
    sim = h.sim(where, 8.0, lockstep=True, args=())
    assert sim.popen.wait(60) == 0, sim.stderr
    assert _stop(daemon) == 0, daemon.stderr
    truth = h.truth(where)
    assert truth.pose_error(params)[-1] < TOLERANCE, "control stopped with the log"
    assert "missing replies 0" in sim.stdout, sim.stdout
    replies = _sim_count(sim, "replies received")
    err = daemon.stderr
    line = next(x for x in err.splitlines() if x.startswith(f"egm-dmp: log {path}:"))
    assert "error:" in line, line
    written = int(line.split(":")[2].split()[0])
    lost = int(line.split(" lost")[0].split()[-1])
    dropped = int(line.split(" dropped")[0].split()[-1])
    # Every cycle's record is accounted for as lost or dropped (three topics per cycle).
    assert written == 0 and lost + dropped >= replies, (line, replies)
    print(f"{where}: {replies} cycles served; {line}")


# --- SIGKILL during a session ---------------------------------------------------------------


def test_sigkill_session_log_recoverable(harness: Harness) -> None:
    """SIGKILL daemon and recorder together (real time); ``egm-dmp recover`` saves the rest."""
    h = harness
    log = h.tmp / "killed.mcap"
    daemon = h.daemon("killed-daemon", log, group=True)
    sim = h.sim("killed", 5.0, lockstep=False, args=("--comm-timeout", "10"))
    sim.wait_for("egm-sim: right arm")
    time.sleep(3.3)
    os.killpg(daemon.popen.pid, signal.SIGKILL)
    daemon.popen.wait(10)
    assert sim.popen.wait(60) == 0, sim.stderr
    replies = _sim_count(sim, "replies received")
    broken = read_session(log)
    assert not broken.complete
    fixed = h.tmp / "fixed.mcap"
    rec = subprocess.run(
        [*daemon_command(0, Path(), Path())[:3], "recover", str(log), "-o", str(fixed)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert rec.returncode == 0, rec.stderr
    data = read_session(fixed)
    assert data.complete and data.tail_error == ""
    # Every complete record of the broken file is in the recovered one.
    assert data.topic_counts == broken.topic_counts
    cycles = data.topic_counts["/egm/right/sensor"]
    assert data.topic_counts["/egm/right/robot"] == cycles == len(data.telemetry["right"])
    seq = data.telemetry["right"].series("seqno")
    assert np.all(np.diff(seq) == 1), "a cycle is missing inside the recovered part"
    lost = replies - cycles
    one_second = 1.0 / PERIOD
    assert 0 <= lost <= 1.25 * one_second, (replies, cycles)
    print(
        f"SIGKILL: simulator got {replies} replies, recovered {cycles} cycles "
        f"(lost {lost} = {lost * PERIOD:.2f} s); {rec.stdout.splitlines()[1]}"
    )
