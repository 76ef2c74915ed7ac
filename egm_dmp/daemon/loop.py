"""The EGM daemon: one process, one UDP socket per arm, the robot as the clock.

Real-time contract:

* Every valid ``EgmRobot`` gets exactly one ``EgmSensor`` reply, at once, to
  its source address; nothing waits for a timer. When several datagrams are
  queued, the socket is drained, ONE control cycle is computed from the newest
  valid message, and every queued valid message is answered (oldest first)
  with that reference, each reply with its own ``seqno``.
* Invalid datagrams (:class:`~egm_dmp.errors.ProtocolError` in the codec) get
  no reply, are counted per reason and produce at most one log line per second
  per reason. Datagrams from another address than the configured robot are
  dropped in the transport, counted and never answered.
* The first message of a session is answered by holding the measured joints
  (no jump); see :mod:`egm_dmp.egm.session` for session and mode rules and
  :mod:`egm_dmp.control.cycle` for the cycle.
* Waiting (``[realtime]``): the hybrid wait sleeps in ``select`` until
  ``wake_early`` before an arm's next datagram is due (its period is learned from
  the stream), then polls awake for at most ``awake_limit`` past the due time, so
  that the CPU is not in an idle state when the datagram comes; ``busy_poll`` polls
  all the time; ``wake_early = 0`` always sleeps until a datagram.
* The command channel (``[control]``, :mod:`egm_dmp.daemon.commanding`) is one more
  socket in the same ``select``; it is read after every reply of the iteration is
  sent, and a command takes effect at the arm's next cycle. Event lines raised
  inside a cycle (a session start, a mode change, a rejection) are written after
  that cycle's last reply.
* A ``select`` timeout is the watchdog: silence longer than
  ``daemon.watchdog_timeout`` sets the arm to WAITING and records an event;
  the robot's return starts a new session.
* SIGINT/SIGTERM (or ``daemon.seconds``) stops gracefully: a moving arm's
  reference is braked to rest within the joint speed and acceleration limits,
  then held for ``daemon.stop_hold_cycles`` replies per arm (or until the robot
  is silent), then the session log is finalised. Exit code 0.
* The hot path records (``SessionRecorder`` in a separate process); it logs
  only rare events (a session start, a mode change, a watchdog, at most one
  rejection line per second and reason). Latency is ``perf_counter_ns`` from
  the return of ``recvfrom`` to after the last ``sendto``; compute time spans
  the same interval minus the receive, i.e. decode, the cycle, encode and the
  send calls.

In-process use::

    with Daemon(load_config("sim.toml")) as daemon:
        summary = daemon.run(seconds=2.0)

Messages go through :mod:`logging`, never straight to a stream: events to the
``egm_dmp.daemon`` logger (WARNING for rejections, drops, the watchdog and
real-time requests not granted; INFO for sessions, mode changes, the stop and
the session log's final counts), each record with a ``kind`` attribute
(``"session"``, ``"mode"``, ``"rejection"``, ``"watchdog"``, ``"realtime"``,
``"log"``); the status line to ``egm_dmp.daemon.status`` (INFO, every
``daemon.status_interval``; never with ``daemon.quiet``). A program that
configures no logging sees nothing; ``egm-dmp run`` prints them as
``egm-dmp: ...`` lines on stderr.

**Contact sensing** (``wrench.source``, :mod:`egm_dmp.control.contact`). With
``"netft"`` the daemon owns one :class:`~egm_dmp.sensors.netft.NetFtClient`: its socket
is registered with the same selector, :meth:`~egm_dmp.sensors.netft.NetFtClient.poll`
runs on every loop iteration before the arms are served (it drains the sensor's records
and re-sends the start request while none arrive), and each cycle gets the newest valid
sample, or none when it is older than ``wrench.sensor.stale_after``. A stale or untared
sensor holds the arm (the mode machine's ``sensor_ready``). What the contact input has to
say (a missing ``torqueRef`` or ``measuredForce``, a stale sensor, a tare, rejected
readings) is logged as events (``kind`` ``"contact"`` or ``"rejection"``) only after the
cycle's replies are sent, rejections at most once per second per reason; the status line
names the source and its state, and the summary has its counts.

Each arm's channel comes from ``transport_factory`` (:func:`udp_transport` by
default; anything that provides :class:`~egm_dmp.egm.transport.Transport`), and
:meth:`Daemon.poll_once` serves what is queued, one step at a time, so that a
test can drive the loop cycle by cycle without sockets.
"""

from __future__ import annotations

import json
import logging
import math
import selectors
import signal
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any, Protocol

import numpy as np

from egm_dmp.config import ArmChannelConfig, Config, parse_address
from egm_dmp.control.cycle import ControlCycle, CycleResult
from egm_dmp.control.modes import ModeInputs, next_mode
from egm_dmp.control.telemetry import ARM_NAMES, LAYOUT, Mode
from egm_dmp.daemon.commanding import ArmCommandState, CommandHandler
from egm_dmp.daemon.feedback import feedback_of, robot_ready
from egm_dmp.daemon.kernels import KernelLoader
from egm_dmp.daemon.realtime import GcGuard, apply_policy
from egm_dmp.daemon.session_log import open_session_log
from egm_dmp.dmp import jit
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.dmp.primitive import load as load_dmp
from egm_dmp.egm.codec import RobotDecoder, RobotMessage, SensorEncoder
from egm_dmp.egm.session import SessionStart, SessionState, is_silent, observe
from egm_dmp.egm.transport import Datagram, Transport, UdpChannel, resolve_host
from egm_dmp.errors import AddressError, ConfigError, ProtocolError, bind_error
from egm_dmp.remote.server import ControlServer
from egm_dmp.robot.kinematics import ArmModel
from egm_dmp.sensors.netft import NetFtClient, RejectionEvent
from egm_dmp.sensors.rdt import DEFAULT_PORT as RDT_PORT
from egm_dmp.system.scheduling import set_timer_slack

