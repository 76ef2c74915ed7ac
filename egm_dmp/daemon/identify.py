"""The EGM loop of a friction identification: excite the arm, record, fit.

One arm, one UDP channel, single-threaded and poll-based, the robot as the clock, like
the daemon (:mod:`egm_dmp.daemon.loop`) but without the DMP and the control cycle:

1. bind the arm's channel (:class:`~egm_dmp.egm.transport.UdpChannel`) and wait for the
   first valid ``EgmRobot`` (``connect_timeout``);
2. refuse (:class:`~egm_dmp.errors.IdentificationError` ``no_torque``) when it carries no
   ``torqueRef``: the fit needs the motor torques;
3. plan the excitation around the measured joints
   (:func:`~egm_dmp.control.excitation.plan_excitation`: a hold, constant-speed passes
   in both directions, the way back, a hold) and stream it as joint position references
   with speed feed-forward, one reply per valid message, the reference taken at the
   message's robot clock since the first message;
4. record every current message: robot clock, measured joints, ``torqueRef``;
5. after the plan, keep holding the start pose until the arm is back within
   ``return_tolerance`` (at most ``return_timeout``);
6. fit (:func:`~egm_dmp.robot.friction.fit_friction`) on the samples inside the
   constant-speed windows, each window shortened by ``settle_time`` at its start so that
   the servo's lag and transients are left out.

The run is bounded: ``max_duration`` of wall-clock time in all (the excitation itself takes
about the plan's duration); a silence longer than ``silence_timeout``, a new EGM session,
a jump of the robot clock, or motors off / EGM stopped during the motion end it with an
:class:`~egm_dmp.errors.IdentificationError`, and so does a plan that would not fit in
``max_duration`` (before anything moves). The message that ended the run is answered with a
hold of the measured joints; then the loop stops answering, so the robot's EGM session
times out (``\\CommTimeout``) where the arm is.
"""

from __future__ import annotations

import logging
import selectors
import time

import numpy as np
from numpy.typing import NDArray

from egm_dmp.config import Config
from egm_dmp.control.excitation import Excitation, plan_excitation
from egm_dmp.daemon.channels import udp_transport
from egm_dmp.daemon.feedback import robot_ready
from egm_dmp.daemon.identify_data import IdentifyRecording, IdentifyResult, IdentifySettings
from egm_dmp.egm.codec import RobotDecoder, RobotMessage, SensorEncoder
from egm_dmp.egm.session import SessionState, observe
from egm_dmp.egm.transport import Datagram, UdpChannel
from egm_dmp.errors import ConfigError, IdentificationError, ProtocolError
from egm_dmp.robot.friction import fit_friction, samples_from_stream
from egm_dmp.robot.kinematics import ArmModel

__all__ = [
    "LOGGER_NAME",
    "IdentifyRecording",
    "IdentifyResult",
    "IdentifySettings",
    "identify",
    "open_channel",
    "record_excitation",
]

LOGGER_NAME = "egm_dmp.daemon.identify"
_LOG = logging.getLogger(LOGGER_NAME)

FloatArray = NDArray[np.float64]

#: Nominal EGM period, used when the robot sends no clock [s].
_PERIOD = 0.004

#: A robot clock step longer than this is no tick (a jump, a long pause) [s].
_MAX_CLOCK_STEP = 0.1

#: Why torqueRef is missing, in the words a user can act on.
NO_TORQUE_HINT = (
    "the robot sends no torqueRef: RobotWare 6, or an External Motion Interface level "
    "other than Raw; the friction fit needs the motor torques"
)


def _robot_clock(msg: RobotMessage) -> float | None:
    if msg.time_s is not None:
        return msg.time_s
    if msg.tm_ms is not None:
        return msg.tm_ms * 1e-3
    return None


