"""The real-time loop benchmark behind ``egm-dmp bench-loop``: the daemon against its floor.

One benchmark run has two phases with identical simulator settings, back to back:

1. **echo**: a bare UDP echo server (:mod:`egm_dmp.tools.echo_server`) answers the
   simulator; its reply latency is the floor of this machine under the same load
   and scheduling;
2. **daemon**: ``egm-dmp run`` as a separate process (recording to an MCAP file in
   the work directory unless ``record=False``) executes the paper's Setup 2 DMP from
   the simulated arm's start pose, then holds at the goal (mode CONVERGED), so every
   cycle decodes, estimates the wrench, steps the coupled DMP, solves the IK and
   encodes.

In both phases the simulator is ``sim_server.latency``: egm-sim in real time at
250 Hz on its absolute clock, scenario ``setup2`` (two pushes), CommTimeout raised so
that the echo's replies (EgmRobot bytes, which egm-sim rejects) do not end the
session. It measures, per EgmRobot, the time to the kernel receive timestamp of its
reply (see :mod:`sim_server.latency_probe`). With ``load=True`` one CPU-bound process per
core (``python -c 'while True: pass'``) starts before each phase and is killed after.

From the daemon the benchmark takes: the compute time per cycle (decode to encode) and
its own receive-to-send latency from the MCAP telemetry (cycles in RUNNING or
CONVERGED); garbage-collector pauses through ``gc.callbacks``, installed by a thin
wrapper that then runs the ``egm-dmp`` program unchanged in the same process
(``python -m egm_dmp.tools.loopbench --gc-log FILE run ...`` runs ``python -m egm_dmp.cli
run ...``); and its resident set size at the end of the phase, before it is stopped
(``VmRSS`` in ``/proc/PID/status``), and its peak over the process's whole life
(``VmHWM``, which includes the start-up: importing and warming up the compiled
kernels), read at the same moment.

Targets: daemon p99 within 0.3 ms of the echo's p99 and its max within 1 ms of the
echo's max, max ≤ 4 ms, 0 missed replies, compute median ≤ 150 µs, receive-to-send
median ≤ 150 µs and p99 ≤ 300 µs, CPU ≤ 10 % of one core for one arm and 15 % for two,
peak RSS ≤ 200 MB (:func:`evaluate_targets`): the memory the machine must have for the
daemon is its peak, not what it holds at the end. The report gives each stage (the
echo's reply, the daemon's reply, its receive-to-send time, its compute time) on one
line each, and the daemon's CPU both as a share of one core and per 250 Hz tick.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import runpy
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from egm_dmp.tools.processes import free_udp_port, wait_for_bind, wait_for_ready

__all__ = [
    "BenchReport",
    "BenchSettings",
    "LatencySummary",
    "PhaseResult",
    "TargetCheck",
    "evaluate_targets",
    "format_report",
    "run_bench",
    "summarize",
]

#: Reply deadline: one EGM cycle at 250 Hz [s].
DEADLINE = 0.004
_P99_MARGIN = 0.3e-3
_MAX_MARGIN = 1e-3
_COMPUTE_MEDIAN = 150e-6
_INTERNAL_MEDIAN = 150e-6
_INTERNAL_P99 = 300e-6
#: The daemon's CPU share [% of one core] by the number of arms.
_CPU_LIMIT = {1: 10.0, 2: 15.0}
_RSS_LIMIT = 200 * 1024 * 1024
_MODE_RUNNING, _MODE_CONVERGED = 2, 3
_STARTUP_TIMEOUT = 60.0


@dataclass(frozen=True)
class BenchSettings:
    """What to run (identical for both phases).

    Attributes:
        seconds: Length of each phase [s].
        load: Run CPU-bound competitors during each phase.
        load_procs: How many (0: one per core).
        record: The daemon records its session to MCAP.
        arms: ``("right",)`` or ``("right", "left")``; the left arm only holds.
        gc_freeze: ``realtime.gc_freeze`` of the daemon.
        daemon_cpus: ``realtime.cpu_affinity`` of the daemon (and the echo server).
        sim_cpus: CPUs of the simulator (empty: not pinned).
        fifo_priority: ``realtime.fifo_priority`` of the daemon (and the echo server).
        sim_fifo_priority: SCHED_FIFO priority of the simulator (0: normal).
        busy_poll: ``realtime.busy_poll`` of the daemon.
        wake_early: ``realtime.wake_early`` of the daemon (the hybrid wait; 0 = off),
            None for the default.
        awake_limit: ``realtime.awake_limit`` of the daemon, None for the default.
        rate: Simulator tick rate [Hz].
        live: Serve the live view in the daemon phase and run that phase twice: without
            a client, then with one WebSocket client subscribed to every channel.
    """

    seconds: float = 60.0
    load: bool = False
    load_procs: int = 0
    record: bool = True
    arms: tuple[str, ...] = ("right",)
    gc_freeze: bool = True
    daemon_cpus: tuple[int, ...] = ()
    sim_cpus: tuple[int, ...] = ()
    fifo_priority: int = 0
    sim_fifo_priority: int = 0
    busy_poll: bool = False
    wake_early: float | None = None
    awake_limit: float | None = None
    rate: float = 250.0
    live: bool = False

    def command(self) -> str:
        """The ``egm-dmp bench-loop`` command line that reproduces these settings."""
        parts = ["egm-dmp", "bench-loop", "--seconds", f"{self.seconds:g}"]
        if self.load:
            parts.append("--load")
            if self.load_procs:
                parts += ["--load-procs", str(self.load_procs)]
        if not self.record:
            parts.append("--no-record")
        if len(self.arms) == 2:
            parts += ["--arms", "both"]
        if not self.gc_freeze:
            parts.append("--no-gc-freeze")
        for cpu in self.daemon_cpus:
            parts += ["--daemon-cpu", str(cpu)]
        for cpu in self.sim_cpus:
            parts += ["--sim-cpu", str(cpu)]
        if self.fifo_priority:
            parts += ["--fifo", str(self.fifo_priority)]
        if self.sim_fifo_priority:
            parts += ["--sim-fifo", str(self.sim_fifo_priority)]
        if self.busy_poll:
            parts.append("--busy-poll")
        if self.wake_early is not None:
            parts += ["--wake-early", f"{self.wake_early:g}"]
        if self.awake_limit is not None:
            parts += ["--awake-limit", f"{self.awake_limit:g}"]
        if self.live:
            parts.append("--live")
        return " ".join(parts)


@dataclass(frozen=True)
class LatencySummary:
    """Distribution of a duration [s].

    Attributes:
        count: Samples.
        p50: Median [s].
        p99: 99th percentile [s].
        p999: 99.9th percentile [s].
        max: Largest sample [s].
        over_deadline: Samples above :data:`DEADLINE`.
    """

    count: int
    p50: float
    p99: float
    p999: float
    max: float
    over_deadline: int


def summarize(values: Sequence[float] | np.ndarray, deadline: float = DEADLINE) -> LatencySummary:
    """Percentiles of durations [s] (all NaN for no samples)."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.size == 0:
        nan = float("nan")
        return LatencySummary(0, nan, nan, nan, nan, 0)
    p50, p99, p999 = np.percentile(arr, [50.0, 99.0, 99.9])
    return LatencySummary(
        int(arr.size),
        float(p50),
        float(p99),
        float(p999),
        float(arr.max()),
        int(np.count_nonzero(arr > deadline)),
    )


