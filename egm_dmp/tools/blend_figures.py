"""Blended queues against stop-and-go, measured on the bundled simulator.

``python -m egm_dmp.tools.blend_figures [--out DIR] [--radius M] [--json]`` runs egm-sim (real
time, 250 Hz, dynamic plant, no contact) and ``egm-dmp run`` with a library of three
movements per arm (:func:`library`), each from the end of the one before with a 90 degree
turn of the path at each hand-over, the second rotating the tool by 1.1π about the vertical:

* ``a``: 6 cm forward (+x), the orientation kept;
* ``b``: 6 cm up (+z), turning by 1.1π (the left arm: −1.1π, mirrored);
* ``c``: 6 cm back (−x).

Six sessions, each ``queue a b c`` from the default start configuration:
``one_arm/stop_and_go`` and ``one_arm/blended`` (the right arm), ``two_arms/stop_and_go``
and ``two_arms/blended`` (both arms, ``daemon.shared_tau = true``, ``--arm both``), and
``one_arm_limited/...``: the right arm with a joint acceleration limit the queue would
exceed (:data:`LIMITED`), which the time scaling keeps.

From each arm's session log (:func:`measure`), over the queue (its first running cycle until
the measured TCP stays within :data:`DONE_RADIUS` of the last goal):

* ``velocity_jump_rad_s``: at each hand-over (the first cycle of the next movement), the
  largest change of a joint speed reference over that cycle, with the bound
  ``joint_accel_limit`` × that cycle's period;
* ``accel_jump_share``: the largest change of a joint's reference acceleration at the
  hand-over, as a share of the smaller of the two segments' peak joint acceleration (the
  target is 5 %); the same for the Cartesian reference accelerations
  (``cartesian_accel_jump_share``, ``‖Δÿ_r‖`` and ``‖Δω̇_r‖`` against the larger of the two
  segments' peak ``‖ÿ_r‖``, ``‖ω̇_r‖``: a segment that does not rotate has no angular peak);
  beside it ``accel_change_share_elsewhere``, the largest one-cycle change of a joint
  acceleration within either segment away from its ends, as a share of that segment's peak;
* ``corner_distance_mm``: the smallest distance of the measured TCP path to each
  intermediate goal (against the blend radius);
* ``total_time_s``: the whole queue; ``time_saved_s`` and ``time_saved_share`` of the blended
  run against stop-and-go;
* the largest limit ratios of the reference (``limit_ratio``: 1 is the limit) and the cycles
  the limiter clamped.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from egm_dmp.control.blend import DEFAULT_RADIUS
from egm_dmp.control.telemetry import Mode
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline.demos import min_jerk
from egm_dmp.offline.setups import mirror_demo
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

__all__ = ["NAMES", "figures", "library", "main", "measure", "run_queue", "segments"]

FloatArray = NDArray[np.float64]
DT = 0.004
#: The three movements, in queue order.
NAMES = ("a", "b", "c")
#: Each movement's displacement [m], rotation about the vertical [rad] and duration [s].
MOVES: tuple[tuple[tuple[float, float, float], float, float], ...] = (
    ((0.06, 0.0, 0.0), 0.0, 2.5),
    ((0.0, 0.0, 0.06), 1.1 * math.pi, 2.5),
    ((-0.06, 0.0, 0.0), 0.0, 2.5),
)
#: The queue counts as done once the measured TCP stays this close to the last goal [m].
DONE_RADIUS = 1e-3
#: The accepted acceleration jump at a hand-over, as a share of the segment's peak.
ACCEL_SHARE = 0.05
#: The limits of ``one_arm_limited``: a joint acceleration limit of a tenth of the default,
#: below the queue's peak (about 3.3 rad/s² in ``b``), so that the time scaling binds.
LIMITED = "[limits]\njoint_accel_limit = 2.0\n"
#: A hand-over: the phase rises by more than this from one cycle to the next.
_PHASE_RISE = 0.5


def _demos(arm: str) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
    """The right arm's three demonstrations from its start pose (the left arm's mirrored)."""
    model = ArmModel("right")
    y, q = model.fk(np.asarray(HOME_CONFIGURATION["right"], dtype=np.float64))
    z_axis = np.array([0.0, 0.0, 1.0])
    out = []
    for displacement, rotation, duration in MOVES:
        t = np.linspace(0.0, duration, 251)
        s = min_jerk(t, duration)
        p = y + np.outer(s, displacement)
        qs = quat.make_continuous(
            np.array([quat.multiply(quat.from_axis_angle(z_axis, rotation * v), q) for v in s])
        )
        demo = (t, p, qs) if arm == "right" else mirror_demo(t, p, qs)
        out.append(demo)
        y, q = p[-1].copy(), qs[-1].copy()
    if arm == "left":  # mirrored from the right arm's start: start at the left arm's own
        y_l, q_l = ArmModel("left").fk(np.asarray(HOME_CONFIGURATION["left"], dtype=np.float64))
        shift = y_l - out[0][1][0]
        out = [(t, p + shift, qs) for t, p, qs in out]
        del q_l
    return out


def library(arms: Sequence[str] = ("right",)) -> dict[str, dict[str, dmp.DmpParameters]]:
    """The movements ``a``, ``b``, ``c`` of each arm (module docstring)."""
    return {
        arm: {
            name: dmp.learn(*demo, n_basis=30)
            for name, demo in zip(NAMES, _demos(arm), strict=True)
        }
        for arm in arms
    }


def segments(phase: FloatArray) -> list[int]:
    """The rows where a movement begins (the phase rises back towards 1)."""
    rise = np.flatnonzero(np.diff(phase) > _PHASE_RISE) + 1
    return [int(i) for i in rise]


def _peak(values: FloatArray) -> float:
    return float(np.abs(values).max()) if values.size else 0.0


def _smooth_change(qdd: FloatArray, begin: int, end: int) -> float:
    """The largest one-cycle change of a joint acceleration over rows ``begin + 3`` to
    ``end − 3`` as a share of the segment's peak (``qdd[k − 1]``: row k's acceleration)."""
    seg = qdd[max(begin, 1) - 1 : end - 1]
    peak = _peak(seg)
    inner = seg[2:-2]
    if peak == 0.0 or len(inner) < 2:
        return 0.0
    return float(np.abs(np.diff(inner, axis=0)).max()) / peak


def measure(
    series: Mapping[str, FloatArray],
    goals: Sequence[FloatArray],
    tcp: FloatArray,
    accel_limit: float,
) -> dict[str, Any]:
    """The figures of one arm's queue (module docstring).

    Args:
        series: The arm's telemetry over the session, by field (``mode``, ``x``, ``t_robot``,
            ``qd_ref``, ``ydd_r``, ``wd_r``, ``limit_ratio``, ``saturated``), one row per
            cycle.
        goals: The goal position (3,) of each movement, in queue order [m].
        tcp: The measured TCP position of each row (n, 3) [m].
        accel_limit: ``limits.joint_accel_limit`` [rad/s²].
    """
    modes = np.asarray(series["mode"])
    moving = np.flatnonzero((modes == Mode.RUNNING) | (modes == Mode.CONVERGED))
    if moving.size == 0:
        raise ValueError("the arm never ran")
    first = int(moving[0])
    t = np.asarray(series["t_robot"], dtype=np.float64)
    qd = np.asarray(series["qd_ref"], dtype=np.float64)
    dt = np.diff(t)
    dt = np.where(dt > 0.0, dt, DT)
    qdd = np.diff(qd, axis=0) / dt[:, None]  # row k+1's acceleration, over (k, k+1]
    ydd = np.asarray(series["ydd_r"], dtype=np.float64)
    wdd = np.asarray(series["wd_r"], dtype=np.float64)
    last_goal = np.asarray(goals[-1], dtype=np.float64)
    far = np.flatnonzero(np.linalg.norm(tcp - last_goal, axis=1) >= DONE_RADIUS)
    done = int(far[-1]) + 1 if far.size else first
    starts = [s for s in segments(np.asarray(series["x"])) if first < s <= done]
    bounds = [first, *starts, done]
    switches = []
    for j, s in enumerate(starts):
        before = slice(bounds[j], s)
        after = slice(s, bounds[j + 2])
        # qdd[k - 1] is row k's acceleration: the new movement's first is qdd[s - 1].
        seg_before = qdd[max(bounds[j], 1) - 1 : s - 1]
        seg_after = qdd[s - 1 : bounds[j + 2] - 1]
        peak = min(_peak(seg_before), _peak(seg_after))
        jump = _peak(qdd[s - 1] - qdd[s - 2])
        # For comparison: the largest one-cycle change of a joint acceleration within each of
        # the two segments, away from their ends, on that segment's peak (a smooth
        # movement's jerk x one cycle).
        elsewhere = max(_smooth_change(qdd, bounds[j], s), _smooth_change(qdd, s, bounds[j + 2]))
        c_peak_p = max(_peak(np.linalg.norm(ydd[before], axis=1)),
                       _peak(np.linalg.norm(ydd[after], axis=1)))  # fmt: skip
        c_peak_o = max(_peak(np.linalg.norm(wdd[before], axis=1)),
                       _peak(np.linalg.norm(wdd[after], axis=1)))  # fmt: skip
        c_jump_p = float(np.linalg.norm(ydd[s] - ydd[s - 1]))
        c_jump_o = float(np.linalg.norm(wdd[s] - wdd[s - 1]))
        switches.append(
            {
                "velocity_jump_rad_s": _peak(qd[s] - qd[s - 1]),
                "velocity_jump_bound_rad_s": accel_limit * float(dt[s - 1]),
                "accel_jump_rad_s2": jump,
                "segment_peak_accel_rad_s2": peak,
                "accel_jump_share": jump / peak if peak > 0.0 else math.inf,
                "accel_change_share_elsewhere": elsewhere,
                "cartesian_accel_jump_share": max(
                    c_jump_p / c_peak_p if c_peak_p > 0.0 else 0.0,
                    c_jump_o / c_peak_o if c_peak_o > 0.0 else 0.0,
                ),
                "time_s": float(t[s] - t[first]),
            }
        )
    corners = []
    for goal in goals[:-1]:
        d = np.linalg.norm(tcp[first:done] - np.asarray(goal), axis=1)
        corners.append(float(d.min()) * 1e3 if d.size else math.nan)
    limit = np.asarray(series["limit_ratio"], dtype=np.float64)[first:done]
    return {
        "handovers": switches,
        "max_velocity_jump_over_bound": max(
            (s["velocity_jump_rad_s"] / s["velocity_jump_bound_rad_s"] for s in switches),
            default=0.0,
        ),
        "max_accel_jump_share": max((s["accel_jump_share"] for s in switches), default=0.0),
        "max_cartesian_accel_jump_share": max(
            (s["cartesian_accel_jump_share"] for s in switches), default=0.0
        ),
        "corner_distance_mm": corners,
        "total_time_s": float(t[done] - t[first]) if done < len(t) else math.nan,
        "max_speed_ratio": float(limit[:, 0].max()) if limit.size else 0.0,
        "max_accel_ratio": float(limit[:, 1].max()) if limit.size else 0.0,
        "limiter_clamps": int(np.asarray(series["saturated"])[first:done].sum()),
    }


_FIELDS = ("mode", "x", "t_robot", "qd_ref", "ydd_r", "wd_r", "limit_ratio", "saturated")


def _rows(arm: Any) -> NDArray[np.intp]:
    """One row per cycle (a batched reply repeats its cycle)."""
    _, index = np.unique(arm.series("cycle"), return_index=True)
    return np.sort(index)


def run_queue(
    out_dir: Path,
    lib: Mapping[str, Mapping[str, dmp.DmpParameters]],
    blend: float | None,
    shared: bool,
    limits: str = "",
) -> dict[str, Any]:
    """One session: ``queue a b c`` on every arm of ``lib`` (``limits``: a ``[limits]``
    table for the daemon, or empty); each arm's figures."""
    from egm_dmp.config import load_config
    from egm_dmp.record.reader import read_session
    from egm_dmp.remote.client import Client
    from egm_dmp.tools.loopback import LoopbackSession

    out_dir.mkdir(parents=True, exist_ok=True)
    key = b"blend-figures-" + b"0123456789abcdef" * 2
    key_file = out_dir / "control.key"
    key_file.write_bytes(key + b"\n")
    arms = tuple(lib)
    config = '[wrench]\nsource = "none"\n'
    if shared:
        config += "[daemon]\nshared_tau = true\n"
    config += limits
    session = LoopbackSession(out_dir, lib, config=config, control=f'key_file = "{key_file}"')
    which = arms[0] if len(arms) == 1 else "both"
    with session, Client(session.control, key, timeout=0.5, retries=10) as client:
        deadline = time.monotonic() + 60.0
        while any(a["mode"] != "holding" for a in client.status("both")["arms"].values()) or len(
            client.status("both")["arms"]
        ) < len(arms):
            if time.monotonic() > deadline:
                raise RuntimeError("the robot never came")
            time.sleep(0.01)
        time.sleep(0.3)
        client.queue(list(NAMES), arm=which, blend=blend)
        for arm in arms:
            client.wait(arm, timeout=120.0)
        time.sleep(0.5)
    accel = load_config(out_dir / "daemon.toml").limits.joint_accel_limit
    data = read_session(session.log)
    out: dict[str, Any] = {}
    for arm in arms:
        telemetry = data.telemetry[arm]
        rows = _rows(telemetry)
        series = {name: telemetry.series(name)[rows] for name in _FIELDS}
        model = ArmModel("left" if arm == "left" else "right")
        tcp = np.array([model.fk(q)[0] for q in telemetry.series("q_meas")[rows]])
        goals = [lib[arm][n].goal_position for n in NAMES]
        out[arm] = measure(series, goals, tcp, accel)
    summary = session.summary or {}
    control = summary.get("control", {})
    out["blends"] = control.get("blends", {})
    out["blend_fallbacks"] = control.get("blend_fallbacks", {})
    out["log"] = str(session.log)
    return out


