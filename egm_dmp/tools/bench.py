"""Benchmark: learning time, coupled step time and reproduction accuracy.

Everything runs on the synthetic demonstrations of
:func:`egm_dmp.offline.demos.synthetic_demo` (1000 samples over 4 s) with 50 basis
functions. When movement_primitives is importable (it is
*not* a dependency) the same demonstration goes through its ``CartesianDMP`` in the
same run and the ratios ours/theirs are reported.

Timings are medians over repeated runs with ``time.perf_counter_ns``; the step
time is the per-call distribution of :func:`egm_dmp.dmp.coupling.step` inside the
offline closed loop (robot integration not timed).

Reproduction is measured twice: the DMP alone (an open-loop rollout, no
coupling), and the closed loop with the ideal robot at the EGM period. The
latter includes the temporal coupling's reaction to the robot's zero-order-hold
lag and to the measured pose being held within a tick.
"""

from __future__ import annotations

import importlib
import math
import os
import platform
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import coupling
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline import simulator as offline
from egm_dmp.offline.demos import resample_pose, synthetic_demo

FloatArray = NDArray[np.float64]

__all__ = [
    "FIGURE_COMMANDS",
    "ROTATIONS",
    "format_report",
    "machine_info",
    "run_benchmark",
]

#: Total rotations of the reproduction table [rad].
ROTATIONS: tuple[float, ...] = (
    0.5 * math.pi,
    0.9 * math.pi,
    1.2 * math.pi,
    1.5 * math.pi,
    1.9 * math.pi,
)

#: The command lines that produce the paper-style figures.
FIGURE_COMMANDS: tuple[str, ...] = (
    "egm-dmp simulate --setup 1 --out out/setup1",
    "egm-dmp simulate --setup 2 --out out/setup2",
    "egm-dmp simulate --setup 3 --out out/setup3",
)


def machine_info() -> dict[str, Any]:
    """Platform, CPU count, Python and NumPy versions."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
    }


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    samples = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        fn()
        samples.append((time.perf_counter_ns() - start) * 1e-9)
    return statistics.median(samples)


def _step_times(params: dmp.DmpParameters, n_steps: int, substeps: int, dt: float) -> FloatArray:
    """Per-call time of coupling.step [s] in the closed loop, with two pushes."""
    gains = coupling.CouplingGains()
    state = coupling.initial_state(params)
    robot = offline.robot_at(params.start_position, params.start_orientation)
    pushes = (
        offline.LoadDisturbance(1.0, 0.2, np.array([0.0, 2.0, 0.0]), np.array([0.0, 0.0, 3.0])),
        offline.LoadDisturbance(3.0, 0.2, np.array([0.0, 0.0, 2.0]), np.array([3.0, 0.0, 0.0])),
    )
    times = np.empty(n_steps)
    for k in range(n_steps):
        measured = robot.measured()
        start = time.perf_counter_ns()
        out = coupling.step(params, gains, state, measured, dt, substeps=substeps)
        times[k] = (time.perf_counter_ns() - start) * 1e-9
        robot = offline.advance_robot(robot, out.ydd_r, out.wd_r, k * dt, dt, 4, pushes)
        state = out.state
    return times


def _errors(
    t_d: FloatArray, p_d: FloatArray, q_d: FloatArray, t: FloatArray, p: FloatArray, q: FloatArray
) -> tuple[float, float]:
    """Max position error [m] and max SO(3) angle [rad] of (t, p, q) against the demo."""
    mask = t <= t_d[-1] + 1e-12
    p_ref, q_ref = resample_pose(t[mask], t_d, p_d, q_d)
    pos = np.linalg.norm(p[mask] - p_ref, axis=1)
    rot = [quat.so3_angle(a, b) for a, b in zip(q[mask], q_ref, strict=True)]
    return float(np.max(pos)), float(np.max(rot))


def _open_loop(
    params: dmp.DmpParameters, duration: float, dt: float = 0.004, substeps: int = 4
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The DMP alone, as an open-loop rollout (movement_primitives' ``open_loop``).

    The robot is placed at the coupled pose each tick and the coupling is
    switched off (k_c = 0), so τ_a = τ exactly. (With coupling on, the pose
    held over a tick would show up as a phantom error of half a tick of motion
    in e; see the module docstring.) Returns (t, y_c, q_c).
    """
    gains = coupling.CouplingGains(k_c=0.0, k_c_o=0.0)
    state = coupling.initial_state(params)
    n = round(duration / dt) + 1
    t, y, q = np.empty(n), np.empty((n, 3)), np.empty((n, 4))
    for k in range(n):
        t[k], y[k], q[k] = state.t, state.y_c, state.q_c
        out = coupling.step(
            params, gains, state, coupling.measured_at(params, state, gains), dt, substeps=substeps
        )
        state = out.state
    return t - t[0], y, q


