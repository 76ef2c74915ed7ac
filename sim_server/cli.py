"""Command line of the simulated YuMi EGM controller (``egm-sim``, ``python -m sim_server``).

Contract (later tools rely on it)::

    egm-sim [--sensor HOST:PORT] [--arm left|right]
            [--sensor-left HOST:PORT] [--sensor-right HOST:PORT]
            [--rate HZ | --real-period] [--lockstep] [--reply-timeout S]
            [--scenario NAME] [--ideal] [--seconds S] [--seed N] [--truth-log PATH]
            [--faults SPEC] [--comm-timeout S] [--cond-time S]
            [--torque-noise STD] [--joint-noise STD] [--list-scenarios]
            [--home Q1,...,Q7] [--max-speed-deviation DEG_S] [--epoch S]
            [--push START,DURATION,FX,FY,FZ,MX,MY,MZ[,RAMP]]...

Without any sensor option the right arm streams to 127.0.0.1:6512 (YuMi convention:
ROB_R 6512, ROB_L 6511). ``--sensor`` addresses the arm named by ``--arm`` (default
right); ``--sensor-left`` / ``--sensor-right`` add that arm, so both give two channels.
``--home`` sets the start configuration of every simulated arm [rad, chain order
1, 2, 7, 3, 4, 5, 6]. ``--max-speed-deviation`` is RAPID's ``\\MaxSpeedDeviation``
[deg/s] (ABB default 1). Each ``--push`` adds a scripted TCP wrench (on the robot,
world axes, [s, N, N·m]; session time; raised-cosine ramps, default 0.25 s) to the
scenario's own.
``--seconds`` is wall time in real-time mode and simulated time with ``--lockstep``;
without it the simulator runs until SIGINT/SIGTERM. One start-up line goes to stdout,
session events to stderr, the summary to stdout at the end. Exit status 0, or 2 for a
bad argument.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from collections.abc import Sequence
from types import FrameType

from egm_dmp.config import parse_address as config_address
from egm_dmp.errors import ConfigError

from .config import (
    DEFAULT_SENSOR_PORTS,
    REAL_CONTROLLER_PERIOD,
    ArmConfig,
    PlantConfig,
    ServoConfig,
    SessionConfig,
    SimConfig,
)
from .contact import WrenchEvent
from .faults import parse_fault_spec
from .robot import SimRobot
from .scenarios import SCENARIOS, Scenario

_DEFAULT_PUSH_RAMP = 0.25

__all__ = ["build_config", "build_scenario", "main", "parse_address", "parse_floats"]


def parse_address(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` → ``(host, port)``: :func:`egm_dmp.config.parse_address`, port required.

    Raises:
        ConfigError: Not of that form (field ``sensor``).
    """
    host, port = config_address(text, "sensor")
    if port is None:
        raise ConfigError("sensor", text, "expected HOST:PORT")
    return host, port


def parse_floats(text: str, name: str, counts: tuple[int, ...]) -> tuple[float, ...]:
    """``"a,b,c"`` → ``(a, b, c)`` with one of the allowed lengths, all finite.

    Raises:
        ConfigError: Not numbers, not finite, or a wrong count.
    """
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(name, text, "expected comma-separated numbers") from None
    if len(values) not in counts or not all(math.isfinite(v) for v in values):
        raise ConfigError(name, text, f"expected {' or '.join(map(str, counts))} finite numbers")
    return values


def build_scenario(args: argparse.Namespace) -> Scenario:
    """The named scenario plus the ``--push`` wrenches.

    Raises:
        ConfigError: Unknown scenario or a malformed push.
    """
    if args.scenario not in SCENARIOS:
        raise ConfigError("scenario", args.scenario, f"unknown; known: {', '.join(SCENARIOS)}")
    base = SCENARIOS[args.scenario]
    if not args.push:
        return base
    pushes = []
    for text in args.push:
        v = parse_floats(text, "push", (8, 9))
        ramp = v[8] if len(v) == 9 else _DEFAULT_PUSH_RAMP
        if v[1] <= 0.0 or ramp < 0.0 or 2.0 * ramp > v[1]:
            raise ConfigError("push", text, "need DURATION > 0 and 0 <= 2 RAMP <= DURATION")
        pushes.append(WrenchEvent(start=v[0], duration=v[1], wrench=v[2:8], ramp=ramp))  # type: ignore[arg-type]
    return Scenario(
        f"{base.name}+push",
        f"{base.description} Plus {len(pushes)} scripted push(es) from the command line.",
        wrenches=base.wrenches + tuple(pushes),
        events=base.events,
    )


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="egm-sim",
        description="Simulated ABB YuMi EGM controller: streams EgmRobot over UDP and "
        "follows EgmSensor joint references.",
    )
    p.add_argument("--sensor", help="HOST:PORT of the sensor for --arm")
    p.add_argument("--arm", choices=("right", "left"), default="right")
    p.add_argument("--sensor-left", help="HOST:PORT of the left arm's sensor")
    p.add_argument("--sensor-right", help="HOST:PORT of the right arm's sensor")
    rate = p.add_mutually_exclusive_group()
    rate.add_argument("--rate", type=float, default=250.0, help="ticks per second (250)")
    rate.add_argument(
        "--real-period",
        action="store_true",
        help=f"use a real controller's period, {REAL_CONTROLLER_PERIOD * 1e3:.3f} ms",
    )
    p.add_argument("--lockstep", action="store_true", help="send as soon as replies arrive")
    p.add_argument("--reply-timeout", type=float, default=0.1, help="lock-step wait [s]")
    p.add_argument("--scenario", default="hold", help="scenario name (--list-scenarios)")
    p.add_argument("--ideal", action="store_true", help="arm follows references exactly")
    p.add_argument("--seconds", type=float, help="run length [s] (default: until killed)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--truth-log", help="write the ground truth as JSON lines here")
    p.add_argument("--faults", default="", help="e.g. drop=0.05,duplicate=0.01,silence=2-3")
    p.add_argument("--comm-timeout", type=float, default=1.0, help="CommTimeout [s]")
    p.add_argument("--cond-time", type=float, default=1.0, help="CondTime [s]")
    p.add_argument("--torque-noise", type=float, default=0.0, help="torque noise std [N·m]")
    p.add_argument("--joint-noise", type=float, default=0.0, help="joint noise std [rad]")
    p.add_argument("--list-scenarios", action="store_true", help="list scenarios and exit")
    p.add_argument("--home", help="start joints Q1,...,Q7 [rad], chain order (axes 1,2,7,3,4,5,6)")
    p.add_argument(
        "--max-speed-deviation",
        type=float,
        default=1.0,
        help="RAPID \\MaxSpeedDeviation [deg/s] (ABB default 1)",
    )
    p.add_argument(
        "--epoch",
        type=float,
        help="EgmClock base [s since 1970] (default: wall clock at start); 0 makes every "
        "tick time an exact number of microseconds",
    )
    p.add_argument(
        "--push",
        action="append",
        default=[],
        metavar="START,DURATION,FX,FY,FZ,MX,MY,MZ[,RAMP]",
        help="add a TCP wrench [s, N, N·m] in session time (repeatable)",
    )
    return p