__all__ = [
    "LOGGER_NAME",
    "STATUS_LOGGER_NAME",
    "ArmRuntime",
    "Daemon",
    "DaemonSummary",
    "TransportFactory",
    "udp_transport",
]

#: Logger of the daemon's events; the status line goes to its child ``.status``.
LOGGER_NAME = "egm_dmp.daemon"
STATUS_LOGGER_NAME = "egm_dmp.daemon.status"
_LOG = logging.getLogger(LOGGER_NAME)
_STATUS_LOG = logging.getLogger(STATUS_LOGGER_NAME)

_LATENCY_WINDOW = 4096
# Hybrid wait: the robot periods it believes in, and the timer slack it asks for.
_MIN_PERIOD_NS = 1_000_000
_MAX_PERIOD_NS = 100_000_000
_TIMER_SLACK_NS = 1_000
_REJECT_LOG_INTERVAL = 1.0
#: How often an arm that hears no robot says so [s].
_SILENCE_REPORT_INTERVAL = 10.0

#: Makes one arm's channel from its name and configuration.
TransportFactory = Callable[[str, ArmChannelConfig], Transport]


def _configured_dmps(config: Config) -> dict[str, DmpParameters | None]:
    """The DMP files named by ``arms.<arm>.dmp`` (None where none is named)."""
    return {name: load_dmp(arm.dmp) if arm.dmp else None for name, arm in config.arms.items()}


def control_server(config: Config) -> ControlServer:
    """The command channel's socket of ``[control]`` (bound; not for ``"off"``).

    Raises:
        ConfigError: a non-loopback address without a key.
        AddressError: the address cannot be bound (an :class:`OSError`), naming
            ``control.address``.
    """
    c = config.control
    try:
        return ControlServer(c.host, c.port, key=c.key, allow=c.allow)
    except OSError as exc:
        raise bind_error(exc, c.host, c.port, host_field=("control.address", c.address)) from None


def _session_index(arm: Any) -> int:
    return int(arm.session.index)


def udp_transport(name: str, arm: ArmChannelConfig) -> UdpChannel:
    """The default transport: a bound :class:`UdpChannel` for ``arms.<name>``.

    Raises:
        AddressError: (an :class:`OSError`) when the port cannot be bound, naming
            ``arms.<name>.bind`` or ``arms.<name>.port``, or the robot host does not
            resolve, naming ``arms.<name>.robot``.
    """
    try:
        robot_ip = resolve_host(arm.robot_host)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise AddressError(f"arms.{name}.robot", arm.robot, reason, exc.errno) from None
    try:
        return UdpChannel(
            name,
            arm.bind,
            arm.port,
            robot_host=robot_ip,
            robot_port=arm.robot_port,
            max_datagram=arm.max_datagram,
        )
    except OSError as exc:
        raise bind_error(
            exc,
            arm.bind,
            arm.port,
            host_field=(f"arms.{name}.bind", arm.bind),
            port_field=(f"arms.{name}.port", arm.port),
        ) from None


class _Recorder(Protocol):
    """The subset of :class:`egm_dmp.record.recorder.SessionRecorder` the daemon uses."""

    def record_cycle(
        self, log_time_ns: int, robot_bytes: bytes, sensor_bytes: bytes, telemetry: Any
    ) -> bool: ...

    def record_event(
        self,
        log_time_ns: int,
        level: int,
        text: str,
        *,
        kind: int = 0,
        arm: int = -1,
        mode_from: int = 0,
        mode_to: int = 0,
    ) -> bool: ...


# Event levels and kinds (numbers of egm_dmp.record.recorder.Level / EventKind).
_INFO, _WARNING = 2, 3
_KIND_CONTACT, _KIND_MODE, _KIND_REJECTION, _KIND_WATCHDOG, _KIND_SESSION = 0, 1, 2, 3, 4
_KIND_KERNELS = 7
_LOG_LEVELS = {_INFO: logging.INFO, _WARNING: logging.WARNING}
_KIND_NAMES = {
    _KIND_CONTACT: "contact",
    _KIND_MODE: "mode",
    _KIND_REJECTION: "rejection",
    _KIND_WATCHDOG: "watchdog",
    _KIND_SESSION: "session",
    _KIND_KERNELS: "kernels",
}


class _ControlKey:
    """Selector data of the command channel's socket."""

    __slots__ = ()


class _KernelKey:
    """Selector data of the compiler process's output pipe."""


class _SensorKey:
    """Selector data of an F/T sensor's socket (its datagrams are read by ``poll``)."""

    __slots__ = ("arm",)

    def __init__(self, arm: ArmRuntime) -> None:
        self.arm = arm


def netft_client(config: Config) -> NetFtClient:
    """The RDT client of ``[wrench.netft]`` and ``[wrench.sensor]`` (not yet started).

    Raises:
        ConfigError: the sensor's host does not resolve.
        AddressError: (an :class:`OSError`) the local socket cannot be bound, naming
            ``wrench.netft.bind`` or ``wrench.netft.local_port``.
    """
    wrench = config.wrench
    net, sensor = wrench.netft, wrench.sensor
    host, port = parse_address(net.address, "wrench.netft.address")
    try:
        return NetFtClient(
            host,
            counts_per_force=net.counts_per_force,
            counts_per_torque=net.counts_per_torque,
            port=RDT_PORT if port is None else port,
            bind=net.bind,
            local_port=net.local_port,
            force_limit=sensor.max_force,
            torque_limit=sensor.max_torque,
            stale_after=sensor.stale_after,
            restart_after=net.restart_after,
        )
    except ConfigError as exc:
        if exc.field == "host":  # the host of wrench.netft.address
            raise ConfigError("wrench.netft.address", net.address, exc.reason) from None
        raise ConfigError(f"wrench.netft.{exc.field}", exc.value, exc.reason) from None
    except OSError as exc:
        raise bind_error(
            exc,
            net.bind,
            net.local_port,
            host_field=("wrench.netft.bind", net.bind),
            port_field=("wrench.netft.local_port", net.local_port),
        ) from None