def _ours(repeats: int, n_steps: int) -> dict[str, Any]:
    t, p, q = synthetic_demo(1.5 * math.pi)
    learn_s = _median_time(lambda: dmp.learn(t, p, q, n_basis=50), repeats)
    params = dmp.learn(t, p, q, n_basis=50)
    steps = {}
    for substeps in (1, 4):
        times = _step_times(params, n_steps, substeps, 0.004)
        steps[f"substeps_{substeps}"] = {
            "median_s": float(np.median(times)),
            "p99_s": float(np.percentile(times, 99)),
        }
    errors = {}
    for rotation in ROTATIONS:
        t_d, p_d, q_d = synthetic_demo(rotation)
        prm = dmp.learn(t_d, p_d, q_d, n_basis=50)
        pos, rot = _errors(t_d, p_d, q_d, *_open_loop(prm, float(t_d[-1])))
        lwr = dmp.learn(t_d, p_d, q_d, n_basis=50, method="lwr")
        pos_lwr, rot_lwr = _errors(t_d, p_d, q_d, *_open_loop(lwr, float(t_d[-1])))
        series = offline.simulate(prm, float(t_d[-1]))
        pos_cl, rot_cl = _errors(t_d, p_d, q_d, series.t, series.y_a, series.q_a)
        errors[f"{rotation / math.pi:.1f}pi"] = {
            "max_pos_m": pos,
            "max_rot_rad": rot,
            "lwr_max_pos_m": pos_lwr,
            "lwr_max_rot_rad": rot_lwr,
            "closed_loop_max_pos_m": pos_cl,
            "closed_loop_max_rot_rad": rot_cl,
            "closed_loop_max_tau_ratio": float(np.max(series.tau_a) / series.tau),
        }
    return {"learn_s": learn_s, "step": steps, "reproduction": errors}


def _movement_primitives(repeats: int, n_steps: int) -> dict[str, Any] | None:
    try:
        mp_dmp = importlib.import_module("movement_primitives.dmp")
    except ImportError:
        return None
    cartesian_dmp = mp_dmp.CartesianDMP
    t, p, q = synthetic_demo(1.5 * math.pi)
    y = np.hstack([p, q])

    def make() -> Any:
        return cartesian_dmp(execution_time=t[-1], dt=t[1] - t[0], n_weights_per_dim=50)

    def learn() -> Any:
        model = make()
        model.imitate(t, y)
        return model

    learn_s = _median_time(learn, repeats)
    stepper = cartesian_dmp(execution_time=t[-1], dt=0.004, n_weights_per_dim=50)
    stepper.imitate(t, y)
    stepper.reset()
    last_y, last_yd = y[0].copy(), np.zeros(6)
    times = np.empty(n_steps)
    for k in range(n_steps):
        start = time.perf_counter_ns()
        last_y, last_yd = stepper.step(last_y, last_yd)
        times[k] = (time.perf_counter_ns() - start) * 1e-9
    errors = {}
    for rotation in ROTATIONS:
        t_d, p_d, q_d = synthetic_demo(rotation)
        model = cartesian_dmp(execution_time=t_d[-1], dt=t_d[1] - t_d[0], n_weights_per_dim=50)
        model.imitate(t_d, np.hstack([p_d, q_d]))
        t_out, y_out = model.open_loop()
        pos, rot = _errors(
            t_d, p_d, q_d, np.asarray(t_out), np.asarray(y_out)[:, :3], np.asarray(y_out)[:, 3:]
        )
        errors[f"{rotation / math.pi:.1f}pi"] = {"max_pos_m": pos, "max_rot_rad": rot}
    version = getattr(importlib.import_module("movement_primitives"), "__version__", "?")
    return {
        "version": version,
        "learn_s": learn_s,
        "step": {"median_s": float(np.median(times)), "p99_s": float(np.percentile(times, 99))},
        "step_calls": n_steps,
        "reproduction": errors,
    }


