"""The daemon's configuration: one TOML file, validated once, when loaded.

Every gain, limit, port, address and path lives here, with its unit and its
default. Each section maps onto a frozen dataclass; the dataclasses of the
math and robot layers (:class:`~egm_dmp.dmp.coupling.CouplingGains`,
:class:`~egm_dmp.robot.ik.IkConfig`, :class:`~egm_dmp.robot.wrench.WrenchConfig`) are
reused as they are, so a value is validated by the module that uses it. A
validation error is a :class:`~egm_dmp.errors.ConfigError` whose ``field`` is
the dotted TOML name, e.g. ``coupling.k_c`` or ``arms.right.port``.

Layout of the file (all sections and keys optional)::

    [daemon]        watchdog, status line, run time, shared tau_a, log path
    [realtime]      gc freeze, CPU affinity, SCHED_FIFO policy
    [coupling]      the paper's gains (CouplingGains)
    [ik]            differential IK (IkConfig)
    [wrench]        contact estimation and load disturbance (WrenchConfig): its source
                    (joint torques, EGM measuredForce, a Net F/T sensor, none)
    [wrench.sensor] the force/torque sensor: mounting, tool, tare, staleness, overload
    [wrench.netft]  the RDT sensor's address and scale
    [limits]        joint speed scale, ramp-in, acceleration bounds
    [recording]     flush interval, ring capacity
    [live]          the live Foxglove view's address (served by the log's writer process)
    [ros]           the ROS 2 bridge: namespace, domain id, rates (fed by the writer process)
    [control]       the run-time command channel: address, key file, allowed clients
    [rws]           Robot Web Services: the controller's URL, user, password file, version,
                    tasks, the restart policy of the session supervisor and what
                    happens to a movement a session end cut short
    [arms.right]    port, bind address, allowed robot address, DMP file
    [arms.left]     same for the left arm
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from egm_dmp.errors import ConfigError
from egm_dmp.remote.channel import read_key

if TYPE_CHECKING:  # imported when first built: they bring Pinocchio and numba
    from egm_dmp.dmp.coupling import CouplingGains
    from egm_dmp.robot.ik import IkConfig
    from egm_dmp.robot.wrench import WrenchConfig

__all__ = [
    "CUT_MOVEMENT_POLICIES",
    "DEFAULT_LIVE_ADDRESS",
    "ArmChannelConfig",
    "Config",
    "ControlConfig",
    "DaemonConfig",
    "LimitsConfig",
    "LiveConfig",
    "RealtimeConfig",
    "RecordingConfig",
    "RosConfig",
    "RwsConfig",
    "build_dataclass",
    "check_ports",
    "check_wrench",
    "is_loopback",
    "load_config",
    "parse_address",
    "parse_live_address",
]

ArmName = Literal["right", "left"]

#: Sensor-side UDP ports of ABB's YuMi examples: 6511 for ROB_L, 6512 for ROB_R.
DEFAULT_PORTS: dict[str, int] = {"left": 6511, "right": 6512}

_HOST_LABEL = re.compile(r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?")


def _is_ipv4(text: str) -> bool:
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        return False
    return True


def _is_host_name(text: str) -> bool:
    """RFC 1123 host name (letters, digits, hyphens; labels of 1..63 characters)."""
    if len(text) > 253 or text.replace(".", "").isdigit():
        return False
    return all(_HOST_LABEL.fullmatch(label) for label in text.rstrip(".").split("."))


def parse_address(text: str, field_name: str) -> tuple[str, int | None]:
    """Parse ``HOST`` or ``HOST:PORT`` (IPv4 dotted quad or a host name).

    Only the syntax is checked (no name resolution when loading a file); a
    name is resolved when the channel is opened.

    Returns:
        ``(host, port)``, with ``port`` None when absent.

    Raises:
        ConfigError: for an empty or malformed host, or a port outside 1..65535.
    """
    if not isinstance(text, str):
        raise ConfigError(field_name, text, "expected a string HOST or HOST:PORT")
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = text, ""
    if not host:
        raise ConfigError(field_name, text, "expected HOST or HOST:PORT")
    if not (_is_ipv4(host) or _is_host_name(host)):
        raise ConfigError(field_name, text, "host is neither an IPv4 address nor a host name")
    if not port_text:
        return host, None
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(field_name, text, "port is not an integer") from None
    if not 1 <= port <= 65535:
        raise ConfigError(field_name, text, "port must be in 1..65535")
    return host, port


@dataclass(frozen=True)
class ArmChannelConfig:
    """One EGM channel (one arm, one UDP port).

    Attributes:
        port: Local UDP port the daemon binds (the robot's UdpUc remote port); 0 lets
            the system pick a free one (tests, library use: ``Daemon.local_address``).
        bind: Local address to bind; use the robot-facing interface.
        robot: Robot address allowed to talk to this channel, ``IP`` or
            ``IP:PORT``. Datagrams from anywhere else are dropped and counted.
        dmp: Path of the DMP JSON file this arm executes ("" = hold only).
        max_datagram: Largest datagram accepted [bytes].
    """

    port: int = 6512
    bind: str = "127.0.0.1"
    robot: str = "127.0.0.1"
    dmp: str = ""
    max_datagram: int = 4096

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ConfigError("port", self.port, "must be in 0..65535 (0 = any free port)")
        if not _is_ipv4(self.bind):
            raise ConfigError("bind", self.bind, "expected a local IPv4 address, e.g. 0.0.0.0")
        parse_address(self.robot, "robot")
        if not 64 <= self.max_datagram <= 65507:
            raise ConfigError("max_datagram", self.max_datagram, "must be in 64..65507")

    @property
    def robot_host(self) -> str:
        """Allowed robot IP."""
        return parse_address(self.robot, "robot")[0]

    @property
    def robot_port(self) -> int | None:
        """Allowed robot source port, or None for any port."""
        return parse_address(self.robot, "robot")[1]


@dataclass(frozen=True)
class DaemonConfig:
    """Process-wide daemon settings.

    Attributes:
        watchdog_timeout: Silence after which the robot counts as gone [s].
        status_interval: Period of the live status line [s].
        seconds: Stop after this long; 0 runs until SIGINT/SIGTERM [s].
        quiet: Suppress the status line.
        shared_tau: Both arms share one tau_a, so that a push on one arm
            slows both (an extension of the paper).
        log: MCAP session log path ("" = no log).
        hold_before_start: Time to hold the measured pose at the start of a
            session before the DMP runs [s].
        stop_hold_cycles: Cycles of hold references sent on a graceful stop, after a
            moving arm is braked to rest.
        convergence_tolerance: ‖ξ‖ component bound for "converged".
        restart_tolerance: Pose error [m, rad] beyond which a resumed session
            restarts the DMP from the measured pose instead of continuing.
        velocity_cutoff: Low-pass cut-off of the finite-difference joint speed
            estimate [Hz]; 0 uses the raw difference (exact for an ideal robot).
        dmp_substeps: Sub-steps of the explicit midpoint rule that advance the
            coupled DMP over one EGM cycle.
        start_converged: Begin with the DMP converged at its goal (x = 0) instead
            of re-anchoring its start at the robot: the arm is regulated to the
            goal (the paper's Setup 1).
        torque_alignment: How a ``torqueRef`` reading relates to the cycle:
            ``"tick_mean"`` (mean over the last tick; averaged with the previous
            reading so that it spans the same interval as the finite-difference
            momentum, see :mod:`egm_dmp.control.cycle`) or ``"sample"`` (consistent with
            the end of the tick, as egm-sim ``--ideal`` reports it).
        pd_state: The "actual" state the Cartesian PD and the error filter close
            on: ``"reference"`` (FK and J q̇ of the joint reference the daemon
            integrates: the paper's double-integrator robot; contact enters only
            as the estimated load disturbance; the measured pose is supervised)
            or ``"measured"`` (FK of the measured joints and J q̇ of their
            filtered finite difference: the loop closes through the robot's
            servo lag). See :mod:`egm_dmp.control.cycle` for the evidence.
    """

    watchdog_timeout: float = 0.1
    status_interval: float = 0.5
    seconds: float = 0.0
    quiet: bool = False
    shared_tau: bool = False
    log: str = ""
    hold_before_start: float = 0.2
    stop_hold_cycles: int = 25
    convergence_tolerance: float = 1e-3
    restart_tolerance: float = 0.05
    velocity_cutoff: float = 0.0
    dmp_substeps: int = 1
    start_converged: bool = False
    torque_alignment: Literal["tick_mean", "sample"] = "tick_mean"
    pd_state: Literal["reference", "measured"] = "reference"

    def __post_init__(self) -> None:
        if self.torque_alignment not in ("tick_mean", "sample"):
            raise ConfigError(
                "torque_alignment", self.torque_alignment, "must be 'tick_mean' or 'sample'"
            )
        if self.pd_state not in ("reference", "measured"):
            raise ConfigError("pd_state", self.pd_state, "must be 'reference' or 'measured'")
        _positive("watchdog_timeout", self.watchdog_timeout)
        _positive("status_interval", self.status_interval)
        _non_negative("seconds", self.seconds)
        _non_negative("hold_before_start", self.hold_before_start)
        _positive("convergence_tolerance", self.convergence_tolerance)
        _positive("restart_tolerance", self.restart_tolerance)
        _non_negative("velocity_cutoff", self.velocity_cutoff)
        if not 1 <= self.dmp_substeps <= 16:
            raise ConfigError("dmp_substeps", self.dmp_substeps, "must be in 1..16")
        if self.stop_hold_cycles < 1:
            raise ConfigError("stop_hold_cycles", self.stop_hold_cycles, "must be >= 1")


@dataclass(frozen=True)
class RealtimeConfig:
    """The real-time policy of the control process: garbage collector, CPUs, scheduling.

    Attributes:
        gc_freeze: Call ``gc.freeze()`` after set-up and disable automatic
            collection of the young generation during the loop.
        cpu_affinity: CPUs to pin the control process to (empty = no pin).
        fifo_priority: SCHED_FIFO priority (0 = normal scheduling).
        policy: ``"ignore"`` logs and continues when a request cannot be
            granted (laptops, CI); ``"enforce"`` refuses to start.
        busy_poll: Wait for the robot by polling the sockets without
            blocking instead of sleeping in ``select``: the CPU stays awake
            and its caches warm, which shortens the cycle's compute time
            (``docs/benchmarks.md``), at the price of one fully busy CPU. Give it its own
            CPU (``cpu_affinity``). With ``fifo_priority`` too, the kernel's RT
            throttling would pause the spinning loop every second, so that
            request is refused unless ``kernel.sched_rt_runtime_us`` is -1.
        wake_early: The hybrid wait (without ``busy_poll``): the loop sleeps until
            this long [s] before the robot's next datagram is due (the robot's period
            is known from its stream), then waits awake for it, so that the CPU is not
            in an idle state when it arrives. 0 = always sleep until a datagram.
        awake_limit: The longest the loop waits awake past the due time [s] before it
            sleeps again (a late or missing datagram costs at most this much CPU). A
            robot later than that is answered from sleep, as without the hybrid wait. With
            the due time on the robot's grid, 0.15 ms early and 0.3 ms past it catch most
            datagrams awake for about 0.7 % of one core more than 0.1 ms past it
            (``docs/benchmarks.md``).
    """

    gc_freeze: bool = True
    cpu_affinity: tuple[int, ...] = ()
    fifo_priority: int = 0
    policy: Literal["ignore", "enforce"] = "ignore"
    busy_poll: bool = False
    wake_early: float = 0.00015
    awake_limit: float = 0.0003

    def __post_init__(self) -> None:
        if not 0 <= self.fifo_priority <= 99:
            raise ConfigError("fifo_priority", self.fifo_priority, "must be in 0..99")
        if self.policy not in ("ignore", "enforce"):
            raise ConfigError("policy", self.policy, "must be 'ignore' or 'enforce'")
        for cpu in self.cpu_affinity:
            if cpu < 0:
                raise ConfigError("cpu_affinity", self.cpu_affinity, "CPU ids are >= 0")
        for name in ("wake_early", "awake_limit"):
            value = getattr(self, name)
            finite = isinstance(value, int | float) and math.isfinite(value)
            if not (finite and 0 <= value <= 0.01):
                raise ConfigError(name, value, "must be a number of seconds in [0, 0.01]")


@dataclass(frozen=True)
class LimitsConfig:
    """Safety limits applied to every reference sent.

    Attributes:
        joint_speed_scale: Fraction of the URDF velocity limits allowed [1].
        joint_accel_limit: Bound on the reference joint acceleration [rad/s²].
        ramp_in_time: Acceleration bound ramps from 0 to full over this
            time at the start of a session [s].
        position_margin: Distance kept from the joint position limits [rad].
        max_pose_error: Pose error beyond which the daemon holds instead of
            tracking [m, rad]: the measured tool pose against the reference
            delayed by the controller's estimated lag (with
            ``coupling.measured_deviation``; else against the latest reference).
            A blocked arm stays much closer, because the measured deviation
            makes the movement wait (``docs/control-cycle.md``); beyond this
            bound something else moves the arm (a person pulling it, a
            collision), and it is held.
    """

    joint_speed_scale: float = 0.5
    joint_accel_limit: float = 20.0
    ramp_in_time: float = 0.2
    position_margin: float = 0.02
    max_pose_error: float = 0.1

    def __post_init__(self) -> None:
        if not 0.0 < self.joint_speed_scale <= 1.0:
            raise ConfigError("joint_speed_scale", self.joint_speed_scale, "must be in (0, 1]")
        _positive("joint_accel_limit", self.joint_accel_limit)
        _non_negative("ramp_in_time", self.ramp_in_time)
        _non_negative("position_margin", self.position_margin)
        _positive("max_pose_error", self.max_pose_error)


@dataclass(frozen=True)
class RecordingConfig:
    """MCAP recording.

    Attributes:
        flush_interval: Period of MCAP flushes: the most a crash loses [s].
        capacity: Records the loop-to-writer ring holds before dropping.
    """

    flush_interval: float = 1.0
    capacity: int = 4096

    def __post_init__(self) -> None:
        _positive("flush_interval", self.flush_interval)
        if self.capacity < 16:
            raise ConfigError("capacity", self.capacity, "must be >= 16")


@dataclass(frozen=True)
class LiveConfig:
    """The live view: a Foxglove WebSocket server in the session log's writer process.

    Attributes:
        address: ``[HOST:]PORT`` to serve on ("" = no live view); HOST defaults to
            127.0.0.1. Needs a session log (``daemon.log``): the server runs in its
            writer process, never in the control loop's.
        allow_remote: Accept an address other than loopback (127.0.0.0/8, localhost).
            The live view has no authentication and its services forward commands
            to the daemon: open it to a network only behind your own access control.
    """

    address: str = ""
    allow_remote: bool = False

    def __post_init__(self) -> None:
        if self.address:
            host, _port = parse_live_address(self.address, "address")
            if not self.allow_remote and not is_loopback(host):
                raise ConfigError(
                    "address",
                    self.address,
                    f"{host} is not a loopback address; set live.allow_remote = true to "
                    "serve the live view (and its services) to the network",
                )

    @property
    def host(self) -> str:
        """The host to bind (127.0.0.1 when the address gives only a port)."""
        return parse_live_address(self.address, "address")[0]

    @property
    def port(self) -> int:
        """The TCP port to bind (0 = any free port)."""
        return parse_live_address(self.address, "address")[1]


@dataclass(frozen=True)
class RosConfig:
    """The ROS 2 bridge (``egm-dmp run --ros``, the ``ros`` extra): a process of its own fed
    by the session log's writer process, never by the control loop; its commands go
    through the command channel.

    Attributes:
        enabled: Start the bridge (``--ros`` sets it). Needs a session log.
        namespace: ``NS`` of the per-arm topics ``/NS/ARM/...`` and of ``/NS/events``.
        domain_id: ROS_DOMAIN_ID of the bridge's node (-1 = the environment's, else 0).
        localhost_only: Discover peers on this host only (ROS_AUTOMATIC_DISCOVERY_RANGE).
        joint_states_rate: Most ``/joint_states`` messages per second and arm [Hz]; 250
            publishes every cycle.
        pose_rate: Most messages per second and arm on ``joint_reference``, ``tcp_pose``,
            ``goal_pose`` and ``wrench`` [Hz].
        diagnostics_rate: ``/diagnostics`` rate [Hz], 1 to 10.
    """

    enabled: bool = False
    namespace: str = "egm_dmp"
    domain_id: int = -1
    localhost_only: bool = True
    joint_states_rate: float = 250.0
    pose_rate: float = 50.0
    diagnostics_rate: float = 2.0

    def __post_init__(self) -> None:
        name = self.namespace.strip("/")
        if not name or not all(part.isidentifier() for part in name.split("/")):
            raise ConfigError("namespace", self.namespace, "must be a ROS name such as egm_dmp")
        if not -1 <= self.domain_id <= 232:
            raise ConfigError("domain_id", self.domain_id, "must be -1 or in 0..232")
        _positive("joint_states_rate", self.joint_states_rate)
        _positive("pose_rate", self.pose_rate)
        if not 1.0 <= self.diagnostics_rate <= 10.0:
            raise ConfigError("diagnostics_rate", self.diagnostics_rate, "must be in 1..10 Hz")


#: Address of ``--live`` given without a value.
DEFAULT_LIVE_ADDRESS = "127.0.0.1:8765"


def parse_live_address(text: str, field_name: str) -> tuple[str, int]:
    """Parse the live view's ``[HOST:]PORT`` (port 0 = any free port).

    Raises:
        ConfigError: for a malformed host or a port outside 0..65535.
    """
    if not isinstance(text, str) or not text:
        raise ConfigError(field_name, text, "expected [HOST:]PORT")
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host = "127.0.0.1"
    elif not (_is_ipv4(host) or _is_host_name(host)):
        raise ConfigError(field_name, text, "host is neither an IPv4 address nor a host name")
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(field_name, text, "expected [HOST:]PORT with an integer port") from None
    if not 0 <= port <= 65535:
        raise ConfigError(field_name, text, "port must be in 0..65535")
    return host, port


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and the IPv4 loopback network 127.0.0.0/8."""
    if host.rstrip(".").lower() == "localhost":
        return True
    return _is_ipv4(host) and ipaddress.IPv4Address(host).is_loopback


