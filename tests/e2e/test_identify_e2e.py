"""End to end: ``egm-dmp identify`` against ``egm-sim``, two processes over 127.0.0.1 UDP.

egm-sim's dynamic plant (rigid-body arm of the same URDF, PID servo, ABB-style reference
handling, friction ``F_v q̇ + F_c tanh(q̇ / v_s)`` with ``v_s = 0.05 rad/s``, a torque
reading that is the mean over each tick) runs in lock-step with seeded sensor noise. The
daemon's configuration is the default one: it does not know the plant's friction, nor its
``v_s`` (it fits with its own ``friction_speed_scale``, 0.005 rad/s; at the excitation's
speeds, 0.15 rad/s and faster, both tanh terms are saturated to within 0.5 %).

Checks: exit code 0 within two minutes; every joint's ``F_v`` and ``F_c`` within 10 % of
the plant's, or 0.02 in their units where that is larger; the file merges into a
configuration as its ``[wrench]`` table; the simulated arm ends where it started.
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

from egm_dmp.config import load_config
from egm_dmp.tools.processes import wait_for_bind
from sim_server.config import PlantConfig

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

TORQUE_NOISE = 0.05  # [N·m]
JOINT_NOISE = 1e-5  # [rad]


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

    data = tomllib.loads(out.read_text())
    wrench = data["wrench"]
    plant = PlantConfig()
    for name, expected in (
        ("friction_viscous", plant.viscous),
        ("friction_coulomb", plant.coulomb),
    ):
        got = np.array(wrench[name])
        want = np.array(expected)
        tolerance = np.maximum(0.1 * want, 0.02)
        assert (np.abs(got - want) <= tolerance).all(), (name, got.round(4), want)
    config = load_config(data={"daemon": {"torque_alignment": "tick_mean"}, "wrench": wrench})
    assert config.wrench.friction_viscous == tuple(wrench["friction_viscous"])

    # The simulated arm (ground truth, not the noisy reading) ends where it started.
    samples = [json.loads(line) for line in truth.read_text().splitlines()]
    q_first = np.array(samples[0]["q"])
    q_last = np.array(samples[-1]["q"])
    moved = max(np.abs(np.array(s["q"]) - q_first).max() for s in samples)
    assert 0.14 <= moved <= 0.155  # it swept ±0.15 rad (plus the servo's overshoot)
    assert np.abs(q_last - q_first).max() <= 1e-3
