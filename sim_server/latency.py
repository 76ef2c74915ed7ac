"""``python -m sim_server.latency``: real-time egm-sim with a reply-latency probe per channel.

Runs the real-time simulator (:meth:`sim_server.robot.SimRobot.run`, absolute clock)
with a :class:`~sim_server.latency_probe.ReplyLatency` probe on each channel (what
is measured: :mod:`sim_server.latency_probe`) and writes the raw latencies and
counters as JSON, for ``egm-dmp bench-loop``. ``--cpu`` and ``--fifo`` pin the
simulator and raise its priority; refusals are listed in the JSON.
"""

from __future__ import annotations

import argparse
import json
import select
import sys
import time
from collections.abc import Sequence

from egm_dmp.errors import ConfigError
from egm_dmp.system.scheduling import apply_scheduling

from .cli import parse_address
from .config import ArmConfig, SessionConfig, SimConfig
from .latency_probe import ReplyLatency
from .robot import SimRobot

__all__ = ["main"]

#: How long to wait for replies still in flight after the last tick [s].
_DRAIN_TIME = 0.05


def _sensor_address(text: str) -> tuple[str, int]:
    try:
        return parse_address(text)
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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
    p.add_argument("--sensor-right", type=_sensor_address, help="HOST:PORT of the right sensor")
    p.add_argument("--sensor-left", type=_sensor_address, help="HOST:PORT of the left sensor")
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


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator in real time with a latency probe per channel; exit status 0."""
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
    refusals = list(apply_scheduling(args.cpu, args.fifo).refusals)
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
