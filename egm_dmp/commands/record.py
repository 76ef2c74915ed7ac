"""``egm-dmp record``: record a lead-through demonstration over EGM.

    egm-dmp record --port P -o DEMO.mcap [--arm left|right] [--seconds S]
                   [--robot HOST[:PORT]] [--bind ADDR] [--config FILE] [--quiet]

A human leads the arm; the daemon only listens and holds. It is the daemon of
``egm-dmp run`` (:class:`egm_dmp.daemon.loop.Daemon`) in its hold-only mode, so the
real-time contract is the same: every valid ``EgmRobot`` is answered at once,
sessions and the watchdog behave alike, SIGINT/SIGTERM or ``--seconds`` stop
gracefully and finalise the log (exit code 0).

The controller may stream in either of two ways; the recording is the same:

* **Streaming only** (RAPID ``EGMStreamStart``, ``examples/EGM_DMP_record.mod``),
  the usual way on a YuMi: lead-through on (``SetLeadThrough \\On``), EGM sends
  feedback and does not move the arm by the replies. ``mciState`` then need not
  read RUNNING; the hold-only daemon never waits for the robot to be ready to
  follow, so any state is recorded.
* **Joint guidance** (``EGMRunJoint``, ``examples/EGM_DMP.mod``) with the arm made
  compliant some other way (a soft-servo or force-control mode). EGM then ends
  the session when the sensor goes silent for ``\\CommTimeout``.

Either way each message is answered with a hold reference, the measured joints
at zero speed: under ``EGMRunJoint`` a reference equal to the measured position
asks the robot for nothing, so it neither resists nor pushes the human; while
only streaming the controller ignores it. Nothing here can make a stiff
position-controlled arm compliant: it only records what the arm does.
``egm-sim --stream-only --lead-through DEMO.csv`` simulates the first way
(docs/simulator.md).

The output is a normal session log (raw ``EgmRobot``/``EgmSensor``, telemetry
with the measured joints and the robot clock, events, the URDF attached), so
``egm-dmp inspect``, ``plot`` and ``recover`` work on it, and
``egm-dmp learn DEMO.mcap -o DMP.json`` learns from it
(:func:`egm_dmp.offline.demonstration.read_demonstration_mcap`).

Exit codes: 0 after a graceful stop; 2 for a configuration or port error, or an
output path that is not ``.mcap`` (one line on stderr).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from egm_dmp.commands.run import add_common_arguments, build_config, serve
from egm_dmp.config import Config
from egm_dmp.errors import ConfigError, EgmDmpError

__all__ = ["record_config", "register", "run"]


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp record``."""
    add_common_arguments(parser)
    parser.add_argument(
        "-o", "--output", type=Path, required=True, help="MCAP demonstration log to write"
    )
    parser.add_argument("--bind", default=None, help="local address to bind (default from config)")


def record_config(args: argparse.Namespace) -> Config:
    """The configuration of a recording: the file, the flags, the log path and no DMP.

    Raises:
        ConfigError: naming the offending field or flag.
    """
    output: Path = args.output
    if output.suffix.lower() != ".mcap":
        raise ConfigError("-o", str(output), "the demonstration must be an .mcap file")
    if output.is_dir():
        raise ConfigError("-o", str(output), "is a directory")
    if not output.parent.is_dir():
        raise ConfigError("-o", str(output), "its directory does not exist")
    flags = argparse.Namespace(**vars(args))
    flags.log = output
    flags.dmp = None
    config = build_config(flags)
    arms = {name: dataclasses.replace(arm, dmp="") for name, arm in config.arms.items()}
    if args.bind is not None:
        try:
            arms = {name: dataclasses.replace(arm, bind=args.bind) for name, arm in arms.items()}
        except ConfigError as exc:
            raise ConfigError("--bind", args.bind, exc.reason) from None
    return dataclasses.replace(config, arms=arms)


def run(args: argparse.Namespace) -> int:
    """Execute ``egm-dmp record``; returns the exit code."""
    try:
        config = record_config(args)
        return serve(config, hold_only=True)
    except BrokenPipeError:
        raise  # the reader of the output went away: egm_dmp.cli ends quietly
    except (EgmDmpError, OSError) as exc:
        print(f"egm-dmp record: {exc}", file=sys.stderr)
        return 2
