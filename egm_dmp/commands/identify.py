"""``egm-dmp identify``: identify the joint friction of one arm over EGM.

    egm-dmp identify --port P -o FRICTION.toml [--arm left|right] [--robot HOST[:PORT]]
                     [--config FILE] [--bind ADDR] [--amplitude RAD] [--speeds V1,V2,...]
                     [--quiet]

The arm makes a small excitation around the pose it is in (by default joints 1-4 sweep
±0.15 rad at 0.15, 0.25 and 0.4 rad/s in both directions, the wrist joints 5-7, ABB axes
4-6, three times as far at three times those speeds; ``--amplitude`` and ``--speeds``
set the values of joints 1-4, the wrist keeps its factor; all within the position limits
minus ``limits.position_margin``, ``limits.joint_speed_scale`` of the speed limits and
``limits.joint_accel_limit``) and returns to that pose; the motor torques it reports
(``torqueRef``) are fitted per joint to ``F_v q̇ + F_c tanh(q̇ / v_s) + offset`` after the
rigid-body model's torque is taken off (:mod:`egm_dmp.daemon.identify`,
:mod:`egm_dmp.robot.friction`). ``v_s`` is ``wrench.friction_speed_scale`` of the
configuration; torques are paired as ``daemon.torque_alignment`` says.

The output is a TOML file with a ``[wrench]`` table (``friction_viscous``,
``friction_coulomb``, ``friction_speed_scale``; chain order, values ≥ 0: a negative fit is
clamped to 0 and noted) and comments with each joint's offset, residual and uncertainty,
and the values as fitted, before clamping, on two lines that read as TOML once their
prefix :data:`RAW_FIT_PREFIX` is taken off. Merge its ``[wrench]`` table into the
daemon's configuration.

Exit codes: 0 when every joint was identified and the file was written; 1 when the
identification failed (no ``torqueRef``, too noisy, the robot stopped or went silent; no
file is written); 2 for a usage, configuration or port error (one line on stderr).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import os
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from egm_dmp.commands.run import build_config, command_line_logging
from egm_dmp.config import Config
from egm_dmp.control.excitation import ExcitationConfig
from egm_dmp.errors import ConfigError, EgmDmpError, IdentificationError

if TYPE_CHECKING:
    from egm_dmp.daemon.identify import IdentifyResult

__all__ = ["RAW_FIT_PREFIX", "friction_toml", "identify_config", "register", "run"]

#: ABB axis number of each chain joint.
_AXES = (1, 2, 7, 3, 4, 5, 6)

#: Prefix of the comment lines that carry the fit before clamping (module docstring).
RAW_FIT_PREFIX = "# fit: "


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp identify``."""
    parser.add_argument("--config", type=Path, default=None, help="TOML configuration")
    parser.add_argument("--port", type=int, default=None, help="UDP port of the arm")
    parser.add_argument("--arm", choices=("right", "left"), default=None, help="the arm")
    parser.add_argument("--robot", default=None, help="HOST[:PORT] allowed to talk to us")
    parser.add_argument("--bind", default=None, help="local address to bind (default from config)")
    parser.add_argument(
        "-o", "--output", type=Path, required=True, help="friction TOML file to write"
    )
    parser.add_argument(
        "--amplitude",
        type=float,
        default=None,
        help="excursion of joints 1-4 [rad] (0.15; the wrist, joints 5-7, 3 times it)",
    )
    parser.add_argument(
        "--speeds",
        default=None,
        help="cruise speeds of joints 1-4 [rad/s], comma separated (0.15,0.25,0.4; the wrist "
        "3 times them)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def identify_config(args: argparse.Namespace) -> tuple[Config, str, ExcitationConfig]:
    """``(configuration, arm, excitation)`` from the file and the flags.

    Raises:
        ConfigError: naming the offending field or flag.
    """
    output: Path = args.output
    if output.is_dir():
        raise ConfigError("-o", str(output), "is a directory")
    if not output.parent.is_dir():
        raise ConfigError("-o", str(output), "its directory does not exist")
    flags = argparse.Namespace(
        config=args.config,
        port=args.port,
        arm=args.arm,
        robot=args.robot,
        seconds=None,
        quiet=args.quiet,
        dmp=None,
        log=None,
    )
    config = build_config(flags)
    if len(config.arms) != 1:
        raise ConfigError("--arm", None, "two arms are configured: choose one with --arm")
    arm = next(iter(config.arms))
    if args.bind is not None:
        try:
            channel = dataclasses.replace(config.arms[arm], bind=args.bind)
        except ConfigError as exc:
            raise ConfigError("--bind", args.bind, exc.reason) from None
        config = dataclasses.replace(config, arms={arm: channel})
    excitation = ExcitationConfig()
    changes: dict[str, Any] = {}
    if args.amplitude is not None:
        changes["amplitude"] = args.amplitude
    if args.speeds is not None:
        try:
            changes["speeds"] = tuple(float(v) for v in args.speeds.split(","))
        except ValueError:
            raise ConfigError("--speeds", args.speeds, "expected numbers V1,V2,...") from None
    if changes:
        try:
            excitation = dataclasses.replace(excitation, **changes)
        except ConfigError as exc:
            flag = "--amplitude" if exc.field.endswith("amplitude") else "--speeds"
            raise ConfigError(flag, exc.value, exc.reason) from None
    return config, arm, excitation


def _number(value: float) -> str:
    """A TOML float (never an integer literal)."""
    return repr(float(round(value, 6)))


def _joint_table(result: IdentifyResult) -> list[str]:
    """One header line and one line per joint: the fit's values and quality figures."""
    lines = [
        "joint axis  F_v [N·m·s/rad]  F_c [N·m]  offset [N·m]  rms residual [N·m]"
        "  uncertainty [N·m]  samples"
    ]
    for i, joint in enumerate(result.fit.joints):
        lines.append(
            f"{i + 1:5d} {_AXES[i]:4d}  {joint.viscous:15.5f}  {joint.coulomb:9.5f}"
            f"  {joint.offset:12.5f}  {joint.rms_residual:18.5f}  {joint.uncertainty:17.5f}"
            f"  {joint.samples:7d}"
        )
    return lines


def friction_toml(result: IdentifyResult, arm: str, when: datetime.datetime | None = None) -> str:
    """The output file of a successful identification (module docstring).

    Args:
        result: The identification.
        arm: The arm's name.
        when: Time stamp of the comment line (default now, UTC).
    """
    fit = result.fit
    plan = result.recording.plan
    viscous, coulomb, notes = fit.clamped()
    stamp = (when or datetime.datetime.now(datetime.UTC)).strftime("%Y-%m-%d %H:%M:%S UTC")
    speeds = sorted({w.nominal_speed for w in plan.windows})
    sweep = ", ".join(f"{max(float(plan.high[j] - plan.low[j]) / 2.0, 0.0):.3g}" for j in range(7))
    fastest = ", ".join(
        f"{max((abs(float(w.speed[j])) for w in plan.windows), default=0.0):.3g}" for j in range(7)
    )
    lines = [
        f"# egm-dmp identify: joint friction of the {arm} arm, {stamp}.",
        "# Model tau_f = F_v qd + F_c tanh(qd / v_s), chain order (ABB axes 1, 2, 7, 3, 4, 5, 6),",
        f"# fitted on constant-speed windows at {', '.join(f'{v:g}' for v in speeds)} rad/s in",
        "# both directions (nominal; the wrist runs faster and further, see below).",
        f"# Half sweep per joint [rad]: {sweep}.",
        f"# Fastest cruise per joint [rad/s]: {fastest}.",
        "# Merge the [wrench] table into the daemon's configuration.",
        "#",
    ]
    lines += [f"# {line}" for line in _joint_table(result)]
    lines.append(
        "# offset: constant torque the rigid-body model does not explain (sensor bias or"
        " gravity-model error); not used."
    )
    for note in notes:
        lines.append(f"# clamped to 0 (the estimator needs values >= 0): {note}")
    lines.append("# As fitted, before any clamping (full precision):")
    for name, values in (
        ("friction_viscous", [j.viscous for j in fit.joints]),
        ("friction_coulomb", [j.coulomb for j in fit.joints]),
    ):
        lines.append(f"{RAW_FIT_PREFIX}{name} = [{', '.join(repr(float(v)) for v in values)}]")
    lines += [
        "[wrench]",
        f"friction_viscous = [{', '.join(_number(v) for v in viscous)}]",
        f"friction_coulomb = [{', '.join(_number(v) for v in coulomb)}]",
        f"friction_speed_scale = {_number(fit.speed_scale)}",
    ]
    return "\n".join(lines) + "\n"


def _write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file renamed over it)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def run(args: argparse.Namespace) -> int:
    """Execute ``egm-dmp identify``; returns the exit code."""
    try:
        config, arm, excitation = identify_config(args)
    except (EgmDmpError, OSError) as exc:
        print(f"egm-dmp identify: {exc}", file=sys.stderr)
        return 2
    from egm_dmp.daemon.identify import IdentifySettings, identify, open_channel
    from egm_dmp.system.notify import READY_PREFIX, notify

    settings = IdentifySettings(excitation=excitation)
    channel = config.arms[arm]
    if not args.quiet:
        print(
            f"egm-dmp identify: {arm} arm on {channel.bind}:{channel.port}, robot "
            f"{channel.robot}; the arm will move up to ±{excitation.amplitude:g} rad per joint "
            f"(the wrist up to ±{excitation.amplitude * max(excitation.joint_scale):g} rad)",
            file=sys.stderr,
            flush=True,
        )
    try:
        bound = open_channel(config, arm)
    except (EgmDmpError, OSError) as exc:
        print(f"egm-dmp identify: {exc}", file=sys.stderr)
        return 2
    host, port = bound.local_address
    print(f"{READY_PREFIX}{arm} {host}:{port}", file=sys.stderr, flush=True)
    notify("READY=1")
    try:
        with command_line_logging(args.quiet):
            result = identify(config, arm, settings, channel=bound)
    except IdentificationError as exc:
        print(f"egm-dmp identify: identification failed: {exc}", file=sys.stderr)
        return 1
    except (EgmDmpError, OSError) as exc:
        print(f"egm-dmp identify: {exc}", file=sys.stderr)
        return 2
    for line in _joint_table(result):
        print(line, file=sys.stderr)
    recording = result.recording
    print(
        f"egm-dmp identify: {len(recording.t)} samples, {recording.wall_time:.1f} s; "
        f"back within {recording.return_error:.2g} rad of the start pose",
        file=sys.stderr,
    )
    failed = [
        f"joint {i + 1}: {joint.reason}"
        for i, joint in enumerate(result.fit.joints)
        if not joint.identified
    ]
    if failed:
        print(
            "egm-dmp identify: identification failed, nothing written: " + "; ".join(failed),
            file=sys.stderr,
        )
        return 1
    for note in result.fit.clamped()[2]:
        print(f"egm-dmp identify: clamped to 0: {note}", file=sys.stderr)
    try:
        _write(args.output, friction_toml(result, arm))
    except OSError as exc:
        print(f"egm-dmp identify: cannot write {args.output}: {exc}", file=sys.stderr)
        return 2
    print(f"egm-dmp identify: wrote {args.output}", file=sys.stderr)
    return 0
