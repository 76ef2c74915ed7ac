"""Command line of the simulated YuMi EGM controller (``egm-sim``, ``python -m sim_server``).

Contract (later tools rely on it)::

    egm-sim [--sensor HOST:PORT] [--arm left|right]
            [--sensor-left HOST:PORT] [--sensor-right HOST:PORT]
            [--rate HZ | --real-period] [--lockstep] [--reply-timeout S]
            [--scenario NAME] [--ideal] [--seconds S] [--seed N] [--truth-log PATH]
            [--faults SPEC] [--comm-timeout S] [--session-retry S|off] [--cond-time S]
            [--torque-noise STD] [--joint-noise STD] [--list-scenarios]
            [--home Q1,...,Q7] [--max-speed-deviation DEG_S] [--epoch S]
            [--push START,DURATION,FX,FY,FZ,MX,MY,MZ[,RAMP]]...
            [--sensor-pose X,Y,Z,QW,QX,QY,QZ] [--tool-mass KG] [--tool-com X,Y,Z]
            [--sensor-bias FX,FY,FZ,TX,TY,TZ] [--sensor-noise N,NM]
            [--netft HOST:PORT] [--netft-arm left|right] [--netft-rate HZ]
            [--counts-per-force C] [--counts-per-torque C]
            [--netft-stop-at S] [--netft-resume-at S]
            [--egm-force] [--robotware 6|7]
            [--obstacle plane:PX,PY,PZ,NX,NY,NZ[:K,D] | box:CX,CY,CZ,HX,HY,HZ[:K,D]]...
            [--obstacle-until S] [--transport-delay S] [--friction-scale F]
            [--rws HOST:PORT [--rws-version 1|2] [--opmode AUTO|MANR]
             [--rws-user USER] [--rws-password-file FILE]]
            [--model-error FRACTION]
            [--stream-only] [--lead-through CSV] [--lead-through-arm left|right]
            [--lead-through-start S]

Without any sensor option the right arm streams to 127.0.0.1:6512 (YuMi convention:
ROB_R 6512, ROB_L 6511). ``--sensor`` addresses the arm named by ``--arm`` (default
right); ``--sensor-left`` / ``--sensor-right`` add that arm, so both give two channels.
``--home`` sets the start configuration of every simulated arm [rad, chain order
1, 2, 7, 3, 4, 5, 6]. ``--max-speed-deviation`` is RAPID's ``\\MaxSpeedDeviation``
[deg/s] (ABB default 1). Each ``--push`` adds a scripted TCP wrench (on the robot,
world axes, [s, N, N·m]; session time; raised-cosine ramps, default 0.25 s) to the
scenario's own.
Contact sensing (docs/simulator.md): every arm has a force/torque sensor between tool0 and
the tool (``--sensor-pose``, ``--tool-mass``, ``--tool-com``, ``--sensor-bias``,
``--sensor-noise``); ``--netft`` serves one arm's over RDT, ``--egm-force`` puts each arm's
into ``EgmRobot.measuredForce``; ``--robotware 6`` drops ``torqueRef`` and uses the V1.1
``measuredForce`` layout. ``--obstacle`` adds a stiff wall for tool0 (until
``--obstacle-until``), ``--transport-delay`` delays every EgmRobot, ``--friction-scale``
scales the joint friction, ``--model-error F`` scales the plant's link masses, inertias,
centres of mass and joint friction by random factors within ``1 ± F`` seeded by ``--seed``
(:mod:`sim_server.model_error`; the daemon's model stays the URDF). ``--stream-only``
behaves like RAPID ``EGMStreamStart``: feedback streams, every reply is read, counted and
ignored; ``--lead-through CSV`` (needs ``--stream-only``) has a person lead one arm along a
demonstrated tool0 path (:mod:`sim_server.leadthrough`). Times of ``--netft-stop-at``,
``--netft-resume-at``, ``--obstacle-until`` and ``--lead-through-start`` are simulated
seconds since the start.
``--seconds`` is wall time in real-time mode and simulated time with ``--lockstep``;
without it the simulator runs until SIGINT/SIGTERM. A session that ends on
``--comm-timeout`` is followed by a new one (seqno 0) ``--session-retry`` seconds later
(1), again and again until a sensor answers, so egm-sim may be started before the daemon.
One start-up line goes to stdout, session events to stderr, the summary to stdout at the
end. A value may start with a minus sign (``--home -0.5,-1.2,...``, ``--epoch -1e3``).
Exit status 0, or 2 for a bad argument.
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
from egm_dmp.system.command_line import ArgumentParser, quiet_broken_pipe

from .config import (
    DEFAULT_SENSOR_PORTS,
    REAL_CONTROLLER_PERIOD,
    ArmConfig,
    NetFtConfig,
    PlantConfig,
    SensorConfig,
    ServoConfig,
    SessionConfig,
    SimConfig,
)
from .contact import WrenchEvent
from .faults import parse_fault_spec
from .leadthrough import JointPath, load_lead_through
from .model_error import check_fraction
from .obstacle import parse_obstacle
from .robot import SimRobot
from .rws import Controller, FaultTimer, RwsServer, drive_channels, split_fault_spec
from .scenarios import SCENARIOS, Scenario

_DEFAULT_PUSH_RAMP = 0.25

__all__ = [
    "build_config",
    "build_scenario",
    "main",
    "parse_address",
    "parse_args",
    "parse_floats",
]


def parse_address(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` → ``(host, port)``: :func:`egm_dmp.config.parse_address`, port required.

    Raises:
        ConfigError: Not of that form (field ``sensor``).
    """
    host, port = config_address(text, "sensor")
    if port is None:
        raise ConfigError("sensor", text, "expected HOST:PORT")
    return host, port


