"""``egm-dmp demo --setup 1|2|3 [--out DIR]``: a paper setup on the bundled simulator.

Starts ``egm-sim`` (package ``sim_server``) and ``egm-dmp run`` as two separate
processes talking EGM over loopback UDP, with egm-sim's scenario of the setup
(``setup1``…``setup3``: the operator's pushes as TCP wrenches), then checks the
session log:

* the setup (DMP, start pose, pushes, run length) is
  :func:`egm_dmp.offline.setups.daemon_setup`, the DMP is written to ``DIR``;
* the simulated arm starts at the DMP's start pose (Setup 1: at its goal, the
  DMP converged), passed to ``egm-sim --home``; the simulator's
  \\MaxSpeedDeviation is that of the example RAPID program (90 deg/s);
* the daemon's configuration (``DIR/daemon.toml``) adds the simulator's joint
  friction to the contact estimator, as an identification would;
* ``DIR/session.mcap`` is the daemon's log; figures go to ``DIR`` via
  ``egm-dmp plot``; the summary is printed and the exit code is 0 only if the
  goal was reached (final pose error ≤ 1 mm and 0.01 rad) and every state
  converged.

``--lockstep`` runs the simulator as fast as the daemon answers (simulated time);
the default is real time at 250 Hz.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline.setups import SETUP_NUMBERS, DaemonSetup, Push, daemon_setup
from egm_dmp.tools.processes import free_udp_port, wait_for_bind

__all__ = [
    "SessionCheck",
    "check_session",
    "daemon_command",
    "daemon_config_text",
    "register",
    "run",
    "run_setup",
    "sim_command",
]

FloatArray = NDArray[np.float64]

#: egm-sim's joint friction (sim_server.config.PlantConfig defaults, chain order), given to
#: the contact estimator as an identified friction model: ``F_v`` [N·m·s/rad], ``F_c`` [N·m],
#: ``v_s`` [rad/s]. Without it the estimator reads the friction of free motion as contact
#: and the load disturbance stalls the DMP.
SIM_FRICTION_VISCOUS = (0.5, 0.5, 0.3, 0.3, 0.05, 0.05, 0.02)
SIM_FRICTION_COULOMB = (0.4, 0.4, 0.3, 0.3, 0.05, 0.05, 0.02)
SIM_FRICTION_SPEED = 0.05

#: RAPID \MaxSpeedDeviation of examples/EGM_DMP.mod [deg/s]; the simulator gets the same.
MAX_SPEED_DEVIATION = 90.0


def daemon_config_text(number: int, *, ideal: bool = False) -> str:
    """The daemon's TOML for a demo run against egm-sim (documented defaults otherwise).

    ``ideal``: egm-sim ``--ideal`` reports the torque of the end of each tick, not its
    mean (``daemon.torque_alignment = "sample"``).
    """
    lines = [
        "# egm-dmp demo: the daemon's configuration against egm-sim (written by egm-dmp demo).",
        "[daemon]",
        f"start_converged = {'true' if number == 1 else 'false'}",
        f'torque_alignment = "{"sample" if ideal else "tick_mean"}"',
        "[wrench]",
        "# identified friction of the simulated arm (egm-sim's plant)",
        f"friction_viscous = {list(SIM_FRICTION_VISCOUS)}",
        f"friction_coulomb = {list(SIM_FRICTION_COULOMB)}",
        f"friction_speed_scale = {SIM_FRICTION_SPEED}",
    ]
    return "\n".join(lines) + "\n"


def sim_command(
    port: int,
    *,
    q_start: FloatArray | None = None,
    scenario: str = "hold",
    seconds: float | None = None,
    lockstep: bool = False,
    ideal: bool = False,
    pushes: Sequence[Push] = (),
    extra: tuple[str, ...] = (),
) -> list[str]:
    """argv that starts egm-sim for the right arm, streaming to 127.0.0.1:port.

    ``pushes`` are added to the scenario's own with ``--push``.
    """
    argv = [sys.executable, "-m", "sim_server", "--sensor", f"127.0.0.1:{port}"]
    argv += ["--scenario", scenario, "--max-speed-deviation", f"{MAX_SPEED_DEVIATION:g}"]
    if q_start is not None:
        argv += ["--home", ",".join(repr(float(v)) for v in q_start)]
    for push in pushes:
        values = (push.start, push.duration, *push.wrench, push.ramp)
        argv += ["--push", ",".join(repr(float(v)) for v in values)]
    if seconds is not None:
        argv += ["--seconds", f"{seconds:g}"]
    if lockstep:
        argv += ["--lockstep", "--reply-timeout", "0.5"]
    if ideal:
        argv.append("--ideal")
    return [*argv, *extra]


def daemon_command(
    port: int, dmp_path: Path, log: Path, *, config: Path | None = None, seconds: float = 0.0
) -> list[str]:
    """argv of ``egm-dmp run`` for one right arm on 127.0.0.1:port."""
    argv = [sys.executable, "-m", "egm_dmp.cli", "run", "--arm", "right", "--port", str(port)]
    argv += ["--dmp", str(dmp_path), "--log", str(log), "--quiet"]
    if config is not None:
        argv += ["--config", str(config)]
    if seconds > 0:
        argv += ["--seconds", f"{seconds:g}"]
    return argv


@dataclass(frozen=True)
class SessionCheck:
    """Verdict on a session log.

    Attributes:
        cycles: Recorded cycles of the right arm.
        final_position_error: ‖y_a − g‖ at the end [m].
        final_orientation_error: angle(q_a, q_g) at the end [rad].
        max_xi: Largest ξ component norm over the last cycle.
        max_tau_ratio: Largest τ_a/τ while running.
        max_rotation: Largest ‖d_cg‖ seen [rad] (Setup 3: > π).
        converged: Every state converged and the goal was reached.
    """

    cycles: int
    final_position_error: float
    final_orientation_error: float
    max_xi: float
    max_tau_ratio: float
    max_rotation: float
    converged: bool


def check_session(log: Path, params: dmp.DmpParameters, tolerance: float = 1e-3) -> SessionCheck:
    """Read the daemon's log and judge convergence to the goal."""
    from egm_dmp.control.telemetry import XI_COMPONENTS
    from egm_dmp.record.reader import read_session

    data = read_session(log)
    arm = data.telemetry["right"]
    running = arm.series("mode") >= 2
    if not running.any():
        return SessionCheck(len(arm), math.inf, math.inf, math.inf, 0.0, 0.0, False)
    last = np.flatnonzero(running)[-1]
    y_a = arm.series("y_a")[last]
    q_a = arm.series("q_a")[last]
    pos_err = float(np.linalg.norm(y_a - params.goal_position))
    ori_err = quat.so3_angle(q_a, params.goal_orientation)
    row = arm.data[last]
    xi = max(float(np.linalg.norm(row[arm.layout.slice(c)])) for c in XI_COMPONENTS)
    tau = arm.series("tau_a")[running] / params.tau
    rotation = float(np.linalg.norm(arm.series("d_cg")[running], axis=1).max())
    ok = pos_err <= 1e-3 and ori_err <= 0.01 and xi < tolerance
    return SessionCheck(len(arm), pos_err, ori_err, xi, float(tau.max()), rotation, ok)