@dataclass
class ArmRuntime:
    """Everything the loop keeps for one arm (mutable, owned by the daemon)."""

    name: str
    index: int
    channel: Transport
    decoder: RobotDecoder
    encoder: SensorEncoder
    control: ControlCycle
    mode: Mode = Mode.WAITING
    session: SessionState = field(default_factory=SessionState)
    last_result: CycleResult | None = None
    rejections: dict[str, int] = field(default_factory=dict)
    last_reject_log: dict[str, float] = field(default_factory=dict)
    cycles: int = 0
    replies: int = 0
    stale: int = 0
    missed: int = 0
    watchdogs: int = 0
    sessions: int = 0
    stop_replies: int = 0
    last_recv_ns: int = 0
    modes_seen: set[Mode] = field(default_factory=set)
    latencies_ns: Any = field(default_factory=lambda: np.zeros(_LATENCY_WINDOW, dtype=np.int64))
    n_latencies: int = 0
    max_latency_ns: int = 0
    foreign_logged: int = 0
    last_drop_log: float = -math.inf
    sensor: NetFtClient | None = None
    contact_logged: dict[str, int] = field(default_factory=dict)
    contact_log_time: dict[str, float] = field(default_factory=dict)
    commands: ArmCommandState = field(default_factory=ArmCommandState)
    period_ns: int = 0
    silence_reported: float = 0.0


@dataclass(frozen=True)
class DaemonSummary:
    """What a finished run did, per arm and overall."""

    cycles: dict[str, int]
    replies: dict[str, int]
    rejections: dict[str, dict[str, int]]
    transport: dict[str, dict[str, int]]
    sessions: dict[str, int]
    watchdogs: dict[str, int]
    final_mode: dict[str, str]
    modes_seen: dict[str, list[str]]
    safety_events: dict[str, int]
    max_latency_ms: float
    gc_collections: int
    gc_pause_max_ms: float
    contact: dict[str, dict[str, Any]] = field(default_factory=dict)
    control: dict[str, Any] = field(default_factory=dict)
    kernels: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> str:
        """The summary as JSON."""
        return json.dumps(asdict(self), indent=2, sort_keys=True)