@dataclass(frozen=True)
class PhaseResult:
    """One phase (``"echo"`` or ``"daemon"``).

    Attributes:
        name: Phase name.
        latency: Reply latency seen by the simulator, all arms together.
        sent: EgmRobot messages sent.
        unanswered: Messages without a reply (missed replies).
        exact_matching: One reply per message, none before its request.
        sim_clock: The simulator's clock counters (ticks, late, skipped, max_lateness).
        compute: Daemon compute time per full cycle (None: echo, or no recording).
        internal_latency: Daemon receive-to-send time per full cycle (None as above).
        full_cycle_fraction: Share of recorded cycles in RUNNING or CONVERGED.
        gc_pauses: Collections during the measured window.
        gc_pause_max: Longest of them [s].
        rss_bytes: ``VmRSS`` of the server process at the end.
        rss_peak_bytes: ``VmHWM`` of the server process (its peak RSS, start-up
            included), read at the end of the phase; the RSS target is checked on it.
        helper_rss_bytes: ``VmRSS`` of its child processes (the MCAP writer).
        helper_rss_peak_bytes: The sum of their ``VmHWM``.
        recorder: Recorder counters from the log (written, dropped, lost), if any.
        daemon_summary: The daemon's own JSON summary, if any.
        cpu_percent: CPU time of the server process (utime + stime) while the simulator
            ran, in % of one core.
        cpu_us_per_tick: The same CPU time per simulator tick (one datagram per arm) [µs].
        helper_cpu_percent: The same for its child processes (the MCAP writer).
        live_messages: Messages the live-view client received (None: no client).
    """

    name: str
    latency: LatencySummary
    sent: int
    unanswered: int
    exact_matching: bool
    sim_clock: dict[str, float]
    compute: LatencySummary | None = None
    internal_latency: LatencySummary | None = None
    full_cycle_fraction: float | None = None
    gc_pauses: int | None = None
    gc_pause_max: float | None = None
    rss_bytes: int = 0
    rss_peak_bytes: int = 0
    helper_rss_bytes: int = 0
    helper_rss_peak_bytes: int = 0
    recorder: dict[str, Any] | None = None
    daemon_summary: dict[str, Any] | None = None
    cpu_percent: float | None = None
    helper_cpu_percent: float | None = None
    live_messages: int | None = None
    cpu_us_per_tick: float | None = None