def run_setup(
    setup: DaemonSetup,
    out_dir: Path,
    *,
    lockstep: bool = False,
    config: Path | None = None,
    timeout: float = 120.0,
    ideal: bool = False,
) -> tuple[Path, int, int]:
    """Run one setup: simulator and daemon as separate processes over loopback.

    Returns:
        ``(session log, simulator exit code, daemon exit code)``.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    if config is None:
        config = out_dir / "daemon.toml"
        config.write_text(daemon_config_text(setup.number, ideal=ideal))
    dmp_path = out_dir / f"setup{setup.number}.json"
    dmp.save(setup.params, dmp_path)
    log = out_dir / "session.mcap"
    port = free_udp_port()
    env = dict(os.environ)
    daemon = subprocess.Popen(
        daemon_command(port, dmp_path, log, config=config),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    sim: subprocess.Popen[str] | None = None
    try:
        wait_for_bind(daemon, [port], timeout=30.0)
        sim = subprocess.Popen(
            sim_command(
                port,
                q_start=setup.q_start,
                scenario=setup.scenario,
                seconds=setup.duration,
                lockstep=lockstep,
                ideal=ideal,
            ),
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        _sim_out, sim_err = sim.communicate(timeout=timeout)
        daemon.send_signal(2)  # SIGINT: graceful stop, the log is finalised
        daemon.communicate(timeout=30.0)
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
    parser.add_argument("--setup", type=int, choices=SETUP_NUMBERS, default=2)
    parser.add_argument("--out", type=Path, default=Path("demo_out"), help="output directory")
    parser.add_argument("--lockstep", action="store_true", help="simulated time (fast)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")


def run(args: argparse.Namespace) -> int:
    """Execute ``egm-dmp demo``; returns the exit code."""
    setup = daemon_setup(args.setup)
    print(
        f"egm-dmp demo: {setup.title}; {setup.duration:.1f} s "
        f"{'simulated (lock-step)' if args.lockstep else 'real time'}",
        flush=True,
    )
    log, sim_rc, daemon_rc = run_setup(setup, args.out, lockstep=args.lockstep)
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
