"""The simulated YuMi controller: one or two EGM channels driven by one clock.

Real-time contract of :class:`SimRobot`:

* :meth:`SimRobot.run` sends on the clock: tick k starts at ``t_0 + k·T``
  (clock.py; late ticks counted, slots more than one period late skipped, never a burst).
  Simulated time is the schedule's time, so a skipped slot still advances the plant.
* :meth:`SimRobot.run_lockstep` sends the next EgmRobot as soon as each streaming
  channel has received one reply per datagram it sent in the tick (two after a
  duplicate or a released delay), or after ``reply_timeout`` of wall time (counted as
  a missing reply; the tick then has no new reference). Simulated time advances
  exactly one period per tick, and every reply that comes within the timeout enters
  at the simulated time of the tick it answers, so runs (with seeded faults too) are
  deterministic and much faster than real time.
* Both drivers call the same :meth:`ArmChannel.tick`, in the same order (upkie's
  ``run()`` / ``simulate()`` pattern): the only difference is what the loop waits for.
* The very first call sends tick 0 (``t = 0``, seqno 0, no plant motion); a run of
  ``n`` lock-step ticks then ends at ``t = n·T``.
* Nothing on the wire raises; everything is counted (:meth:`SimRobot.stats`).

The simulated RDT force/torque sensor (``config.netft``, :mod:`sim_server.netft`) runs in the
same loop, without a thread: every tick services it at the tick's time, after the plant moved
and before the EgmRobot leaves, so lock-step sends the records due up to the current simulated
time (each computed at its own sample time) ahead of the tick's message.
In real time the loop also services it between ticks: instead of sleeping until the next
slot it waits on the sensor's socket until the next record or delayed EgmRobot
(``config.transport_delay``) falls due, so a 1 kHz stream and the delayed datagrams leave at
their own times between 4 ms ticks.
"""

from __future__ import annotations

import select
import threading
import time
from collections.abc import Callable
from types import TracebackType

import numpy as np

from .arm_channel import ArmChannel, ChannelStats
from .clock import ClockStats, TickClock
from .config import SimConfig
from .netft import SimNetFt
from .scenarios import Scenario, get_scenario
from .truth import TruthLog

__all__ = ["SimRobot"]

_ARM_INDEX = {"right": 0, "left": 1}