def build_config(args: argparse.Namespace) -> SimConfig:
    """Turn parsed arguments into a :class:`SimConfig`.

    Raises:
        ConfigError: Inconsistent or invalid arguments.
    """
    sensors: dict[str, tuple[str, int]] = {}
    if args.sensor_right:
        sensors["right"] = parse_address(args.sensor_right)
    if args.sensor_left:
        sensors["left"] = parse_address(args.sensor_left)
    if args.sensor:
        if args.arm in sensors:
            raise ConfigError("sensor", args.sensor, f"--sensor-{args.arm} was given too")
        sensors[args.arm] = parse_address(args.sensor)
    if not sensors:
        sensors[args.arm] = ("127.0.0.1", DEFAULT_SENSOR_PORTS[args.arm])
    if args.scenario not in SCENARIOS:
        raise ConfigError("scenario", args.scenario, f"unknown; known: {', '.join(SCENARIOS)}")
    if args.real_period:
        period = REAL_CONTROLLER_PERIOD
    else:
        if not args.rate > 0.0:
            raise ConfigError("rate", args.rate, "must be > 0")
        period = 1.0 / args.rate
    order = [a for a in ("right", "left") if a in sensors]
    home = None if not args.home else parse_floats(args.home, "home", (7,))
    if not (math.isfinite(args.max_speed_deviation) and args.max_speed_deviation > 0.0):
        raise ConfigError("max_speed_deviation", args.max_speed_deviation, "must be > 0 [deg/s]")
    return SimConfig(
        arms=tuple(ArmConfig(arm, sensors[arm], home=home) for arm in order),
        period=period,
        lockstep=args.lockstep,
        reply_timeout=args.reply_timeout,
        ideal=args.ideal,
        seed=args.seed,
        scenario=args.scenario,
        faults=parse_fault_spec(args.faults),
        truth_log=args.truth_log,
        session=SessionConfig(comm_timeout=args.comm_timeout, cond_time=args.cond_time),
        servo=ServoConfig(max_speed_deviation_deg_s=args.max_speed_deviation),
        epoch=args.epoch,
        plant=PlantConfig(torque_noise_std=args.torque_noise, joint_noise_std=args.joint_noise),
    )


def _startup_line(sim: SimRobot) -> str:
    cfg = sim.config
    arms = "; ".join(
        f"{arm} arm {sim.channel(arm).local_address[0]}:{sim.channel(arm).local_address[1]}"
        f" -> {sim.channel(arm).sensor_address[0]}:{sim.channel(arm).sensor_address[1]}"
        for arm in sim.arms
    )
    mode = "lock-step" if cfg.lockstep else "real-time"
    plant = "ideal" if cfg.ideal else "dynamic"
    faults = "on" if cfg.faults.active else "off"
    return (
        f"egm-sim: {arms}; {1.0 / cfg.period:.3f} Hz {mode}; {plant} plant; "
        f"scenario {sim.scenario.name}; seed {cfg.seed}; faults {faults}; "
        f"comm timeout {cfg.session.comm_timeout:g} s"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator from the command line.

    Args:
        argv: Arguments without the program name (``None``: ``sys.argv[1:]``).

    Returns:
        The exit status.
    """
    args = _parser().parse_args(argv)
    if args.list_scenarios:
        for scenario in SCENARIOS.values():
            print(f"{scenario.name:14s} {scenario.description}")
        return 0
    try:
        config = build_config(args)
        scenario = build_scenario(args)
        sim = SimRobot(
            config, scenario, on_event=lambda text: print(f"egm-sim: {text}", file=sys.stderr)
        )
    except (ConfigError, OSError) as exc:
        print(f"egm-sim: error: {exc}", file=sys.stderr)
        return 2

    def _stop(signum: int, frame: FrameType | None) -> None:
        del signum, frame
        sim.stop(timeout=0.0)

    previous = {sig: signal.signal(sig, _stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(_startup_line(sim), flush=True)
        if config.lockstep:
            if args.seconds is None:
                while not sim._stop.is_set():
                    sim.run_lockstep(250)
            else:
                sim.run_lockstep(round(args.seconds / config.period))
        else:
            sim.run(args.seconds)
        print(sim.summary(), flush=True)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        sim.close()
    return 0
