"""The limit-aware time scaling's figures, measured on the bundled simulator.

``python -m egm_dmp.tools.limit_figures [--out DIR] [--json]`` runs egm-sim (real time,
250 Hz, dynamic plant, no contact) and ``egm-dmp run`` with the hand-over movement (Setup
3, 1.5π about the vertical) and joint limits that bind when it is commanded at twice its
demonstrated speed: the joint speed limit at 0.6 and the acceleration limit at 0.5 of the
peaks of an unconstrained 2x run (``binding_limits``). Three runs with these limits:

* ``1x``: the demonstrated speed (the limits do not bind; ``limits = "time_scale"``);
* ``time_scale``: 2x, ``[coupling] limits = "time_scale"``;
* ``clip``: 2x, ``[coupling] limits = "clip"``.

``--pushes`` adds Setup 2 (reaching) at 2x with its two pushes (egm-sim's ``setup2``
scenario), both modes, with limits that bind set the same way.

From each run's session log, over the movement (its first running cycle to ``SETTLE`` after
it converged): the largest distance of the measured TCP path to the densely sampled nominal
path (the DMP rolled out at 1 ms, point to segment) and the orientation angle there; the
largest angle of the measured orientation to the nominal orientation path on its own
(``orientation_path_deviation``, nearest in orientation: a second reading beside the
first, which pairs the orientation by position); the
largest limit ratios of the IK's reference (``limit_ratio``); the cycles the limiter
clamped; the completion time (to ``‖y_a − g‖ < 1 mm`` for good); τ_a/τ's peak, its value
at the end and when it came back within 10⁻³ of nominal; the final pose error. The
completion time is compared with the time-optimal one on the same joint path and limits
(``toppra``, a benchmark dependency: ``pip install egm-dmp[bench]``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from egm_dmp.config import load_config
from egm_dmp.control.cycle import ControlCycle, Feedback
from egm_dmp.control.telemetry import Mode
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline import simulator as offline
from egm_dmp.offline.setups import PUSHES, daemon_setup
from egm_dmp.robot.kinematics import ArmModel

__all__ = [
    "binding_limits",
    "figures",
    "main",
    "orientation_path_deviation",
    "path_deviation",
    "time_optimal_duration",
]

FloatArray = NDArray[np.float64]
DT = 0.004
#: Shares of the unconstrained 2x run's peaks that the limits are set to.
SPEED_SHARE = 0.6
ACCEL_SHARE = 0.5
#: The completion criterion [m].
DONE_RADIUS = 1e-3
#: How long a session goes on after its movement converged [s] (τ_a's return).
SETTLE = 8.0


def _joint_run(
    params: dmp.DmpParameters, q0: FloatArray, data: dict[str, Any], cycles: int
) -> tuple[FloatArray, FloatArray]:
    """The daemon's cycle against an arm that follows every reference: the joint
    references (n, 7) and the reference TCP positions (n, 3) of the running cycles."""
    model = ArmModel("right")
    control = ControlCycle(model, load_config(data=data), params)
    q = q0.copy()
    control.start_session(Feedback(q, 0.0, 0))
    qs, ys = [], []
    for tick in range(1, cycles + 1):
        mode = Mode.HOLDING if tick <= 50 else Mode.RUNNING
        res = control.cycle(Feedback(q, tick * DT, tick), mode)
        q = res.q_ref
        if mode is Mode.RUNNING:
            qs.append(q.copy())
            ys.append(model.fk(q)[0])
    return np.array(qs), np.array(ys)


_FREE = {"limits": {"joint_speed_scale": 1.0, "joint_accel_limit": 1e4}}


def binding_limits(params: dmp.DmpParameters, q0: FloatArray) -> tuple[float, float]:
    """``(joint_speed_scale, joint_accel_limit)`` at ``SPEED_SHARE`` and ``ACCEL_SHARE`` of
    the peaks of ``params`` run unconstrained (the speed as a share of the URDF limits)."""
    qs, _ = _joint_run(params, q0, _FREE, int(3 * params.tau / DT))
    qd = np.diff(qs, axis=0) / DT
    qdd = np.diff(qd, axis=0) / DT
    urdf = np.asarray(ArmModel("right").velocity_limit)
    speed = float(np.max(np.abs(qd) / urdf))
    return SPEED_SHARE * speed, ACCEL_SHARE * float(np.max(np.abs(qdd)))


def path_deviation(
    y: FloatArray, q: FloatArray, y_nom: FloatArray, q_nom: FloatArray
) -> tuple[float, float]:
    """The largest distance [m] of the positions ``y`` (n, 3) to the polyline ``y_nom``
    (m, 3), and the largest angle [rad] between ``q`` (n, 4) and the nominal orientation
    ``q_nom`` (m, 4) at the nearest point of that polyline."""
    worst_p = worst_o = 0.0
    seg = y_nom[1:] - y_nom[:-1]
    seg_len2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-30)
    for start in range(0, len(y), 256):
        chunk = y[start : start + 256]
        rel = chunk[:, None, :] - y_nom[None, :-1, :]
        u = np.clip(np.einsum("nij,ij->ni", rel, seg) / seg_len2, 0.0, 1.0)
        gap = rel - u[:, :, None] * seg[None, :, :]
        dist = np.linalg.norm(gap, axis=2)
        best = np.argmin(dist, axis=1)
        worst_p = max(worst_p, float(dist[np.arange(len(chunk)), best].max()))
        for k, (i, w) in enumerate(zip(best, u[np.arange(len(chunk)), best], strict=True)):
            a, b = q_nom[i], q_nom[i + 1]
            b = b if float(a @ b) >= 0.0 else -b
            mid = (1.0 - w) * a + w * b
            angle = quat.so3_angle(q[start + k], mid / np.linalg.norm(mid))
            worst_o = max(worst_o, angle)
    return worst_p, worst_o


def orientation_path_deviation(q: FloatArray, q_nom: FloatArray) -> float:
    """The largest angle [rad] of the orientations ``q`` (n, 4) to the nominal orientation
    path ``q_nom`` (m, 4), each to its nearest point of that path on its own (between
    samples along the chord, renormalised): the orientation path's counterpart of the
    position path's deviation, whatever the position there.

    :func:`path_deviation` takes the orientation at the nearest point of the *position*
    path; where the path turns the tool on the spot (the hand-over's start), many points of
    the position path are about equally near, and an arm that is on the path but late is
    paired with a point whose orientation is ahead: that reading measures its lag, not its
    distance to the path. This one does not; a pose that is on neither is on neither."""
    nom = np.array(q_nom, dtype=np.float64)
    for i in range(1, len(nom)):  # one sign along the path
        if float(nom[i] @ nom[i - 1]) < 0.0:
            nom[i] = -nom[i]
    a = nom[:-1]
    seg = nom[1:] - a
    seg_len2 = np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-30)
    worst = 0.0
    for start in range(0, len(q), 64):
        chunk = np.asarray(q[start : start + 64], dtype=np.float64)
        sign = np.where(chunk @ a.T >= 0.0, 1.0, -1.0)  # (n, m)
        aligned = sign[:, :, None] * chunk[:, None, :]
        rel = aligned - a[None, :, :]
        u = np.clip(np.einsum("nij,ij->ni", rel, seg) / seg_len2, 0.0, 1.0)
        point = a[None, :, :] + u[:, :, None] * seg[None, :, :]
        cos = np.abs(np.einsum("nij,nij->ni", aligned, point)) / np.linalg.norm(point, axis=2)
        best = np.clip(cos.max(axis=1), -1.0, 1.0)
        worst = max(worst, float((2.0 * np.arccos(best)).max()))
    return worst


def time_optimal_duration(qs: FloatArray, vmax: FloatArray, amax: float) -> float:
    """The time-optimal duration [s] along the joint path ``qs`` (n, 7) from rest to rest
    within the speed limits ``vmax`` (7,) and the acceleration limit ``amax`` (toppra)."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    steps = np.linalg.norm(np.diff(qs, axis=0), axis=1)
    keep = np.concatenate([[True], steps > 1e-9])
    qs = qs[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(qs, axis=0), axis=1))])
    path = ta.SplineInterpolator(s / s[-1], qs)
    vlim = np.stack([-vmax, vmax], axis=1)
    alim = np.tile([-amax, amax], (qs.shape[1], 1))
    instance = algo.TOPPRA(
        [constraint.JointVelocityConstraint(vlim), constraint.JointAccelerationConstraint(alim)],
        path,
        gridpoints=np.linspace(0.0, 1.0, 2001),
        parametrizer="ParametrizeConstAccel",
    )
    trajectory = instance.compute_trajectory(0.0, 0.0)
    if trajectory is None:
        raise RuntimeError("toppra found no feasible parameterisation")
    return float(trajectory.duration)


