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
* Waiting (``[realtime]``, :mod:`~egm_dmp.daemon.wake`): the hybrid wait sleeps until
  ``wake_early`` before an arm's next datagram is due, then polls awake for at most
  ``awake_limit``; ``busy_poll`` polls all the time; ``wake_early = 0`` sleeps until a
  datagram.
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

Messages go through :mod:`logging`, never straight to a stream
(:mod:`~egm_dmp.daemon.events`); contact sensing (``wrench.source``) is described in
:mod:`~egm_dmp.daemon.answer`.

Each arm's channel comes from ``transport_factory`` (:func:`udp_transport` by
default; anything that provides :class:`~egm_dmp.egm.transport.Transport`), and
:meth:`Daemon.poll_once` serves what is queued, one step at a time, so that a
test can drive the loop cycle by cycle without sockets.

The parts: :mod:`~egm_dmp.daemon.answer` answers one arm's datagrams,
:mod:`~egm_dmp.daemon.wake` says how long each ``select`` may sleep,
:mod:`~egm_dmp.daemon.events` writes the events, :mod:`~egm_dmp.daemon.supervise` runs
the watchdog and the stop, :mod:`~egm_dmp.daemon.reporting` builds the status line and
the summary, :mod:`~egm_dmp.daemon.channels` binds the sockets and
:mod:`~egm_dmp.daemon.beside` runs the compiler and the RWS supervisor beside the loop.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from types import TracebackType
from typing import Any

from egm_dmp.config import Config
from egm_dmp.daemon.arm import ArmRuntime
from egm_dmp.daemon.beside import Beside
from egm_dmp.daemon.build import command_side, configured_dmps, open_arms
from egm_dmp.daemon.channels import TransportFactory, control_server, netft_client, udp_transport
from egm_dmp.daemon.commanding import CommandHandler
from egm_dmp.daemon.events import LOGGER_NAME, EventLog
from egm_dmp.daemon.events import Recorder as _Recorder
from egm_dmp.daemon.kernels import KernelLoader
from egm_dmp.daemon.realtime import GcGuard, apply_policy
from egm_dmp.daemon.reporting import (
    STATUS_LOGGER_NAME,
    DaemonSummary,
    contact_line,
    report_sensor_rejections,
    summarize,
)
from egm_dmp.daemon.rws_link import RwsLink
from egm_dmp.daemon.session_log import close_session_log, open_session_log
from egm_dmp.daemon.supervise import Stop, Supervisor, stop_on_signals
from egm_dmp.daemon.wake import COMMANDS, COMPILER, SUPERVISOR, Waiter, WakeSchedule
from egm_dmp.dmp.primitive import DmpParameters
from egm_dmp.record.ring import EventKind
from egm_dmp.remote.server import ControlServer
from egm_dmp.robot.kinematics import ArmModel

__all__ = [
    "LOGGER_NAME",
    "STATUS_LOGGER_NAME",
    "ArmRuntime",
    "Daemon",
    "DaemonSummary",
    "TransportFactory",
    "control_server",
    "netft_client",
    "udp_transport",
]