@dataclass(frozen=True)
class ControlConfig:
    """The run-time command channel (``egm-dmp ctl``, :class:`egm_dmp.Client`).

    Attributes:
        address: Local ``HOST:PORT`` the daemon listens on for commands (``HOST``
            alone: port 6600; port 0: any free port); ``"off"`` opens no channel.
            An address other than loopback needs ``key_file``.
        key_file: File holding the shared key that authenticates every command
            (HMAC-SHA256; its bytes without the trailing newline); "" = no key,
            allowed on a loopback address only.
        allow: Client addresses allowed to send commands, ``"HOST"`` or
            ``"HOST:PORT"``; empty allows any (the key still applies).
        goal_time_constant: Time constant of the filter that moves the DMP's goal
            to a new one sent while it runs [s].

    ``key`` holds the key read from ``key_file`` when the section was loaded
    (None without a key file).
    """

    address: str = "127.0.0.1:6600"
    key_file: str = ""
    allow: tuple[str, ...] = ()
    goal_time_constant: float = 0.1
    key: bytes | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.address != "off":
            host, sep, port_text = self.address.rpartition(":")
            if not sep:
                host = self.address
            if not (_is_ipv4(host) or _is_host_name(host)):
                raise ConfigError("address", self.address, "expected HOST:PORT or 'off'")
            if sep and not (port_text.isdigit() and 0 <= int(port_text) <= 65535):
                raise ConfigError("address", self.address, "port must be in 0..65535")
            if not self.key_file and not is_loopback(host):
                raise ConfigError(
                    "key_file", self.key_file, f"required: {self.address} is not a loopback address"
                )
        if self.key_file:
            object.__setattr__(self, "key", read_key(self.key_file, "key_file"))
        for entry in self.allow:
            parse_address(entry, "allow")
        _positive("goal_time_constant", self.goal_time_constant)

    @property
    def host(self) -> str:
        """The host of ``address`` (not for ``"off"``)."""
        host, sep, _ = self.address.rpartition(":")
        return host if sep else self.address

    @property
    def port(self) -> int:
        """The port of ``address`` (6600 when absent; not for ``"off"``)."""
        _, sep, port_text = self.address.rpartition(":")
        return int(port_text) if sep and port_text.isdigit() else 6600