@dataclass(frozen=True)
class TargetCheck:
    """One target: ``value`` against ``limit`` (same unit)."""

    name: str
    value: float
    limit: float
    passed: bool


@dataclass(frozen=True)
class BenchReport:
    """A finished benchmark."""

    command: str
    settings: BenchSettings
    echo: PhaseResult
    daemon: PhaseResult
    targets: tuple[TargetCheck, ...]
    machine: dict[str, Any] = field(default_factory=dict)
    daemon_live_client: PhaseResult | None = None

    @property
    def passed(self) -> bool:
        """Every target met."""
        return all(t.passed for t in self.targets)

    def to_dict(self) -> dict[str, Any]:
        """The report as plain data (JSON-ready)."""
        data: dict[str, Any] = _finite(asdict(self))
        data["passed"] = self.passed
        return data


def _finite(value: Any) -> Any:
    """``value`` with NaN replaced by None, so that the JSON is strict."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    if isinstance(value, float) and value != value:
        return None
    return value


def _within(name: str, value: float, limit: float) -> TargetCheck:
    return TargetCheck(name, value, limit, bool(value <= limit))


def evaluate_targets(
    echo: PhaseResult, daemon: PhaseResult, arms: int = 1
) -> tuple[TargetCheck, ...]:
    """Compare a daemon phase with the echo phase of the same run against the targets
    (``arms``: how many arms the daemon served, for the CPU target)."""
    gap = daemon.latency.p99 - echo.latency.p99
    max_gap = daemon.latency.max - echo.latency.max
    checks = [
        TargetCheck("p99 gap to echo [ms]", gap * 1e3, _P99_MARGIN * 1e3, bool(gap <= _P99_MARGIN)),
        _within("max gap to echo [ms]", max_gap * 1e3, _MAX_MARGIN * 1e3),
        TargetCheck(
            "max latency [ms]",
            daemon.latency.max * 1e3,
            DEADLINE * 1e3,
            bool(daemon.latency.max <= DEADLINE),
        ),
        TargetCheck("missed replies", daemon.unanswered, 0, daemon.unanswered == 0),
    ]
    if daemon.compute is not None:
        med = daemon.compute.p50
        checks.append(
            TargetCheck(
                "compute median [us]",
                med * 1e6,
                _COMPUTE_MEDIAN * 1e6,
                bool(med <= _COMPUTE_MEDIAN),
            )
        )
    if daemon.internal_latency is not None:
        internal = daemon.internal_latency
        checks.append(_within("in-daemon median [us]", internal.p50 * 1e6, _INTERNAL_MEDIAN * 1e6))
        checks.append(_within("in-daemon p99 [us]", internal.p99 * 1e6, _INTERNAL_P99 * 1e6))
    if daemon.cpu_percent is not None:
        limit = _CPU_LIMIT[min(max(arms, 1), 2)]
        checks.append(_within("CPU [% of one core]", daemon.cpu_percent, limit))
    peak = daemon.rss_peak_bytes
    checks.append(
        TargetCheck("peak RSS [MB]", peak / 2**20, _RSS_LIMIT / 2**20, peak <= _RSS_LIMIT)
    )
    return tuple(checks)


# -- processes -------------------------------------------------------------------------------


@contextlib.contextmanager
def _cpu_load(enabled: bool, count: int = 0) -> Iterator[None]:
    """``count`` busy-looping Python processes (0: one per core) while the block runs."""
    procs: list[subprocess.Popen[bytes]] = []
    if enabled:
        for _ in range(count or os.cpu_count() or 1):
            procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"]))
    try:
        yield
    finally:
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait()


def _stop(proc: subprocess.Popen[str], timeout: float = 30.0) -> tuple[str, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


def _proc_status(pid: int) -> dict[str, int]:
    """VmRSS and VmHWM of a process [bytes] (0 if it is gone)."""
    out = {"VmRSS": 0, "VmHWM": 0}
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key, _sep, value = line.partition(":")
            if key in out:
                out[key] = int(value.split()[0]) * 1024
    return out


def _descendants(pid: int) -> list[int]:
    found: list[int] = []
    stack = [pid]
    while stack:
        parent = stack.pop()
        with contextlib.suppress(OSError):
            for task in Path(f"/proc/{parent}/task").iterdir():
                children = [int(c) for c in (task / "children").read_text().split()]
                found += children
                stack += children
    return found


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value))


def _write_toml(path: Path, tables: dict[str, dict[str, Any]]) -> None:
    lines = []
    for name, table in tables.items():
        lines.append(f"[{name}]")
        lines += [f"{key} = {_toml_value(value)}" for key, value in table.items()]
        lines.append("")
    path.write_text("\n".join(lines), encoding="utf-8")


@dataclass(frozen=True)
class _Plan:
    """Files and start poses shared by both phases."""

    workdir: Path
    dmp_path: Path
    homes: dict[str, list[float]]
    scenario: str


def _prepare(workdir: Path, arms: Sequence[str]) -> _Plan:
    from egm_dmp.dmp import primitive as dmp
    from egm_dmp.offline.setups import daemon_setup
    from egm_dmp.robot.kinematics import HOME_CONFIGURATION

    setup = daemon_setup(2)
    dmp_path = workdir / "setup2.json"
    dmp.save(setup.params, dmp_path)
    homes = {"right": [float(v) for v in setup.q_start]}
    if "left" in arms:
        homes["left"] = [float(v) for v in HOME_CONFIGURATION["left"]]
    return _Plan(workdir, dmp_path, homes, setup.scenario)


def _sim_argv(settings: BenchSettings, plan: _Plan, ports: dict[str, int], out: Path) -> list[str]:
    argv = [sys.executable, "-m", "sim_server.latency", "--seconds", f"{settings.seconds:g}"]
    argv += ["--rate", f"{settings.rate:g}", "--scenario", plan.scenario, "--out", str(out)]
    # The echo's replies are not valid EgmSensor: keep the session alive in both phases.
    argv += ["--comm-timeout", "1e6"]
    for arm, port in ports.items():
        argv += [
            f"--sensor-{arm}",
            f"127.0.0.1:{port}",
            f"--home-{arm}",
            json.dumps(plan.homes[arm]),
        ]
    for cpu in settings.sim_cpus:
        argv += ["--cpu", str(cpu)]
    if settings.sim_fifo_priority:
        argv += ["--fifo", str(settings.sim_fifo_priority)]
    return argv


def _run_sim(
    settings: BenchSettings, plan: _Plan, ports: dict[str, int], tag: str
) -> dict[str, Any]:
    out = plan.workdir / f"sim_{tag}.json"
    proc = subprocess.run(
        _sim_argv(settings, plan, ports, out),
        capture_output=True,
        text=True,
        timeout=settings.seconds + _STARTUP_TIMEOUT,
        check=False,
    )
    if proc.returncode != 0 or not out.exists():
        raise RuntimeError(f"simulator failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    result: dict[str, Any] = json.loads(out.read_text())
    return result


def _sim_latency(sim: dict[str, Any]) -> tuple[LatencySummary, int, int, bool]:
    values: list[int] = []
    sent = unanswered = 0
    exact = True
    for arm in sim["arms"].values():
        values += arm["latencies_ns"]
        sent += arm["sent"]
        unanswered += arm["unanswered"]
        exact = exact and bool(arm["exact"])
    return summarize(np.asarray(values, dtype=np.float64) * 1e-9), sent, unanswered, exact


def _echo_phase(settings: BenchSettings, plan: _Plan) -> PhaseResult:
    ports = {arm: free_udp_port() for arm in settings.arms}
    with _cpu_load(settings.load, settings.load_procs):
        servers = []
        try:
            for port in ports.values():
                argv = [sys.executable, "-m", "egm_dmp.tools.echo_server", "--port", str(port)]
                for cpu in settings.daemon_cpus:
                    argv += ["--cpu", str(cpu)]
                if settings.fifo_priority:
                    argv += ["--fifo", str(settings.fifo_priority)]
                proc = subprocess.Popen(
                    argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
                )
                servers.append(proc)
                wait_for_bind(proc, [port], _STARTUP_TIMEOUT)
            sim = _run_sim(settings, plan, ports, "echo")
            status = _proc_status(servers[0].pid)
        finally:
            for proc in servers:
                _stop(proc)
    latency, sent, unanswered, exact = _sim_latency(sim)
    return PhaseResult(
        "echo",
        latency,
        sent,
        unanswered,
        exact,
        sim["clock"],
        rss_bytes=status["VmRSS"],
        rss_peak_bytes=status["VmHWM"],
    )


def _cpu_ticks(pid: int) -> int:
    """utime + stime of a process [clock ticks] (0 if it is gone)."""
    with contextlib.suppress(OSError, IndexError, ValueError):
        fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
        return int(fields[11]) + int(fields[12])
    return 0


def _free_tcp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def _daemon_config(
    settings: BenchSettings,
    plan: _Plan,
    ports: dict[str, int],
    log: Path,
    live_port: int | None = None,
) -> Path:
    tables: dict[str, dict[str, Any]] = {
        "daemon": {"quiet": True, "log": str(log) if settings.record else ""},
        "realtime": {
            "gc_freeze": settings.gc_freeze,
            "cpu_affinity": list(settings.daemon_cpus),
            "fifo_priority": settings.fifo_priority,
            "busy_poll": settings.busy_poll,
            "policy": "enforce",
            **({} if settings.wake_early is None else {"wake_early": settings.wake_early}),
            **({} if settings.awake_limit is None else {"awake_limit": settings.awake_limit}),
        },
        # The command channel on any free port: the benchmark does not command it.
        "control": {"address": "127.0.0.1:0"},
    }
    for arm, port in ports.items():
        tables[f"arms.{arm}"] = {
            "port": port,
            "bind": "127.0.0.1",
            "robot": "127.0.0.1",
            "dmp": str(plan.dmp_path) if arm == "right" else "",
        }
    if live_port is not None:
        tables["live"] = {"address": f"127.0.0.1:{live_port}"}
    path = plan.workdir / "daemon.toml"
    _write_toml(path, tables)
    return path


def _telemetry(log: Path) -> tuple[LatencySummary, LatencySummary, float, dict[str, Any] | None]:
    from egm_dmp.record.reader import read_session

    data = read_session(log)
    compute: list[np.ndarray] = []
    internal: list[np.ndarray] = []
    total = full = 0
    for arm in data.telemetry.values():
        mode = arm.series("mode")
        running = (mode == _MODE_RUNNING) | (mode == _MODE_CONVERGED)
        total += len(arm)
        full += int(np.count_nonzero(running))
        compute.append(arm.series("compute_time")[running])
        internal.append(arm.series("latency")[running])
    fraction = full / total if total else 0.0
    return (
        summarize(np.concatenate(compute) if compute else []),
        summarize(np.concatenate(internal) if internal else []),
        fraction,
        dict(data.recorder_stats) if data.recorder_stats is not None else None,
    )


def _daemon_phase(
    settings: BenchSettings, plan: _Plan, *, client: bool = False, name: str = "daemon"
) -> PhaseResult:
    # The daemon measured runs compiled from its first cycle: fill the kernel cache first,
    # in a process of its own (numba loaded in this one would keep LLVM's pages shared,
    # and resident in the daemon's RSS, however the daemon releases them).
    subprocess.run(
        [sys.executable, "-m", "egm_dmp.daemon.kernels"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        check=False,
    )
    ports = {arm: free_udp_port() for arm in settings.arms}
    log = plan.workdir / f"{'session' if name == 'daemon' else name}.mcap"
    gc_log = plan.workdir / "gc.json"
    live_port = _free_tcp_port() if settings.live and settings.record else None
    config = _daemon_config(settings, plan, ports, log, live_port)
    argv = [sys.executable, "-m", "egm_dmp.tools.loopbench", "--gc-log", str(gc_log)]
    argv += ["run", "--config", str(config), "--quiet"]
    probe = None
    hz = os.sysconf("SC_CLK_TCK")
    with _cpu_load(settings.load, settings.load_procs):
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            early = wait_for_ready(proc, timeout=_STARTUP_TIMEOUT)
            helper_pids = _descendants(proc.pid)
            if client and live_port is not None:
                probe = _live_client(live_port)
            ticks0, t0 = _cpu_ticks(proc.pid), time.monotonic()
            helper0 = sum(_cpu_ticks(pid) for pid in helper_pids)
            sim = _run_sim(settings, plan, ports, name)
            wall = time.monotonic() - t0
            cpu_seconds = (_cpu_ticks(proc.pid) - ticks0) / hz
            cpu = 100.0 * cpu_seconds / wall
            helper_cpu = 100.0 * (sum(_cpu_ticks(p) for p in helper_pids) - helper0) / hz / wall
            status = _proc_status(proc.pid)
            helper_status = [_proc_status(pid) for pid in _descendants(proc.pid)]
            helpers = sum(h["VmRSS"] for h in helper_status)
            helpers_peak = sum(h["VmHWM"] for h in helper_status)
            live_messages = sum(probe.counts.values()) if probe is not None else None
        finally:
            if probe is not None:
                probe.close()
            out, err = _stop(proc)
    if proc.returncode != 0:
        err = early + err
        raise RuntimeError(f"daemon failed ({proc.returncode}): {err.strip()[-2000:]}")
    summary: dict[str, Any] | None
    try:
        summary = json.loads(out)
    except json.JSONDecodeError:
        summary = None
    pauses = json.loads(gc_log.read_text()) if gc_log.exists() else []
    window = [p for p in pauses if sim["start_monotonic_ns"] <= p[0] <= sim["end_monotonic_ns"]]
    latency, sent, unanswered, exact = _sim_latency(sim)
    ticks = sent / max(len(settings.arms), 1)
    compute = internal = None
    fraction = None
    recorder = None
    if settings.record and log.exists():
        compute, internal, fraction, recorder = _telemetry(log)
    return PhaseResult(
        name,
        latency,
        sent,
        unanswered,
        exact,
        sim["clock"],
        compute=compute,
        internal_latency=internal,
        full_cycle_fraction=fraction,
        gc_pauses=len(window),
        gc_pause_max=max((p[1] for p in window), default=0) * 1e-9,
        rss_bytes=status["VmRSS"],
        rss_peak_bytes=status["VmHWM"],
        helper_rss_bytes=helpers,
        helper_rss_peak_bytes=helpers_peak,
        recorder=recorder,
        daemon_summary=summary,
        cpu_percent=cpu,
        helper_cpu_percent=helper_cpu,
        live_messages=live_messages,
        cpu_us_per_tick=cpu_seconds / ticks * 1e6 if ticks else None,
    )


def _live_client(port: int) -> Any:
    """A WebSocket client subscribed to every channel of the live view (all arms' topics
    are advertised by the first cycles; the simulator has not started yet, so the per-arm
    channels are subscribed as they appear)."""
    from egm_dmp.tools.live_probe import LiveProbe

    probe = LiveProbe(f"ws://127.0.0.1:{port}")
    probe.wait_for(lambda: len(probe.channels) >= 4, 10.0)
    probe.subscribe()
    threading.Thread(target=_subscribe_new, args=(probe,), daemon=True).start()
    return probe


def _subscribe_new(probe: Any) -> None:
    """Subscribe to channels advertised later (the arms' topics on their first cycle)."""
    seen = set(probe.topics())
    while not probe._closed.is_set():
        time.sleep(0.2)
        new = [t for t in probe.topics() if t not in seen]
        if new:
            seen.update(new)
            with contextlib.suppress(Exception):
                probe.subscribe(new)


def _machine() -> dict[str, Any]:
    with contextlib.suppress(OSError):
        load1, load5, _load15 = os.getloadavg()
        return {"cpus": os.cpu_count(), "loadavg_1min": load1, "loadavg_5min": load5}
    return {"cpus": os.cpu_count()}


def run_bench(
    settings: BenchSettings,
    workdir: Path | None = None,
    progress: Callable[[str], None] | None = None,
) -> BenchReport:
    """Run the echo phase, then the daemon phase (module docstring).

    Args:
        settings: What to run.
        workdir: Where the DMP, configs, the MCAP log and raw results go (a temporary
            directory, removed afterwards, if None).
        progress: Called with one line before each phase.

    Raises:
        RuntimeError: if a server or the simulator fails to start or exits with an error.
    """
    with contextlib.ExitStack() as stack:
        if workdir is None:
            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="bench-loop-")))
        workdir = workdir.resolve()
        workdir.mkdir(parents=True, exist_ok=True)
        plan = _prepare(workdir, settings.arms)
        machine = _machine()
        if progress is not None:
            progress(f"echo phase: {settings.seconds:g} s")
        echo = _echo_phase(settings, plan)
        if progress is not None:
            progress(f"daemon phase: {settings.seconds:g} s")
        daemon = _daemon_phase(settings, plan)
        with_client = None
        if settings.live:
            if progress is not None:
                progress(f"daemon phase with a live-view client: {settings.seconds:g} s")
            with_client = _daemon_phase(settings, plan, client=True, name="daemon_live_client")
    return BenchReport(
        settings.command(),
        settings,
        echo,
        daemon,
        evaluate_targets(echo, daemon, len(settings.arms)),
        machine,
        daemon_live_client=with_client,
    )


