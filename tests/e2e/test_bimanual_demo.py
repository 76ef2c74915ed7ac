"""``egm-dmp demo --setup bimanual``: the real daemon serving both arms of egm-sim.

Both arms start on one ``ctl start --arm both`` (through the command channel), egm-sim
pushes the left arm only, and with ``daemon.shared_tau`` the push slows both arms: the
demo's verdict, read from the daemon's session log, must say so, and that both converge.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(300)


def test_a_push_on_the_left_arm_slows_both_arms_and_both_converge(tmp_path: Path) -> None:
    argv = [sys.executable, "-m", "egm_dmp.cli", "demo", "--setup", "bimanual", "--lockstep"]
    argv += ["--no-plots", "--out", str(tmp_path)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(proc.stdout[proc.stdout.index("{") : proc.stdout.rindex("}") + 1])
    right, left = report["right"], report["left"]
    for arm in (right, left):
        assert arm["converged"]
        assert arm["final_position_error"] < 1e-3
        assert arm["max_tau_ratio"] > 1.5  # slowed down, not just noise
    # The right arm was never touched: it slowed because the left arm was pushed, at once.
    assert abs(right["tau_rise_time"] - left["tau_rise_time"]) < 0.05
    assert left["max_own_error"] > 10 * right["max_own_error"]
    assert (tmp_path / "library" / "right" / "reach.json").is_file()
    assert (tmp_path / "library" / "left" / "reach.json").is_file()


def test_the_torque_contact_identifies_the_friction_and_runs_both_arms(tmp_path: Path) -> None:
    """``--contact torque`` is used, not ignored: the daemon estimates both arms' contact
    from torqueRef with the identified friction, and the push still slows both arms."""
    argv = [sys.executable, "-m", "egm_dmp.cli", "demo", "--setup", "bimanual", "--lockstep"]
    argv += ["--contact", "torque", "--no-plots", "--out", str(tmp_path)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "contact from torque" in proc.stdout
    wrench = tomllib.loads((tmp_path / "daemon.toml").read_text(encoding="utf-8"))["wrench"]
    assert wrench["source"] == "torque" and len(wrench["friction_coulomb"]) == 7
    report = json.loads(proc.stdout[proc.stdout.index("{") : proc.stdout.rindex("}") + 1])
    for arm in (report["right"], report["left"]):
        assert arm["converged"] and arm["final_position_error"] < 1e-3
        assert arm["max_tau_ratio"] > 1.5
    assert report["left"]["max_own_error"] > 10 * report["right"]["max_own_error"]