def _saved(stop: Mapping[str, Any], blended: Mapping[str, Any], arms: Sequence[str]) -> None:
    for arm in arms:
        t0, t1 = stop[arm]["total_time_s"], blended[arm]["total_time_s"]
        blended[arm]["time_saved_s"] = t0 - t1
        blended[arm]["time_saved_share"] = (t0 - t1) / t0


def figures(out_dir: Path, radius: float = DEFAULT_RADIUS) -> dict[str, Any]:
    """Run the six sessions and return every figure (module docstring)."""
    out: dict[str, Any] = {"radius_mm": radius * 1e3, "accel_share_target": ACCEL_SHARE}
    runs: tuple[tuple[str, tuple[str, ...], bool, str], ...] = (
        ("one_arm", ("right",), False, ""),
        ("two_arms", ("right", "left"), True, ""),
        ("one_arm_limited", ("right",), False, LIMITED),
    )
    for label, arms, shared, limits in runs:
        lib = library(arms)
        stop = run_queue(out_dir / label / "stop_and_go", lib, None, shared, limits)
        blended = run_queue(out_dir / label / "blended", lib, radius, shared, limits)
        _saved(stop, blended, arms)
        out[label] = {"stop_and_go": stop, "blended": blended}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m egm_dmp.tools.blend_figures")
    parser.add_argument("--out", type=Path, default=None, help="session directory (default: temp)")
    parser.add_argument("--radius", type=float, default=DEFAULT_RADIUS, help="blend radius [m]")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    out_dir = args.out or Path(tempfile.mkdtemp(prefix="egm-dmp-blend-"))
    result = figures(out_dir, args.radius)
    command = "python -m egm_dmp.tools.blend_figures " + " ".join(argv or sys.argv[1:])
    result["command"] = command.strip()
    if args.json:
        print(json.dumps(result, indent=2, default=float))
    else:
        for section, values in result.items():
            print(f"{section}: {json.dumps(values, default=float)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