# -- report ----------------------------------------------------------------------------------


def _ms(value: float | None) -> str:
    return "-" if value is None or value != value else f"{value * 1e3:.3f}"


def _stage(name: str, lat: LatencySummary | None, extra: str = "") -> str:
    if lat is None:
        return f"  {name:24s} not available (recording off)"
    return (
        f"  {name:24s} {_ms(lat.p50):>7s} {_ms(lat.p99):>7s} {_ms(lat.p999):>7s} "
        f"{_ms(lat.max):>7s}  {extra}"
    ).rstrip()


def _stages(report: BenchReport) -> list[str]:
    """One line per stage: the echo's reply, the daemon's reply (and its gaps to the
    echo's), the daemon's receive-to-send time and its compute time."""
    e, d = report.echo, report.daemon
    share = d.full_cycle_fraction or 0.0
    gaps = (
        f"p99 {(d.latency.p99 - e.latency.p99) * 1e3:+.3f}, "
        f"max {(d.latency.max - e.latency.max) * 1e3:+.3f} to the echo; "
        f"n={d.latency.count}, >4ms {d.latency.over_deadline}, missed {d.unanswered}"
    )
    return [
        f"by stage [ms]              {'p50':>7s} {'p99':>7s} {'p99.9':>7s} {'max':>7s}",
        _stage(
            "echo reply (egm-sim)",
            e.latency,
            f"n={e.latency.count}, >4ms {e.latency.over_deadline}, missed {e.unanswered}",
        ),
        _stage("daemon reply (egm-sim)", d.latency, gaps),
        _stage("in daemon, recv to send", d.internal_latency, f"({share:.0%} of cycles)"),
        _stage("  of which compute", d.compute, "(decode to the last sendto)"),
    ]