#: ``[rws] cut_movement``: what happens to a movement a session end cut short.
CUT_MOVEMENT_POLICIES = ("hold", "restart", "drop")


@dataclass(frozen=True)
class RwsConfig:
    """The controller session over Robot Web Services (``egm-dmp run --rws``, ``docs/rws.md``).

    Attributes:
        url: ``http://HOST[:PORT]`` (RWS 1.0) or ``https://HOST[:PORT]`` (RWS 2.0); "" runs
            no supervisor.
        user: The RWS user.
        password_file: File whose first line is the password; "" = ``$EGM_DMP_RWS_PASSWORD``,
            else the factory default. The password itself is never a key here.
        version: 1, 2, or 0 (from the URL's scheme: https means 2).
        tasks: The motion tasks started together.
        restart: ``"never"``, ``"always"`` or ``"on_error"`` after a session ends.
        max_restarts: At most this many restarts ...
        window_minutes: ... in this many minutes.
        backoff: Wait before a restart [s], doubled per restart in the window.
        timeout: Seconds per RWS call.
        cut_movement: What the daemon does with a movement that the end of an EGM session
            cut short, at the start of the next session: ``"hold"`` (hold the measured
            pose; the movement and the queue behind it wait until a movement is
            commanded: ``ctl start``, ``goal``, ``queue``; ``stop`` clears them),
            ``"restart"`` (run the cut DMP again from the measured pose, to its goal) or
            ``"drop"`` (forget it and clear the queue, then hold).
    """

    url: str = ""
    user: str = "Default User"
    password_file: str = ""
    version: int = 0
    tasks: tuple[str, ...] = ("T_ROB_L", "T_ROB_R")
    restart: Literal["never", "always", "on_error"] = "on_error"
    max_restarts: int = 5
    window_minutes: float = 10.0
    backoff: float = 0.5
    timeout: float = 2.0
    cut_movement: Literal["hold", "restart", "drop"] = "hold"

    def __post_init__(self) -> None:
        if self.url and not re.fullmatch(r"https?://[^/\s]+/?", self.url):
            raise ConfigError("url", self.url, "expected http://HOST[:PORT] or https://HOST[:PORT]")
        if self.version not in (0, 1, 2):
            raise ConfigError("version", self.version, "must be 0 (from the URL), 1 or 2")
        if self.restart not in ("never", "always", "on_error"):
            raise ConfigError("restart", self.restart, "must be never, always or on_error")
        if not self.tasks:
            raise ConfigError("tasks", self.tasks, "at least one task")
        if self.max_restarts < 0:
            raise ConfigError("max_restarts", self.max_restarts, "must be >= 0")
        _positive("window_minutes", self.window_minutes)
        _non_negative("backoff", self.backoff)
        if self.backoff > 10.0:
            raise ConfigError("backoff", self.backoff, "must be <= 10 s")
        _positive("timeout", self.timeout)
        if self.cut_movement not in CUT_MOVEMENT_POLICIES:
            raise ConfigError("cut_movement", self.cut_movement, "must be hold, restart or drop")


