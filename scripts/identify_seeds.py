"""Scatter of ``egm-dmp identify`` against egm-sim over the simulator's noise seeds.

For each seed: ``egm-dmp identify`` and ``egm-sim --lockstep`` as two processes on
127.0.0.1, the torque and joint noise of the end-to-end test (0.05 N·m, 1e-5 rad), the
daemon's default configuration. Prints each joint's error of ``F_v`` and ``F_c`` *as
fitted* (the ``# fit:`` lines of the file, before clamping) against the plant's friction,
in percent, then the RMS and the largest error over the seeds. Arguments after the seeds
go to egm-sim (e.g. ``--model-error 0.1``; the errors are then against the nominal
friction, not the perturbed plant's).

Usage::

    python scripts/identify_seeds.py 0,1,2,...,13 [EGM-SIM FLAGS...]
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from egm_dmp.commands.identify import RAW_FIT_PREFIX
from egm_dmp.tools.processes import free_udp_port, wait_for_bind
from sim_server.config import PlantConfig


def identify(seed: int, sim_flags: list[str], out: Path) -> dict[str, list[float]]:
    """The raw fit of one run (``friction_viscous``, ``friction_coulomb``)."""
    port = free_udp_port()
    argv = [sys.executable, "-m", "egm_dmp.cli", "identify", "--port", str(port)]
    argv += ["--arm", "right", "-o", str(out), "--quiet"]
    ident = subprocess.Popen(
        argv,
        stderr=subprocess.PIPE,
        text=True,
    )
    wait_for_bind(ident, [port])
    argv = [sys.executable, "-m", "sim_server", "--sensor", f"127.0.0.1:{port}", "--lockstep"]
    argv += ["--reply-timeout", "0.5", "--torque-noise", "0.05", "--joint-noise", "1e-5"]
    argv += ["--seed", str(seed), *sim_flags]
    sim = subprocess.Popen(
        argv,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _, report = ident.communicate(timeout=200)
    sim.terminate()
    sim.wait(timeout=30)
    if ident.returncode != 0:
        raise SystemExit(f"seed {seed}: egm-dmp identify exited {ident.returncode}\n{report}")
    lines = out.read_text().splitlines()
    raw = "\n".join(x.removeprefix(RAW_FIT_PREFIX) for x in lines if x.startswith(RAW_FIT_PREFIX))
    return tomllib.loads(raw)


def main() -> None:
    seeds = [int(s) for s in sys.argv[1].split(",")]
    plant = PlantConfig()
    truth = {"friction_viscous": plant.viscous, "friction_coulomb": plant.coulomb}
    errors: dict[str, list[np.ndarray]] = {name: [] for name in truth}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            fit = identify(seed, sys.argv[2:], Path(tmp) / "friction.toml")
            parts = []
            for name, want in truth.items():
                error = 100.0 * (np.array(fit[name]) - want) / np.array(want)
                errors[name].append(error)
                parts.append(f"{name[9:]} " + " ".join(f"{e:+6.1f}" for e in error))
            print(f"seed {seed:3d} [%]  " + " | ".join(parts), flush=True)
    for name, rows in errors.items():
        table = np.array(rows)
        print(f"{name} RMS [%]     " + " ".join(f"{e:6.1f}" for e in np.sqrt((table**2).mean(0))))
        print(f"{name} max |e| [%] " + " ".join(f"{e:6.1f}" for e in np.abs(table).max(0)))


if __name__ == "__main__":
    main()
