"""``egm-dmp demo --setup 1|2|3|bimanual [--contact SOURCE] [--out DIR]``: a paper setup
(or both arms, :mod:`egm_dmp.commands.demo_bimanual`) on the bundled simulator.

``--contact`` defaults to ``torque`` for the paper setups and to ``egm_force`` for
``bimanual``, which takes ``torque`` too (one friction identification on the right arm
serves both: egm-sim's arms have the same joint friction) but not ``netft`` (egm-sim
serves one Net F/T sensor, for one arm): that is refused with exit code 2.

Starts ``egm-sim`` (package ``sim_server``) and ``egm-dmp run`` as two separate
processes talking EGM over loopback UDP, with egm-sim's scenario of the setup
(``setup1``…``setup3``: the operator's pushes as TCP wrenches), then checks the
session log:

* the setup (DMP, start pose, pushes, run length) is
  :func:`egm_dmp.offline.setups.daemon_setup`, the DMP is written to ``DIR``;
* the simulated arm starts at the DMP's start pose (Setup 1: at its goal, the
  DMP converged), passed to ``egm-sim --home``; the simulator's
  \\MaxSpeedDeviation is that of the example RAPID program (90 deg/s);
* the contact wrench comes from ``--contact`` (``wrench.source``):

  - ``torque`` (default): EGM ``torqueRef`` (egm-sim as RobotWare 7). The joint
    friction the observer needs is first identified by ``egm-dmp identify`` against
    egm-sim at the start pose (``DIR/friction.toml``; ``--friction FILE`` reuses one),
    and the identified values go into the daemon's configuration, with half of each
    Coulomb friction as the joint dead zone (:data:`JOINT_DEADZONE_SHARE`);
  - ``egm_force``: EGM ``measuredForce`` of a force/torque sensor between the flange and
    a tool (egm-sim as RobotWare 6, which has no ``torqueRef``, with ``--egm-force``);
  - ``netft``: the same sensor served over RDT by egm-sim (``--netft``, RobotWare 6),
    read by the daemon's Net F/T client;

  the sensor, its mounting and its tool are
  :data:`~egm_dmp.offline.setups.DEMO_SENSOR`; the daemon knows the mounting and the
  tool, and tares the bias;
* ``DIR/daemon.toml`` is the daemon's configuration, ``DIR/session.mcap`` its log;
  figures go to ``DIR`` via ``egm-dmp plot``; the summary is printed and the exit code
  is 0 only if the goal was reached (final pose error ≤ 1 mm and 0.01 rad) and every
  state converged, 1 otherwise, 2 for bad arguments (an ``--out`` that cannot be made).

``--lockstep`` runs the simulator as fast as the daemon answers (simulated time);
the default is real time at 250 Hz. ``--model-error F`` (``0 ≤ F < 1``) goes to both egm-sim
runs, the identification's and the setup's: the plant's link inertias and joint friction are
then off the daemon's model by seeded factors within ``1 ± F`` (``egm-sim --model-error``,
seed 0), and the daemon works with the friction identified on that plant.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import primitive as dmp
from egm_dmp.offline.setups import (
    CONTACT_SOURCES,
    SETUP_NUMBERS,
    DaemonSetup,
    daemon_setup,
)
from egm_dmp.tools.processes import StartupError, free_udp_port, wait_for_ready
from egm_dmp.tools.sim_session import (
    JOINT_DEADZONE_SHARE,
    SessionCheck,
    daemon_config_text,
    judge_arm,
    sim_command,
)

__all__ = [
    "JOINT_DEADZONE_SHARE",
    "DemoFailed",
    "SessionCheck",
    "check_session",
    "daemon_command",
    "daemon_config_text",
    "identify_friction",
    "model_error_flags",
    "read_friction",
    "register",
    "run",
    "run_setup",
    "sim_command",
]

FloatArray = NDArray[np.float64]

_FRICTION_KEYS = ("friction_viscous", "friction_coulomb", "friction_speed_scale")


class DemoFailed(Exception):
    """A step of the demo (the identification) did not succeed; the message says why."""


def read_friction(path: Path) -> dict[str, Any]:
    """The friction keys of the ``[wrench]`` table of an ``egm-dmp identify`` file.

    Raises:
        DemoFailed: the file cannot be read or lacks a key.
    """
    try:
        table = tomllib.loads(path.read_text(encoding="utf-8"))["wrench"]
        return {key: table[key] for key in _FRICTION_KEYS}
    except (OSError, tomllib.TOMLDecodeError, KeyError, TypeError) as exc:
        raise DemoFailed(f"{path}: no identified friction ({exc})") from None


def daemon_command(
    port: int,
    dmp_path: Path,
    log: Path,
    *,
    config: Path | None = None,
    seconds: float = 0.0,
    live: str | None = None,
) -> list[str]:
    """argv of ``egm-dmp run`` for one right arm on 127.0.0.1:port (``live``: ``--live``)."""
    argv = [sys.executable, "-m", "egm_dmp.cli", "run", "--arm", "right", "--port", str(port)]
    argv += ["--dmp", str(dmp_path), "--log", str(log), "--quiet"]
    if live is not None:
        argv += ["--live", live]
    # A free port of its own (not 6600, which another daemon may hold), picked by the
    # daemon when it binds; the live view's services (demo --live) learn it from there.
    argv += ["--control", "127.0.0.1:0"]
    if config is not None:
        argv += ["--config", str(config)]
    if seconds > 0:
        argv += ["--seconds", f"{seconds:g}"]
    return argv


def check_session(log: Path, params: dmp.DmpParameters, tolerance: float = 1e-3) -> SessionCheck:
    """Read the daemon's log and judge the right arm's convergence to the goal."""
    from egm_dmp.record.reader import read_session

    return judge_arm(read_session(log).telemetry["right"], params, tolerance)


def identify_friction(
    setup: DaemonSetup | None,
    out_dir: Path,
    *,
    sim_extra: tuple[str, ...] = (),
    timeout: float = 120.0,
) -> Path:
    """``egm-dmp identify`` against egm-sim (lock-step) at the setup's start pose (the
    right arm; ``setup`` None: at egm-sim's default start configuration).

    Returns:
        ``out_dir/friction.toml``, the identified ``[wrench]`` table.

    Raises:
        DemoFailed: the identification failed (its report is in the message).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / "friction.toml"
    port = free_udp_port()
    argv = [sys.executable, "-m", "egm_dmp.cli", "identify", "--port", str(port)]
    argv += ["--arm", "right", "-o", str(out), "--quiet"]
    ident = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sim: subprocess.Popen[str] | None = None
    try:
        try:
            early = wait_for_ready(ident)
        except StartupError as exc:
            raise DemoFailed(f"egm-dmp identify did not start: {exc}") from None
        sim = subprocess.Popen(
            sim_command(
                port,
                q_start=None if setup is None else setup.q_start,
                lockstep=True,
                extra=sim_extra,
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        _out, report = ident.communicate(timeout=timeout)
        report = early + report
        sim.terminate()
        sim.communicate(timeout=30.0)
    finally:
        for proc in (sim, ident):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    if ident.returncode != 0:
        raise DemoFailed(f"egm-dmp identify exited {ident.returncode}:\n{report}")
    return out


def run_setup(
    setup: DaemonSetup,
    out_dir: Path,
    *,
    lockstep: bool = False,
    config: Path | None = None,
    timeout: float = 120.0,
    ideal: bool = False,
    contact: str = "torque",
    friction: Path | None = None,
    sim_extra: tuple[str, ...] = (),
    live: str | None = None,
) -> tuple[Path, int, int]:
    """Run one setup: simulator and daemon as separate processes over loopback.

    Without ``config``, the daemon's configuration is written to ``out_dir/daemon.toml``
    for ``contact``; with the ``torque`` source against the dynamic plant, the friction
    is identified first (:func:`identify_friction`) unless ``friction`` names an
    ``egm-dmp identify`` file. ``sim_extra`` goes to both egm-sim runs.

    Returns:
        ``(session log, simulator exit code, daemon exit code)``.

    Raises:
        DemoFailed: the identification failed.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    netft_port = free_udp_port() if contact == "netft" else None
    if config is None:
        table = None
        if contact == "torque" and not ideal:
            if friction is None:
                friction = identify_friction(setup, out_dir, sim_extra=sim_extra)
            table = read_friction(friction)
        config = out_dir / "daemon.toml"
        config.write_text(
            daemon_config_text(
                setup.number, ideal=ideal, contact=contact, friction=table, netft_port=netft_port
            )
        )
    dmp_path = out_dir / f"setup{setup.number}.json"
    dmp.save(setup.params, dmp_path)
    log = out_dir / "session.mcap"
    port = free_udp_port()
    env = dict(os.environ)
    daemon = subprocess.Popen(
        daemon_command(port, dmp_path, log, config=config, live=live),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    daemon_log = out_dir / "daemon.log"
    sim: subprocess.Popen[str] | None = None
    early = ""
    try:
        try:  # --live: show the daemon's lines up to readiness (the view's address)
            early = wait_for_ready(daemon, echo=live is not None, log=str(daemon_log))
        except StartupError as exc:
            daemon_log.write_text((daemon.communicate(timeout=30.0)[1] or ""), encoding="utf-8")
            raise DemoFailed(f"the daemon did not start: {exc}") from None
        sim = subprocess.Popen(
            sim_command(
                port,
                q_start=setup.q_start,
                scenario=setup.scenario,
                seconds=setup.duration,
                lockstep=lockstep,
                ideal=ideal,
                extra=sim_extra,
                contact=contact,
                netft_port=netft_port,
            ),
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        _sim_out, sim_err = sim.communicate(timeout=timeout)
        daemon.send_signal(2)  # SIGINT: graceful stop, the log is finalised
        daemon_err = daemon.communicate(timeout=30.0)[1] or ""
        daemon_log.write_text(early + daemon_err, encoding="utf-8")
        if sim.returncode != 0:
            print(sim_err, file=sys.stderr)
        return log, sim.returncode, daemon.returncode
    finally:
        for proc in (sim, daemon):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp demo``."""
    parser.add_argument(
        "--setup",
        choices=[*(str(n) for n in SETUP_NUMBERS), "bimanual"],
        default="2",
        help="a paper setup (1, 2, 3) or both arms with a push on the left (bimanual)",
    )
    parser.add_argument(
        "--contact",
        choices=CONTACT_SOURCES,
        default=None,
        help="contact wrench from EGM torqueRef (RobotWare 7), EGM measuredForce or a "
        "Net F/T sensor (both on a simulated RobotWare 6); default torque for the paper "
        "setups, egm_force for bimanual (which takes torque or egm_force)",
    )
    parser.add_argument(
        "--friction",
        type=Path,
        default=None,
        help="egm-dmp identify file to use instead of identifying (torque)",
    )
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output directory")
    parser.add_argument("--lockstep", action="store_true", help="simulated time (fast)")
    parser.add_argument(
        "--model-error",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="the simulated arm's link inertias and joint friction are off the daemon's "
        "model by random factors within 1 ± FRACTION, 0 <= FRACTION < 1 (egm-sim "
        "--model-error, seed 0; 0: none)",
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    from egm_dmp.commands.run import add_live_argument

    add_live_argument(parser)


def model_error_flags(fraction: float) -> tuple[str, ...]:
    """egm-sim's flags for ``--model-error fraction`` (none for 0).

    Raises:
        ValueError: ``fraction`` is not a finite number in ``[0, 1)``.
    """
    if not (math.isfinite(fraction) and 0.0 <= fraction < 1.0):
        raise ValueError(
            f"--model-error {fraction!r}: must be a fraction in [0, 1) (0.1 = within ±10 %)"
        )
    return ("--model-error", repr(float(fraction))) if fraction > 0.0 else ()


def run(args: argparse.Namespace) -> int:
    """Execute ``egm-dmp demo``; returns the exit code."""
    try:
        sim_extra = model_error_flags(args.model_error)
    except ValueError as exc:
        print(f"egm-dmp demo: {exc}", file=sys.stderr)
        return 2
    if args.setup == "bimanual" and sim_extra:
        print("egm-dmp demo: --model-error does not apply to --setup bimanual", file=sys.stderr)
        return 2
    if args.setup == "bimanual":
        return _run_bimanual(args)
    if not _made(args.out):
        return 2
    contact = args.contact or "torque"
    setup = daemon_setup(int(args.setup))
    error = f"; model error ±{args.model_error * 100:g} %" if sim_extra else ""
    print(
        f"egm-dmp demo: {setup.title}; contact from {contact}; {setup.duration:.1f} s "
        f"{'simulated (lock-step)' if args.lockstep else 'real time'}{error}",
        flush=True,
    )
    if contact == "torque" and args.friction is None:
        print("egm-dmp demo: identifying the joint friction (egm-dmp identify)", flush=True)
    try:
        log, sim_rc, daemon_rc = run_setup(
            setup,
            args.out,
            lockstep=args.lockstep,
            contact=contact,
            friction=args.friction,
            sim_extra=sim_extra,
            live=args.live,
        )
    except DemoFailed as exc:
        print(f"egm-dmp demo: FAILED: {exc}", file=sys.stderr)
        return 1
    check = check_session(log, setup.params)
    if not args.no_plots:
        subprocess.run(
            [sys.executable, "-m", "egm_dmp.cli", "plot", str(log), "-o", str(args.out)],
            check=False,
        )
    print(json.dumps(check.__dict__, indent=2))
    ok = check.converged and sim_rc == 0 and daemon_rc == 0
    print(f"egm-dmp demo: {'goal reached, every state converged' if ok else 'FAILED'}")
    return 0 if ok else 1


def _made(out: Path) -> bool:
    """Create the output directory (after the arguments were checked: a refused demo
    leaves nothing behind); False, with one line on stderr, if it cannot be made."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"egm-dmp demo: --out {out}: cannot create ({exc.strerror})", file=sys.stderr)
        return False
    return True


def _run_bimanual(args: argparse.Namespace) -> int:
    """``egm-dmp demo --setup bimanual``: the contact source checked, the friction identified
    for ``torque``, then :func:`egm_dmp.commands.demo_bimanual.run`."""
    from egm_dmp.commands import demo_bimanual

    contact = args.contact or demo_bimanual.DEFAULT_CONTACT
    if contact not in demo_bimanual.CONTACTS:
        print(
            f"egm-dmp demo: --setup bimanual cannot take --contact {contact}: egm-sim serves "
            f"one Net F/T sensor, for one arm (use {' or '.join(demo_bimanual.CONTACTS)})",
            file=sys.stderr,
        )
        return 2
    if args.friction is not None and contact != "torque":
        print(
            "egm-dmp demo: --setup bimanual: --friction applies to --contact torque, "
            f"not {contact}",
            file=sys.stderr,
        )
        return 2
    if not _made(args.out):
        return 2
    friction = None
    if contact == "torque":
        try:
            if args.friction is None:
                print("egm-dmp demo: identifying the joint friction (egm-dmp identify)", flush=True)
                args.out.mkdir(parents=True, exist_ok=True)
                friction = read_friction(identify_friction(None, args.out))
            else:
                friction = read_friction(args.friction)
        except DemoFailed as exc:
            print(f"egm-dmp demo: FAILED: {exc}", file=sys.stderr)
            return 1
    return demo_bimanual.run(
        args.out,
        lockstep=args.lockstep,
        plots=not args.no_plots,
        live=args.live,
        contact=contact,
        friction=friction,
    )
