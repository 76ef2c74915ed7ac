"""Lock-step simulation of the coupled loop with the paper's ideal robot.

The robot is the double integrator of the paper (``ÿ_a = ÿ_r``, ``ω̇_a = ω̇_r``,
reference ``karlsson2018convergence``), driven by the references of
:func:`egm_dmp.coupling.step` held constant over each tick (zero-order hold,
as a real robot receives them), plus an optional load disturbance added to the
accelerations (``reference/dmp.md`` §1.10). Position is integrated exactly for
a constant acceleration; orientation with the mid-tick angular velocity,
``q ← exp(dt/2 · (ω + ½ω̇ dt)) ⊗ q`` (world frame, left multiplication).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from egm_dmp import quaternion as quat
from egm_dmp.coupling import (
    CouplingGains,
    Integrator,
    LoopState,
    Measured,
    initial_state,
    step,
)
from egm_dmp.dmp import DmpParameters

FloatArray = NDArray[np.float64]

#: ``disturbance(t) -> (linear [m/s²], angular [rad/s²])`` added to the robot's acceleration.
Disturbance = Callable[[float], tuple[ArrayLike, ArrayLike]]
#: ``perturb(t, state) -> state``: called before every tick; may return a modified state.
Perturbation = Callable[[float, LoopState], LoopState]

__all__ = ["Disturbance", "Perturbation", "Rollout", "rollout"]


@dataclass(frozen=True, eq=False)
class Rollout:
    """Sampled result of :func:`rollout`, one row per tick start plus the end (K+1 rows).

    Attributes:
        t: (K+1,) [s]; x, tau_a: (K+1,).
        y_c, y_a, yd_c, v_a: (K+1, 3) [m], [m/s]; q_c, q_a: (K+1, 4) wxyz.
        w_c, w_a: (K+1, 3) [rad/s]; ydd_r, wd_r: (K+1, 3) references.
        ydd_c, wd_c: (K+1, 3) feedforward.
        d_ac, d_cg, e_p, e_o: (K+1, 3).
        final_state: LoopState at the end; final_robot: Measured at the end.
    """

    t: FloatArray
    x: FloatArray
    tau_a: FloatArray
    y_c: FloatArray
    q_c: FloatArray
    yd_c: FloatArray
    w_c: FloatArray
    y_a: FloatArray
    q_a: FloatArray
    v_a: FloatArray
    w_a: FloatArray
    ydd_r: FloatArray
    wd_r: FloatArray
    ydd_c: FloatArray
    wd_c: FloatArray
    d_ac: FloatArray
    d_cg: FloatArray
    e_p: FloatArray
    e_o: FloatArray
    final_state: LoopState
    final_robot: Measured


def rollout(
    params: DmpParameters,
    gains: CouplingGains,
    dt: float,
    duration: float,
    *,
    substeps: int = 1,
    disturbance: Disturbance | None = None,
    perturb: Perturbation | None = None,
    initial_robot: Measured | None = None,
    state: LoopState | None = None,
    integrator: Integrator = "midpoint",
) -> Rollout:
    """Simulate the coupled loop for ``duration`` [s] in ticks of ``dt`` [s].

    Args:
        params: The DMP.
        gains: Coupling and PD gains.
        dt: Tick length [s] (the EGM period is 4 ms).
        duration: Simulated time [s]; K = round(duration/dt) ticks.
        substeps: RK4 sub-steps of the DMP per tick (passed to ``step``).
        disturbance: Load disturbance on the robot's accelerations.
        perturb: Hook that may change the DMP state before each tick.
        initial_robot: Robot start; default at the DMP start, at rest.
        state: DMP start state; default :func:`egm_dmp.coupling.initial_state`.
        integrator: Passed to ``step``.
    """
    n_ticks = round(duration / dt)
    s = initial_state(params) if state is None else state
    if initial_robot is None:
        y = params.start_position.copy()
        q = params.start_orientation.copy()
        v = np.zeros(3)
        w = np.zeros(3)
    else:
        y = initial_robot.y_a.copy()
        q = initial_robot.q_a.copy()
        v = initial_robot.v_a.copy()
        w = initial_robot.w_a.copy()
    rows: dict[str, list[FloatArray | float]] = {
        k: []
        for k in (
            "t",
            "x",
            "tau_a",
            "y_c",
            "q_c",
            "yd_c",
            "w_c",
            "y_a",
            "q_a",
            "v_a",
            "w_a",
            "ydd_r",
            "wd_r",
            "ydd_c",
            "wd_c",
            "d_ac",
            "d_cg",
            "e_p",
            "e_o",
        )
    }
    for k in range(n_ticks + 1):
        if perturb is not None:
            s = perturb(s.t, s)
        measured = Measured(y_a=y, q_a=q, v_a=v, w_a=w)
        out = step(params, gains, s, measured, dt, substeps=substeps, integrator=integrator)
        for key, value in (
            ("t", s.t),
            ("x", s.x),
            ("tau_a", out.tau_a),
            ("y_c", out.y_c),
            ("q_c", out.q_c),
            ("yd_c", out.yd_c),
            ("w_c", out.w_c),
            ("y_a", y),
            ("q_a", q),
            ("v_a", v),
            ("w_a", w),
            ("ydd_r", out.ydd_r),
            ("wd_r", out.wd_r),
            ("ydd_c", out.ydd_c),
            ("wd_c", out.wd_c),
            ("d_ac", out.d_ac),
            ("d_cg", out.d_cg),
            ("e_p", s.e_p),
            ("e_o", s.e_o),
        ):
            rows[key].append(value)
        if k == n_ticks:
            break
        acc = out.ydd_r
        ang = out.wd_r
        if disturbance is not None:
            lin_d, ang_d = disturbance(s.t)
            acc = acc + np.asarray(lin_d, dtype=np.float64)
            ang = ang + np.asarray(ang_d, dtype=np.float64)
        y = y + v * dt + 0.5 * acc * dt * dt
        v = v + acc * dt
        q = quat.integrate_angular_velocity(q, w + 0.5 * ang * dt, dt)
        w = w + ang * dt
        s = out.state
    arrays = {key: np.array(value) for key, value in rows.items()}
    return Rollout(
        **arrays,
        final_state=s,
        final_robot=Measured(y_a=y, q_a=q, v_a=v, w_a=w),
    )