def _bind_address(text: str, name: str) -> tuple[str, int]:
    """``"HOST:PORT"`` to bind, where port 0 picks a free one."""
    host, sep, port = text.rpartition(":")
    if sep and port == "0":
        config_address(host, name)
        return host, 0
    address, number = config_address(text, name)
    if number is None:
        raise ConfigError(name, text, "expected HOST:PORT")
    return address, number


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
        obstacles=base.obstacles,
    )


def _parser() -> argparse.ArgumentParser:
    p = ArgumentParser(
        prog="egm-sim",
        description="Simulated ABB YuMi EGM controller: streams EgmRobot over UDP and "
        "follows EgmSensor joint references.",
        epilog="Contact sensing, obstacles, transport delay and friction: docs/simulator.md.",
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
    p.add_argument(
        "--session-retry",
        default="1",
        metavar="S|off",
        help="after a session ended on CommTimeout, open a new one (seqno 0) S seconds "
        "later, and again while nobody answers, as a RAPID program that retries "
        "EGMRunJoint does (1); off: the first CommTimeout ends streaming for good",
    )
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
    fts = p.add_argument_group(
        "force/torque sensor",
        "A sensor between tool0 and the tool on every arm. It reads the contact wrench on "
        "tool0 (pushes and obstacles) plus the tool's weight, in the sensor frame about its "
        "origin (+F along its x axis = a force +F on the robot along that axis), plus bias "
        "and noise. The tool's mass also loads the arm (torqueRef includes its weight).",
    )
    fts.add_argument(
        "--sensor-pose",
        metavar="X,Y,Z,QW,QX,QY,QZ",
        help="the sensor frame in tool0 [m, unit quaternion w first] (default identity)",
    )
    fts.add_argument("--tool-mass", type=float, default=0.0, metavar="KG", help="tool mass (0)")
    fts.add_argument(
        "--tool-com", metavar="X,Y,Z", help="tool centre of mass in the sensor frame [m] (0)"
    )
    fts.add_argument(
        "--sensor-bias",
        metavar="FX,FY,FZ,TX,TY,TZ",
        help="constant offset of every reading [N, N·m] (0)",
    )
    fts.add_argument(
        "--sensor-noise",
        metavar="N,NM",
        help="noise std of each force [N] and torque [N·m] component, seeded by --seed (0,0)",
    )
    fts.add_argument(
        "--netft",
        metavar="HOST:PORT",
        help="serve the sensor over RDT (ATI Net F/T, OnRobot HEX) on this UDP address; "
        "port 0 picks a free one (the start-up line names it)",
    )
    fts.add_argument(
        "--netft-arm",
        choices=("right", "left"),
        help="whose sensor --netft serves (default: right if simulated, else left)",
    )
    fts.add_argument(
        "--netft-rate", type=float, default=1000.0, metavar="HZ", help="RDT records/s (1000)"
    )
    fts.add_argument(
        "--counts-per-force", type=float, default=1e6, metavar="C", help="RDT counts per N (1e6)"
    )
    fts.add_argument(
        "--counts-per-torque",
        type=float,
        default=1e6,
        metavar="C",
        help="RDT counts per N·m (1e6)",
    )
    fts.add_argument(
        "--netft-stop-at",
        type=float,
        metavar="S",
        help="fault: the RDT sensor goes silent and deaf at this simulated time [s]",
    )
    fts.add_argument(
        "--netft-resume-at",
        type=float,
        metavar="S",
        help="it answers again at this time, its stream ended (needs --netft-stop-at)",
    )
    fts.add_argument(
        "--egm-force",
        action="store_true",
        help="fill EgmRobot.measuredForce with the sensor's reading (ABB Force Control)",
    )
    fts.add_argument(
        "--robotware",
        type=int,
        choices=(6, 7),
        default=7,
        help="7: torqueRef, RobotWare 7 measuredForce; 6: no torqueRef, V1.1 measuredForce",
    )
    world = p.add_argument_group("world and plant")
    world.add_argument(
        "--obstacle",
        action="append",
        default=[],
        metavar="plane:PX,PY,PZ,NX,NY,NZ[:K,D]|box:CX,CY,CZ,HX,HY,HZ[:K,D]",
        help="a stiff obstacle for the tool0 origin of every arm, base axes [m]: a plane "
        "through P whose normal N points to the free side, or an axis-aligned box with "
        "centre C and half-sizes H; K [N/m] (1e5), D [N·s/m] (300) (repeatable)",
    )
    world.add_argument(
        "--obstacle-until",
        type=float,
        metavar="S",
        help="remove every --obstacle at this simulated time [s] (default: never)",
    )
    world.add_argument(
        "--transport-delay",
        type=float,
        default=0.0,
        metavar="S",
        help="send every EgmRobot this long after its tick [s] (feedback direction; 0). "
        "A real controller's control lag is 10-20 ms",
    )
    world.add_argument(
        "--friction-scale",
        type=float,
        default=1.0,
        metavar="F",
        help="scale the joint friction (viscous and Coulomb) by F >= 0 (1)",
    )
    world.add_argument(
        "--model-error",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="the plant differs from the URDF (and the daemon's model): every link's mass, "
        "rotational inertia and centre-of-mass coordinates and every joint's friction are "
        "scaled by random factors within 1 ± FRACTION, 0 <= FRACTION < 1, seeded by --seed "
        "(0: none)",
    )
    record = p.add_argument_group(
        "recording a demonstration",
        "What a YuMi does while a person leads an arm and RAPID only streams EGM feedback "
        "(SetLeadThrough \\On, EGMStreamStart; examples/EGM_DMP_record.mod), for "
        "egm-dmp record.",
    )
    record.add_argument(
        "--stream-only",
        action="store_true",
        help="behave like RAPID EGMStreamStart: stream EgmRobot at the tick rate and read, "
        "count and ignore every reply (the arms are not driven by references, no "
        "CommTimeout); feedback reports motors on, RAPID running, mciState STOPPED",
    )
    record.add_argument(
        "--lead-through",
        metavar="CSV",
        help="(needs --stream-only) a person leads one arm along this tool0 path: a "
        "demonstration CSV as egm-dmp learn reads it (t,x,y,z,qw,qx,qy,qz; tool0 in the "
        "base frame [s, m], quaternion w first). The arm STARTS AT THE PATH'S FIRST POSE "
        "(inverse kinematics seeded from --home or the default start configuration), rests "
        "there until --lead-through-start, follows the path and stays at its last pose",
    )
    record.add_argument(
        "--lead-through-arm",
        choices=("right", "left"),
        help="the arm --lead-through leads (default: right if simulated, else left)",
    )
    record.add_argument(
        "--lead-through-start",
        type=float,
        default=1.0,
        metavar="S",
        help="simulated time at which the arm leaves the path's first pose [s] (1)",
    )
    _rws_arguments(p)
    return p


def _rws_arguments(p: argparse.ArgumentParser) -> None:
    rws = p.add_argument_group(
        "Robot Web Services",
        "serve RWS like the controller: RAPID start starts the EGM stream, stop ends it; "
        "controller faults in --faults: supervision@T, collision@T, joint_range@T, egm_timeout@T",
    )
    rws.add_argument("--rws", metavar="HOST:PORT", help="serve RWS here (sessions wait for it)")
    rws.add_argument("--rws-version", type=int, choices=(1, 2), default=1, help="1 (HTTP) or 2")
    rws.add_argument("--opmode", choices=("AUTO", "MANR"), default="AUTO", help="operating mode")
    rws.add_argument("--rws-user", default="Default User", help="the RWS user")
    rws.add_argument("--rws-password-file", metavar="FILE", help="its password (default: robotics)")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse egm-sim's command line (``None``: ``sys.argv[1:]``); exits 2 on a usage error."""
    return _parser().parse_args(argv)


def _sensor_config(args: argparse.Namespace) -> SensorConfig:
    pose = (
        parse_floats(args.sensor_pose, "sensor_pose", (7,))
        if args.sensor_pose
        else SensorConfig.pose
    )
    noise = parse_floats(args.sensor_noise, "sensor_noise", (2,)) if args.sensor_noise else (0, 0)
    return SensorConfig(
        pose=pose,
        tool_mass=args.tool_mass,
        tool_com=parse_floats(args.tool_com, "tool_com", (3,)) if args.tool_com else (0.0,) * 3,
        bias=parse_floats(args.sensor_bias, "sensor_bias", (6,)) if args.sensor_bias else (0,) * 6,
        noise_force=noise[0],
        noise_torque=noise[1],
    )


def _netft_config(args: argparse.Namespace) -> NetFtConfig | None:
    if not args.netft:
        for flag in ("netft_arm", "netft_stop_at", "netft_resume_at"):
            if getattr(args, flag) is not None:
                raise ConfigError(flag, getattr(args, flag), "needs --netft")
        return None
    host, port = _bind_address(args.netft, "netft")
    return NetFtConfig(
        host=host,
        port=port,
        arm=args.netft_arm,
        rate=args.netft_rate,
        counts_per_force=args.counts_per_force,
        counts_per_torque=args.counts_per_torque,
        stop_at=args.netft_stop_at,
        resume_at=args.netft_resume_at,
    )


def _plant_config(args: argparse.Namespace) -> PlantConfig:
    scale = args.friction_scale
    if not (math.isfinite(scale) and scale >= 0.0):
        raise ConfigError("friction_scale", scale, "must be finite and >= 0")
    base = PlantConfig()
    return PlantConfig(
        torque_noise_std=args.torque_noise,
        joint_noise_std=args.joint_noise,
        viscous=tuple(scale * v for v in base.viscous),
        coulomb=tuple(scale * c for c in base.coulomb),
        model_error=check_fraction(args.model_error),
    )


def _session_retry(text: str) -> float | None:
    """``--session-retry``: seconds >= 0, or ``off`` (None)."""
    if text.strip().lower() == "off":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ConfigError("session_retry", text, "expected seconds >= 0 or off") from None
    if not (math.isfinite(value) and value >= 0.0):
        raise ConfigError("session_retry", text, "expected seconds >= 0 or off")
    return value


def _lead_through(
    args: argparse.Namespace, order: Sequence[str], home: tuple[float, ...] | None
) -> dict[str, JointPath]:
    """The ``--lead-through`` path by arm (empty without it)."""
    if not args.lead_through:
        if args.lead_through_arm is not None:
            raise ConfigError("lead_through_arm", args.lead_through_arm, "needs --lead-through")
        return {}
    if not args.stream_only:
        raise ConfigError(
            "lead_through",
            args.lead_through,
            "needs --stream-only (a person leads the arm while EGM only streams, as "
            "EGMStreamStart does)",
        )
    start = args.lead_through_start
    if not (math.isfinite(start) and start >= 0.0):
        raise ConfigError("lead_through_start", start, "must be finite and >= 0 [s]")
    arm = args.lead_through_arm or ("right" if "right" in order else order[0])
    if arm not in order:
        raise ConfigError("lead_through_arm", arm, "that arm is not simulated")
    return {arm: load_lead_through(args.lead_through, arm, seed=home, start=start)}


def build_config(args: argparse.Namespace) -> SimConfig:
    """Turn parsed arguments into a :class:`SimConfig`.

    Raises:
        ConfigError: Inconsistent or invalid arguments, or a ``--lead-through`` CSV that
            is bad (columns, values) or that the arm cannot follow.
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
    if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds >= 0.0):
        raise ConfigError("seconds", args.seconds, "must be finite and >= 0")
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
    if args.obstacle_until is not None and not args.obstacle:
        raise ConfigError("obstacle_until", args.obstacle_until, "needs --obstacle")
    obstacles = tuple(parse_obstacle(text, args.obstacle_until) for text in args.obstacle)
    lead = _lead_through(args, order, home)
    datagram_faults, controller_faults = split_fault_spec(args.faults)
    if controller_faults and not args.rws:
        raise ConfigError("faults", args.faults, "controller faults (KIND@T) need --rws")
    return SimConfig(
        arms=tuple(
            ArmConfig(arm, sensors[arm], home=home, lead_through=lead.get(arm)) for arm in order
        ),
        period=period,
        lockstep=args.lockstep,
        reply_timeout=args.reply_timeout,
        ideal=args.ideal,
        seed=args.seed,
        scenario=args.scenario,
        faults=parse_fault_spec(datagram_faults),
        truth_log=args.truth_log,
        session=SessionConfig(
            comm_timeout=args.comm_timeout,
            cond_time=args.cond_time,
            retry_after=_session_retry(args.session_retry),
            auto_start=not args.rws,
        ),
        servo=ServoConfig(max_speed_deviation_deg_s=args.max_speed_deviation),
        epoch=args.epoch,
        plant=_plant_config(args),
        sensor=_sensor_config(args),
        netft=_netft_config(args),
        egm_force=args.egm_force,
        robotware=args.robotware,
        obstacles=obstacles,
        transport_delay=args.transport_delay,
        stream_only=args.stream_only,
    )


def _rws_server(args: argparse.Namespace, sim: SimRobot) -> RwsServer | None:
    """The RWS server of ``--rws`` (not started yet), or None."""
    if not args.rws:
        return None
    password = "robotics"
    if args.rws_password_file:
        with open(args.rws_password_file, encoding="utf-8") as f:
            password = f.read().strip()
    controller = Controller(
        opmode=args.opmode,
        on_rapid=drive_channels([sim.channel(arm) for arm in sim.arms]),
    )
    return RwsServer(
        controller,
        _bind_address(args.rws, "rws"),
        version=args.rws_version,
        user=args.rws_user,
        password=password,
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
    line = (
        f"egm-sim: {arms}; {1.0 / cfg.period:.3f} Hz {mode}; {plant} plant; "
        f"scenario {sim.scenario.name}; seed {cfg.seed}; faults {faults}; "
        f"comm timeout {cfg.session.comm_timeout:g} s"
    )
    retry = cfg.session.retry_after
    if not cfg.stream_only:
        line += f" (then a new session {retry:g} s later)" if retry is not None else " (final)"
    if sim.netft is not None:
        host, port = sim.netft.address
        line += f"; netft {cfg.netft_arm} {host}:{port}"
    extras = [f"robotware {cfg.robotware}"]
    if cfg.egm_force:
        extras.append("measuredForce")
    if cfg.obstacles:
        extras.append(f"{len(cfg.obstacles)} obstacle(s)")
    if cfg.transport_delay > 0.0:
        extras.append(f"transport delay {cfg.transport_delay * 1e3:g} ms")
    if cfg.plant.model_error > 0.0:
        extras.append(f"model error ±{cfg.plant.model_error * 100:g} % (seed {cfg.seed})")
    if cfg.stream_only:
        extras.append("stream only (replies ignored)")
    for arm in cfg.arms:
        path = arm.lead_through
        if path is not None:
            extras.append(
                f"lead-through {arm.arm} {path.source}: {path.duration:.3f} s from "
                f"t = {path.start:g} s"
            )
    return line + "; " + ", ".join(extras)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator from the command line.

    Args:
        argv: Arguments without the program name (``None``: ``sys.argv[1:]``).

    Returns:
        The exit status (:data:`~egm_dmp.system.command_line.BROKEN_PIPE_EXIT` when the
        reader of standard output went away).
    """
    return quiet_broken_pipe(lambda: _main(parse_args(argv)))


def _main(args: argparse.Namespace) -> int:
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
        rws = _rws_server(args, sim)
    except (ConfigError, OSError) as exc:
        print(f"egm-sim: error: {exc}", file=sys.stderr)
        return 2

    def _stop(signum: int, frame: FrameType | None) -> None:
        del signum, frame
        sim.stop(timeout=0.0)

    previous = {sig: signal.signal(sig, _stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    faults = None
    try:
        line = _startup_line(sim)
        if rws is not None:
            faults = FaultTimer(rws.controller, lambda: sim.time, split_fault_spec(args.faults)[1])
            rws.start()
            faults.start()
            line += f"; rws {rws.version} {rws.url} {rws.controller.opmode}"
        print(line, flush=True)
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
        if faults is not None:
            faults.stop()
        if rws is not None:
            rws.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        sim.close()
    return 0
