"""The paper's setups and the blocked arm on egm-sim, with and without a model error.

Each run is what ``egm-dmp demo --setup N --lockstep --model-error F`` runs (Setups 1-3:
the friction identified first by ``egm-dmp identify`` against the same perturbed plant,
then the setup with its pushes, the contact from ``torqueRef``), or what the blocked-arm
end-to-end test runs (``tests/unit/control/test_deviation.py``: Setup 2 without pushes, no contact
estimate, a wall at x = 0.35 m until 5 s, 20 ms transport delay). egm-sim in lock-step,
seed 0. Per run, from the daemon's session log:

* final position / orientation error of the measured tool to the goal [mm, mrad];
* ``t_conv``: from the DMP's start to the last entry into CONVERGED [s];
* ``t_1mm``: from the DMP's start until the measured tool stays within 1 mm of the goal [s];
* largest ``τ_a/τ``;
* pushes: largest ``‖y_a − y_c‖`` during a push (plus 0.5 s; session time, as egm-sim
  schedules them; the blocked arm: until the wall goes) [mm], the coupling's deviation;
* push ‖F‖: largest estimated force during the pushes [N] (the pushes are 15-20 N; the
  blocked arm has no contact estimate, 0);
* free ‖F‖: largest estimated force while running outside the pushes (plus 0.5 s) [N],
  what the estimator reads as contact where there is none.

``--reuse`` analyses the session logs already in ``--out`` instead of running again (the
runs are deterministic in lock-step).

Usage::

    python scripts/bench_model_error.py [--errors 0,0.1] [--runs 1,2,3,wall] [--out DIR]
                                        [--reuse]
"""

from __future__ import annotations

import argparse
import math
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from egm_dmp.commands.demo import check_session, daemon_command, model_error_flags, run_setup
from egm_dmp.dmp import primitive as dmp
from egm_dmp.offline.setups import PUSHES, daemon_setup
from egm_dmp.record.reader import read_session
from egm_dmp.robot.kinematics import ArmModel
from egm_dmp.tools.processes import free_udp_port, wait_for_bind
from egm_dmp.tools.sim_session import sim_command

WALL_X = 0.35
WALL_UNTIL = 5.0
TRANSPORT_DELAY = 0.02


def _wall_run(out: Path, sim_extra: tuple[str, ...]) -> Path:
    """The blocked-arm run of the end-to-end test; returns the session log."""
    setup = daemon_setup(2)
    out.mkdir(parents=True, exist_ok=True)
    dmp_path = out / "setup2.json"
    dmp.save(setup.params, dmp_path)
    config = out / "daemon.toml"
    config.write_text('[wrench]\nsource = "none"\n')
    log = out / "session.mcap"
    port = free_udp_port()
    daemon = subprocess.Popen(
        daemon_command(port, dmp_path, log, config=config),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_for_bind(daemon, [port], timeout=30.0)
        flags = ("--obstacle", f"plane:{WALL_X},0,0,-1,0,0", "--obstacle-until", str(WALL_UNTIL))
        flags += ("--transport-delay", str(TRANSPORT_DELAY), *sim_extra)
        argv = sim_command(port, q_start=setup.q_start, seconds=12.0, lockstep=True, extra=flags)
        subprocess.run(argv, capture_output=True, text=True, timeout=300, check=True)
        daemon.send_signal(2)
        daemon.wait(timeout=30)
    finally:
        if daemon.poll() is None:
            daemon.kill()
            daemon.wait()
    return log


def _figures(log: Path, number: int, windows: tuple[tuple[float, float], ...]) -> dict[str, float]:
    setup = daemon_setup(number)
    arm = read_session(log).telemetry["right"]
    mode = arm.series("mode")
    running = mode >= 2
    session = arm.series("t_robot") - arm.series("t_robot")[0]  # the pushes' clock
    t = session - float(session[np.flatnonzero(running)[0]])  # from the DMP's start
    model = ArmModel("right")
    y = np.array([model.fk(q)[0] for q in arm.series("q_meas")])
    far = np.linalg.norm(y - setup.params.goal_position, axis=1) >= 1e-3
    outside = np.flatnonzero(far & (t >= 0.0))
    # The last entry into CONVERGED (Setup 1 starts converged and is pushed out of it).
    entries = np.flatnonzero((mode[1:] == 3) & (mode[:-1] != 3)) + 1
    check = check_session(log, setup.params)
    pushed = np.zeros(len(t), dtype=bool)
    for start, end in windows:
        pushed |= (session >= start) & (session <= end + 0.5)
    gap = np.linalg.norm(arm.series("pos_error"), axis=1)
    force = np.linalg.norm(arm.series("wrench")[:, :3], axis=1)
    free = running & ~pushed
    return {
        "pos_mm": 1e3 * check.final_position_error,
        "ori_mrad": 1e3 * check.final_orientation_error,
        "t_conv": float(t[entries[-1]]) if entries.size else math.nan,
        "t_1mm": float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < len(t) else 0.0,
        "tau_max": check.max_tau_ratio,
        "push_gap_mm": 1e3 * float(gap[running & pushed].max()) if pushed.any() else math.nan,
        "push_force": float(force[running & pushed].max()) if pushed.any() else math.nan,
        "free_force": float(force[free].max()) if free.any() else math.nan,
        "converged": float(check.converged),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--errors", default="0,0.1")
    parser.add_argument("--runs", default="1,2,3,wall")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--reuse", action="store_true", help="analyse the logs in --out")
    args = parser.parse_args()
    root = args.out or Path(tempfile.mkdtemp(prefix="bench_model_error_"))
    header = "| run | model error | final pos [mm] | final ori [mrad] | t_conv [s] | t_1mm [s] "
    header += "| max τ_a/τ | push ‖y_a − y_c‖ [mm] | push ‖F‖ [N] | free ‖F‖ [N] | converged |"
    print(header)
    print("|" + "---|" * 11)
    for name in args.runs.split(","):
        for error in (float(e) for e in args.errors.split(",")):
            extra = model_error_flags(error)
            out = root / f"{name}_{error:g}"
            reuse = args.reuse and (out / "session.mcap").exists()
            if name == "wall":
                log = out / "session.mcap" if reuse else _wall_run(out, extra)
                windows: tuple[tuple[float, float], ...] = ((0.0, WALL_UNTIL),)
                number = 2
            else:
                number = int(name)
                log, sim_rc, daemon_rc = (
                    (out / "session.mcap", 0, 0)
                    if reuse
                    else run_setup(daemon_setup(number), out, lockstep=True, sim_extra=extra)
                )
                if (sim_rc, daemon_rc) != (0, 0):
                    raise SystemExit(f"{name}: egm-sim exited {sim_rc}, the daemon {daemon_rc}")
                windows = tuple((p.start, p.end) for p in PUSHES[number])
            f = _figures(log, number, windows)
            label = "blocked arm (wall)" if name == "wall" else f"Setup {name}"
            print(
                f"| {label} | {100 * error:g} % | {f['pos_mm']:.3f} | {f['ori_mrad']:.3f} "
                f"| {f['t_conv']:.2f} | {f['t_1mm']:.2f} | {f['tau_max']:.2f} "
                f"| {f['push_gap_mm']:.1f} | {f['push_force']:.1f} | {f['free_force']:.2f} "
                f"| {'yes' if f['converged'] else 'NO'} |",
                flush=True,
            )
    print(f"logs in {root}")


if __name__ == "__main__":
    main()