class SimRobot:
    """A simulated YuMi EGM controller (module docstring for the timing contract).

    Args:
        config: The configuration.
        scenario: A scenario object; ``None`` looks ``config.scenario`` up by name.
        on_event: Called with one line of text on rare events (session start/end, state
            changes). Called from the simulation thread.

    Example::

        sim = SimRobot(SimConfig(arms=(ArmConfig("right", ("127.0.0.1", 6512)),),
                                 lockstep=True))
        sim.run_lockstep(250)       # 1 s of simulated time
        sim.channel("right").truth  # what really happened
        sim.close()
    """

    def __init__(
        self,
        config: SimConfig,
        scenario: Scenario | None = None,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config
        self.scenario = scenario if scenario is not None else get_scenario(config.scenario)
        self.epoch = config.epoch if config.epoch is not None else time.time()
        self._truth_log = TruthLog(config.truth_log) if config.truth_log else None
        root = np.random.SeedSequence(config.seed)
        seeds = root.spawn(2)
        self._channels: dict[str, ArmChannel] = {}
        self._netft: SimNetFt | None = None
        self._stop = threading.Event()  # before anything can fail: close() sets it
        self._thread: threading.Thread | None = None
        try:
            for arm_cfg in config.arms:
                self._channels[arm_cfg.arm] = ArmChannel(
                    arm_cfg,
                    config,
                    self.scenario,
                    seeds[_ARM_INDEX[arm_cfg.arm]],
                    self.epoch,
                    self._truth_log,
                    on_event,
                )
            netft = config.netft
            arm = config.netft_arm
            if netft is not None and arm is not None:
                self._netft = SimNetFt(
                    self._channels[arm].sensor_source(),
                    host=netft.host,
                    port=netft.port,
                    rate=netft.rate,
                    counts_per_force=netft.counts_per_force,
                    counts_per_torque=netft.counts_per_torque,
                    mute_from=netft.stop_at,
                    mute_until=netft.resume_at,
                )
        except BaseException:
            self.close()
            raise
        self._k = 0
        self._started = False
        self._awaiting: list[ArmChannel] = []
        self._clock_stats = ClockStats(0, 0, 0, 0.0)
        self._error: BaseException | None = None

    # --- access ----------------------------------------------------------------------

    @property
    def arms(self) -> tuple[str, ...]:
        """The simulated arms."""
        return tuple(self._channels)

    def channel(self, arm: str) -> ArmChannel:
        """The channel of one arm (``"right"`` / ``"left"``)."""
        return self._channels[arm]

    @property
    def netft(self) -> SimNetFt | None:
        """The simulated RDT sensor (``config.netft``), or None."""
        return self._netft

    @property
    def time(self) -> float:
        """Simulated time of the latest tick [s]."""
        return self._k * self.config.period

    @property
    def ticks(self) -> int:
        """Index of the latest tick."""
        return self._k

    def stats(self) -> dict[str, ChannelStats]:
        """Counters of every channel."""
        return {arm: ch.stats() for arm, ch in self._channels.items()}

    @property
    def clock_stats(self) -> ClockStats:
        """Real-time clock counters of the latest :meth:`run`."""
        return self._clock_stats

    @property
    def error(self) -> BaseException | None:
        """The exception that ended a background run, if any."""
        return self._error

    def start_session(self, arm: str | None = None) -> None:
        """Start a new session (seqno from 0) on one arm or all, at the next tick."""
        for name, ch in self._channels.items():
            if arm is None or arm == name:
                ch.start_session()

    # --- drivers ---------------------------------------------------------------------

    def _first_tick(self) -> None:
        if self._started:
            return
        self._started = True
        if self.config.session.auto_start:
            for ch in self._channels.values():
                ch.start_session()
        self._tick(0)

    def _tick(self, steps: int) -> None:
        t = self.time
        sent = []
        channels = self._channels.values()
        for ch in channels:
            ch.poll(t)
            ch.advance(t, steps)
        # The sensor's records up to t leave before the EgmRobot of t, so a peer that reads
        # both when the EgmRobot arrives sees the same records in every lock-step run.
        if self._netft is not None:
            self._netft.service(t)
        for ch in channels:
            if ch.emit(t):
                sent.append(ch)
        self._awaiting = sent

    def _idle(self, seconds: float) -> None:
        """Real time: wait ``seconds`` for the next slot, serving the sensor and the delayed
        datagrams at their own times meanwhile (module docstring)."""
        end = time.perf_counter() + max(0.0, seconds)
        t_next = self.time + self.config.period  # the simulated time of the slot at ``end``
        netft = self._netft
        fds = [] if netft is None else [netft.fileno()]
        while True:
            now = time.perf_counter()
            t = min(t_next, t_next - (end - now))
            wake = end
            if netft is not None:
                netft.service(t)
                due = netft.next_due(t)
                if due is not None:
                    wake = min(wake, end - (t_next - due))
            for ch in self._channels.values():
                ch.release_delayed(t)
                due = ch.next_delayed
                if due is not None:
                    wake = min(wake, end - (t_next - due))
            if now >= end:
                return
            timeout = min(wake, end) - now
            if timeout <= 0.0:
                continue
            if fds:
                select.select(fds, [], [], timeout)
            else:
                time.sleep(timeout)

    def run_lockstep(self, n_ticks: int) -> None:
        """Run ``n_ticks`` exchanges in lock-step (simulated time, module docstring).

        Args:
            n_ticks: Number of ticks after the current one.
        """
        self._first_tick()
        for _ in range(n_ticks):
            if self._stop.is_set():
                return
            self._await_replies()
            self._k += 1
            self._tick(1)

    def _await_replies(self) -> None:
        # One reply per datagram sent: a sensor answers every EgmRobot, so waiting for
        # all of them keeps late second replies from landing in a later tick by chance.
        pending = {ch.fileno(): ch for ch in self._awaiting}
        expected = {fd: ch.sent_last_tick for fd, ch in pending.items()}
        t = self.time
        deadline = time.perf_counter() + self.config.reply_timeout
        while pending and not self._stop.is_set():
            remaining = deadline - time.perf_counter()
            if remaining <= 0.0:
                for ch in pending.values():
                    ch.missing_reply()
                return
            ready, _, _ = select.select(list(pending), [], [], min(remaining, 0.05))
            for fd in ready:
                expected[fd] -= pending[fd].poll(t)
                if expected[fd] <= 0:
                    del pending[fd]

    def run(self, seconds: float | None = None) -> ClockStats:
        """Run in real time on the absolute-schedule clock.

        Args:
            seconds: How long [s]; ``None`` runs until :meth:`stop`.

        Returns:
            The clock counters of this run.
        """
        serviced = self._netft is not None or self.config.transport_delay > 0.0
        if serviced:
            clock = TickClock(self.config.period, self.config.late_threshold, sleep=self._idle)
        else:
            clock = TickClock(self.config.period, self.config.late_threshold)
        clock.start()
        self._first_tick()
        t_end = None if seconds is None else self.time + seconds
        while not self._stop.is_set() and (t_end is None or self.time < t_end - 1e-12):
            steps = clock.wait()
            self._k += steps
            self._tick(steps)
            self._clock_stats = clock.stats()
        return self._clock_stats

    def start_background(
        self, *, seconds: float | None = None, lockstep_ticks: int | None = None
    ) -> threading.Thread:
        """Run in a daemon thread: real time (``seconds``) or lock-step (``lockstep_ticks``).

        With neither given, runs in the mode of ``config.lockstep`` until :meth:`stop`.
        An exception in the thread is kept in :attr:`error`.
        """
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("the simulator is already running")
        self._stop.clear()

        def target() -> None:
            try:
                if lockstep_ticks is not None:
                    self.run_lockstep(lockstep_ticks)
                elif seconds is not None or not self.config.lockstep:
                    self.run(seconds)
                else:
                    while not self._stop.is_set():
                        self.run_lockstep(250)
            except BaseException as exc:  # kept for the test thread to inspect
                self._error = exc

        self._thread = threading.Thread(target=target, name="egm-sim", daemon=True)
        self._thread.start()
        return self._thread

    def stop(self, timeout: float = 5.0) -> None:
        """Stop a run (from another thread) and wait for the background thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def close(self) -> None:
        """Stop, close the sockets and the truth log."""
        self.stop()
        for ch in self._channels.values():
            ch.close()
        if self._netft is not None:
            self._netft.close()
        if self._truth_log is not None:
            self._truth_log.close()

    def __enter__(self) -> SimRobot:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # --- reporting -------------------------------------------------------------------

    def summary(self) -> str:
        """A human-readable summary of the counters (several lines)."""
        lines = [f"egm-sim summary: simulated {self.time:.3f} s, {self._k + 1} ticks"]
        cs = self._clock_stats
        if cs.ticks:
            lines.append(
                f"  clock: {cs.ticks} ticks, {cs.late} late, {cs.skipped} skipped, "
                f"max lateness {cs.max_lateness * 1e3:.2f} ms"
            )
        for arm, s in self.stats().items():
            ends = ", ".join(f"{reason} at {t:.3f} s" for t, reason in s.session_ends) or "none"
            faults = {f"out.{k}": v for k, v in s.faults_out.items()}
            faults.update({f"in.{k}": v for k, v in s.faults_in.items()})
            malformed = f" {dict(s.malformed)}" if s.malformed else ""
            injected = f" {faults}" if faults else ""
            lines.append(
                f"  {arm}: sent {s.sent}, replies received {s.received} "
                f"(valid {s.valid}, applied {s.applied}), malformed {s.malformed_total}"
                f"{malformed}, foreign {s.foreign}, duplicates {s.duplicates}, "
                f"stale {s.stale}, missing replies {s.missing_replies}, "
                f"send errors {s.send_errors}"
            )
            lines.append(
                f"  {arm}: sessions started {s.sessions_started}, session ends: {ends}; "
                f"faults injected {sum(faults.values())}{injected}"
            )
            if self.config.stream_only:
                lines.append(f"  {arm}: stream only: {s.ignored} replies ignored")
        if self._netft is not None:
            c = self._netft.counters
            lines.append(
                f"  netft {self.config.netft_arm}: records {c['records']}, starts {c['starts']}, "
                f"stops {c['stops']}, biases {c['biases']}, bad requests {c['bad_requests']}, "
                f"skipped {c['skipped']}, saturated {c['saturated']}, "
                f"send errors {c['send_errors']}, ignored while stopped "
                f"{c['ignored_while_muted']}"
            )
        return "\n".join(lines)
