"""The per-arm answer: the datagrams one arm's channel held, one control cycle, one reply
to each valid message.

The newest valid message feeds the cycle; every valid one is answered (oldest first) with
its reference and its own ``seqno``; invalid ones are counted and get no reply. What is
not needed for the replies (the latency, the session log's telemetry, the period, the
contact events, the next queued command) comes after the last ``sendto``, and the event
lines raised meanwhile are written after it too (:class:`~egm_dmp.daemon.events.EventLog`);
so does the session log's record of the cycle (the event log's recorder).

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
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence

from egm_dmp.config import Config
from egm_dmp.control.cycle import CycleResult
from egm_dmp.control.modes import ModeInputs, next_mode
from egm_dmp.control.telemetry import Mode
from egm_dmp.daemon.arm import ArmRuntime, note_latency, set_mode
from egm_dmp.daemon.commanding import CommandHandler
from egm_dmp.daemon.cycle_record import CycleRecord
from egm_dmp.daemon.events import REJECT_LOG_INTERVAL, EventLog, Recorder
from egm_dmp.daemon.feedback import feedback_of, robot_ready
from egm_dmp.daemon.kernels import KernelLoader
from egm_dmp.daemon.supervise import Stop
from egm_dmp.dmp import jit
from egm_dmp.egm.codec import RobotMessage
from egm_dmp.egm.session import SessionStart, advance, observe
from egm_dmp.egm.transport import Datagram
from egm_dmp.errors import ProtocolError
from egm_dmp.record.ring import EventKind

__all__ = ["Answerer"]


class Answerer:
    """Answers what an arm's channel held (module docstring); one for all arms.

    Args:
        config: ``daemon.watchdog_timeout``, ``hold_before_start``, ``shared_tau``.
        arms: The daemon's arms (both, for a shared τ).
        events: Where the events go (held while a batch is answered).
        kernels: Counts the cycles per path.
        commands: The command channel's handler (its new movements, its queue).
        stop: The daemon's stop (the mode machine brakes the arms).
        on_session_start: Called with the arm at the first message of each of its sessions,
            before the session's first cycle (:mod:`egm_dmp.daemon.cut_movement`).
    """

    def __init__(
        self,
        config: Config,
        arms: Sequence[ArmRuntime],
        events: EventLog,
        kernels: KernelLoader,
        commands: CommandHandler,
        stop: Stop,
        on_session_start: Callable[[ArmRuntime], None] | None = None,
    ) -> None:
        self._arms = arms
        self._on_session_start = on_session_start
        self._events = events
        self._kernels = kernels
        self._commands = commands
        self._stop = stop
        self._source = config.wrench.source
        self._watchdog = config.daemon.watchdog_timeout
        self._hold_before_start = config.daemon.hold_before_start
        self._share_tau = config.daemon.shared_tau and len(arms) == 2
        # One batch at a time: its valid datagrams, their messages and replies, reused.
        self._dgrams: list[Datagram] = []
        self._msgs: list[RobotMessage] = []
        self._replies: list[bytes] = []
        self._newest = -1  # index of the message the cycle runs on (-1: none current)
        self._start: RobotMessage | None = None  # the first message of a new session
        self._started = SessionStart.NONE
        self._fields = CycleRecord()

    def answer(self, arm: ArmRuntime, batch: list[Datagram]) -> None:
        """Run one cycle from the newest valid message of ``batch``, reply to each valid one;
        the events of the cycle are written after the last reply."""
        events = self._events
        events.hold()
        try:
            self._answer(arm, batch)
        finally:
            events.release()

    def _answer(self, arm: ArmRuntime, batch: list[Datagram]) -> None:
        t_compute = time.perf_counter_ns()
        self._take(arm, batch)
        if not self._dgrams:
            return
        if self._start is not None:
            self._start_session(arm, self._start)
        result = self._cycle(arm) if self._newest >= 0 else arm.last_result
        if result is None:  # only stale messages and no reference yet: nothing to send
            return
        t_sent = self._reply(arm, result)
        self._after_replies(arm, t_compute, t_sent)

    def _take(self, arm: ArmRuntime, batch: list[Datagram]) -> None:
        """Decode and check each datagram, follow the session; keep the valid ones."""
        dgrams, msgs = self._dgrams, self._msgs
        dgrams.clear()
        msgs.clear()
        self._newest = -1
        self._start = None
        decoder, control, watchdog = arm.decoder, arm.control, self._watchdog
        for dgram in batch:
            try:
                msg = decoder.decode(dgram.data)
                control.check_plausible(msg.q)
            except ProtocolError as exc:
                self._reject(arm, exc, dgram)
                continue
            now = dgram.recv_ns * 1e-9
            state = advance(arm.session, msg.seqno, now, watchdog)  # the common case
            if state is not None:
                arm.session = state
                self._newest = len(msgs)
                dgrams.append(dgram)
                msgs.append(msg)
                continue
            obs = observe(arm.session, msg.seqno, now, watchdog)
            arm.session = obs.state
            arm.missed += obs.missed
            if obs.start:
                self._started = obs.start
                self._start = msg
                self._newest = len(msgs)
            elif obs.current:
                self._newest = len(msgs)
            else:
                arm.stale += 1
            dgrams.append(dgram)
            msgs.append(msg)

    def _start_session(self, arm: ArmRuntime, msg: RobotMessage) -> None:
        arm.sessions += 1
        arm.period.reset()  # the stream of a session may begin with a pause
        if self._on_session_start is not None:
            self._on_session_start(arm)
        arm.control.start_session(feedback_of(msg))
        self._events.info(
            arm.index,
            f"{arm.name}: session {arm.session.index} started ({self._started.name.lower()}, "
            f"seqno {msg.seqno})",
            EventKind.SESSION,
        )

    def _cycle(self, arm: ArmRuntime) -> CycleResult:
        """The mode machine and the control cycle on the newest message."""
        msg = self._msgs[self._newest]
        control, last, commands = arm.control, arm.last_result, self._commands
        sample = None if arm.sensor is None else arm.sensor.latest(time.monotonic())
        wrench = None if sample is None else sample.wrench
        feedback = feedback_of(msg, source=self._source, sensor=wrench)
        inputs = ModeInputs(
            message=True,
            session_started=self._start is not None,
            robot_ready=robot_ready(msg),
            hold_elapsed=control.session_time >= self._hold_before_start,
            has_motion=control.params is not None,
            converged=last is not None and last.converged,
            diverged=last is not None and last.diverged,
            stop_requested=self._stop.requested,
            sensor_ready=control.contact.ready(feedback.force, control.session_time),
            new_motion=commands.new_motion(arm),
        )
        set_mode(arm, next_mode(arm.mode, inputs), self._events)
        result = control.cycle(feedback, arm.mode)
        arm.last_result = result
        arm.cycles += 1
        if jit.use_compiled:
            self._kernels.cycles_compiled += 1
        else:
            self._kernels.cycles_reference += 1
        if self._share_tau:
            self._update_shared_tau()
        return result

    def _update_shared_tau(self) -> None:
        right, left = self._arms
        terms = [
            a.control.gains.k_c * a.control.last_error_sq[0]
            + a.control.gains.k_c_o * a.control.last_error_sq[1]
            for a in (right, left)
        ]
        right.control.tau_extra = terms[1]
        left.control.tau_extra = terms[0]

    def _reply(self, arm: ArmRuntime, result: CycleResult) -> int:
        """One reply to each valid message, oldest first; returns the time of the last."""
        q_ref, qd_ref = result.q_ref, result.qd_ref
        encoder, channel, replies = arm.encoder, arm.channel, self._replies
        replies.clear()
        tm_ms = time.monotonic_ns() // 1_000_000
        for dgram in self._dgrams:
            data = encoder.encode(q_ref, qd_ref, tm_ms)
            channel.send(data, dgram.source)
            replies.append(data)
        return time.perf_counter_ns()

    def _after_replies(self, arm: ArmRuntime, t_compute: int, t_sent: int) -> None:
        """The counters, the telemetry, the period, the contact events, the queue."""
        n = len(self._dgrams)
        arm.replies += n
        if arm.mode is Mode.STOPPING and not arm.control.braking:
            arm.stop_replies += n  # hold replies, once a moving arm is braked
        ref = self._dgrams[self._newest if self._newest >= 0 else n - 1]
        latency = t_sent - ref.recv_ns
        note_latency(arm, latency)
        recorder = self._events.recorder
        if recorder is not None:
            self._record(recorder, arm, latency, t_sent - t_compute, ref)
        arm.last_recv_ns = ref.recv_ns
        arm.period.note(ref.recv_ns)
        self._contact_events(arm)
        if arm.commands.queue:
            self._commands.after_cycle(arm)

    def _record(
        self, recorder: Recorder, arm: ArmRuntime, latency_ns: int, compute_ns: int, ref: Datagram
    ) -> None:
        row, fields, last = arm.control.telemetry, self._fields, arm.last_recv_ns
        fields.write(
            row,
            cycle=arm.cycles,
            latency_ns=latency_ns,
            compute_ns=compute_ns,
            rx_interval_ns=ref.recv_ns - last if last else 0,
            rejected=sum(arm.rejections.values()),
            late=arm.missed + arm.stale,
            watchdogs=arm.watchdogs,
            compiled=jit.use_compiled,
            fallbacks=jit.FALLBACKS.total,
        )
        log_ns = time.monotonic_ns()
        seqno = fields.seqno
        computed_seqno = row[seqno]  # each reply is recorded with its request's seqno
        record = recorder.record_cycle
        for dgram, msg, reply in zip(self._dgrams, self._msgs, self._replies, strict=True):
            row[seqno] = msg.seqno
            record(log_ns, dgram.data, reply, row)
        row[seqno] = computed_seqno

    def _reject(self, arm: ArmRuntime, exc: ProtocolError, dgram: Datagram) -> None:
        reason = exc.reason
        count = arm.rejections.get(reason, 0) + 1
        arm.rejections[reason] = count
        now = time.monotonic()
        if now - arm.last_reject_log.get(reason, -math.inf) >= REJECT_LOG_INTERVAL:
            arm.last_reject_log[reason] = now
            self._events.warning(
                arm.index,
                f"{arm.name}: rejected datagram from {dgram.source[0]}:{dgram.source[1]} "
                f"({len(dgram.data)} bytes): {reason}: {exc.detail} [{count} so far]",
                EventKind.REJECTION,
            )

    def _contact_events(self, arm: ArmRuntime) -> None:
        """Log what the contact input reported in this cycle (after the replies are out):
        its notices, and its rejected readings at most once per second per reason."""
        contact = arm.control.contact
        for notice in contact.take_notices():
            text = f"{arm.name}: {notice.text}"
            if notice.warning:
                self._events.warning(arm.index, text, EventKind.GENERIC)
            else:
                self._events.info(arm.index, text, EventKind.GENERIC)
        if not contact.rejections:
            return
        now = time.monotonic()
        for reason, total in contact.rejections.items():
            logged = arm.contact_logged.get(reason, 0)
            if total == logged:
                continue
            if now - arm.contact_log_time.get(reason, -math.inf) < REJECT_LOG_INTERVAL:
                continue
            arm.contact_logged[reason] = total
            arm.contact_log_time[reason] = now
            self._events.warning(
                arm.index,
                f"{arm.name}: {contact.sensor_name}: {total - logged} reading(s) rejected: "
                f"{reason} [{total} so far]",
                EventKind.REJECTION,
            )
