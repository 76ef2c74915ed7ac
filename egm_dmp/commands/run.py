"""``egm-dmp run --config FILE``: run the EGM daemon against a robot or ``egm-sim``.

Flags override the configuration file::

    egm-dmp run --config FILE [--dmp DMP.json] [--library DIR] [--port P]
                [--arm left|right] [--log SESSION.mcap] [--seconds S] [--quiet]
                [--robot HOST[:PORT]] [--control HOST:PORT|off]

``--arm`` restricts the daemon to one arm (adding it with its default port if
the file does not list it); ``--port``, ``--robot`` and ``--dmp`` apply to the
selected arm, or to the only arm. Relative DMP paths in the file are taken
relative to the file. ``--library DIR`` loads every ``*.json`` DMP in DIR (its name
is the file stem) for the command channel (``egm-dmp ctl``); ``--dmp`` adds one and
runs it at once. ``--control`` sets the command channel's address (default
``control.address``, ``127.0.0.1:6600``; ``off`` disables it; port 0 picks a free
port, printed in the start-up lines). Exit codes: 0 after a graceful stop (SIGINT, SIGTERM or
``--seconds``), 2 for a configuration, DMP or port error (one line on stderr that names the
setting: ``arms.right.bind`` for an address that is not this machine's, ``arms.right.port``
or ``control.address`` for a port in use, ``--log`` for a log whose directory does not
exist). A daemon that fails to start leaves no session log behind.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import os
import sys
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from egm_dmp.config import DEFAULT_PORTS, ArmChannelConfig, Config, load_config, parse_address
from egm_dmp.control.telemetry import ARM_NAMES
from egm_dmp.errors import ConfigError, EgmDmpError
from egm_dmp.system.notify import READY_PREFIX

__all__ = [
    "add_common_arguments",
    "announce_ready",
    "build_config",
    "check_log_path",
    "command_line_logging",
    "open_recorder",
    "ready_line",
    "register",
    "run",
    "serve",
]


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments shared by ``run`` and ``record``."""
    parser.add_argument("--config", type=Path, default=None, help="TOML configuration")
    parser.add_argument("--port", type=int, default=None, help="UDP port of the arm")
    parser.add_argument("--arm", choices=("right", "left"), default=None, help="serve one arm")
    parser.add_argument("--seconds", type=float, default=None, help="stop after S seconds")
    parser.add_argument("--quiet", action="store_true", help="no status line")
    parser.add_argument("--robot", default=None, help="HOST[:PORT] allowed to talk to the daemon")


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp run``."""
    add_common_arguments(parser)
    parser.add_argument("--dmp", type=Path, default=None, help="DMP JSON to execute")
    parser.add_argument(
        "--library", type=Path, default=None, help="directory of DMP JSON files to command"
    )
    parser.add_argument(
        "--control",
        default=None,
        metavar="HOST:PORT|off",
        help="command channel address (default control.address, 127.0.0.1:6600)",
    )
    parser.add_argument("--log", type=Path, default=None, help="MCAP session log to write")
    parser.add_argument(
        "--rws",
        default=None,
        metavar="URL",
        help="run the controller's RAPID session over Robot Web Services (rws.url)",
    )
    add_live_argument(parser)
    parser.add_argument(
        "--ros",
        action="store_true",
        help="ROS 2 bridge in a process of its own ([ros]; needs a log and the ros extra)",
    )


def add_live_argument(parser: argparse.ArgumentParser) -> None:
    """``--live [HOST:]PORT``: serve the session to Foxglove (``[live] address``)."""
    from egm_dmp.config import DEFAULT_LIVE_ADDRESS

    parser.add_argument(
        "--live",
        nargs="?",
        const=DEFAULT_LIVE_ADDRESS,
        default=None,
        metavar="[HOST:]PORT",
        help=f"live Foxglove view (default {DEFAULT_LIVE_ADDRESS}; needs a log)",
    )


def build_config(args: argparse.Namespace) -> Config:
    """The configuration file with the command-line overrides applied.

    Raises:
        ConfigError: naming the offending field or flag.
    """
    config = load_config(args.config)
    arms = dict(config.arms)
    if args.arm is not None:
        arms = {args.arm: arms.get(args.arm, ArmChannelConfig(port=DEFAULT_PORTS[args.arm]))}
    if len(arms) > 1 and (args.port is not None or getattr(args, "dmp", None) is not None):
        raise ConfigError("--arm", None, "--port/--dmp need --arm when two arms are configured")
    base = Path(args.config).parent if args.config is not None else Path.cwd()
    for name, arm in list(arms.items()):
        changes: dict[str, Any] = {}
        if args.port is not None:
            changes["port"] = args.port
        if args.robot is not None:
            parse_address(args.robot, "--robot")
            changes["robot"] = args.robot
        dmp_flag = getattr(args, "dmp", None)
        if dmp_flag is not None:
            changes["dmp"] = str(dmp_flag)
        elif arm.dmp and not Path(arm.dmp).is_absolute():
            changes["dmp"] = str(base / arm.dmp)
        try:
            arms[name] = dataclasses.replace(arm, **changes)
        except ConfigError as exc:
            raise ConfigError(f"arms.{name}.{exc.field}", exc.value, exc.reason) from None
    daemon = config.daemon
    daemon_changes: dict[str, Any] = {}
    if args.seconds is not None:
        daemon_changes["seconds"] = args.seconds
    if args.quiet:
        daemon_changes["quiet"] = True
    log_flag = getattr(args, "log", None)
    if log_flag is not None:
        daemon_changes["log"] = str(log_flag)
    live = config.live
    if getattr(args, "live", None) is not None:
        try:
            live = dataclasses.replace(live, address=args.live)
        except ConfigError as exc:
            raise ConfigError(f"--live (live.{exc.field})", exc.value, exc.reason) from None
        config = dataclasses.replace(config, live=live)
    if live.address and not (log_flag or config.daemon.log):
        raise ConfigError("live.address", live.address, "the live view needs a log (--log)")
    if getattr(args, "ros", False):
        config = dataclasses.replace(config, ros=dataclasses.replace(config.ros, enabled=True))
    if config.ros.enabled and not (log_flag or config.daemon.log):
        raise ConfigError("ros.enabled", True, "the ROS 2 bridge needs a log (--log)")
    try:
        daemon = dataclasses.replace(daemon, **daemon_changes)
    except ConfigError as exc:
        raise ConfigError(f"daemon.{exc.field}", exc.value, exc.reason) from None
    if daemon.log:
        check_log_path(daemon.log, "--log" if log_flag is not None else "daemon.log")
    control = config.control
    control_flag = getattr(args, "control", None)
    if control_flag is not None:
        try:
            control = dataclasses.replace(control, address=control_flag)
        except ConfigError as exc:
            raise ConfigError(f"--control ({exc.field})", exc.value, exc.reason) from None
    rws = config.rws
    if getattr(args, "rws", None) is not None:
        try:
            rws = dataclasses.replace(rws, url=args.rws)
        except ConfigError as exc:
            raise ConfigError(f"--rws (rws.{exc.field})", exc.value, exc.reason) from None
    if rws.password_file and not Path(rws.password_file).is_absolute():
        rws = dataclasses.replace(rws, password_file=str(base / rws.password_file))
    return dataclasses.replace(config, arms=arms, daemon=daemon, control=control, rws=rws)


def check_log_path(path: str, field: str) -> None:
    """Refuse a session log that cannot be written, before anything starts.

    Raises:
        ConfigError: ``field`` names a directory, or a file in a directory that does
            not exist or is not writable.
    """
    target = Path(path)
    parent = target.parent
    if target.is_dir():
        raise ConfigError(field, path, "is a directory")
    if not parent.is_dir():
        raise ConfigError(field, path, "its directory does not exist")
    if not os.access(parent, os.W_OK):
        raise ConfigError(field, path, "its directory is not writable")


def load_library(directory: Path | None, arms: Iterable[str] = ARM_NAMES) -> dict[str, Any]:
    """The DMP library of ``directory``: ``{arm: {name: DmpParameters}}``.

    Every ``DIR/*.json`` is offered to every arm, ``DIR/right/*.json`` and
    ``DIR/left/*.json`` to that arm only (they win over a common file of the same
    name): a two-arm movement is one name with a file for each arm. The name is
    the file stem. None gives an empty library.

    Raises:
        ConfigError: the directory does not exist.
        DmpFileError: a file is not a valid DMP (its path in the message).
    """
    from egm_dmp.dmp.primitive import load

    library: dict[str, Any] = {arm: {} for arm in arms}
    if directory is None:
        return library
    if not directory.is_dir():
        raise ConfigError("--library", str(directory), "is not a directory")
    common = {path.stem: load(path) for path in sorted(directory.glob("*.json"))}
    for arm, dmps in library.items():
        dmps.update(common)
        dmps.update({p.stem: load(p) for p in sorted((directory / arm).glob("*.json"))})
    return library


def open_recorder(
    config: Config,
    path: str,
    extra: dict[str, str] | None = None,
    control_address: tuple[str, int] | None = None,
    ros_feed: tuple[str, int] | None = None,
) -> Any:
    """A :class:`~egm_dmp.record.recorder.SessionRecorder` with config, DMP files and URDF;
    its live view's services (``[live]``) go to ``control_address``."""
    from egm_dmp.daemon.session_log import open_session_log

    return open_session_log(
        config, path, extra=extra, control_address=control_address, ros_feed=ros_feed
    )


class _Quiet(logging.Filter):
    """``--quiet``: no mode changes (the daemon sends no status line then)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return getattr(record, "kind", None) != "mode"


@contextlib.contextmanager
def command_line_logging(quiet: bool) -> Iterator[None]:
    """Print the package's log records as ``egm-dmp: MESSAGE`` lines on stderr.

    INFO and above; with ``quiet`` mode changes are left out. The handler is
    removed on the way out, so that an in-process caller of :func:`main` keeps its
    own logging as it was.
    """
    logger = logging.getLogger("egm_dmp")
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("egm-dmp: %(message)s"))
    if quiet:
        handler.addFilter(_Quiet())
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


def serve(config: Config, *, hold_only: bool, library: dict[str, Any] | None = None) -> int:
    """Build the daemon (and recorder), run it until stopped, close everything."""
    with command_line_logging(config.daemon.quiet):
        return _serve(config, hold_only=hold_only, library=library)


def _serve(config: Config, *, hold_only: bool, library: dict[str, Any] | None = None) -> int:
    from egm_dmp.daemon.loop import control_server
    from egm_dmp.dmp.primitive import load

    dmps = {}
    if not hold_only:
        for name, arm in config.arms.items():
            dmps[name] = load(arm.dmp) if arm.dmp else None
    # The command socket is bound first, so that the live view's services know its
    # port, a free one included (port 0); the daemon takes it over.
    command_socket = None
    if not hold_only and config.control.address != "off":
        command_socket = control_server(config)
    bridge = None
    try:
        bound = None if command_socket is None else command_socket.local_address
        if config.ros.enabled and config.daemon.log:
            from egm_dmp.ros.process import BridgeProcess

            bridge = BridgeProcess(config, bound)
        recorder = (
            open_recorder(
                config,
                config.daemon.log,
                control_address=bound,
                ros_feed=None if bridge is None else bridge.feed,
            )
            if config.daemon.log
            else None
        )
    except BaseException:
        if command_socket is not None:
            command_socket.close()
        if bridge is not None:
            bridge.close()
        raise
    try:
        return _serve_with(config, hold_only, library, dmps, command_socket, recorder)
    finally:
        if bridge is not None:
            bridge.close()


def _serve_with(
    config: Config,
    hold_only: bool,
    library: dict[str, Any] | None,
    dmps: dict[str, Any],
    command_socket: Any,
    recorder: Any,
) -> int:
    from egm_dmp.daemon.loop import Daemon

    if recorder is not None and recorder.live_port is not None:
        print(
            f"egm-dmp: live view on ws://{config.live.host}:{recorder.live_port} "
            "(Foxglove: Open connection, Foxglove WebSocket)",
            file=sys.stderr,
            flush=True,
        )
    try:
        daemon = Daemon(
            config,
            dmps,
            recorder=recorder,
            hold_only=hold_only,
            library=library,
            command_channel=not hold_only,
            control_socket=command_socket,
            background_kernels=True,
        )
    except BaseException:
        if recorder is not None:
            _discard_log(recorder)
        if command_socket is not None:
            command_socket.close()
        raise
    served = False
    try:
        daemon.install_signal_handlers()
        for runtime in daemon.arms:
            host, port = runtime.channel.local_address
            robot_ip, robot_port = runtime.channel.robot_filter
            what = "hold only" if runtime.control.params is None else "DMP loaded"
            print(
                f"egm-dmp: {runtime.name} arm on {host}:{port}, robot "
                f"{robot_ip}:{robot_port or '*'}, {what}",
                file=sys.stderr,
                flush=True,
            )
        server = daemon.control_server
        if server is not None:
            host, port = server.local_address
            names = ", ".join(
                sorted({n for dmps in daemon.commands.library.values() for n in dmps})
                if daemon.commands
                else ()
            )
            print(
                f"egm-dmp: command channel on {host}:{port}"
                + (" (HMAC key required)" if config.control.key_file else "")
                + f", library: {names or 'empty'}",
                file=sys.stderr,
                flush=True,
            )
        announce_ready(daemon)
        summary = daemon.run()
        served = True
    finally:
        daemon.close()
        # A run that raised before serving a cycle did not start (e.g. a refused real-time
        # request under realtime.policy = "enforce"): its log would hold nothing.
        if recorder is not None and not served and not any(a.cycles for a in daemon.arms):
            _discard_log(recorder)
            recorder = None
        stats = recorder.close() if recorder is not None else None
    print(summary.to_json(), flush=True)
    if stats is not None:
        print(
            f"egm-dmp: log {config.daemon.log}: {stats.written} records written, "
            f"{stats.dropped} dropped, {stats.lost} lost"
            + (f", error: {stats.last_error}" if stats.last_error else ""),
            file=sys.stderr,
            flush=True,
        )
    return 0


def ready_line(daemon: Any) -> str:
    """The one line that says the daemon answers: every bound address and the kernels.

    ``egm-dmp: ready: right 0.0.0.0:6511, left 0.0.0.0:6512, control 127.0.0.1:6600,
    kernels reference (compiling)``; programs that start the daemon wait for it
    (:func:`egm_dmp.tools.processes.wait_for_ready`).
    """
    parts = []
    for runtime in daemon.arms:
        host, port = runtime.channel.local_address
        parts.append(f"{runtime.name} {host}:{port}")
    server = daemon.control_server
    if server is not None:
        parts.append("control {}:{}".format(*server.local_address))
    kernels = daemon.kernels
    state = " (compiling)" if kernels.compiling else " (loading)" if kernels.pending else ""
    parts.append(f"kernels {kernels.path}{state}")
    return READY_PREFIX + ", ".join(parts)


def announce_ready(daemon: Any) -> None:
    """Print :func:`ready_line` on stderr and tell a service manager (``READY=1``)."""
    from egm_dmp.system.notify import notify

    print(ready_line(daemon), file=sys.stderr, flush=True)
    notify("READY=1")


def _discard_log(recorder: Any) -> None:
    """Close the session log of a daemon that did not start, and delete the file."""
    recorder.close()
    with contextlib.suppress(FileNotFoundError):
        os.unlink(recorder.path)


def run(args: argparse.Namespace) -> int:
    """Execute ``egm-dmp run``; returns the exit code."""
    try:
        config = build_config(args)
        if config.ros.enabled:
            from egm_dmp.ros.process import missing_extra

            problem = missing_extra()
            if problem is not None:
                print(f"egm-dmp run: {problem}", file=sys.stderr)
                return 2
        library = load_library(args.library)
        return serve(config, hold_only=False, library=library)
    except BrokenPipeError:
        raise  # the reader of the output went away: egm_dmp.cli ends quietly
    except (EgmDmpError, OSError) as exc:
        print(f"egm-dmp run: {exc}", file=sys.stderr)
        return 2
