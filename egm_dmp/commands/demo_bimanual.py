"""``egm-dmp demo --setup bimanual``: both arms, one movement, a push on the left arm.

egm-sim serves both arms on two EGM channels (scenario ``bimanual``: one push on the
left arm only, mid-movement) and ``egm-dmp run`` serves both with ``daemon.shared_tau``
and a library holding the movement :data:`~egm_dmp.offline.setups.BIMANUAL_NAME` for
each arm (``DIR/library/right/``, ``DIR/library/left/``). The demo is a client of the
daemon's command channel, as a user's program would be: it waits for both arms to
hold, starts the movement with ``--arm both`` (both arms start on the same cycle) and
waits for both to converge. The contact wrench comes, for each arm, from
:data:`CONTACTS`:

* ``egm_force`` (the default): the arm's force/torque sensor in EGM ``measuredForce``
  (egm-sim as RobotWare 6, ``--egm-force``); no friction identification is needed;
* ``torque``: EGM ``torqueRef`` (egm-sim as RobotWare 7) with the joint friction that
  ``egm-dmp demo`` identified on the right arm (egm-sim's arms share their friction,
  so one table in ``[wrench]`` serves both).

``netft`` is not offered: egm-sim serves one Net F/T sensor, for one arm.

Verdict (exit 0 only if all hold): both arms reached their goals (≤ 1 mm, 0.01 rad)
with every ξ component converged; the left arm's τ_a rose under the push and, through
the shared τ_a, the right arm's rose as much although nothing touched it.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from egm_dmp.dmp import primitive as dmp
from egm_dmp.offline.setups import BimanualSetup, bimanual_setup
from egm_dmp.tools.processes import free_udp_port, wait_for_ready
from egm_dmp.tools.sim_session import daemon_config_text, judge_arm, sim_command

__all__ = ["CONTACTS", "DEFAULT_CONTACT", "ArmCheck", "check_bimanual", "run", "run_bimanual"]

#: The smallest τ_a/τ that counts as "slowed down" for the verdict.
TAU_RISE = 1.02
#: The contact sources the two-arm demo runs with (``wrench.source``).
CONTACTS = ("egm_force", "torque")
#: The one it runs with when none is asked for.
DEFAULT_CONTACT = "egm_force"


@dataclass(frozen=True)
class ArmCheck:
    """One arm's verdict.

    Attributes:
        cycles: Recorded cycles.
        final_position_error: ‖y_a − g‖ at the end [m].
        final_orientation_error: angle(q_a, q_g) at the end [rad].
        max_xi: Largest ξ component norm in the last running cycle.
        max_tau_ratio: Largest τ_a/τ while running.
        tau_rise_time: Session time when τ_a/τ first exceeded :data:`TAU_RISE` [s]
            (NaN if never).
        max_own_error: Largest ‖e‖ of the arm's own filtered pose error [m, rad]: what
            slows this arm by itself (the rest of its τ_a is the other arm's).
        converged: The goal was reached and every state converged.
    """

    cycles: int
    final_position_error: float
    final_orientation_error: float
    max_xi: float
    max_tau_ratio: float
    tau_rise_time: float
    max_own_error: float
    converged: bool


def check_bimanual(log: Path, params: dict[str, dmp.DmpParameters]) -> dict[str, ArmCheck]:
    """Each arm's verdict from the session log (:func:`~egm_dmp.tools.sim_session.judge_arm`,
    plus when τ_a rose and the arm's own largest error)."""
    from egm_dmp.record.reader import read_session

    data = read_session(log)
    out: dict[str, ArmCheck] = {}
    for name, p in params.items():
        arm = data.telemetry.get(name)
        if arm is None or len(arm) == 0:
            out[name] = ArmCheck(0, math.inf, math.inf, math.inf, 0.0, math.nan, 0.0, False)
            continue
        verdict = judge_arm(arm, p)
        running = arm.series("mode") >= 2
        rise, own = math.nan, 0.0
        if running.any():
            risen = np.flatnonzero(running & (arm.series("tau_a") / p.tau > TAU_RISE))
            t_robot = arm.series("t_robot")
            rise = float(t_robot[risen[0]] - t_robot[0]) if risen.size else math.nan
            own = float(np.linalg.norm(arm.series("e")[running], axis=1).max())
        out[name] = ArmCheck(
            verdict.cycles,
            verdict.final_position_error,
            verdict.final_orientation_error,
            verdict.max_xi,
            verdict.max_tau_ratio,
            rise,
            own,
            verdict.converged,
        )
    return out


def _write_inputs(
    setup: BimanualSetup,
    out_dir: Path,
    ports: dict[str, int],
    control: int,
    contact: str,
    friction: Mapping[str, Any] | None,
) -> Path:
    for arm, params in setup.params.items():
        folder = out_dir / "library" / arm
        folder.mkdir(parents=True, exist_ok=True)
        dmp.save(params, folder / f"{setup.name}.json")
    text = daemon_config_text(2, contact=contact, friction=friction).replace(
        "[daemon]\n", "[daemon]\nshared_tau = true\n", 1
    )
    text += "[control]\n" + f'address = "127.0.0.1:{control}"\n'
    for arm, port in ports.items():
        text += f"[arms.{arm}]\nport = {port}\n"
    config = out_dir / "daemon.toml"
    config.write_text(text, encoding="utf-8")
    return config


def run_bimanual(
    out_dir: Path,
    *,
    lockstep: bool = False,
    timeout: float = 120.0,
    live: str | None = None,
    contact: str = DEFAULT_CONTACT,
    friction: Mapping[str, Any] | None = None,
) -> tuple[Path, dict[str, ArmCheck], int, int]:
    """Run the two-arm demo; returns ``(log, verdict per arm, sim exit, daemon exit)``.

    ``contact`` is one of :data:`CONTACTS`; ``friction`` the ``[wrench]`` friction keys
    of an ``egm-dmp identify`` file (``torque``).

    Raises:
        ValueError: a contact source the demo does not run with.
    """
    from egm_dmp.remote.client import Client

    if contact not in CONTACTS:
        raise ValueError(f"the two-arm demo runs with {' or '.join(CONTACTS)}, not {contact!r}")
    setup = bimanual_setup()
    out_dir.mkdir(parents=True, exist_ok=True)
    ports = {"right": free_udp_port(), "left": free_udp_port()}
    control = free_udp_port()
    config = _write_inputs(setup, out_dir, ports, control, contact, friction)
    log = out_dir / "session.mcap"
    argv = [sys.executable, "-m", "egm_dmp.cli", "run", "--config", str(config)]
    argv += ["--library", str(out_dir / "library"), "--log", str(log), "--quiet"]
    if live is not None:
        argv += ["--live", live]
    env = dict(os.environ)
    daemon = subprocess.Popen(
        argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    sim: subprocess.Popen[str] | None = None
    try:
        early = wait_for_ready(daemon)
        sim_argv = sim_command(
            ports["right"],
            scenario=setup.scenario,
            seconds=setup.duration,
            lockstep=lockstep,
            contact=contact,
        )
        sim_argv += ["--sensor-left", f"127.0.0.1:{ports['left']}"]
        sim = subprocess.Popen(
            sim_argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        with Client(f"127.0.0.1:{control}", timeout=0.5, retries=10) as client:
            deadline = time.monotonic() + 30.0
            while True:  # both arms' sessions have started: they hold
                arms = client.status("both")["arms"]
                if all(arms.get(a, {}).get("mode") == "holding" for a in ("right", "left")):
                    break
                if time.monotonic() > deadline or sim.poll() is not None:
                    raise RuntimeError(f"the arms never held: {arms}")
                time.sleep(0.005)
            client.start(setup.name, arm="both")
            client.wait("right", timeout=setup.duration + 30.0)
            client.wait("left", timeout=setup.duration + 30.0)
        _out, sim_err = sim.communicate(timeout=timeout)
        daemon.send_signal(2)  # SIGINT: graceful stop, the log is finalised
        _dout, daemon_err = daemon.communicate(timeout=30.0)
        if sim.returncode != 0:
            print(sim_err, file=sys.stderr)
        if daemon.returncode != 0:
            print(early + daemon_err, file=sys.stderr)
        return log, check_bimanual(log, dict(setup.params)), sim.returncode, daemon.returncode
    finally:
        for proc in (sim, daemon):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()


def run(
    out_dir: Path,
    *,
    lockstep: bool,
    plots: bool,
    live: str | None = None,
    contact: str = DEFAULT_CONTACT,
    friction: Mapping[str, Any] | None = None,
) -> int:
    """``egm-dmp demo --setup bimanual``; returns the exit code."""
    from egm_dmp.errors import EgmDmpError

    print(
        "egm-dmp demo: both arms, one movement started on the command channel with --arm "
        f"both, shared tau_a, a push on the left arm only; contact from {contact}; "
        f"{'simulated (lock-step)' if lockstep else 'real time'}",
        flush=True,
    )
    try:
        log, checks, sim_rc, daemon_rc = run_bimanual(
            out_dir, lockstep=lockstep, live=live, contact=contact, friction=friction
        )
    except (EgmDmpError, RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        print(f"egm-dmp demo: FAILED: {exc}", file=sys.stderr)
        return 1
    if plots:
        subprocess.run(
            [sys.executable, "-m", "egm_dmp.cli", "plot", str(log), "-o", str(out_dir)],
            check=False,
        )
    report: dict[str, Any] = {arm: asdict(c) for arm, c in checks.items()}
    print(json.dumps(report, indent=2))
    both_slowed = all(c.max_tau_ratio > TAU_RISE for c in checks.values())
    ok = all(c.converged for c in checks.values()) and both_slowed and sim_rc == daemon_rc == 0
    verdict = "both arms slowed by the left push and converged" if ok else "FAILED"
    print(f"egm-dmp demo: {verdict}")
    return 0 if ok else 1