def _session_run(
    out_dir: Path,
    params: dmp.DmpParameters,
    q0: FloatArray,
    duration: float,
    limits_text: str,
    mode: str,
    scenario: str = "hold",
    name: str = "handover",
    sim_args: tuple[str, ...] = (),
) -> Any:
    """One session: hold, start the movement with τ = ``duration``, wait until it
    converged and ``SETTLE`` more; the session data."""
    from egm_dmp.record.reader import read_session
    from egm_dmp.remote.client import Client
    from egm_dmp.tools.loopback import LoopbackSession

    out_dir.mkdir(parents=True, exist_ok=True)
    key = b"limit-figures-" + b"0123456789abcdef" * 2
    key_file = out_dir / "control.key"
    key_file.write_bytes(key + b"\n")
    home = ",".join(f"{v:.12g}" for v in q0)
    session = LoopbackSession(
        out_dir,
        {"right": {name: params}},
        config=f'[wrench]\nsource = "none"\n{limits_text}[coupling]\nlimits = "{mode}"\n',
        control=f'key_file = "{key_file}"',
        sim_args=["--scenario", scenario, "--home", home, *sim_args],
    )
    with session, Client(session.control, key, timeout=0.5, retries=10) as client:
        deadline = time.monotonic() + 30.0
        while client.status("right")["arms"]["right"]["mode"] != "holding":
            if time.monotonic() > deadline:
                raise RuntimeError("the robot never came")
            time.sleep(0.01)
        time.sleep(0.3)
        client.start(name, duration=duration)
        client.wait(timeout=60.0)
        time.sleep(SETTLE)
    return read_session(session.log).telemetry["right"]


