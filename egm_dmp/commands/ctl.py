"""``egm-dmp ctl``: send a command to a running daemon over its command channel.

::

    egm-dmp ctl [--daemon HOST:PORT] [--key FILE] COMMAND ...

    status [--arm A] [--json]     the state of the arms (default both)
    list [--json]                 the DMPs the daemon can run
    start NAME [--arm A] [--goal-position X,Y,Z] [--goal-orientation W,X,Y,Z] [--duration S]
    goal [--arm A] [--position X,Y,Z] [--orientation W,X,Y,Z]
    stop [--arm A]
    queue NAME... [--arm A] [--blend [RADIUS]]   --blend: each starts within RADIUS m (5 mm)
    wait [--arm A] [--timeout S] [--ready]   converged (or, --ready, the robot streams)

``--arm`` is ``right`` (the default, except for ``status``), ``left`` or ``both``.
Positions are in metres, orientations unit quaternions (w, x, y, z), of tool0 in the
arm's base frame, comma separated; a vector may start with a minus sign, as in
``--position -0.1,0.2,0.3`` (or ``--position=-0.1,0.2,0.3``). Exit codes: 0 done
(``wait``: the arm converged), 1 the daemon refused the command or ``wait`` timed out
(the reason on stderr), 2 a usage error, an unreadable key file or no answer from the
daemon.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from typing import Any

from egm_dmp.errors import ConfigError
from egm_dmp.remote.channel import DEFAULT_ADDRESS
from egm_dmp.remote.client import Client, CommandRefused, NoAnswer, WaitTimeout

__all__ = ["format_status", "register", "run"]

ARM_CHOICES = ("right", "left", "both")


def _vector(length: int) -> Callable[[str], list[float]]:
    def parse(text: str) -> list[float]:
        try:
            values = [float(part) for part in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r}: expected numbers separated by commas"
            ) from None
        if len(values) != length:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {length} numbers")
        if not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(f"{text!r}: numbers must be finite")
        return values

    parse.__name__ = f"vector of {length}"
    return parse


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be > 0")
    return value


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp ctl``."""
    parser.add_argument(
        "--daemon",
        default=DEFAULT_ADDRESS,
        metavar="HOST:PORT",
        help=f"the daemon's command channel (default {DEFAULT_ADDRESS})",
    )
    parser.add_argument("--key", default=None, metavar="FILE", help="the channel's key file")
    sub = parser.add_subparsers(dest="ctl_command", metavar="COMMAND", required=True)

    def arm_option(cmd: argparse.ArgumentParser, default: str = "right") -> None:
        cmd.add_argument("--arm", choices=ARM_CHOICES, default=default, help=f"(default {default})")

    status = sub.add_parser("status", help="the state of the arms")
    arm_option(status, "both")
    status.add_argument("--json", action="store_true", help="print JSON")

    listing = sub.add_parser("list", help="the DMPs the daemon can run")
    listing.add_argument("--json", action="store_true", help="print JSON")

    start = sub.add_parser("start", help="start a DMP now")
    start.add_argument("name", help="DMP name (see `list`)")
    arm_option(start)
    start.add_argument(
        "--goal-position",
        type=_vector(3),
        metavar="X,Y,Z",
        help="another goal position [m], e.g. -0.1,0.3,0.2",
    )
    start.add_argument(
        "--goal-orientation",
        type=_vector(4),
        metavar="W,X,Y,Z",
        help="another goal orientation (unit quaternion), e.g. -0.5,0.5,0.5,0.5",
    )
    start.add_argument(
        "--duration", type=_seconds, default=None, metavar="S", help="another duration tau [s]"
    )

    goal = sub.add_parser("goal", help="move the running DMP's goal")
    arm_option(goal)
    goal.add_argument(
        "--position", type=_vector(3), metavar="X,Y,Z", help="goal position [m], e.g. -0.1,0.3,0.2"
    )
    goal.add_argument(
        "--orientation",
        type=_vector(4),
        metavar="W,X,Y,Z",
        help="goal orientation (w, x, y, z), e.g. -0.5,0.5,0.5,0.5",
    )

    stop = sub.add_parser("stop", help="stop and hold; clears the queue")
    arm_option(stop)

    queue = sub.add_parser("queue", help="run DMPs one after the other after the current one")
    queue.add_argument("names", nargs="+", metavar="NAME", help="DMP names")
    arm_option(queue)
    queue.add_argument(
        "--blend",
        type=float,
        nargs="?",
        const=0.0,
        default=None,
        metavar="RADIUS",
        help="start each movement once the one before is within RADIUS m of its goal, "
        "without stopping (default radius 5 mm; without --blend: each after convergence)",
    )

    sub.add_parser("restart-session", help="ask the daemon's RWS supervisor to start RAPID again")

    wait = sub.add_parser("wait", help="wait until the arm has converged with nothing queued")
    arm_option(wait)
    wait.add_argument(
        "--timeout", type=_seconds, default=30.0, metavar="S", help="give up after S s (30)"
    )
    wait.add_argument(
        "--ready",
        action="store_true",
        help="instead, wait until the daemon answers and the arm's robot streams "
        "(a start can be accepted)",
    )