def run_benchmark(
    *, repeats: int = 21, n_steps: int = 10_000, mp_steps: int = 1000, compare: bool = True
) -> dict[str, Any]:
    """Run the whole benchmark and return the results as plain data.

    Args:
        repeats: Repetitions of each learning measurement (median reported).
        n_steps: Closed-loop steps timed for our step.
        mp_steps: ``step()`` calls timed for movement_primitives.
        compare: Whether to run movement_primitives when it is importable.

    Returns:
        ``{"machine", "ours", "movement_primitives" (None if unavailable),
        "ratios", "figure_commands"}``; times in seconds, errors in m / rad.
    """
    with warnings.catch_warnings():
        # 1.9π triggers the learner's large-rotation warning, which is the point.
        warnings.simplefilter("ignore", UserWarning)
        ours = _ours(repeats, n_steps)
        theirs = _movement_primitives(max(3, repeats // 3), mp_steps) if compare else None
    status = "compared" if theirs is not None else ("skipped" if not compare else "not installed")
    ratios: dict[str, Any] | None = None
    if theirs is not None:
        ratios = {
            "learn": ours["learn_s"] / theirs["learn_s"],
            "step_median_substeps_4": ours["step"]["substeps_4"]["median_s"]
            / theirs["step"]["median_s"],
            "reproduction": {
                key: {
                    "pos": ours["reproduction"][key]["max_pos_m"] / v["max_pos_m"],
                    "rot": ours["reproduction"][key]["max_rot_rad"] / v["max_rot_rad"],
                }
                for key, v in theirs["reproduction"].items()
            },
        }
    return {
        "machine": machine_info(),
        "ours": ours,
        "movement_primitives": theirs,
        "movement_primitives_status": status,
        "ratios": ratios,
        "figure_commands": list(FIGURE_COMMANDS),
    }


def format_report(result: dict[str, Any]) -> str:
    """Human-readable text of :func:`run_benchmark`'s result."""
    m = result["machine"]
    ours = result["ours"]
    lines = [
        f"machine: {m['platform']}, {m['cpu_count']} CPUs, "
        f"python {m['python']}, numpy {m['numpy']}",
        "synthetic demo: 1000 samples over 4 s, 50 basis functions",
        f"learn (1.5π demo): {ours['learn_s'] * 1e3:.2f} ms median  (target <= 5 ms)",
    ]
    for key, s in ours["step"].items():
        lines.append(
            f"coupled step, dt 4 ms, {key.replace('_', ' ')}: median {s['median_s'] * 1e6:.1f} µs, "
            f"p99 {s['p99_s'] * 1e6:.1f} µs  (target median <= 30 µs)"
        )
    lines.append(
        "reproduction vs demo, max pos / max SO(3) angle: DMP alone (robot at the coupled pose,"
        " dt 4 ms, 1 ms substeps), ridge fit (default) | the same with the paper's LWR fit |"
        " closed loop with the ideal robot (y_a, q_a; 4 ms ZOH), ridge"
    )
    for key, e in ours["reproduction"].items():
        lines.append(
            f"  {key:>6}: {e['max_pos_m'] * 1e3:8.4f} mm  {e['max_rot_rad']:.2e} rad | "
            f"{e['lwr_max_pos_m'] * 1e3:6.3f} mm  {e['lwr_max_rot_rad']:.2e} rad | "
            f"{e['closed_loop_max_pos_m'] * 1e3:6.3f} mm  {e['closed_loop_max_rot_rad']:.2e} rad"
            f"  (max tau_a/tau {e['closed_loop_max_tau_ratio']:.3f})"
        )
    theirs = result["movement_primitives"]
    if theirs is None:
        lines.append(f"movement_primitives {result['movement_primitives_status']}")
    else:
        ratios = result["ratios"]
        lines.append(f"movement_primitives {theirs['version']} CartesianDMP (same demo):")
        lines.append(
            f"  imitate: {theirs['learn_s'] * 1e3:.1f} ms median; "
            f"ours/theirs = {ratios['learn']:.3f}"
        )
        lines.append(
            f"  step (dt 4 ms, int_dt 1 ms, {theirs['step_calls']} calls): median "
            f"{theirs['step']['median_s'] * 1e6:.1f} µs, "
            f"p99 {theirs['step']['p99_s'] * 1e6:.1f} µs; "
            f"ours (4 substeps)/theirs = {ratios['step_median_substeps_4']:.3f}"
        )
        for key, e in theirs["reproduction"].items():
            r = ratios["reproduction"][key]
            lines.append(
                f"  {key:>6}: {e['max_pos_m'] * 1e3:8.4f} mm  {e['max_rot_rad']:.2e} rad   "
                f"ours/theirs: pos {r['pos']:.3f}, rot {r['rot']:.3f}"
            )
    lines.append("figures: " + "; ".join(result["figure_commands"]))
    return "\n".join(lines)