def _measure(
    arm: Any, params: dmp.DmpParameters, tau: float, y_nom: FloatArray, q_nom: FloatArray
) -> dict[str, Any]:
    """The figures of one run (module docstring); ``tau`` is the commanded τ [s]."""
    modes = arm.series("mode")
    running = np.flatnonzero((modes == Mode.RUNNING) | (modes == Mode.CONVERGED))
    rows = np.arange(running[0], running[-1] + 1)
    t = arm.series("t_robot")[rows]
    t = t - t[0]
    y = arm.series("y_a")[rows]
    q = arm.series("q_a")[rows]
    goal_p, goal_q = params.goal_position, params.goal_orientation
    dist = np.linalg.norm(y - goal_p, axis=1)
    outside = np.flatnonzero(dist >= DONE_RADIUS)
    done = float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < len(t) else 0.0
    ratio = arm.series("tau_a")[rows] / tau
    bound = arm.series("limit_bound")[rows]
    binding = np.flatnonzero(bound > 0)
    after = binding[-1] if binding.size else 0
    away = np.flatnonzero(np.abs(ratio[after:] - 1.0) >= 1e-3)
    back = 0.0  # how long after the limits last bound τ_a/τ stayed within 1e-3 of 1
    if away.size:
        last = after + int(away[-1]) + 1
        back = float(t[last] - t[after]) if last < len(t) else float("nan")
    dev_p, dev_o = path_deviation(y, q, y_nom, q_nom)
    limit = arm.series("limit_ratio")[rows]
    return {
        "path_deviation_mm": dev_p * 1e3,
        "orientation_deviation_mrad": dev_o * 1e3,
        "orientation_path_deviation_mrad": orientation_path_deviation(q, q_nom) * 1e3,
        "max_speed_ratio": float(limit[:, 0].max()),
        "max_accel_ratio": float(limit[:, 1].max()),
        "limiter_clamps": int(arm.series("saturated")[rows].sum()),
        "cycles": len(rows),
        "completion_time_s": done,
        "max_tau_ratio": float(ratio.max()),
        "final_tau_ratio": float(ratio[-1]),
        "tau_back_within_1e-3_s": back,
        "final_position_error_mm": float(dist[-1] * 1e3),
        "final_orientation_error_mrad": quat.so3_angle(q[-1], goal_q) * 1e3,
    }


