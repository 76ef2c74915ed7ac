"""End to end: ``egm-dmp identify`` against ``egm-sim``, two processes over 127.0.0.1 UDP.

egm-sim's dynamic plant (rigid-body arm of the same URDF, PID servo, ABB-style reference
handling, friction ``F_v q̇ + F_c tanh(q̇ / v_s)`` with ``v_s = 0.05 rad/s``, a torque
reading that is the mean over each tick) runs in lock-step with seeded sensor noise. The
daemon's configuration is the default one: it does not know the plant's friction, nor its
``v_s`` (it fits with its own ``friction_speed_scale``, 0.005 rad/s; at the excitation's
speeds, 0.15 rad/s and faster, both tanh terms are saturated to within 0.5 %).

Checks: exit code 0 within two minutes; every joint's ``F_v`` and ``F_c`` *as fitted*
(the file's raw lines, before a negative value would be clamped to 0) within 10 % of the
plant's plus a floor, 0.004 N·m·s/rad for ``F_v`` and 0.003 N·m for ``F_c``. For the
wrist the bound is 2-3 standard deviations of its fit over noise seeds (13 of 14 seeds
meet it, docs/friction-identification.md), for joints 1-4 about 10 %; it is far less than
the smallest friction, 0.02, so a joint identified as 0 fails, and so does a fit off by
more than about 30 % on any joint (the former excitation failed 9 of the 14 seeds); the file
merges into a configuration as its ``[wrench]`` table; every joint swept its planned
range, and the simulated arm ends where it started.
"""

from __future__ import annotations

import json
import signal
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from processes import Process, egm_dmp, egm_sim, free_udp_port

from egm_dmp.commands.identify import RAW_FIT_PREFIX
from egm_dmp.config import load_config
from egm_dmp.control.excitation import ExcitationConfig
from egm_dmp.tools.processes import wait_for_bind
from sim_server.config import PlantConfig

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

TORQUE_NOISE = 0.05  # [N·m]
JOINT_NOISE = 1e-5  # [rad]
RELATIVE = 0.1
FLOOR = {"friction_viscous": 0.004, "friction_coulomb": 0.003}  # [N·m·s/rad], [N·m]


def test_identify_recovers_the_simulated_friction(tmp_path: Path) -> None:
    port = free_udp_port()
    out = tmp_path / "friction.toml"
    truth = tmp_path / "truth.jsonl"
    start = time.monotonic()
    ident = Process(egm_dmp("identify", "--port", str(port), "--arm", "right", "-o", str(out)))
    sim: Process | None = None
    try:
        wait_for_bind(ident.popen, [port])
        sim = Process(
            egm_sim(
                "--sensor",
                f"127.0.0.1:{port}",
                "--lockstep",
                "--reply-timeout",
                "0.5",
                "--torque-noise",
                str(TORQUE_NOISE),
                "--joint-noise",
                str(JOINT_NOISE),
                "--truth-log",
                str(truth),
            )
        )
        code = ident.finish(timeout=150.0)
        elapsed = time.monotonic() - start
        sim.signal(signal.SIGTERM)
        assert sim.finish(timeout=30.0) == 0
    finally:
        ident.kill()
        if sim is not None:
            sim.kill()
    report = "\n".join(ident.stderr_lines)
    print(report)
    print(f"wall time {elapsed:.1f} s")
    assert code == 0, report
    assert elapsed < 120.0

    text = out.read_text()
    data = tomllib.loads(text)
    wrench = data["wrench"]
    raw = tomllib.loads(
        "\n".join(
            line.removeprefix(RAW_FIT_PREFIX)
            for line in text.splitlines()
            if line.startswith(RAW_FIT_PREFIX)
        )
    )
    plant = PlantConfig()
    for name, expected in (
        ("friction_viscous", plant.viscous),
        ("friction_coulomb", plant.coulomb),
    ):
        got = np.array(raw[name])
        want = np.array(expected)
        error = got - want
        print(name, "error [%]", (100.0 * error / want).round(1))
        assert (np.abs(error) <= RELATIVE * want + FLOOR[name]).all(), (name, got.round(4), want)
        # The [wrench] table is the fit, clamped to >= 0 (none is negative here).
        assert wrench[name] == pytest.approx(np.maximum(got, 0.0).tolist(), abs=1e-6)
    config = load_config(data={"daemon": {"torque_alignment": "tick_mean"}, "wrench": wrench})
    assert config.wrench.friction_viscous == tuple(wrench["friction_viscous"])

    # The simulated arm (ground truth, not the noisy reading) swept each joint's planned
    # range (±0.15 rad, the wrist ±0.45 rad, plus the servo's overshoot) and ends where it
    # started.
    q = np.array([json.loads(line)["q"] for line in truth.read_text().splitlines()])
    moved = np.abs(q - q[0]).max(axis=0)
    excitation = ExcitationConfig()
    planned = excitation.amplitude * np.array(excitation.joint_scale)
    assert (moved >= 0.95 * planned).all() and (moved <= 1.04 * planned).all(), moved
    assert np.abs(q[-1] - q[0]).max() <= 1e-3
