"""One EGM channel of the simulated controller: one arm, one UDP socket, one session.

Per tick (:meth:`ArmChannel.tick`), in the order a controller would do it:

1. apply pending API requests and due scenario events (motors, RAPID, sessions);
2. take the inbound datagrams that are due, parse each with the generated EgmSensor
   class, count and ignore malformed or stale ones, keep the newest by ``seqno``;
3. supervise: no valid EgmSensor for ``comm_timeout`` ends the session (mciState
   STOPPED; one last EgmRobot says so, then streaming stops); with
   ``SessionConfig.retry_after`` a new session (seqno 0) starts that long after, and
   so on while nobody answers, as a RAPID program that retries ``EGMRunJoint``;
4. move: reference handling (servo.py) and the plant (plant.py) over the tick; while the
   motors are off, RAPID is stopped or no session runs, references are ignored and the
   arm holds (the last reference is held anyway when replies merely stop);
5. update the convergence flag (``\\CondTime`` inside ``±window`` on every joint);
6. build the EgmRobot (wire.py), with the force sensor's reading in ``measuredForce`` if
   asked, and send it through the transport delay and the outbound fault injector.

Stream only (``SimConfig.stream_only``, RAPID ``EGMStreamStart``): sessions stream as
usual, but step 2 counts every valid reference as ignored, step 3 does not supervise the
replies, ``mciState`` stays STOPPED and step 4 holds the arm, or, with a lead-through path
(``ArmConfig.lead_through``, :mod:`sim_server.leadthrough`), gives the path's joints to
the plant's servo as its reference: a person moves the arm, the controller reports it.

Contact: the scripted wrench is evaluated once per tick, the obstacles
(:mod:`sim_server.obstacle`) at every plant sub-step. The channel keeps the contact wrench
and tool0 orientation of the recent sub-steps with their times, so a force/torque sensor
(:meth:`ArmChannel.sensor_source`) reads the contact of its own sample time.

The channel uses ONE socket for sending and receiving, because a sensor replies to the
source address of the datagram it got. Datagrams from any other address are counted
and ignored. Nothing here raises on wire data.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp.quaternion import as_quaternion, to_matrix
from egm_dmp.egm import egm_pb2
from egm_dmp.errors import AddressError, bind_error
from egm_dmp.system.udp import open_udp

from .config import ArmConfig, SimConfig
from .contact import wrench_at
from .faults import FaultInjector
from .netft import SensorModel
from .obstacle import ContactForce, Obstacle, contact_force
from .plant import ArmPlant
from .scenarios import Scenario, StateEvent
from .servo import ReferenceHandler
from .truth import TruthLog, TruthSample
from .wire import EgmRobotWriter, RobotStatus, SensorReference, parse_sensor

if TYPE_CHECKING:
    from .latency_probe import ReplyLatency

__all__ = ["ArmChannel", "ChannelStats"]

FloatArray = NDArray[np.float64]

_MCI = egm_pb2.EgmMCIState
_MCI_NAMES = {_MCI.MCI_RUNNING: "RUNNING", _MCI.MCI_STOPPED: "STOPPED", _MCI.MCI_ERROR: "ERROR"}
_U32 = 1 << 32
#: A seqno this far behind the newest one is taken as a restarted sensor, not a late packet.
_RESTART_BACKSTEP = 1000
#: Contact samples kept for the sensors (0.5 s at 1 kHz sub-steps).
_CONTACT_HISTORY = 512
#: Times closer than this are the same instant [s] (sub-step times carry rounding).
_TIME_EPS = 1e-9


@dataclass(frozen=True)
class ChannelStats:
    """Counters of one channel (a snapshot).

    Attributes:
        sent: EgmRobot datagrams put on the wire (after fault injection).
        built: EgmRobot messages built (one per streaming tick).
        send_errors: ``sendto`` failures (e.g. ICMP port unreachable).
        received: Datagrams from the sensor address.
        valid: Of those, well-formed EgmSensor joint references.
        applied: References that became the new reference (newest by seqno).
        malformed: Rejected datagrams by reason (wire.parse_sensor tags).
        foreign: Datagrams from other addresses (ignored).
        duplicates: Valid references with the seqno of the newest one.
        stale: Valid references older than the newest one (reordered, late).
        seqno_gaps: Sum of forward seqno jumps beyond 1.
        sensor_restarts: References whose seqno went back to 0 or far back.
        ignored: Valid references that arrived while references are not followed.
        missing_replies: Lock-step ticks whose reply did not come within the timeout.
        sessions_started: Sessions started.
        session_ends: ``(time [s], reason)`` per ended session.
        faults_out: Injected faults robot → sensor, by kind.
        faults_in: Injected faults sensor → robot, by kind.
    """

    sent: int
    built: int
    send_errors: int
    received: int
    valid: int
    applied: int
    malformed: dict[str, int]
    foreign: int
    duplicates: int
    stale: int
    seqno_gaps: int
    sensor_restarts: int
    ignored: int
    missing_replies: int
    sessions_started: int
    session_ends: tuple[tuple[float, str], ...]
    faults_out: dict[str, int]
    faults_in: dict[str, int]

    @property
    def malformed_total(self) -> int:
        """All rejected datagrams."""
        return sum(self.malformed.values())


@dataclass
class _Counts:
    sent: int = 0
    built: int = 0
    send_errors: int = 0
    received: int = 0
    valid: int = 0
    applied: int = 0
    malformed: Counter[str] = field(default_factory=Counter)
    foreign: int = 0
    duplicates: int = 0
    stale: int = 0
    seqno_gaps: int = 0
    sensor_restarts: int = 0
    ignored: int = 0
    missing_replies: int = 0
    sessions_started: int = 0
    session_ends: list[tuple[float, str]] = field(default_factory=list)


def _resolve(host: str, port: int) -> tuple[str, int]:
    info = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    address = info[0][4]
    return str(address[0]), int(address[1])


class ArmChannel:
    """The simulated controller side of one EGM channel (module docstring).

    Public methods that change state (:meth:`start_session`, :meth:`set_motors`,
    :meth:`set_rapid`, :meth:`set_external_wrench`, :meth:`end_session`) may be called
    from another thread: they only post a request that the next tick applies.

    Args:
        arm_config: Arm and sensor address.
        config: The whole simulator configuration.
        scenario: Scripted wrenches and events.
        seed: This channel's seed sequence (faults out, faults in, noise).
        epoch: EgmClock time of simulated time 0 [s since 1970].
        truth_log: Shared ground-truth log, or ``None``.
        on_event: Called with a one-line text on rare events (session start/end).
    """

    def __init__(
        self,
        arm_config: ArmConfig,
        config: SimConfig,
        scenario: Scenario,
        seed: np.random.SeedSequence,
        epoch: float,
        truth_log: TruthLog | None = None,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        from egm_dmp.robot.kinematics import HOME_CONFIGURATION

        self.arm = arm_config.arm
        self._cfg = config
        self._period = config.period
        self._session_cfg = config.session
        self._scenario = scenario
        self._events: tuple[StateEvent, ...] = tuple(
            e for e in scenario.events if e.arm in (None, self.arm)
        )
        self._truth_log = truth_log
        self._on_event = on_event
        self._stream_only = config.stream_only
        self._lead = arm_config.lead_through
        if self._lead is not None:
            q0 = self._lead.q_start
        else:
            q0 = np.array(
                arm_config.home if arm_config.home is not None else HOME_CONFIGURATION[self.arm],
                dtype=np.float64,
            )
        sensor = config.sensor
        mount = to_matrix(as_quaternion(np.array(sensor.pose[3:])))
        self._sensor = sensor
        self.plant = ArmPlant(
            self.arm,
            config.plant,
            q0,
            ideal=config.ideal,
            tool_mass=sensor.tool_mass,
            tool_com=np.array(sensor.pose[:3]) + mount @ np.array(sensor.tool_com),
            seed=config.seed,
        )
        self._obstacles: tuple[Obstacle, ...] = tuple(
            o for o in config.obstacles + scenario.obstacles if o.arm in (None, self.arm)
        )
        # Keep the contact history only when something reads it.
        self._sensing = config.egm_force or config.netft is not None or bool(self._obstacles)
        self.plant.record_contact = self._sensing
        self._handler = ReferenceHandler(
            config.servo,
            config.period,
            q0,
            self.plant.velocity_limit,
            self.plant.lower,
            self.plant.upper,
            config.session.ramp_in_time,
        )
        self._message = EgmRobotWriter(
            epoch, robotware=config.robotware, measured_force=config.egm_force
        )
        out_seed, in_seed, noise_seed = seed.spawn(3)
        # Spawned after the three above, so those streams do not depend on the sensors.
        self._seed = seed
        self._force_model = self.sensor_model() if config.egm_force else None
        self._delay = config.transport_delay
        self._delayed: deque[tuple[float, bytes]] = deque()
        faults = config.faults
        self._out = FaultInjector(
            faults if faults.applies_to("out") else None, np.random.default_rng(out_seed)
        )
        self._in = FaultInjector(
            faults if faults.applies_to("in") else None, np.random.default_rng(in_seed)
        )
        self._noise = np.random.default_rng(noise_seed)
        host, port = arm_config.sensor
        try:
            self.sensor_address = _resolve(host, port)
        except OSError as exc:
            reason = f"does not resolve: {exc.strerror or exc}"
            raise AddressError(f"{self.arm}.sensor", f"{host}:{port}", reason, exc.errno) from None
        local = (arm_config.local_host, arm_config.local_port)
        try:
            self._sock = open_udp(*local)
        except OSError as exc:
            raise bind_error(
                exc,
                *local,
                host_field=(f"{self.arm}.local_host", local[0]),
                port_field=(f"{self.arm}.local_port", local[1]),
            ) from None
        self._counts = _Counts()
        self._probe: ReplyLatency | None = None
        self._lock = threading.Lock()
        self._requests: list[Callable[[float], None]] = []
        self._override = np.zeros(6)
        # Session and controller state.
        self._streaming = False
        self._ending: str | None = None
        self._mci = _MCI.MCI_STOPPED
        self._motors_on = True
        self._rapid_running = True
        self._seqno = 0
        self._session = 0
        self._t_session: float | None = None
        #: When the RAPID program's retry opens the next session (after a comm timeout).
        self._retry_at: float | None = None
        self._last_rx = 0.0
        self._last_ref_seqno: int | None = None
        self._ref_q = q0.copy()
        self._ref_v: FloatArray | None = None
        self._ref_new = False
        self._was_following = False
        self._window = math.radians(config.session.convergence_window_deg)
        self._in_window_since: float | None = None
        self._converged = False
        self._fired_sim: set[int] = set()
        self._fired_session: set[int] = set()
        self.truth: TruthSample | None = None
        self._tick_wrench = np.zeros(6)
        # (time, contact wrench on tool0 in base axes, R_base_tool0) of recent sub-steps.
        self._contact: deque[tuple[float, FloatArray, FloatArray]] = deque(maxlen=_CONTACT_HISTORY)
        self._record_contact(0.0, *self.plant.contact_sample(np.zeros(6), self._contact_model(0.0)))
        #: Datagrams put on the wire by the latest tick (lock-step waits for as many replies).
        self.sent_last_tick = 0

    # --- public API ----------------------------------------------------------------

    @property
    def local_address(self) -> tuple[str, int]:
        """``(host, port)`` the channel's socket is bound to."""
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def fileno(self) -> int:
        """The socket's file descriptor (for ``select``)."""
        return self._sock.fileno()

    @property
    def streaming(self) -> bool:
        """True while a session runs and EgmRobot messages are sent."""
        return self._streaming

    def start_session(self) -> None:
        """Start a new EGM session at the next tick (seqno restarts at 0)."""
        self._post(self._begin_session)

    def end_session(self, reason: str = "api") -> None:
        """End the current session at the next tick (mciState STOPPED)."""
        self._post(lambda t: self._finish_session(t, reason))

    def set_motors(self, on: bool) -> None:
        """Switch the motors on or off at the next tick."""
        self._post(lambda t: self._set_motors(on, t))

    def set_rapid(self, running: bool) -> None:
        """Start or stop RAPID execution at the next tick."""
        self._post(lambda t: self._set_rapid(running, t))

    def set_external_wrench(self, wrench: FloatArray) -> None:
        """Add a constant wrench on the TCP (on the robot, world axes) [N, N·m], shape (6,)."""
        w = np.array(wrench, dtype=np.float64)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ValueError(f"wrench must be 6 finite values, got {wrench!r}")
        self._override = w

    def applied_wrench(self, t: float) -> FloatArray:
        """Wrench on the robot at time ``t`` [s]: scenario plus API override, shape (6,)."""
        t_session = None if self._t_session is None else t - self._t_session
        return wrench_at(self._scenario.wrenches, self.arm, t, t_session) + self._override

    def sensor_model(self) -> SensorModel:
        """A new model of this arm's force/torque sensor, with its own seeded noise stream."""
        (child,) = self._seed.spawn(1)
        sensor = self._sensor
        return SensorModel(
            sensor.pose,
            tool_mass=sensor.tool_mass,
            tool_com=sensor.tool_com,
            gravity=self.plant.gravity_vector,
            bias=sensor.bias,
            noise_force=sensor.noise_force,
            noise_torque=sensor.noise_torque,
            seed=int(child.generate_state(1)[0]),
        )

    def contact_at(self, t: float) -> tuple[FloatArray, FloatArray]:
        """The contact wrench on tool0 (base axes) and the tool0 orientation at time ``t`` [s].

        The latest sub-step at or before ``t``; the newest one for a later ``t`` (between
        ticks), the oldest kept one for an earlier ``t``.
        """
        for when, wrench, rotation in reversed(self._contact):
            if when <= t + _TIME_EPS:
                return wrench, rotation
        _, wrench, rotation = self._contact[0]
        return wrench, rotation

    def sensor_source(self, model: SensorModel | None = None) -> Callable[[float], FloatArray]:
        """The reading of this arm's sensor at a time [s], for :class:`sim_server.netft.SimNetFt`.

        Calling it makes the channel keep its contact history from the next tick on.

        Args:
            model: The sensor model (default: a new :meth:`sensor_model`).
        """
        sensor = self.sensor_model() if model is None else model
        self._sensing = True
        self.plant.record_contact = True

        def read(t: float) -> FloatArray:
            return sensor.reading(*self.contact_at(t))

        return read

    @property
    def next_delayed(self) -> float | None:
        """When the next delayed EgmRobot is due [s], or None."""
        return self._delayed[0][0] if self._delayed else None

    def release_delayed(self, t: float) -> int:
        """Send the delayed EgmRobot datagrams due by ``t`` [s] (between ticks, real time).

        Returns:
            Datagrams put on the wire.
        """
        if not self._delayed or self._delayed[0][0] > t + _TIME_EPS:
            return 0
        return self._send_due(t)

    def stats(self) -> ChannelStats:
        """A snapshot of the counters."""
        c = self._counts
        return ChannelStats(
            sent=c.sent,
            built=c.built,
            send_errors=c.send_errors,
            received=c.received,
            valid=c.valid,
            applied=c.applied,
            malformed=dict(c.malformed),
            foreign=c.foreign,
            duplicates=c.duplicates,
            stale=c.stale,
            seqno_gaps=c.seqno_gaps,
            sensor_restarts=c.sensor_restarts,
            ignored=c.ignored,
            missing_replies=c.missing_replies,
            sessions_started=c.sessions_started,
            session_ends=tuple(c.session_ends),
            faults_out=dict(self._out.counts),
            faults_in=dict(self._in.counts),
        )

    def attach_latency_probe(self, probe: ReplyLatency) -> None:
        """Time every EgmRobot sent and every reply received (``python -m sim_server.latency``)."""
        probe.attach(self._sock)
        self._probe = probe

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()

    # --- driver interface (called by SimRobot) -------------------------------------

    def poll(self, t: float) -> int:
        """Read every waiting datagram into the inbound queue.

        Args:
            t: Current simulated time [s] (arrival time for the fault injector).

        Returns:
            The number of datagrams that came from the sensor address.
        """
        n = 0
        probe = self._probe
        rx_ns = 0
        while True:
            try:
                if probe is None:
                    data, address = self._sock.recvfrom(65536)
                else:
                    data, address, rx_ns = probe.receive(self._sock, 65536)
            except (BlockingIOError, InterruptedError):
                return n
            except ConnectionRefusedError:
                # ICMP port unreachable from an earlier send: nobody listens yet.
                continue
            except OSError:
                return n
            if (str(address[0]), int(address[1])) != self.sensor_address:
                self._counts.foreign += 1
                continue
            n += 1
            self._counts.received += 1
            if probe is not None:
                probe.replied(rx_ns)
            self._in.submit(data, t)

    def missing_reply(self) -> None:
        """Lock-step: the reply to the last EgmRobot did not come in time."""
        self._counts.missing_replies += 1

    def tick(self, t: float, steps: int) -> bool:
        """Run one controller cycle ending at simulated time ``t`` [s]: :meth:`advance`, then
        :meth:`emit`.

        Args:
            t: Time of this tick [s].
            steps: Periods since the previous tick (0 for the very first tick, more
                than 1 when the real-time clock skipped slots; one message is sent).

        Returns:
            True if at least one datagram was put on the wire.
        """
        self.advance(t, steps)
        return self.emit(t)

    def advance(self, t: float, steps: int) -> None:
        """Steps 1-5 of a cycle (module docstring): everything up to the message."""
        self._apply_requests(t)
        self._run_events(t)
        if self._retry_at is not None and not self._streaming and t >= self._retry_at - 1e-9:
            self._begin_session(t)
        for data in self._in.release(t):
            self._handle(data, t)
        if (
            self._streaming
            and not self._stream_only
            and self._ending is None
            and t - self._last_rx >= self._session_cfg.comm_timeout - 1e-9
        ):
            self._finish_session(t, "comm_timeout")
        following = self._follows()
        if following and not self._was_following:
            self._handler.restart(self._handler.q_c, t)
        self._was_following = following
        wrench = self.applied_wrench(t)
        contact = self._contact_model(t)
        for i in range(steps):
            self._move(t - (steps - 1 - i) * self._period, following, wrench, contact)
        if steps == 0:
            self._record_contact(t, *self.plant.contact_sample(wrench, contact))
        self._ref_new = False
        self._update_convergence(t)
        self._tick_wrench = self._contact[-1][1] if self._sensing else wrench

    def emit(self, t: float) -> bool:
        """Step 6 of the cycle after :meth:`advance` at the same ``t``: build and send.

        Returns:
            True if at least one datagram was put on the wire.
        """
        return self._emit(t, self._tick_wrench)

    # --- internals -----------------------------------------------------------------

    def _contact_model(
        self, t: float
    ) -> Callable[[FloatArray, FloatArray], ContactForce | None] | None:
        present = [o for o in self._obstacles if o.present(t, self.arm)]
        if not present:
            return None
        return lambda p, v: contact_force(present, p, v)

    def _record_contact(self, t: float, wrench: FloatArray, rotation: FloatArray) -> None:
        self._contact.append((t, wrench, rotation))

    def _post(self, request: Callable[[float], None]) -> None:
        with self._lock:
            self._requests.append(request)

    def _apply_requests(self, t: float) -> None:
        if not self._requests:
            return
        with self._lock:
            requests, self._requests = self._requests, []
        for request in requests:
            request(t)

    def _run_events(self, t: float) -> None:
        for index, event in enumerate(self._events):
            if event.time_base == "sim":
                if index in self._fired_sim or t < event.time:
                    continue
                self._fired_sim.add(index)
            else:
                if self._t_session is None or index in self._fired_session:
                    continue
                if t - self._t_session < event.time:
                    continue
                self._fired_session.add(index)
            self._apply_event(event, t)

    def _apply_event(self, event: StateEvent, t: float) -> None:
        action = event.action
        if action == "motors_off":
            self._set_motors(False, t)
        elif action == "motors_on":
            self._set_motors(True, t)
        elif action == "rapid_stop":
            self._set_rapid(False, t)
        elif action == "rapid_start":
            self._set_rapid(True, t)
        elif action == "start_session":
            self._begin_session(t)
        else:
            self._finish_session(t, "scenario")

    def _set_motors(self, on: bool, t: float) -> None:
        self._motors_on = on
        self._notify(t, f"motors {'on' if on else 'off'}")

    def _set_rapid(self, running: bool, t: float) -> None:
        self._rapid_running = running
        if self._streaming and not self._stream_only:
            self._mci = _MCI.MCI_RUNNING if running else _MCI.MCI_STOPPED
        self._notify(t, f"RAPID {'running' if running else 'stopped'}")

    def _begin_session(self, t: float) -> None:
        self._retry_at = None
        self._session += 1
        self._counts.sessions_started += 1
        self._streaming = True
        self._ending = None
        # Streaming only, no EGM motion runs: the motion control interface is stopped.
        running = self._rapid_running and not self._stream_only
        self._mci = _MCI.MCI_RUNNING if running else _MCI.MCI_STOPPED
        self._seqno = 0
        self._t_session = t
        self._last_rx = t
        self._last_ref_seqno = None
        # The reference starts as a hold at the measured position.
        self._ref_q = self.plant.q.copy()
        self._ref_v = None
        self._ref_new = False
        self._handler.restart(self.plant.q, t)
        self._was_following = False
        self._in_window_since = None
        self._converged = False
        self._fired_session.clear()
        self._notify(t, f"session {self._session} started (seqno 0)")

    def _finish_session(self, t: float, reason: str) -> None:
        if not self._streaming or self._ending is not None:
            return
        self._ending = reason
        self._mci = _MCI.MCI_STOPPED
        self._counts.session_ends.append((t, reason))
        retry = self._session_cfg.retry_after
        if reason == "comm_timeout" and retry is not None:
            self._retry_at = t + retry
            self._notify(t, f"session {self._session} ended: {reason}; next in {retry:g} s")
        else:
            self._notify(t, f"session {self._session} ended: {reason}")

    def _notify(self, t: float, text: str) -> None:
        if self._on_event is not None:
            self._on_event(f"t={t:.3f} s {self.arm}: {text}")

    def _follows(self) -> bool:
        return (
            self._streaming
            and not self._stream_only
            and self._ending is None
            and self._mci == _MCI.MCI_RUNNING
            and self._motors_on
            and self._rapid_running
        )

    def _handle(self, data: bytes, t: float) -> None:
        c = self._counts
        ref = parse_sensor(data, self.plant.lower, self.plant.upper)
        if isinstance(ref, str):
            c.malformed[ref] += 1
            return
        c.valid += 1
        if not self._streaming:
            c.ignored += 1
            return
        self._last_rx = t
        if not self._is_newest(ref):
            return
        if not self._follows():
            c.ignored += 1
            return
        c.applied += 1
        self._ref_q = ref.q
        self._ref_v = ref.v
        self._ref_new = True

    def _is_newest(self, ref: SensorReference) -> bool:
        c = self._counts
        s = ref.seqno
        last = self._last_ref_seqno
        if s is None or last is None:
            self._last_ref_seqno = s
            return True
        ahead = (s - last) % _U32
        if ahead == 0:
            c.duplicates += 1
            return False
        if ahead < _U32 // 2:
            c.seqno_gaps += ahead - 1
        elif s == 0 or _U32 - ahead > _RESTART_BACKSTEP:
            c.sensor_restarts += 1
        else:
            c.stale += 1
            return False
        self._last_ref_seqno = s
        return True

    def _move(
        self,
        t: float,
        following: bool,
        wrench: FloatArray,
        contact: Callable[[FloatArray, FloatArray], ContactForce | None] | None,
    ) -> None:
        plant = self.plant
        if not self._motors_on:
            plant.brake()
            self._handler.hold()
            if self._sensing:
                self._record_contact(t, *plant.contact_sample(wrench, contact))
            return
        if self._lead is not None:
            # A person leads the arm: the path, not EGM, is the servo's reference.
            q_d, v_d = self._lead.at(t)
            self._handler.restart(q_d, t)
            plant.step(q_d, v_d, wrench, self._period, contact)
            self._record_samples(t)
            return
        if plant.ideal:
            if following and self._ref_new:
                q_d = self._ref_q
                v_d = (
                    self._ref_v
                    if self._ref_v is not None
                    else (self._ref_q - plant.q) / self._period
                )
                self._ref_new = False
            else:
                q_d, v_d = plant.q, np.zeros(7)
            self._handler.restart(q_d, t)
            plant.step(q_d, v_d, wrench, self._period, contact)
            self._record_samples(t)
            return
        if following:
            v_ref = self._ref_v if self._ref_v is not None else np.zeros(7)
            q_d, v_d = self._handler.step(self._ref_q, v_ref, t)
        else:
            q_d, v_d = self._handler.hold()
        plant.step(q_d, v_d, wrench, self._period, contact)
        self._record_samples(t)

    def _record_samples(self, t: float) -> None:
        if not self._sensing:
            return
        # The plant's samples: the start of each sub-step, then the end of the tick.
        *starts, end = self.plant.contact_samples
        h = self._period / max(1, len(starts))
        for i, (wrench, rotation) in enumerate(starts):
            self._record_contact(t - self._period + i * h, wrench, rotation)
        self._record_contact(t, *end)

    def _update_convergence(self, t: float) -> None:
        if not self._follows():
            self._in_window_since = None
            self._converged = False
            return
        inside = bool(np.all(np.abs(self._ref_q - self.plant.q) <= self._window))
        if not inside:
            self._in_window_since = None
            self._converged = False
            return
        if self._in_window_since is None:
            self._in_window_since = t
        self._converged = t - self._in_window_since >= self._session_cfg.cond_time - 1e-9
        if self._converged and self._session_cfg.stop_on_convergence:
            self._finish_session(t, "converged")

    def _emit(self, t: float, wrench: FloatArray) -> bool:
        plant = self.plant
        seqno: int | None = None
        sent_before = self._counts.sent
        if self._streaming:
            cfg = self._cfg.plant
            q_meas = plant.q
            tau = plant.tau_m
            if cfg.joint_noise_std > 0.0:
                q_meas = q_meas + self._noise.normal(0.0, cfg.joint_noise_std, 7)
            if cfg.torque_noise_std > 0.0:
                tau = tau + self._noise.normal(0.0, cfg.torque_noise_std, 7)
            q_planned = plant.q if plant.ideal else self._handler.q_c
            pose_true = plant.tool_pose(plant.q)
            speed = plant.v if plant.ideal or self._lead is not None else self._handler.v
            utilization = 100.0 * float(np.max(np.abs(speed) / plant.velocity_limit))
            force = None
            if self._force_model is not None:
                _, contact, rotation = self._contact[-1]
                force = self._force_model.reading(contact, rotation)
            seqno = self._seqno & 0xFFFFFFFF
            data = self._message.build(
                seqno=seqno,
                t=t,
                q_measured=q_meas,
                pose_measured=pose_true if q_meas is plant.q else plant.tool_pose(q_meas),
                q_planned=q_planned,
                pose_planned=plant.tool_pose(q_planned),
                torque=tau,
                status=RobotStatus(
                    motors_on=self._motors_on,
                    mci_state=self._mci,
                    rapid_running=self._rapid_running,
                    convergence_met=self._converged,
                ),
                utilization=utilization,
                force=force,
            )
            self._seqno += 1
            self._counts.built += 1
            self._delayed.append((t + self._delay, data))
        self._send_due(t)
        if self._ending is not None:
            self._streaming = False
            self._ending = None
            self._out.flush_held()
        self.sent_last_tick = self._counts.sent - sent_before
        self._record(t, seqno, wrench, self.sent_last_tick > 0)
        return self.sent_last_tick > 0

    def _send_due(self, t: float) -> int:
        """Pass the datagrams whose transport delay is over to the fault injector, then send
        what it releases; returns the number sent."""
        delayed = self._delayed
        while delayed and delayed[0][0] <= t + _TIME_EPS:
            self._out.submit(delayed.popleft()[1], t)
        sent_before = self._counts.sent
        probe = self._probe
        for datagram in self._out.release(t):
            t_send_ns = time.time_ns() if probe is not None else 0
            try:
                self._sock.sendto(datagram, self.sensor_address)
                self._counts.sent += 1
            except OSError:
                self._counts.send_errors += 1
                continue
            if probe is not None:
                probe.sent(t_send_ns)
        return self._counts.sent - sent_before

    def _record(self, t: float, seqno: int | None, wrench: FloatArray, sent: bool) -> None:
        plant = self.plant
        position, quat = plant.tool_pose(plant.q)
        sample = TruthSample(
            t=t,
            arm=self.arm,
            seqno=seqno,
            session=self._session,
            sent=sent,
            wrench=wrench.copy(),
            q=plant.q.copy(),
            qd=plant.v.copy(),
            tau=plant.tau_m.copy(),
            q_ref=self._ref_q.copy(),
            position=position,
            quaternion=quat,
            mci=_MCI_NAMES.get(self._mci, "UNDEFINED"),
            motors_on=self._motors_on,
            rapid_running=self._rapid_running,
            converged=self._converged,
        )
        self.truth = sample
        if self._truth_log is not None:
            self._truth_log.write(sample)