def _cpu_line(measured: PhaseResult) -> str:
    per_tick = measured.cpu_us_per_tick
    tick = "" if per_tick is None else f" = {per_tick:.0f} us per 250 Hz tick"
    return (
        f"{measured.name} CPU while egm-sim ran: {measured.cpu_percent:.1f} % of one core"
        f"{tick}; recorder process {measured.helper_cpu_percent or 0.0:.1f} %"
    )


def format_report(report: BenchReport) -> str:
    """A text report: the stages' latencies, the daemon's CPU, memory and the targets."""
    lines = [f"command: {report.command}", "", *_stages(report)]
    for measured in (report.daemon, report.daemon_live_client):
        if measured is not None and measured.cpu_percent is not None:
            lines.append(_cpu_line(measured))
    d = report.daemon
    lines.append(
        f"daemon GC pauses in the loop: {d.gc_pauses} (max {_ms(d.gc_pause_max)} ms); "
        f"RSS {d.rss_bytes / 2**20:.1f} MB (peak {d.rss_peak_bytes / 2**20:.1f} MB), "
        f"recorder process {d.helper_rss_bytes / 2**20:.1f} MB "
        f"(peak {d.helper_rss_peak_bytes / 2**20:.1f} MB)"
    )
    if d.recorder:
        lines.append(
            f"recorder: {d.recorder.get('written', '?')} written, "
            f"{d.recorder.get('dropped', '?')} dropped, {d.recorder.get('lost', '?')} lost"
        )
    for phase in (report.echo, report.daemon):
        clk = phase.sim_clock
        lines.append(
            f"egm-sim clock ({phase.name}): {clk['ticks']} ticks, {clk['late']} late, "
            f"{clk['skipped']} skipped, max lateness {clk['max_lateness'] * 1e3:.2f} ms"
        )
    live = report.daemon_live_client
    if live is not None:
        gap = (live.latency.p99 - report.daemon.latency.p99) * 1e3
        lines.append(
            f"live view A/B: p99 without a client {_ms(report.daemon.latency.p99)} ms, with "
            f"one client on every channel {_ms(live.latency.p99)} ms ({gap:+.3f} ms; "
            f"client got {live.live_messages} messages); max {_ms(live.latency.max)} ms, "
            f"missed {live.unanswered}"
        )
    lines.append("targets:")
    for t in report.targets:
        lines.append(
            f"  [{'ok' if t.passed else 'FAIL'}] {t.name}: {t.value:.3f} (limit {t.limit:g})"
        )
    m = report.machine
    if "loadavg_1min" in m:
        lines.append(f"machine: {m['cpus']} CPUs, load average {m['loadavg_1min']:.2f} at start")
    return "\n".join(lines)