def figures(out_dir: Path) -> dict[str, Any]:
    """Run the three sessions and return every figure (module docstring)."""
    setup = daemon_setup(3)
    model = ArmModel("right")
    q0 = np.asarray(setup.q_start, dtype=np.float64)
    params = setup.params.with_start(*model.fk(q0))
    fast = params.with_tau(params.tau / 2.0)
    speed_scale, accel = binding_limits(fast, q0)
    limits_text = (
        f"[limits]\njoint_speed_scale = {speed_scale:.6g}\njoint_accel_limit = {accel:.6g}\n"
    )
    # The nominal path: the DMP rolled out without a robot in the loop, 1 ms steps.
    nominal = offline.simulate(params, 3.0 * params.tau, dt=0.001, substeps=1)
    y_nom, q_nom = nominal.y_c, nominal.q_c
    runs: dict[str, Any] = {}
    for name, run_params, mode in (
        ("1x", params, "time_scale"),
        ("time_scale", fast, "time_scale"),
        ("clip", fast, "clip"),
    ):
        arm = _session_run(out_dir / name, params, q0, run_params.tau, limits_text, mode)
        runs[name] = _measure(arm, params, run_params.tau, y_nom, q_nom)
    # The time-optimal bound on the same joint path (the 1x path, cut at 1 mm).
    qs, ys = _joint_run(params, q0, _FREE, int(3 * params.tau / DT))
    inside = np.flatnonzero(np.linalg.norm(ys - params.goal_position, axis=1) < DONE_RADIUS)
    qs = qs[: int(inside[0]) + 1]
    vmax = speed_scale * np.asarray(model.velocity_limit)
    optimal = time_optimal_duration(qs, vmax, accel)
    for run in runs.values():
        run["completion_over_time_optimal"] = run["completion_time_s"] / optimal
    return {
        "limits": {
            "joint_speed_scale": speed_scale,
            "joint_accel_limit_rad_s2": accel,
            "commanded_tau_s": fast.tau,
            "demonstrated_tau_s": params.tau,
        },
        "time_optimal_s": optimal,
        "runs": runs,
    }


def push_figures(out_dir: Path, force_scale: float = 1.0) -> dict[str, Any]:
    """Setup 2 (reaching, 0.5π) commanded at 2x with limits that bind (as for the
    hand-over), on egm-sim's Setup 2 scenario (two pushes during the motion, felt through
    the measured deviation): ``time_scale`` against ``clip``. ``force_scale`` scales the
    scenario's pushes (15 N each; they displace egm-sim's arm by less than the measured
    deviation's dead band, about 2 mm, so they are not felt at 1)."""
    setup = daemon_setup(2)
    model = ArmModel("right")
    q0 = np.asarray(setup.q_start, dtype=np.float64)
    params = setup.params.with_start(*model.fk(q0))
    fast = params.with_tau(params.tau / 2.0)
    speed_scale, accel = binding_limits(fast, q0)
    limits_text = (
        f"[limits]\njoint_speed_scale = {speed_scale:.6g}\njoint_accel_limit = {accel:.6g}\n"
    )
    nominal = offline.simulate(params, 3.0 * params.tau, dt=0.001, substeps=1)
    runs: dict[str, Any] = {}
    scenario = "setup2"
    extra: tuple[str, ...] = ()
    if force_scale != 1.0:  # the same pushes, scaled, on the plain hold scenario
        scenario = "hold"
        extra = tuple(
            arg
            for push in PUSHES[2]
            for arg in (
                "--push",
                ",".join(
                    f"{v:.6g}"
                    for v in (
                        push.start,
                        push.duration,
                        *(force_scale * f for f in push.force),
                        *(force_scale * m for m in push.moment),
                        push.ramp,
                    )
                ),
            )
        )
    for mode in ("time_scale", "clip"):
        arm = _session_run(
            out_dir / f"pushes-{mode}-x{force_scale:g}",
            params,
            q0,
            fast.tau,
            limits_text,
            mode,
            scenario,
            "reach",
            extra,
        )
        runs[mode] = _measure(arm, params, fast.tau, nominal.y_c, nominal.q_c)
    return {
        "limits": {"joint_speed_scale": speed_scale, "joint_accel_limit_rad_s2": accel},
        "force_scale": force_scale,
        "runs": runs,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="session directory (default: temp)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--pushes", action="store_true", help="also Setup 2 at 2x with its two pushes"
    )
    parser.add_argument(
        "--push-scale",
        type=float,
        default=1.0,
        help="with --pushes: scale the pushes' wrenches by this (default 1: 15 N)",
    )
    args = parser.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="limit-figures-"))
    result = figures(out)
    if args.pushes:
        result["pushes"] = push_figures(out, args.push_scale)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        print()
    else:
        print(f"limits: {result['limits']}, time-optimal {result['time_optimal_s']:.3f} s")
        names = list(result["runs"])
        print("figure".ljust(34) + "".join(n.rjust(14) for n in names))
        for key in result["runs"][names[0]]:
            values = [result["runs"][n][key] for n in names]
            print(key.ljust(34) + "".join(f"{v:14.4g}" for v in values))
        if "pushes" in result:
            pushes = result["pushes"]["runs"]
            print(f"Setup 2 with pushes at 2x, limits {result['pushes']['limits']}")
            for key in pushes["time_scale"]:
                values = [pushes[n][key] for n in ("time_scale", "clip")]
                print(key.ljust(34) + "".join(f"{v:14.4g}" for v in values))
    return 0


if __name__ == "__main__":
    sys.exit(main())