_LOG = logging.getLogger(LOGGER_NAME)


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
        background_kernels: Compile the kernels in another process and answer on the
            reference meanwhile (:mod:`egm_dmp.daemon.kernels`).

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
        self.arms: list[ArmRuntime] = []
        #: The daemon's events (to the session log and to :mod:`logging`).
        self.events = EventLog(recorder)
        #: Final counts of the session log the daemon opened itself (after :meth:`close`).
        self.log_stats: Any = None
        self._owned_log: Any = None
        self._stop, self._waiter = Stop(), Waiter()
        self.control_server: ControlServer | None = control_socket
        self.commands: CommandHandler | None = None
        #: The path the cycles run (compiled or reference) and the compiler process.
        self.kernels = KernelLoader(background=background_kernels)
        self.kernels.select()
        #: The RWS supervisor's process (``[rws] url``), None without one.
        self.rws = RwsLink(config.rws) if config.rws.url else None
        self._beside = Beside(
            self.kernels, self.rws, self._waiter, self.events, cut_movement=config.rws.cut_movement
        )
        #: What happens to a movement a session end cut short (with the supervisor only).
        self.cut_movements = self._beside.cut
        self._source = config.wrench.source
        self._gc = GcGuard(enabled=config.realtime.gc_freeze)
        rws_status = None if self.rws is None else self._beside.rws_status
        self._rest = Supervisor(
            config, self.arms, self.events, self.kernels, self._gc, self._stop, rws=rws_status
        )
        try:
            run = {} if hold_only else configured_dmps(config) if dmps is None else dmps
            open_arms(
                config, self.arms, self._waiter, dmps=run, models=models, factory=transport_factory
            )
            self.commands, self._answerer = command_side(
                config, self.arms, library, self.events, self.kernels, self._stop, self._beside
            )
            self._open_control(command_channel)
            if recorder is None and config.daemon.log:
                # What the session log stores: the DMPs given, or (None) the configured files.
                self._open_log({} if hold_only else dmps)
            self._beside.begin()  # the sockets are bound
        except BaseException:
            self.close()
            raise

    # -- construction ----------------------------------------------------------------------

    def _open_control(self, wanted: bool) -> None:
        if self.control_server is None and wanted and self.config.control.address != "off":
            self.control_server = control_server(self.config)
        if self.control_server is not None:
            self._waiter.add(self.control_server.fileno(), COMMANDS)

    def _open_log(self, dmps: Mapping[str, DmpParameters | None] | None) -> None:
        bound = self.control_server
        self._owned_log = open_session_log(
            self.config,
            self.config.daemon.log,
            dmps=dmps,
            control_address=None if bound is None else bound.local_address,
        )
        self.recorder = self._owned_log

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

    @property
    def recorder(self) -> _Recorder | None:
        """The session log the cycles and events go to (None: not recorded)."""
        return self.events.recorder

    @recorder.setter
    def recorder(self, recorder: _Recorder | None) -> None:
        self.events.recorder = recorder

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask for a graceful stop (safe from a signal handler)."""
        self._stop.request(reason)

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM request a graceful stop (main thread only)."""
        stop_on_signals(self.request_stop)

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
        if self.rws is not None:  # after the arms were braked: now RAPID stops
            self.rws.close()
        if self.control_server is not None:
            self.control_server.close()
        self._waiter.close()
        owned, self._owned_log = self._owned_log, None
        if owned is not None:
            self.recorder = None
            self.log_stats = close_session_log(owned, self.config.daemon.log)

    def summary(self) -> DaemonSummary:
        """What the daemon has done so far (what :meth:`run` returns)."""
        return summarize(
            self.arms,
            gc=self._gc,
            kernels=self.kernels,
            server=self.control_server,
            commands=self.commands,
        )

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
        self._rest.check_watchdog(time.monotonic())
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
        self._announce()
        self._rest.begin(self.config.daemon.seconds if seconds is None else seconds, should_stop)
        wake = WakeSchedule(self.config.realtime, self.arms, self._rest.idle_after)
        wake.start()
        with self._gc:
            while True:
                ready = self._serve_ready(wake.timeout())  # wait, then answer each arm
                if self._rest.after_answers(time.monotonic(), ready):  # then the rest
                    break
        return self.summary()

    def _announce(self) -> None:
        """The real-time policy, then the first events: contact sensing, kernels."""
        report = apply_policy(self.config.realtime)
        for refusal in report.refusals:
            _LOG.warning("real-time request not granted: %s", refusal, extra={"kind": "realtime"})
        for arm in self.arms:
            self.events.info(arm.index, contact_line(arm, self._source), EventKind.GENERIC)
        self._beside.announce()

    def _serve_ready(self, timeout: float) -> bool:
        """Wait up to ``timeout`` for a readable channel; serve every arm that has data.

        Returns:
            True if a channel was readable or a polled channel held datagrams.
        """
        ready = False
        keys = self._waiter.select(timeout)
        # The sensors first, so that the cycles below get their newest samples; what they
        # rejected is logged once the replies are out.
        sensor_events = self._waiter.poll_sensors()
        commands = False
        for key, _mask in keys:
            data = key.data
            if isinstance(data, ArmRuntime):
                ready = self._serve(data) or ready
            elif data is COMMANDS:
                commands = True
            elif data is COMPILER:
                self._beside.kernel_output()
            elif data is SUPERVISOR:
                self._beside.rws_output()
        for arm in self._waiter.polled:
            ready = self._serve(arm) or ready
        if commands and self.commands is not None and self.control_server is not None:
            self.commands.serve(self.control_server)  # after every reply of this iteration
        for arm, rejected in sensor_events:
            report_sensor_rejections(arm, rejected, self.events)
        return ready

    def _serve(self, arm: ArmRuntime) -> bool:
        """Drain one arm's channel and answer what it held; False if it held nothing."""
        batch = arm.channel.drain()
        if batch:
            self._answerer.answer(arm, batch)
        return bool(batch)
