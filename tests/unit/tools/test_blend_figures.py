"""The blend figures' metrics: on made-up telemetry with known jumps, and on the control
cycle against an ideal arm (the library of the figures, stop-and-go and blended)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from egm_dmp.config import load_config
from egm_dmp.control.cycle import ControlCycle, Feedback
from egm_dmp.control.telemetry import LAYOUT, Mode
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel
from egm_dmp.tools import blend_figures as bf

FloatArray = NDArray[np.float64]
DT = 0.004


def _made_up(
    jump_v: float, jump_a: float
) -> tuple[dict[str, FloatArray], list[FloatArray], FloatArray]:
    """Two movements of 200 cycles each along x, the second starting at row 210 with a joint
    speed step ``jump_v`` and an acceleration step ``jump_a`` on joint 0."""
    n = 420
    t = np.arange(n) * DT
    mode = np.full(n, float(Mode.RUNNING))
    mode[:10] = Mode.HOLDING
    x = np.ones(n)
    x[10:210] = np.exp(-np.arange(200) * 0.02)
    x[210:] = np.exp(-np.arange(210) * 0.02)
    acc = np.zeros((n, 7))
    acc[10:210, 0] = 1.0  # a constant 1 rad/s² in the first movement
    acc[210:, 0] = 1.0 + jump_a
    qd = np.cumsum(acc, axis=0) * DT
    qd[210:, 0] += jump_v
    ydd = np.zeros((n, 3))
    ydd[10:, 0] = 1.0
    tcp = np.zeros((n, 3))
    tcp[:, 0] = np.linspace(0.0, 0.2, n)
    goals = [np.array([0.1, 0.003, 0.0]), np.array([0.2, 0.0, 0.0])]
    series = {
        "mode": mode,
        "x": x,
        "t_robot": t,
        "qd_ref": qd,
        "ydd_r": ydd,
        "wd_r": np.zeros((n, 3)),
        "limit_ratio": np.full((n, 2), 0.5),
        "saturated": np.zeros(n),
    }
    return series, goals, tcp


def test_the_metrics_of_made_up_telemetry() -> None:
    series, goals, tcp = _made_up(jump_v=0.02, jump_a=0.1)
    m = bf.measure(series, goals, tcp, accel_limit=20.0)
    (h,) = m["handovers"]
    # The speed step plus one cycle of the new acceleration; the bound is 20 rad/s² x 4 ms.
    assert h["velocity_jump_rad_s"] == pytest.approx(0.02 + 1.1 * DT)
    assert h["velocity_jump_bound_rad_s"] == pytest.approx(0.08)
    assert m["max_velocity_jump_over_bound"] == pytest.approx((0.02 + 1.1 * DT) / 0.08)
    # The speed step reads as an acceleration step of 0.02/DT at the hand-over.
    assert h["accel_jump_rad_s2"] == pytest.approx(0.02 / DT + 0.1)
    assert h["time_s"] == pytest.approx(200 * DT)
    assert m["corner_distance_mm"] == [pytest.approx(3.0, abs=0.3)]
    # Done when the TCP stays within 1 mm of the last goal: row 418 on the 0.2 m line.
    assert m["total_time_s"] == pytest.approx((418 - 10) * DT, abs=2 * DT)
    assert m["max_speed_ratio"] == 0.5 and m["limiter_clamps"] == 0


def test_an_acceleration_step_alone_is_its_share_of_the_peak() -> None:
    series, goals, tcp = _made_up(jump_v=0.0, jump_a=0.1)
    h = bf.measure(series, goals, tcp, accel_limit=20.0)["handovers"][0]
    assert h["accel_jump_share"] == pytest.approx(0.1 / 1.0)
    assert h["accel_change_share_elsewhere"] == pytest.approx(0.0, abs=1e-9)  # constant
    assert h["velocity_jump_rad_s"] == pytest.approx(1.1 * DT)


def test_the_library_turns_90_degrees_at_each_hand_over_and_rotates_beyond_pi() -> None:
    lib = bf.library(("right", "left"))
    for arm in ("right", "left"):
        a, b, c = (lib[arm][n] for n in bf.NAMES)
        d = [p.goal_position - p.start_position for p in (a, b, c)]
        for u, v in ((d[0], d[1]), (d[1], d[2])):
            assert abs(float(u @ v)) < 1e-9 * float(np.linalg.norm(u) * np.linalg.norm(v))
        assert float(np.linalg.norm(b.rotation_start_to_goal)) > math.pi
        assert np.allclose(b.start_position, a.goal_position, atol=1e-9)


def _ideal_run(arm: str, radius: float | None) -> dict[str, object]:
    """The queue a, b, c through the control cycle against an arm that follows every
    reference, handed over as the daemon does (blended within ``radius``, or at
    convergence); the figures."""
    lib = bf.library((arm,))[arm]
    model = ArmModel(arm)
    control = ControlCycle(model, load_config(data={"wrench": {"source": "none"}}), lib["a"])
    q = np.asarray(HOME_CONFIGURATION[arm], dtype=np.float64)
    control.start_session(Feedback(q, 0.0, 0))
    queue = ["b", "c"]
    rows, tcp = [], []
    mode = Mode.HOLDING
    for tick in range(1, 6000):
        res = control.cycle(Feedback(q, tick * DT, tick), mode)
        q = res.q_ref
        rows.append(control.telemetry.copy())
        tcp.append(model.fk(q)[0])
        if tick == 10:
            mode = Mode.RUNNING
        elif mode is Mode.RUNNING and res.converged:
            mode = Mode.CONVERGED
        if mode is Mode.HOLDING:
            continue
        if queue and radius is not None and mode is Mode.RUNNING:
            if not control.blending and control.goal_distance() <= radius:
                assert control.blend_into(lib[queue[0]]) is None
                queue.pop(0)
        elif queue and mode is Mode.CONVERGED:
            control.begin(lib[queue.pop(0)])
            mode = Mode.RUNNING
        elif not queue and mode is Mode.CONVERGED:
            break
    data = np.array(rows)
    series = {}
    for name in ("mode", "x", "t_robot", "qd_ref", "ydd_r", "wd_r", "limit_ratio", "saturated"):
        block = data[:, LAYOUT.slice(name)]
        series[name] = block[:, 0] if block.shape[1] == 1 else block
    goals = [lib[n].goal_position for n in bf.NAMES]
    return bf.measure(series, goals, np.array(tcp), 20.0)


@pytest.mark.parametrize("arm", ["right", "left"])
def test_blended_hand_overs_meet_the_targets_against_an_ideal_arm(arm: str) -> None:
    stop = _ideal_run(arm, None)
    blended = _ideal_run(arm, bf.DEFAULT_RADIUS)
    assert len(stop["handovers"]) == len(blended["handovers"]) == 2  # type: ignore[arg-type]
    assert blended["max_velocity_jump_over_bound"] <= 1.0  # type: ignore[operator]
    assert blended["max_accel_jump_share"] <= bf.ACCEL_SHARE  # type: ignore[operator]
    assert blended["max_cartesian_accel_jump_share"] <= bf.ACCEL_SHARE  # type: ignore[operator]
    for d in blended["corner_distance_mm"]:  # type: ignore[attr-defined]
        assert d <= bf.DEFAULT_RADIUS * 1e3
    assert blended["total_time_s"] < 0.8 * stop["total_time_s"]  # type: ignore[operator]
    assert blended["max_speed_ratio"] <= 1.0 and blended["max_accel_ratio"] <= 1.0  # type: ignore[operator]
    # Stop-and-go starts each movement from rest: its acceleration steps at the hand-over.
    assert stop["max_accel_jump_share"] > bf.ACCEL_SHARE  # type: ignore[operator]