class Daemon:
    """The EGM control loop over one or two arms.

    The channels are open once the constructor returns (the robot can send);
    :meth:`run` serves them until a stop, :meth:`close` (or leaving the ``with``
    block) closes them and a session log the daemon opened itself.

    Args:
        config: Validated configuration (``config.arms`` selects the arms).
        dmps: DMP per arm name; an arm without one only holds. None loads
            ``arms.<arm>.dmp`` of the configuration (paths as given there).
        recorder: A :class:`egm_dmp.record.recorder.SessionRecorder` the caller
            owns, or None: then ``daemon.log``, if set, names a session log that
            the daemon opens and closes itself.
        hold_only: Never run a DMP (``egm-dmp record``).
        models: Prebuilt arm models (tests); built from the URDF otherwise.
        transport_factory: Makes each arm's channel (default :func:`udp_transport`).
        library: DMPs the command channel can start, by arm name and DMP name (the
            arms' own DMPs join it under their file names).
        command_channel: Serve the command channel of ``[control]`` (unless its
            address is ``"off"``); False never opens it (``egm-dmp record``).
        control_socket: The command channel's socket, bound by the caller (who needed
            its port before the daemon existed, for the live view's services); the
            daemon owns it from here on. None binds ``[control]`` itself.

    Raises:
        OSError: when a port cannot be bound.
        DmpFileError: when ``dmps`` is None and a configured DMP file is bad.
    """

    def __init__(
        self,
        config: Config,
        dmps: Mapping[str, DmpParameters | None] | None = None,
        *,
        recorder: Any = None,
        hold_only: bool = False,
        models: Mapping[str, ArmModel] | None = None,
        transport_factory: TransportFactory = udp_transport,
        library: Mapping[str, Mapping[str, DmpParameters]] | None = None,
        command_channel: bool = True,
        control_socket: ControlServer | None = None,
        background_kernels: bool = False,
    ) -> None:
        self.config = config
        self.recorder: _Recorder | None = recorder
        self.arms: list[ArmRuntime] = []
        #: Final counts of the session log the daemon opened itself (after :meth:`close`).
        self.log_stats: Any = None
        self._owned_log: Any = None
        self._quiet = config.daemon.quiet
        self._stop_requested = False
        self._stop_reason = ""
        self._selector = selectors.DefaultSelector()
        self._polled: list[ArmRuntime] = []
        self._sensed: list[ArmRuntime] = []  # arms with a Net F/T client to poll
        self.control_server: ControlServer | None = control_socket
        self.commands: CommandHandler | None = None
        # Event lines raised inside a cycle wait here until its replies are sent.
        self._in_cycle = False
        self._deferred: list[tuple[Any, ...]] = []
        log_dmps: Mapping[str, DmpParameters | None] | None = {} if hold_only else dmps
        #: The path the cycles run (compiled or reference) and the compiler process.
        self.kernels = KernelLoader(background=background_kernels)
        self.kernels.select()
        self._kernel_line = ""
        source = config.wrench.source if config.wrench is not None else "none"
        self._source = source
        try:
            if source == "netft" and len(config.arms) != 1:
                raise ConfigError(
                    "wrench.source",
                    source,
                    f"one Net F/T sensor serves one arm, but {len(config.arms)} arms are "
                    "configured (run one daemon per arm, or select one with --arm)",
                )
            if dmps is None:
                dmps = {} if hold_only else _configured_dmps(config)
            for name, channel_config in config.arms.items():
                model = models[name] if models and name in models else ArmModel(name)  # type: ignore[arg-type]
                params = None if hold_only else dmps.get(name)
                index = ARM_NAMES.index(name)
                control = ControlCycle(
                    model,
                    config,
                    params,
                    arm_index=index,
                    velocity_cutoff=config.daemon.velocity_cutoff,
                    substeps=config.daemon.dmp_substeps,
                )
                channel = transport_factory(name, channel_config)
                arm = ArmRuntime(
                    name=name,
                    index=index,
                    channel=channel,
                    decoder=RobotDecoder(7, max_datagram=channel_config.max_datagram),
                    encoder=SensorEncoder(7),
                    control=control,
                )
                self.arms.append(arm)
                fd = channel.fileno()
                if fd is None:
                    self._polled.append(arm)
                else:
                    self._selector.register(fd, selectors.EVENT_READ, arm)
                if source == "netft":
                    arm.sensor = netft_client(config)
                    self._selector.register(
                        arm.sensor.fileno(), selectors.EVENT_READ, _SensorKey(arm)
                    )
                    arm.sensor.start()
                    self._sensed.append(arm)
            known = {a.name: dict((library or {}).get(a.name, {})) for a in self.arms}
            for arm in self.arms:
                own = arm.control.params
                if own is not None:
                    path = config.arms[arm.name].dmp
                    name = Path(path).stem if path else arm.name
                    known[arm.name].setdefault(name, own)
                    arm.commands.dmp = name
            for dmps in known.values():  # the tables a start needs, built now, not in the loop
                for params in dmps.values():
                    _ = params.step_constants
            self.commands = CommandHandler(known, self.arms, _session_index)
            wanted = command_channel and config.control.address != "off"
            if self.control_server is None and wanted:
                self.control_server = control_server(config)
            if self.control_server is not None:
                self._selector.register(
                    self.control_server.fileno(), selectors.EVENT_READ, _ControlKey()
                )
            if recorder is None and config.daemon.log:
                bound = self.control_server
                self._owned_log = open_session_log(
                    config,
                    config.daemon.log,
                    dmps=log_dmps,
                    control_address=None if bound is None else bound.local_address,
                )
                self.recorder = self._owned_log
            # The sockets are bound: no cycle waits for the compiler from here on (a warm
            # cache was loaded before they were, a cold one is filled by another process).
            self._kernel_line = self.kernels.begin()
            fd = self.kernels.fileno()
            if fd is not None:
                self._selector.register(fd, selectors.EVENT_READ, _KernelKey())
        except BaseException:
            self.close()
            raise
        self._gc = GcGuard(config.realtime.gc_freeze)

    def __enter__(self) -> Daemon:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    # -- control ---------------------------------------------------------------------------

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask for a graceful stop (safe from a signal handler)."""
        if not self._stop_requested:
            self._stop_requested = True
            self._stop_reason = reason

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM request a graceful stop (main thread only)."""

        def handler(signum: int, _frame: FrameType | None) -> None:
            self.request_stop(signal.Signals(signum).name)

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def _contact_line(self, arm: ArmRuntime) -> str:
        """What the arm's contact sensing uses, in one line."""
        what = {
            "torque": "torque (EGM torqueRef, momentum observer)",
            "egm_force": "egm_force (EGM measuredForce, ABB Force Control)",
            "none": "none (no contact estimate)",
        }
        if arm.sensor is not None:
            ip, port = arm.sensor.sensor_address
            local = arm.sensor.local_address
            text = f"netft (RDT sensor at {ip}:{port}, from local port {local[1]})"
        else:
            text = what.get(self._source, self._source)
        return f"{arm.name}: contact sensing: {text}"

    def contact_source(self) -> str:
        """``wrench.source`` in use."""
        return self._source

    def sensor_address(self, arm: str) -> tuple[str, int] | None:
        """Local address of an arm's F/T sensor socket (None without ``"netft"``)."""
        for a in self.arms:
            if a.name == arm:
                return None if a.sensor is None else a.sensor.local_address
        raise KeyError(arm)

    def local_address(self, arm: str) -> tuple[str, int]:
        """Bound address of an arm's channel."""
        for a in self.arms:
            if a.name == arm:
                return a.channel.local_address
        raise KeyError(arm)

    def close(self) -> None:
        """Close the channels, and the session log if the daemon opened it (idempotent).

        The log's final counts are then in :attr:`log_stats` and logged at INFO.
        """
        for arm in self.arms:
            arm.channel.close()
            if arm.sensor is not None:
                arm.sensor.close()
        self.kernels.close()
        if self.control_server is not None:
            self.control_server.close()
        self._selector.close()
        owned, self._owned_log = self._owned_log, None
        if owned is not None:
            self.recorder = None
            stats = owned.close()
            self.log_stats = stats
            _LOG.info(
                "log %s: %d records written, %d dropped, %d lost%s",
                self.config.daemon.log,
                stats.written,
                stats.dropped,
                stats.lost,
                f", error: {stats.last_error}" if stats.last_error else "",
                extra={"kind": "log"},
            )

    def summary(self) -> DaemonSummary:
        """What the daemon has done so far (what :meth:`run` returns)."""
        return self._summary()

    def poll_once(self, timeout: float = 0.0) -> int:
        """Serve one step: what the channels hold now, then the watchdog.

        Waits up to ``timeout`` [s] for a selectable channel to become readable,
        answers every queued datagram (one cycle per arm, as :meth:`run` does) and
        checks the watchdog. No real-time policy, GC guard, status line or stop
        handling: those belong to :meth:`run`.

        Returns:
            The number of replies sent.
        """
        before = sum(a.replies for a in self.arms)
        self._serve_ready(timeout)
        self._check_watchdog(time.monotonic())
        return sum(a.replies for a in self.arms) - before

    # -- the loop --------------------------------------------------------------------------

    def run(
        self, seconds: float | None = None, *, should_stop: Callable[[], bool] | None = None
    ) -> DaemonSummary:
        """Serve until stopped; returns the summary.

        A stop (:meth:`request_stop`, ``seconds``, ``should_stop``) is graceful: a
        moving arm is braked to rest, then ``daemon.stop_hold_cycles`` hold references
        per arm, or until the robot is silent. Stopping is final: a later call returns
        at once. The channels stay open until :meth:`close`; a recorder passed in is
        the caller's to close.

        Args:
            seconds: Stop after this long [s]; None uses ``daemon.seconds`` (0 = forever).
            should_stop: Polled once per loop iteration (tests, embedding).
        """
        cfg = self.config.daemon
        duration = cfg.seconds if seconds is None else seconds
        report = apply_policy(self.config.realtime)
        for refusal in report.refusals:
            _LOG.warning("real-time request not granted: %s", refusal, extra={"kind": "realtime"})
        for arm in self.arms:
            self._event(arm.index, _INFO, self._contact_line(arm), _KIND_CONTACT)
        if self._kernel_line:
            self._event(-1, _INFO, self._kernel_line, _KIND_KERNELS)
            self._kernel_line = ""
        start = time.monotonic()
        deadline = start + duration if duration > 0 else math.inf
        next_status = start + cfg.status_interval
        status_from = time.monotonic()
        watchdog = cfg.watchdog_timeout
        poll_timeout = min(watchdog / 2.0, 0.05)
        # Busy polling keeps the CPU out of idle states between robot packets
        # (realtime.busy_poll); the hybrid wait does so only around the due time of the
        # next datagram (realtime.wake_early). The watchdog and idle GC keep their timing.
        rt = self.config.realtime
        busy = rt.busy_poll
        hybrid = not busy and rt.wake_early > 0.0
        if hybrid:
            set_timer_slack(_TIMER_SLACK_NS)
        early_ns = int(rt.wake_early * 1e9)
        awake_ns = int(rt.awake_limit * 1e9)
        last_event = start
        with self._gc:
            while True:
                if busy:
                    wait = 0.0
                elif hybrid:
                    wait = self._hybrid_wait(poll_timeout, early_ns, awake_ns)
                else:
                    wait = poll_timeout
                ready = self._serve_ready(wait)
                now = time.monotonic()
                if ready:
                    last_event = now
                if not self._stop_requested:
                    if now >= deadline:
                        self.request_stop(f"run time of {duration:g} s reached")
                    elif should_stop is not None and should_stop():
                        self.request_stop("stop requested")
                if self._stop_requested:
                    if self._stop_reason:
                        self._event(-1, _INFO, f"stopping: {self._stop_reason}", _KIND_SESSION)
                        self._stop_reason = ""
                    if self._stop_done(now):
                        break
                self._check_watchdog(now)
                if self.kernels.pending:
                    self._load_kernels_if_idle()
                self._report_silence(now)
                if now >= next_status:
                    self._status(now - status_from)
                    status_from = now
                    next_status = now + cfg.status_interval
                if not ready and now - last_event >= poll_timeout:
                    self._gc.collect_if_idle(now)
        return self._summary()

    def _hybrid_wait(self, longest: float, early_ns: int, awake_ns: int) -> float:
        """How long the next ``select`` may sleep [s]: until ``early_ns`` before the
        earliest datagram due, 0 (awake) from then until ``awake_ns`` past it, else
        ``longest`` (an arm whose datagram is later than that is waited for asleep)."""
        now = time.perf_counter_ns()
        due = 0
        for arm in self.arms:
            period = arm.period_ns
            if period:
                d = arm.last_recv_ns + period
                if now <= d + awake_ns and (not due or d < due):
                    due = d
        if not due:
            return longest
        sleep_ns = due - early_ns - now
        if sleep_ns <= 0:
            return 0.0
        return min(sleep_ns * 1e-9, longest)

    def _serve_ready(self, timeout: float) -> bool:
        """Wait up to ``timeout`` for a readable channel; serve every arm that has data.

        Returns:
            True if a channel was readable or a polled channel held datagrams.
        """
        ready = False
        keys = self._selector.select(timeout)
        # The sensors first, on every iteration (readable or not: poll re-sends the start
        # request when due), so that the cycles below get their newest samples; what they
        # rejected is logged once the replies are out.
        sensor_events: list[tuple[ArmRuntime, list[RejectionEvent]]] = []
        for arm in self._sensed:
            assert arm.sensor is not None
            events = arm.sensor.poll(time.monotonic())
            if events:
                sensor_events.append((arm, events))
        commands = False
        for key, _mask in keys:
            data = key.data
            if isinstance(data, _SensorKey):
                continue
            if isinstance(data, _ControlKey):
                commands = True
                continue
            if isinstance(data, _KernelKey):
                self._kernel_output()
                continue
            self._serve(data)
            ready = True
        for arm in self._polled:
            ready = self._serve(arm) or ready
        if commands:  # between cycles, after every reply of this iteration
            self._serve_commands()
        for arm, events in sensor_events:
            for event in events:
                self._event(
                    arm.index,
                    _WARNING,
                    f"{arm.name}: {arm.control.contact.sensor_name}: {event.new} datagram(s) "
                    f"rejected: {event.reason} [{event.total} so far], last: {event.detail}",
                    _KIND_REJECTION,
                )
        return ready

    def _serve_commands(self) -> None:
        """Act on what the command channel holds; each answer goes back at once."""
        server, handler = self.control_server, self.commands
        assert server is not None and handler is not None
        for incoming in server.receive():
            response = handler.handle(incoming.request)
            if response.arms:  # a status: the kernels too
                k = self.kernels.summary()
                response.kernels.path = k["path"]
                response.kernels.cycles_compiled = k["cycles_compiled"]
                response.kernels.cycles_reference = k["cycles_reference"]
                response.kernels.fallbacks = k["fallbacks"]
                if k["compile_seconds"] is not None:
                    response.kernels.compile_seconds = k["compile_seconds"]
            server.respond(incoming, response)

    def _kernel_output(self) -> None:
        """The compiler process wrote or ended; unregister its pipe at its end."""
        fd = self.kernels.fileno()
        line = self.kernels.on_readable()
        if self.kernels.fileno() is None and fd is not None:
            self._selector.unregister(fd)
        if line:
            self._event(-1, _INFO, line, _KIND_KERNELS)

    def _load_kernels_if_idle(self) -> None:
        """Load the compiled kernels while no arm has a session (no reply can wait)."""
        idle = not self._stop_requested and all(a.mode is Mode.WAITING for a in self.arms)
        line = self.kernels.load_if_idle(idle)
        if line:
            self._event(-1, _INFO, line, _KIND_KERNELS)

    def _report_silence(self, now: float) -> None:
        """Every so often, say which arm hears no robot, naming its address."""
        for arm in self.arms:
            if arm.mode is not Mode.WAITING:
                arm.silence_reported = now
                continue
            if not arm.silence_reported:
                arm.silence_reported = now
            elif now - arm.silence_reported >= _SILENCE_REPORT_INTERVAL:
                arm.silence_reported = now
                host, port = arm.channel.local_address
                last = arm.session.last_receive
                since = "yet" if last is None else f"for {now - last:.0f} s"
                self._event(
                    arm.index,
                    _WARNING,
                    f"{arm.name}: no robot heard on {host}:{port} {since} (is the robot's "
                    "EGM program running and sending to this address?)",
                    _KIND_WATCHDOG,
                )

    def _stop_done(self, now: float) -> bool:
        need = self.config.daemon.stop_hold_cycles
        for arm in self.arms:
            if arm.mode is Mode.WAITING or arm.session.last_receive is None:
                continue
            silent = is_silent(arm.session, now, self.config.daemon.watchdog_timeout)
            if arm.stop_replies < need and not silent:
                return False
        return True

    def _check_watchdog(self, now: float) -> None:
        timeout = self.config.daemon.watchdog_timeout
        for arm in self.arms:
            if arm.mode is not Mode.WAITING and is_silent(arm.session, now, timeout):
                if arm.mode is Mode.STOPPING:
                    continue
                silence = now - (arm.session.last_receive or now)
                arm.watchdogs += 1
                self._set_mode(arm, next_mode(arm.mode, ModeInputs(silent=True)))
                self._event(
                    arm.index,
                    _WARNING,
                    f"{arm.name}: robot silent for {silence * 1e3:.0f} ms (watchdog)",
                    _KIND_WATCHDOG,
                )

    def _serve(self, arm: ArmRuntime) -> bool:
        """Drain one arm's channel and answer what it held; False if it held nothing."""
        batch = arm.channel.drain()
        if batch:
            self._answer(arm, batch)
        return bool(batch)

    def _answer(self, arm: ArmRuntime, batch: list[Datagram]) -> None:
        """Run one cycle from the newest valid message of ``batch``, reply to each valid one.

        Event lines of the cycle (a session start, a mode change, a rejection) are written
        after the last reply of the batch is sent.
        """
        self._in_cycle = True
        try:
            self._answer_batch(arm, batch)
        finally:
            self._flush_deferred()

    def _answer_batch(self, arm: ArmRuntime, batch: list[Datagram]) -> None:
        t_compute = time.perf_counter_ns()
        decoder = arm.decoder
        valid: list[tuple[Datagram, RobotMessage]] = []
        newest: tuple[Datagram, RobotMessage] | None = None
        start_msg: RobotMessage | None = None
        started = SessionStart.NONE
        watchdog = self.config.daemon.watchdog_timeout
        for dgram in batch:
            try:
                msg = decoder.decode(dgram.data)
                arm.control.check_plausible(msg.q)
            except ProtocolError as exc:
                self._reject(arm, exc, dgram)
                continue
            obs = observe(arm.session, msg.seqno, dgram.recv_ns * 1e-9, watchdog)
            arm.session = obs.state
            arm.missed += obs.missed
            if obs.start:
                started = obs.start
                start_msg = msg
                newest = (dgram, msg)
            elif obs.current:
                newest = (dgram, msg)
            else:
                arm.stale += 1
            valid.append((dgram, msg))
        if not valid:
            return
        if start_msg is not None:
            arm.sessions += 1
            arm.control.start_session(feedback_of(start_msg))
            self._event(
                arm.index,
                _INFO,
                f"{arm.name}: session {arm.session.index} started ({started.name.lower()}, "
                f"seqno {start_msg.seqno})",
                _KIND_SESSION,
            )
        control = arm.control
        result: CycleResult | None
        commands = self.commands
        if newest is not None:
            dgram, msg = newest
            last = arm.last_result
            sample = None if arm.sensor is None else arm.sensor.latest(time.monotonic())
            feedback = feedback_of(msg, self._source, None if sample is None else sample.wrench)
            inputs = ModeInputs(
                message=True,
                session_started=start_msg is not None,
                robot_ready=robot_ready(msg),
                hold_elapsed=control.session_time >= self.config.daemon.hold_before_start,
                has_motion=control.params is not None,
                converged=last is not None and last.converged,
                diverged=last is not None and last.diverged,
                stop_requested=self._stop_requested,
                sensor_ready=control.contact.ready(feedback.force, control.session_time),
                new_motion=commands.new_motion(arm) if commands is not None else False,
            )
            self._set_mode(arm, next_mode(arm.mode, inputs))
            result = control.cycle(feedback, arm.mode)
            arm.last_result = result
            arm.cycles += 1
            if jit.use_compiled:
                self.kernels.cycles_compiled += 1
            else:
                self.kernels.cycles_reference += 1
            if self._share_tau():
                self._update_shared_tau()
        else:
            result = arm.last_result
            if result is None:  # only stale messages and no reference yet: nothing to send
                return
        q_ref, qd_ref = result.q_ref, result.qd_ref
        encoder = arm.encoder
        tm_ms = time.monotonic_ns() // 1_000_000
        replies: list[bytes] = []
        for dgram, _msg in valid:
            data = encoder.encode(q_ref, qd_ref, tm_ms)
            arm.channel.send(data, dgram.source)
            replies.append(data)
        t_sent = time.perf_counter_ns()
        arm.replies += len(valid)
        if arm.mode is Mode.STOPPING and not arm.control.braking:
            arm.stop_replies += len(valid)  # hold replies, once a moving arm is braked
        ref_dgram = newest[0] if newest is not None else valid[-1][0]
        latency = t_sent - ref_dgram.recv_ns
        self._note_latency(arm, latency)
        if self.recorder is not None:
            self._record(arm, valid, replies, latency, t_sent - t_compute, ref_dgram)
        # The robot's period, for the hybrid wait: a running mean of the intervals,
        # leaving out gaps (a lost or late datagram) and bursts.
        if arm.last_recv_ns:
            interval = ref_dgram.recv_ns - arm.last_recv_ns
            period = arm.period_ns
            if not period:
                if _MIN_PERIOD_NS <= interval <= _MAX_PERIOD_NS:
                    arm.period_ns = interval
            elif 0.5 * period <= interval <= 1.5 * period:
                arm.period_ns = period + (interval - period) // 16
        arm.last_recv_ns = ref_dgram.recv_ns
        self._contact_events(arm)
        if commands is not None and arm.commands.queue:
            commands.after_cycle(arm)

    def _flush_deferred(self) -> None:
        self._in_cycle = False
        deferred = self._deferred
        if deferred:
            for event in deferred:
                self._event(*event)
            deferred.clear()

    def _contact_events(self, arm: ArmRuntime) -> None:
        """Log what the contact input reported in this cycle (after the replies are out):
        its notices, and its rejected readings at most once per second per reason."""
        contact = arm.control.contact
        for notice in contact.take_notices():
            self._event(
                arm.index,
                _WARNING if notice.warning else _INFO,
                f"{arm.name}: {notice.text}",
                _KIND_CONTACT,
            )
        if not contact.rejections:
            return
        now = time.monotonic()
        for reason, total in contact.rejections.items():
            logged = arm.contact_logged.get(reason, 0)
            if total == logged:
                continue
            if now - arm.contact_log_time.get(reason, -math.inf) < _REJECT_LOG_INTERVAL:
                continue
            arm.contact_logged[reason] = total
            arm.contact_log_time[reason] = now
            self._event(
                arm.index,
                _WARNING,
                f"{arm.name}: {contact.sensor_name}: {total - logged} reading(s) rejected: "
                f"{reason} [{total} so far]",
                _KIND_REJECTION,
            )

    def _record(
        self,
        arm: ArmRuntime,
        valid: list[tuple[Datagram, RobotMessage]],
        replies: list[bytes],
        latency_ns: int,
        compute_ns: int,
        ref_dgram: Datagram,
    ) -> None:
        assert self.recorder is not None
        buf = arm.control.telemetry
        lay = LAYOUT
        buf[lay.index("cycle")] = arm.cycles
        buf[lay.index("latency")] = latency_ns * 1e-9
        buf[lay.index("compute_time")] = compute_ns * 1e-9
        buf[lay.index("rx_interval")] = (
            (ref_dgram.recv_ns - arm.last_recv_ns) * 1e-9 if arm.last_recv_ns else 0.0
        )
        buf[lay.index("rejected_count")] = sum(arm.rejections.values())
        buf[lay.index("late_count")] = arm.missed + arm.stale
        buf[lay.index("watchdog_count")] = arm.watchdogs
        buf[lay.index("kernels_compiled")] = 1.0 if jit.use_compiled else 0.0
        buf[lay.index("kernel_fallbacks")] = jit.FALLBACKS.total
        log_ns = time.monotonic_ns()
        seq_index = lay.index("seqno")
        computed_seqno = buf[seq_index]
        for (dgram, msg), reply in zip(valid, replies, strict=True):
            buf[seq_index] = msg.seqno
            self.recorder.record_cycle(log_ns, dgram.data, reply, buf)
        buf[seq_index] = computed_seqno

    def _share_tau(self) -> bool:
        return self.config.daemon.shared_tau and len(self.arms) == 2

    def _update_shared_tau(self) -> None:
        gains = [a.control.gains for a in self.arms]
        terms = [
            g.k_c * a.control.last_error_sq[0] + g.k_c_o * a.control.last_error_sq[1]
            for g, a in zip(gains, self.arms, strict=True)
        ]
        self.arms[0].control.tau_extra = terms[1]
        self.arms[1].control.tau_extra = terms[0]

    def _set_mode(self, arm: ArmRuntime, mode: Mode) -> None:
        if mode is arm.mode:
            return
        old = arm.mode
        arm.mode = mode
        arm.modes_seen.add(mode)
        self._event(
            arm.index,
            _INFO,
            f"{arm.name}: mode {old.name.lower()} -> {mode.name.lower()}",
            _KIND_MODE,
            old,
            mode,
        )

    def _reject(self, arm: ArmRuntime, exc: ProtocolError, dgram: Datagram) -> None:
        reason = exc.reason
        count = arm.rejections.get(reason, 0) + 1
        arm.rejections[reason] = count
        now = time.monotonic()
        if now - arm.last_reject_log.get(reason, -math.inf) >= _REJECT_LOG_INTERVAL:
            arm.last_reject_log[reason] = now
            self._event(
                arm.index,
                _WARNING,
                f"{arm.name}: rejected datagram from {dgram.source[0]}:{dgram.source[1]} "
                f"({len(dgram.data)} bytes): {reason}: {exc.detail} [{count} so far]",
                _KIND_REJECTION,
            )

    def _note_latency(self, arm: ArmRuntime, latency_ns: int) -> None:
        arm.latencies_ns[arm.n_latencies % _LATENCY_WINDOW] = latency_ns
        arm.n_latencies += 1
        if latency_ns > arm.max_latency_ns:
            arm.max_latency_ns = latency_ns

    # -- reporting -------------------------------------------------------------------------

    def _event(
        self,
        arm_index: int,
        level: int,
        text: str,
        kind: int,
        mode_from: Mode | None = None,
        mode_to: Mode | None = None,
    ) -> None:
        if self._in_cycle:  # inside a cycle: after its replies are sent
            self._deferred.append((arm_index, level, text, kind, mode_from, mode_to))
            return
        if self.recorder is not None:
            self.recorder.record_event(
                time.monotonic_ns(),
                level,
                text,
                kind=kind,
                arm=arm_index,
                mode_from=int(mode_from or 0),
                mode_to=int(mode_to or 0),
            )
        _LOG.log(_LOG_LEVELS[level], text, extra={"kind": _KIND_NAMES[kind]})

    def _status(self, interval: float) -> None:
        for arm in self.arms:
            ch = arm.channel.counters
            dropped = ch.foreign + ch.oversized
            now = time.monotonic()
            if dropped > arm.foreign_logged and now - arm.last_drop_log >= _REJECT_LOG_INTERVAL:
                arm.last_drop_log = now
                new = dropped - arm.foreign_logged
                arm.foreign_logged = dropped
                who = ch.last_foreign
                where = f", last from {who[0]}:{who[1]}" if who else ""
                self._event(
                    arm.index,
                    _WARNING,
                    f"{arm.name}: dropped {new} datagram(s) (foreign {ch.foreign}, oversized "
                    f"{ch.oversized}{where})",
                    _KIND_REJECTION,
                )
        if self._quiet or not _STATUS_LOG.isEnabledFor(logging.INFO):
            for arm in self.arms:
                arm.n_latencies = 0
            return
        parts = []
        for arm in self.arms:
            n = min(arm.n_latencies, _LATENCY_WINDOW)
            lat = arm.latencies_ns[:n]
            p50 = float(np.median(lat)) * 1e-6 if n else 0.0
            mx = float(lat.max()) * 1e-6 if n else 0.0
            rate = arm.n_latencies / interval if interval > 0 else 0.0
            res = arm.last_result
            tau = arm.control.run_params.tau if arm.control.run_params else 0.0
            tau_ratio = res.tau_a / tau if res is not None and tau > 0 and res.tau_a else 0.0
            err = res.pose_error if res is not None else 0.0
            counters = arm.channel.counters
            drops = sum(arm.rejections.values()) + counters.foreign + counters.oversized
            parts.append(
                f"[{arm.name}] {rate:5.1f} Hz lat p50 {p50:.2f} max {mx:.2f} ms "
                f"{arm.mode.name.lower():9s} |e| {err * 1e3:6.2f} mm "
                f"tau_a/tau {tau_ratio:5.2f} drops {drops} "
                f"contact {arm.control.contact.describe()}"
            )
            arm.n_latencies = 0
        k = self.kernels
        state = "compiling" if k.compiling else ("loading" if k.pending else k.path)
        fallbacks = jit.FALLBACKS.total
        parts.append(f"kernels {state}" + (f" fallbacks {fallbacks}" if fallbacks else ""))
        _STATUS_LOG.info("  ".join(parts), extra={"kind": "status"})

    def _summary(self) -> DaemonSummary:
        return DaemonSummary(
            cycles={a.name: a.cycles for a in self.arms},
            replies={a.name: a.replies for a in self.arms},
            rejections={a.name: dict(a.rejections) for a in self.arms},
            transport={a.name: a.channel.counters.as_dict() for a in self.arms},
            sessions={a.name: a.sessions for a in self.arms},
            watchdogs={a.name: a.watchdogs for a in self.arms},
            final_mode={a.name: a.mode.name.lower() for a in self.arms},
            modes_seen={a.name: sorted(m.name.lower() for m in a.modes_seen) for a in self.arms},
            safety_events={a.name: a.control.safety_events for a in self.arms},
            max_latency_ms=max((a.max_latency_ns for a in self.arms), default=0) * 1e-6,
            gc_collections=self._gc.collections,
            gc_pause_max_ms=self._gc.pause_ns_max * 1e-6,
            contact={a.name: self._contact_summary(a) for a in self.arms},
            control=self._control_summary(),
            kernels=self.kernels.summary(),
        )

    def _control_summary(self) -> dict[str, Any]:
        server, handler = self.control_server, self.commands
        if server is None or handler is None:
            return {}
        return {
            "address": "{}:{}".format(*server.local_address),
            "requests": server.requests,
            "answered": server.answered,
            "retries": server.retries,
            "rejected": dict(server.rejections),
            **handler.counters(),
        }

    def _contact_summary(self, arm: ArmRuntime) -> dict[str, Any]:
        out: dict[str, Any] = dict(arm.control.contact.summary())
        if arm.sensor is not None:
            out["netft"] = arm.sensor.counters
        return out
