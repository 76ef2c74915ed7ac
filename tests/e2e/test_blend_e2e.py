"""Blended queues against the real daemon and egm-sim (real time, dynamic plant).

One run of :func:`egm_dmp.tools.blend_figures.figures`: ``queue a b c`` (90 degree turns at
the hand-overs, 1.1π of rotation in ``b``) stop-and-go and blended, on one arm, on both
arms sharing τ_a, and on one arm with an acceleration limit that the time scaling has to
keep. The physical targets are asserted without margins; only the timing
comparison (blended faster than stop-and-go) is what a loaded machine could blur, and the
margin there is wide. Then ``egm-dmp ctl queue --blend`` as a process: bad radii refused
with a typed one-line reason, and a stop during a blend braking within the limits.
"""

from __future__ import annotations

import math
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from processes import REPO, egm_dmp

from egm_dmp.record.reader import read_session
from egm_dmp.remote.client import Client
from egm_dmp.tools import blend_figures as bf
from egm_dmp.tools.loopback import LoopbackSession

pytestmark = pytest.mark.timeout(900)
KEY = b"blend e2e key 0123456789abcdef"


@pytest.fixture(scope="module")
def measured(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out: Path = tmp_path_factory.mktemp("blend")
    return bf.figures(out)


def _arms(run: dict[str, Any]) -> list[dict[str, Any]]:
    return [v for k, v in run.items() if k in ("right", "left")]


@pytest.mark.parametrize("label", ["one_arm", "two_arms", "one_arm_limited"])
def test_blended_hand_overs_meet_the_targets(measured: dict[str, Any], label: str) -> None:
    blended = measured[label]["blended"]
    arms = _arms(blended)
    assert len(arms) == (2 if label == "two_arms" else 1)
    assert all(n == 2 for n in blended["blends"].values())
    assert all(not f for f in blended["blend_fallbacks"].values())
    for arm in arms:
        assert len(arm["handovers"]) == 2
        assert arm["max_velocity_jump_over_bound"] <= 1.0
        assert arm["max_accel_jump_share"] <= bf.ACCEL_SHARE
        assert arm["max_cartesian_accel_jump_share"] <= bf.ACCEL_SHARE
        for d in arm["corner_distance_mm"]:
            assert d <= measured["radius_mm"]
        assert arm["max_speed_ratio"] <= 1.0 and arm["max_accel_ratio"] <= 1.0
        assert arm["limiter_clamps"] == 0


@pytest.mark.parametrize("label", ["one_arm", "two_arms", "one_arm_limited"])
def test_blended_is_faster_than_stop_and_go(measured: dict[str, Any], label: str) -> None:
    for arm in _arms(measured[label]["blended"]):
        assert math.isfinite(arm["total_time_s"])
        assert arm["time_saved_share"] > 0.2


@pytest.mark.parametrize("label", ["one_arm", "two_arms", "one_arm_limited"])
def test_stop_and_go_stops_at_each_hand_over(measured: dict[str, Any], label: str) -> None:
    stop = measured[label]["stop_and_go"]
    assert all(n == 0 for n in stop["blends"].values())
    for arm in _arms(stop):
        assert len(arm["handovers"]) == 2
        for h in arm["handovers"]:  # from rest: no speed to carry
            assert h["velocity_jump_rad_s"] < 0.01


def ctl(address: str, key_file: Path, *args: str) -> subprocess.CompletedProcess[str]:
    argv = egm_dmp("ctl", "--daemon", address, "--key", str(key_file), *args)
    return subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=30)


def test_ctl_queue_blend_refuses_bad_radii_and_a_stop_brakes_during_a_blend(
    tmp_path: Path,
) -> None:
    key_file = tmp_path / "control.key"
    key_file.write_bytes(KEY + b"\n")
    lib = bf.library(("right",))
    session = LoopbackSession(
        tmp_path, lib, config='[wrench]\nsource = "none"\n', control=f'key_file = "{key_file}"'
    )
    with session, Client(session.control, KEY, timeout=0.5, retries=10) as client:
        deadline = time.monotonic() + 60.0
        while client.status("right")["arms"]["right"]["mode"] != "holding":
            assert time.monotonic() < deadline, "the robot never came"
            time.sleep(0.01)
        for radius in ("-0.001", "nan", "1e9"):
            proc = ctl(session.control, key_file, "queue", "a", "b", "--blend", radius)
            assert proc.returncode == 1, proc.stderr
            assert proc.stderr.startswith("egm-dmp ctl: refused: bad_value: ")
            assert "blend radius" in proc.stderr and proc.stderr.count("\n") == 1
        assert client.status("right")["arms"]["right"]["dmp"] == ""  # nothing started
        proc = ctl(session.control, key_file, "queue", "a", "b", "c", "--blend")
        assert proc.returncode == 0, proc.stderr
        # Stop right after the first blended hand-over, while b carries a's speed.
        deadline = time.monotonic() + 30.0
        while client.status("right")["arms"]["right"]["dmp"] != "b":
            assert time.monotonic() < deadline, "no hand-over"
            time.sleep(0.005)
        time.sleep(0.1)
        answer = client.stop("right")
        assert answer["arms"]["right"]["mode"] == "braking"
        assert answer["arms"]["right"]["queue"] == []
        client.wait("right", timeout=30.0)
    summary = session.summary or {}
    assert summary["control"]["blends"] == {"right": 1}
    arm = read_session(session.log).telemetry["right"]
    _, rows = np.unique(arm.series("cycle"), return_index=True)
    qd = arm.series("qd_ref")[np.sort(rows)]
    t = arm.series("t_robot")[np.sort(rows)]
    dt = np.diff(t)
    dt = np.where(dt > 0, dt, bf.DT)
    accel = np.abs(np.diff(qd, axis=0)).max(axis=1) / dt
    assert float(np.abs(qd).max()) > 0.05  # it moved
    # limits.joint_accel_limit; 1e-3 for the robot clock's rounding of the period (as the
    # command channel's stop figure)
    assert float(accel.max()) <= 20.0 * (1.0 + 1e-3)
    assert float(np.abs(qd[-5:]).max()) < 1e-9  # and rests