class _Run:
    """State of one recording (see :func:`record_excitation`)."""

    def __init__(
        self, config: Config, arm: str, model: ArmModel, settings: IdentifySettings
    ) -> None:
        self.config = config
        self.arm = arm
        self.model = model
        self.settings = settings
        self.decoder = RobotDecoder(7, max_datagram=config.arms[arm].max_datagram)
        self.encoder = SensorEncoder(7)
        self.session = SessionState()
        self.plan: Excitation | None = None
        self.t0: float | None = None
        self.t_prev: float | None = None
        self.ticks = 0
        self.q_ref = np.zeros(7)
        self.qd_ref = np.zeros(7)
        self.q_last = np.zeros(7)
        self.rows: list[tuple[float, FloatArray, FloatArray, FloatArray]] = []
        self.datagrams = self.rejected = self.not_current = 0
        self.missing_torque = self.no_clock = 0
        self.done = False
        self.plan_end_time: float | None = None
        self.first_receive: float | None = None  # of the first valid message [s]
        self.last_receive = 0.0  # of the newest valid message [s]

    def _start(self, msg: RobotMessage) -> None:
        if msg.torques is None:
            raise IdentificationError("no_torque", NO_TORQUE_HINT)
        model = self.model
        plan = plan_excitation(
            msg.q,
            model.lower,
            model.upper,
            model.velocity_limit,
            self.config.limits,
            self.settings.excitation,
        )
        if plan.duration + self.settings.return_timeout > self.settings.max_duration:
            raise IdentificationError(
                "too_long",
                f"the excitation takes {plan.duration:.1f} s (plus up to "
                f"{self.settings.return_timeout:g} s to return), more than the "
                f"{self.settings.max_duration:g} s allowed; use fewer or faster speeds",
            )
        self.plan = plan
        _LOG.info(
            "%s arm: excitation of %.1f s, %d constant-speed windows, sweep up to ±%.3g rad",
            self.arm,
            self.plan.duration,
            len(self.plan.windows),
            float(np.max(self.plan.high - self.plan.low)) / 2.0,
        )

    def _clock(self, msg: RobotMessage) -> float:
        """Robot time since the first message [s] (nominal period without a clock)."""
        clock = _robot_clock(msg)
        if clock is None:
            self.no_clock += 1
            return self.ticks * _PERIOD
        if self.t0 is None:
            self.t0 = clock
        return round((clock - self.t0) * 1e6) * 1e-6

    def on_message(self, msg: RobotMessage, now: float) -> bool:
        """Account for one valid message; True if it is current (a new sample)."""
        self.datagrams += 1
        obs = observe(self.session, msg.seqno, now, self.settings.silence_timeout)
        self.session = obs.state
        if obs.start and self.plan is not None:
            raise IdentificationError(
                "session_restart", f"the robot started a new EGM session ({obs.start.name})"
            )
        if not obs.current:
            self.not_current += 1
            return False
        if self.plan is None:
            self._start(msg)
        assert self.plan is not None
        if not robot_ready(msg):
            raise IdentificationError(
                "robot_stopped",
                f"motors {msg.motor_state.name}, EGM {msg.mci_state.name}, "
                f"RAPID {msg.rapid_state.name} during the excitation",
            )
        t = self._clock(msg)
        self.ticks += 1
        if self.t_prev is not None and t <= self.t_prev:
            self.not_current += 1
            return False
        if self.t_prev is not None and t - self.t_prev > _MAX_CLOCK_STEP:
            # Following the plan's clock would step the reference.
            raise IdentificationError(
                "clock_jump", f"the robot clock jumped by {t - self.t_prev:.3g} s"
            )
        self.t_prev = t
        self.q_last = np.array(msg.q)
        self.q_ref, self.qd_ref = self.plan.sample(t)
        if msg.torques is None:
            self.missing_torque += 1
        else:
            self.rows.append((t, self.q_last, np.array(msg.torques), self.q_ref.copy()))
        if t >= self.plan.duration:
            if self.plan_end_time is None:
                self.plan_end_time = t
            back = float(np.max(np.abs(self.q_last - self.plan.q0)))
            waited = t - self.plan_end_time
            if back <= self.settings.return_tolerance or waited >= self.settings.return_timeout:
                self.done = True
        return True

    def reply(self) -> bytes:
        return self.encoder.encode(self.q_ref, self.qd_ref, time.monotonic_ns() // 1_000_000)

    def recording(self, wall_time: float) -> IdentifyRecording:
        assert self.plan is not None
        plan = self.plan
        n = len(self.rows)
        t = np.array([r[0] for r in self.rows])
        q = np.array([r[1] for r in self.rows]).reshape(n, 7)
        tau = np.array([r[2] for r in self.rows]).reshape(n, 7)
        q_ref = np.array([r[3] for r in self.rows]).reshape(n, 7)
        window = np.full((n, 7), -1, dtype=np.int64)
        settle = self.settings.settle_time
        for w in plan.windows:
            rows = (t >= w.start + settle) & (t <= w.end)
            window[np.ix_(rows, w.joints)] = w.index
        return IdentifyRecording(
            arm=self.arm,
            plan=plan,
            t=t,
            q=q,
            tau=tau,
            q_ref=q_ref,
            window=window,
            q_final=self.q_last.copy(),
            datagrams=self.datagrams,
            rejected=self.rejected,
            not_current=self.not_current,
            missing_torque=self.missing_torque,
            no_clock=self.no_clock,
            wall_time=wall_time,
        )


def _check_time(run: _Run, chan: UdpChannel, start: float) -> None:
    """End the run (an :class:`IdentificationError`) when the robot did not come, fell
    silent, or the whole run took too long."""
    cfg = run.settings
    now = time.monotonic()
    if run.first_receive is None and now - start > cfg.connect_timeout:
        host, port = chan.local_address
        raise IdentificationError(
            "no_robot", f"no EgmRobot on {host}:{port} within {cfg.connect_timeout:g} s"
        )
    if run.first_receive is not None and now - run.last_receive > cfg.silence_timeout:
        raise IdentificationError("robot_silent", f"no EgmRobot for {cfg.silence_timeout:g} s")
    if now - start > cfg.max_duration:
        raise IdentificationError(
            "timeout", f"the identification took longer than {cfg.max_duration:g} s"
        )


def _answer(run: _Run, chan: UdpChannel, datagram: Datagram) -> None:
    """Record one datagram and answer it; a message that ends the run is answered with a
    hold of the measured joints before its error goes up."""
    try:
        msg = run.decoder.decode(datagram.data)
    except ProtocolError:
        run.rejected += 1
        return
    received = time.monotonic()
    run.last_receive = received
    if run.first_receive is None:
        run.first_receive = received
        _LOG.info("%s arm: robot at %s:%d", run.arm, *datagram.source)
    try:
        run.on_message(msg, received)
    except IdentificationError:
        run.q_ref, run.qd_ref = np.array(msg.q), np.zeros(7)
        chan.send(run.reply(), datagram.source)
        raise
    chan.send(run.reply(), datagram.source)


def open_channel(config: Config, arm: str) -> UdpChannel:
    """The arm's EGM channel, bound as ``config.arms[arm]`` says.

    Raises:
        ConfigError: The arm is not configured.
        OSError: The port cannot be bound.
    """
    if arm not in config.arms:
        raise ConfigError("arm", arm, f"not configured (arms: {sorted(config.arms)})")
    return udp_transport(arm, config.arms[arm])


def record_excitation(
    config: Config,
    arm: str,
    settings: IdentifySettings | None = None,
    *,
    model: ArmModel | None = None,
    channel: UdpChannel | None = None,
) -> IdentifyRecording:
    """Stream the excitation to the robot and record its answers (module docstring).

    Args:
        config: The daemon's configuration (``arms.<arm>``, ``limits``).
        arm: ``"right"`` or ``"left"``.
        settings: Run settings; default :class:`IdentifySettings`.
        model: The arm model (limits); built from the URDF if None.
        channel: An open channel to use (closed on return); bound from
            ``config.arms[arm]`` if None.

    Raises:
        IdentificationError: ``no_robot`` (nothing within ``connect_timeout``),
            ``no_torque``, ``too_long`` (the plan would not fit in ``max_duration``; the
            arm is not moved), ``robot_silent``, ``session_restart``, ``robot_stopped``,
            ``clock_jump``, ``timeout``, or from the plan (``start_outside_limits``,
            ``no_excitation``).
        ConfigError: The arm is not configured.
        OSError: The port cannot be bound.
    """
    cfg = IdentifySettings() if settings is None else settings
    arm_model = ArmModel(arm) if model is None else model  # type: ignore[arg-type]
    chan = open_channel(config, arm) if channel is None else channel
    run = _Run(config, arm, arm_model, cfg)
    selector = selectors.DefaultSelector()
    selector.register(chan.fileno(), selectors.EVENT_READ)
    start = time.monotonic()
    try:
        while not run.done:
            _check_time(run, chan, start)
            if not selector.select(0.05):
                continue
            for datagram in chan.drain():
                _answer(run, chan, datagram)
    finally:
        selector.close()
        chan.close()
    first = run.first_receive
    recording = run.recording(time.monotonic() - (first if first is not None else start))
    _LOG.info(
        "%s arm: %d samples in %.1f s, back within %.2g rad of the start",
        arm,
        len(recording.t),
        recording.wall_time,
        recording.return_error,
    )
    return recording


def identify(
    config: Config,
    arm: str,
    settings: IdentifySettings | None = None,
    *,
    model: ArmModel | None = None,
    channel: UdpChannel | None = None,
) -> IdentifyResult:
    """Run the excitation and fit the friction (module docstring).

    The fit uses ``wrench.friction_speed_scale`` as ``v_s`` and pairs the torques as
    ``daemon.torque_alignment`` says.

    Raises:
        IdentificationError: As :func:`record_excitation`.
        ConfigError, OSError: As :func:`record_excitation`.
    """
    cfg = IdentifySettings() if settings is None else settings
    arm_model = ArmModel(arm) if model is None else model  # type: ignore[arg-type]
    recording = record_excitation(config, arm, cfg, model=arm_model, channel=channel)
    if len(recording.t) < 2:
        raise IdentificationError("no_data", "fewer than two samples with torques")
    samples = samples_from_stream(
        recording.t,
        recording.q,
        recording.tau,
        recording.window,
        tick_mean=config.daemon.torque_alignment == "tick_mean",
    )
    fit = fit_friction(
        arm_model,
        samples,
        config.wrench.friction_speed_scale,
        relative_tolerance=cfg.relative_tolerance,
        absolute_tolerance=cfg.absolute_tolerance,
    )
    return IdentifyResult(recording, fit)