def _numbers(values: Sequence[float], digits: int = 3) -> str:
    if not values:
        return "-"
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def format_status(status: dict[str, Any]) -> list[str]:
    """Readable lines of :meth:`Client.status`'s answer."""
    lines: list[str] = []
    for name, arm in status["arms"].items():
        queue = ", ".join(arm["queue"]) or "-"
        lines += [
            f"{name}: {arm['mode'] or '-'}, dmp {arm['dmp'] or '-'}, session {arm['session']}"
            f"{', converged' if arm['converged'] else ''}",
            f"  phase {arm['phase']:.3f}  tau {arm['tau']:.3f} s  tau_a {arm['tau_a']:.3f} s"
            f"  tau ratio {arm['tau_ratio']:.3f}",
            f"  position    {_numbers(arm['position'])} m",
            f"  orientation {_numbers(arm['orientation'], 4)}",
            f"  goal        {_numbers(arm['goal_position'])} m  "
            f"{_numbers(arm['goal_orientation'], 4)}",
            f"  wrench      {_numbers(arm['wrench'], 2)} N, N m",
            f"  queue       {queue}",
        ]
        if arm["counters"]:
            counts = ", ".join(f"{k} {v}" for k, v in sorted(arm["counters"].items()))
            lines.append(f"  counters    {counts}")
    if status["counters"]:
        counts = ", ".join(f"{k} {v}" for k, v in sorted(status["counters"].items()))
        lines.append(f"channel: {counts}")
    kernels = status.get("kernels")
    if kernels:
        seconds = kernels["compile_seconds"]
        lines.append(
            f"kernels: {kernels['path']}, cycles compiled {kernels['cycles_compiled']}, "
            f"reference {kernels['cycles_reference']}, fallbacks {kernels['fallbacks']}"
            + (f", compiled in {seconds:.1f} s" if seconds is not None else "")
        )
    rws = status.get("rws")
    if rws:
        cause = rws["last_cause"]
        lines.append(
            f"rws: {rws['state']}, restarts {rws['restarts']}"
            + (f", last cause: {cause}" if cause else "")
        )
        cut = rws.get("cut_movement")
        if cut:
            lines.append(f"rws cut movement ({cut['policy']}): " + _cut_text(cut))
    return lines


def _cut_text(cut: dict[str, Any]) -> str:
    if cut["action"] == "none":
        return "none so far"
    arms = ", ".join(cut["arms"])
    hint = "; ctl start runs it again" if cut["action"] == "held" else ""
    return f"{cut['dmp']} on {arms} {cut['action']} at session {cut['session']}{hint}"


def _format_library(library: list[dict[str, Any]]) -> list[str]:
    if not library:
        return ["no DMPs"]
    width = max(len(d["name"]) for d in library)
    return [
        f"{d['name']:<{width}}  {d['arm'] or '-':<5}  tau {d['tau']:.3f} s  "
        f"goal {_numbers(d['goal_position'])} m {_numbers(d['goal_orientation'], 4)}"
        for d in library
    ]


def _summary(answer: dict[str, Any]) -> list[str]:
    lines = []
    for name, arm in answer["arms"].items():
        queued = f", then {', '.join(arm['queue'])}" if arm["queue"] else ""
        lines.append(
            f"{name}: {arm['mode'] or '-'} {arm['dmp'] or '-'} (phase {arm['phase']:.2f}), "
            f"goal {_numbers(arm['goal_position'])}{queued}"
        )
    if answer["detail"]:
        lines.append(answer["detail"])
    return lines or ["ok"]


def _execute(client: Client, args: argparse.Namespace) -> list[str]:
    command = args.ctl_command
    if command == "status":
        status = client.status(args.arm)
        return [json.dumps(status, indent=2)] if args.json else format_status(status)
    if command == "list":
        library = client.list()
        return [json.dumps(library, indent=2)] if args.json else _format_library(library)
    if command == "start":
        answer = client.start(
            args.name,
            arm=args.arm,
            goal_position=args.goal_position,
            goal_orientation=args.goal_orientation,
            duration=args.duration,
        )
    elif command == "goal":
        answer = client.goal(arm=args.arm, position=args.position, orientation=args.orientation)
    elif command == "stop":
        answer = client.stop(args.arm)
    elif command == "queue":
        answer = client.queue(args.names, arm=args.arm, blend=args.blend)
    elif command == "restart-session":
        rws = client.restart_session()["rws"]
        return [f"restart requested (rws: {rws.get('state', '?')})"]
    elif args.ready:
        status = client.wait_ready(args.arm, timeout=args.timeout)
        modes = ", ".join(f"{name} {a['mode']}" for name, a in status["arms"].items())
        return [f"{args.arm}: ready ({modes})"]
    else:
        client.wait(args.arm, timeout=args.timeout)
        return [f"{args.arm}: done"]
    return _summary(answer)


def run(args: argparse.Namespace) -> int:
    """Send the command and print the answer; returns the exit code (0, 1 or 2)."""
    try:
        with Client(args.daemon, args.key) as client:
            lines = _execute(client, args)
    except CommandRefused as exc:
        print(f"egm-dmp ctl: refused: {exc.reason}: {exc.detail}", file=sys.stderr)
        return 1
    except WaitTimeout as exc:
        print(f"egm-dmp ctl: timed out: {exc}", file=sys.stderr)
        return 1
    except NoAnswer as exc:
        print(f"egm-dmp ctl: {exc}", file=sys.stderr)
        return 2
    except ConfigError as exc:
        print(f"egm-dmp ctl: {exc}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 0
