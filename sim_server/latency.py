"""Reply latency seen by the simulated controller: EgmRobot sent → its EgmSensor received.

What is measured, per message: from just before the simulator's ``sendto`` of an
EgmRobot (``time.time_ns``) to the kernel's receive timestamp of the reply on the
simulator's socket (``SO_TIMESTAMPNS``, same clock: CLOCK_REALTIME). The kernel
timestamp is taken when the reply enters the simulator's socket, so the figure is the
sensor's turnaround (its wake-up, its work, both system calls) and not the
simulator's own wake-up, which happens only at its next tick.

Matching is by arrival order: the i-th reply answers the i-th EgmRobot. That is exact
when every message gets exactly one reply in order, which loopback UDP and a sensor that
answers each message (oldest first) guarantee. The record says whether the counts
agree (:attr:`LatencyRecord.exact`); a reply that would precede its request
(``negative``) shows that the matching broke.

:func:`main` (``python -m sim_server.latency``) runs the real-time simulator
(:meth:`sim_server.robot.SimRobot.run`, absolute clock) with a probe on each channel
and writes the raw latencies and counters as JSON, for ``egm-dmp bench-loop``.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import socket
import struct
import sys
import time
from array import array
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["LatencyRecord", "ReplyLatency", "main"]

_TIMESPEC = struct.Struct("@qq")
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size)
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
#: How long to wait for replies still in flight after the last tick [s].
_DRAIN_TIME = 0.05


@dataclass(frozen=True)
class LatencyRecord:
    """The matched latencies of one channel.

    Attributes:
        latencies_ns: Reply latency per answered message [ns], in send order.
        sent: EgmRobot datagrams sent.
        replies: Datagrams received from the sensor address.
        kernel_timestamps: Replies that carried a kernel receive timestamp (the others
            fell back to the time of ``recvmsg``).
        negative: Matched pairs whose reply came before the request (broken matching).
    """

    latencies_ns: tuple[int, ...]
    sent: int
    replies: int
    kernel_timestamps: int
    negative: int

    @property
    def unanswered(self) -> int:
        """EgmRobot messages without a reply."""
        return max(self.sent - self.replies, 0)

    @property
    def exact(self) -> bool:
        """True if order matching is exact: one reply per message, none before its request."""
        return self.sent == self.replies and self.negative == 0


class ReplyLatency:
    """Latency probe of one channel (``ArmChannel.attach_latency_probe``).

    Per message the probe appends one integer to an array; nothing else happens in
    the simulator's tick.
    """

    def __init__(self) -> None:
        self._sent = array("q")
        self._received = array("q")
        self._kernel = 0

    def attach(self, sock: socket.socket) -> None:
        """Ask the kernel to timestamp every datagram received on ``sock``."""
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)

    def receive(self, sock: socket.socket, bufsize: int) -> tuple[bytes, tuple[str, int], int]:
        """``recvfrom`` with the receive time.

        Returns:
            ``(data, address, receive time [ns, CLOCK_REALTIME])``.

        Raises:
            OSError: as ``socket.recvmsg`` (BlockingIOError when nothing is queued).
        """
        data, ancillary, _flags, address = sock.recvmsg(bufsize, _ANCILLARY)
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                seconds, nanoseconds = _TIMESPEC.unpack(payload[: _TIMESPEC.size])
                self._kernel += 1
                return data, address, seconds * 1_000_000_000 + nanoseconds
        return data, address, time.time_ns()

    def sent(self, t_ns: int) -> None:
        """An EgmRobot left at ``t_ns`` [ns, CLOCK_REALTIME]."""
        self._sent.append(t_ns)

    def replied(self, rx_ns: int) -> None:
        """A datagram from the sensor arrived at ``rx_ns`` [ns] (from :meth:`receive`)."""
        self._received.append(rx_ns)

    def record(self) -> LatencyRecord:
        """The latencies matched so far (module docstring)."""
        n = min(len(self._sent), len(self._received))
        latencies = tuple(self._received[i] - self._sent[i] for i in range(n))
        return LatencyRecord(
            latencies_ns=latencies,
            sent=len(self._sent),
            replies=len(self._received),
            kernel_timestamps=self._kernel,
            negative=sum(1 for v in latencies if v < 0),
        )


def _parse_address(text: str) -> tuple[str, int]:
    host, _sep, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _parse_home(text: str) -> tuple[float, ...]:
    values = json.loads(text)
    if not isinstance(values, list) or len(values) != 7:
        raise argparse.ArgumentTypeError("expected a JSON list of 7 joint angles [rad]")
    return tuple(float(v) for v in values)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sim_server.latency",
        description="Real-time egm-sim with reply-latency measurement; writes JSON.",
    )
    p.add_argument("--sensor-right", type=_parse_address, help="HOST:PORT of the right sensor")
    p.add_argument("--sensor-left", type=_parse_address, help="HOST:PORT of the left sensor")
    p.add_argument("--home-right", type=_parse_home, help="right start joints, JSON [rad]")
    p.add_argument("--home-left", type=_parse_home, help="left start joints, JSON [rad]")
    p.add_argument("--seconds", type=float, required=True, help="wall time to run [s]")
    p.add_argument("--rate", type=float, default=250.0, help="ticks per second")
    p.add_argument("--scenario", default="hold")
    p.add_argument("--ideal", action="store_true", help="ideal plant")
    p.add_argument("--comm-timeout", type=float, default=1.0, help="CommTimeout [s]")
    p.add_argument("--cpu", type=int, action="append", default=[], help="pin to this CPU")
    p.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority (0 = normal)")
    p.add_argument("--out", required=True, help="JSON file to write")
    return p


def _apply_scheduling(cpus: Sequence[int], fifo: int) -> list[str]:
    refusals = []
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
        except OSError as exc:
            refusals.append(f"affinity {list(cpus)}: {exc}")
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo))
        except OSError as exc:
            refusals.append(f"SCHED_FIFO {fifo}: {exc}")
    return refusals


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator in real time with a latency probe per channel; exit status 0."""
    from .config import ArmConfig, SessionConfig, SimConfig
    from .robot import SimRobot

    args = _parser().parse_args(argv)
    arms = []
    for arm, sensor, home in (
        ("right", args.sensor_right, args.home_right),
        ("left", args.sensor_left, args.home_left),
    ):
        if sensor is not None:
            arms.append(ArmConfig(arm, sensor, home=home))
    if not arms:
        print("sim_server.latency: give --sensor-right and/or --sensor-left", file=sys.stderr)
        return 2
    config = SimConfig(
        arms=tuple(arms),
        period=1.0 / args.rate,
        ideal=args.ideal,
        scenario=args.scenario,
        session=SessionConfig(comm_timeout=args.comm_timeout),
    )
    refusals = _apply_scheduling(args.cpu, args.fifo)
    sim = SimRobot(config)
    probes = {}
    for arm in sim.arms:
        probes[arm] = ReplyLatency()
        sim.channel(arm).attach_latency_probe(probes[arm])
    try:
        start_ns = time.monotonic_ns()
        clock = sim.run(args.seconds)
        end_ns = time.monotonic_ns()
        # Collect the replies to the last messages (still in flight).
        deadline = time.monotonic() + _DRAIN_TIME
        channels = [sim.channel(arm) for arm in sim.arms]
        while (remaining := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select(channels, [], [], remaining)
            for ch in ready:
                ch.poll(sim.time)
        stats = sim.stats()
    finally:
        sim.close()
    per_arm: dict[str, dict[str, object]] = {}
    result = {
        "period": config.period,
        "start_monotonic_ns": start_ns,
        "end_monotonic_ns": end_ns,
        "clock": {
            "ticks": clock.ticks,
            "late": clock.late,
            "skipped": clock.skipped,
            "max_lateness": clock.max_lateness,
        },
        "refusals": refusals,
        "arms": per_arm,
    }
    for arm, probe in probes.items():
        rec = probe.record()
        per_arm[arm] = {
            "latencies_ns": list(rec.latencies_ns),
            "sent": rec.sent,
            "replies": rec.replies,
            "unanswered": rec.unanswered,
            "exact": rec.exact,
            "negative": rec.negative,
            "kernel_timestamps": rec.kernel_timestamps,
            "valid_replies": stats[arm].valid,
            "malformed_replies": stats[arm].malformed_total,
            "sessions_started": stats[arm].sessions_started,
        }
    with open(args.out, "w", encoding="utf-8") as handle:
        json.dump(result, handle)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