# -- the daemon wrapper (python -m egm_dmp.tools.loopbench --gc-log FILE run ...) -----------------


def _exit_status(code: object) -> int:
    """The process exit status of ``SystemExit(code)``."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def _daemon_main(argv: Sequence[str]) -> int:
    """Run ``egm-dmp`` with every GC pause recorded to a JSON file at exit.

    Each pause is ``[monotonic start ns, duration ns, generation]``.
    """
    if len(argv) < 2 or argv[0] != "--gc-log":
        print(
            "usage: python -m egm_dmp.tools.loopbench --gc-log FILE egm-dmp-args...",
            file=sys.stderr,
        )
        return 2
    path, rest = Path(argv[1]), list(argv[2:])
    pauses: list[list[int]] = []
    started = [0, 0]

    def on_gc(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            started[0], started[1] = time.monotonic_ns(), time.perf_counter_ns()
        else:
            pauses.append([started[0], time.perf_counter_ns() - started[1], info["generation"]])

    gc.callbacks.append(on_gc)
    # The program itself, as `python -m egm_dmp.cli ARGS` would run it, in this process.
    sys.argv = ["egm-dmp", *rest]
    try:
        runpy.run_module("egm_dmp.cli", run_name="__main__", alter_sys=True)
        return 0
    except SystemExit as stop:
        return _exit_status(stop.code)
    finally:
        gc.callbacks.remove(on_gc)
        path.write_text(json.dumps(pauses), encoding="utf-8")


if __name__ == "__main__":
    raise SystemExit(_daemon_main(sys.argv[1:]))