@dataclass(frozen=True)
class Config:
    """The whole configuration. Sub-sections are built by :func:`load_config`.

    ``coupling``, ``ik`` and ``wrench`` hold the dataclasses of their own modules; their
    defaults are built (and those modules imported) only when a ``Config`` is made
    without them, so that importing this module stays light.
    """

    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    realtime: RealtimeConfig = field(default_factory=RealtimeConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    live: LiveConfig = field(default_factory=LiveConfig)
    ros: RosConfig = field(default_factory=RosConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    rws: RwsConfig = field(default_factory=RwsConfig)
    coupling: CouplingGains = field(default_factory=lambda: _default("coupling"))
    ik: IkConfig = field(default_factory=lambda: _default("ik"))
    wrench: WrenchConfig = field(default_factory=lambda: _default("wrench"))
    arms: Mapping[str, ArmChannelConfig] = field(
        default_factory=lambda: {"right": ArmChannelConfig(port=DEFAULT_PORTS["right"])}
    )
    source: str = "<defaults>"


def _default(section: str) -> Any:
    """The documented defaults of ``[coupling]``, ``[ik]`` or ``[wrench]``."""
    from egm_dmp.dmp.coupling import CouplingGains
    from egm_dmp.robot.ik import IkConfig
    from egm_dmp.robot.wrench import WrenchConfig

    return {"coupling": CouplingGains, "ik": IkConfig, "wrench": WrenchConfig}[section]()


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(name, value, "must be a finite number > 0")


def _non_negative(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
        raise ConfigError(name, value, "must be a finite number >= 0")


def _check_type(name: str, value: Any, annotation: Any) -> Any:
    """Check a TOML value against a dataclass field annotation; coerce ints to floats."""
    origin = typing.get_origin(annotation)
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(name, value, "expected a number")
        if not math.isfinite(float(value)):
            raise ConfigError(name, value, "must be finite")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(name, value, "expected an integer")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(name, value, "expected true or false")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(name, value, "expected a string")
        return value
    if origin is Literal:
        if value not in typing.get_args(annotation):
            raise ConfigError(name, value, f"expected one of {typing.get_args(annotation)}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(name, value, "expected an array")
        args = typing.get_args(annotation)
        item_type = args[0] if args else Any
        return tuple(_check_type(f"{name}[{i}]", v, item_type) for i, v in enumerate(value))
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        # A nested table, e.g. [wrench.sensor]: built and checked like a section.
        return build_dataclass(annotation, value, name)
    if origin in (types.UnionType, typing.Union):
        errors = []
        for option in typing.get_args(annotation):
            if option is type(None):
                if value is None:
                    return None
                continue
            try:
                return _check_type(name, value, option)
            except ConfigError as exc:
                errors.append(exc.reason)
        raise ConfigError(name, value, " or ".join(errors))
    return value


def build_dataclass(cls: type[Any], table: Mapping[str, Any], prefix: str) -> Any:
    """Build a frozen dataclass from a TOML table, naming fields in errors.

    Unknown keys, wrong types and the dataclass's own validation failures
    all become :class:`ConfigError` with the dotted field name.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(prefix, table, "expected a table")
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in known:
            raise ConfigError(f"{prefix}.{key}", value, f"unknown key (known: {sorted(known)})")
        kwargs[key] = _check_type(f"{prefix}.{key}", value, hints.get(key, Any))
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        field_name = exc.field if exc.field.startswith(prefix) else f"{prefix}.{exc.field}"
        raise ConfigError(field_name, exc.value, exc.reason) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(prefix, dict(table), str(exc)) from None


def check_ports(arms: Mapping[str, ArmChannelConfig]) -> None:
    """Each arm needs its own local port (one UDP socket per arm).

    Raises:
        ConfigError: ``arms.<arm>.port`` of the second arm using a port.
    """
    owner: dict[tuple[str, int], str] = {}
    for name, arm in arms.items():
        if arm.port == 0:
            continue  # the system gives each socket a port of its own
        # 0.0.0.0 overlaps every local address.
        keys = [(arm.bind, arm.port), ("0.0.0.0", arm.port)]
        clash = next((owner[k] for k in keys if k in owner), None)
        if clash is None and arm.bind == "0.0.0.0":
            clash = next((o for (_, p), o in owner.items() if p == arm.port), None)
        if clash is not None:
            raise ConfigError(f"arms.{name}.port", arm.port, f"already used by arms.{clash}")
        owner[(arm.bind, arm.port)] = name


_SECTIONS = (
    "daemon",
    "realtime",
    "limits",
    "recording",
    "live",
    "ros",
    "control",
    "rws",
    "coupling",
    "ik",
    "wrench",
    "arms",
)


def load_config(path: str | Path | None = None, data: Mapping[str, Any] | None = None) -> Config:
    """Load and validate a configuration.

    Args:
        path: TOML file; None for the documented defaults.
        data: An already parsed table (used by tests and by flag overrides);
            takes precedence over ``path``.

    Raises:
        ConfigError: naming the first invalid field.
    """
    from egm_dmp.dmp.coupling import CouplingGains
    from egm_dmp.robot.ik import IkConfig
    from egm_dmp.robot.wrench import WrenchConfig

    source = "<defaults>"
    if data is None:
        if path is None:
            data = {}
        else:
            source = str(path)
            try:
                with open(path, "rb") as handle:
                    data = tomllib.load(handle)
            except OSError as exc:
                raise ConfigError("<file>", str(path), f"cannot read: {exc.strerror}") from None
            except tomllib.TOMLDecodeError as exc:
                raise ConfigError("<file>", str(path), f"invalid TOML: {exc}") from None
    for key in data:
        if key not in _SECTIONS:
            raise ConfigError(key, data[key], f"unknown section (known: {list(_SECTIONS)})")
    arms_table = data.get("arms", {"right": {}})
    if not isinstance(arms_table, Mapping) or not arms_table:
        raise ConfigError("arms", arms_table, "expected a table with 'right' and/or 'left'")
    arms: dict[str, ArmChannelConfig] = {}
    for name, table in arms_table.items():
        if name not in DEFAULT_PORTS:
            raise ConfigError(f"arms.{name}", table, "arm must be 'right' or 'left'")
        if not isinstance(table, Mapping):
            raise ConfigError(f"arms.{name}", table, "expected a table")
        merged = {"port": DEFAULT_PORTS[name], **dict(table)}
        arms[name] = build_dataclass(ArmChannelConfig, merged, f"arms.{name}")
    check_ports(arms)
    wrench = build_dataclass(WrenchConfig, data.get("wrench", {}), "wrench")
    check_wrench(wrench)
    return Config(
        daemon=build_dataclass(DaemonConfig, data.get("daemon", {}), "daemon"),
        realtime=build_dataclass(RealtimeConfig, data.get("realtime", {}), "realtime"),
        limits=build_dataclass(LimitsConfig, data.get("limits", {}), "limits"),
        recording=build_dataclass(RecordingConfig, data.get("recording", {}), "recording"),
        live=build_dataclass(LiveConfig, data.get("live", {}), "live"),
        ros=build_dataclass(RosConfig, data.get("ros", {}), "ros"),
        control=build_dataclass(ControlConfig, data.get("control", {}), "control"),
        rws=build_dataclass(RwsConfig, data.get("rws", {}), "rws"),
        coupling=build_dataclass(CouplingGains, data.get("coupling", {}), "coupling"),
        ik=build_dataclass(IkConfig, data.get("ik", {}), "ik"),
        wrench=wrench,
        arms=arms,
        source=source,
    )


def check_wrench(wrench: WrenchConfig) -> None:
    """What :class:`~egm_dmp.robot.wrench.WrenchConfig` cannot check alone (it sits below
    this module): ``wrench.netft.address`` is ``HOST`` or ``HOST:PORT`` and
    ``wrench.netft.bind`` a local IPv4 address.

    Raises:
        ConfigError: naming ``wrench.netft.address`` or ``wrench.netft.bind``.
    """
    parse_address(wrench.netft.address, "wrench.netft.address")
    if not _is_ipv4(wrench.netft.bind):
        raise ConfigError("wrench.netft.bind", wrench.netft.bind, "expected a local IPv4 address")
