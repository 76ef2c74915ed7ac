"""Blended hand-overs: the next DMP starts from the current pose, velocity and acceleration.

A queue with a blend radius (``egm-dmp ctl queue A B --blend``) starts the next movement as
soon as the running one is within the radius of its goal, without waiting for it to
converge. ``docs/blending.md`` derives what this module does; in short, at the hand-over:

* **Pose and velocity carried over.** The new DMP is re-anchored at the running DMP's
  coupled pose ``(y_c, q_c)`` and its velocity states take the coupled twist ``(ẏ_c, ω_c)``:
  ``z = τ_a ẏ_c`` and ``ω_z = τ_a ω_c`` (``τ_a`` of the new DMP at its start). The filtered
  errors ``e_p``, ``e_o`` are carried over too. Only the trajectory generator changes: the
  PD's error, the error filter and with it τ_a (and a τ_a shared with the other arm) go on
  as they were. The joint reference integrates accelerations, so its speed cannot jump.
* **Acceleration carried over: a virtual goal.** With those states, the new DMP's own
  acceleration at x = 1 generally differs from the running one's (its damping ``−α_z z``
  alone does not match). The spring is therefore anchored at a *virtual goal* ``r`` chosen
  so that the reference acceleration ``ÿ_r`` (PD plus feedforward) of the first cycle is
  the one the running DMP would have given in that cycle ``ÿ⁻``: in position
  ``α_z β_z (r − y) = τ_a² ÿ⁻ + α_z z − f(1)`` (plus the PD and τ̇_a terms, which are the
  same for both), solved by Newton steps on the DMP step itself (exact in position; the
  orientation's spring acts through the left Jacobian of the exponential map,
  :func:`blended_start`).
* **The virtual goal returns to the real one.** The offset ``r − g`` (and the rotation from
  the goal to the virtual orientation) then decays as ``(1 + s) e^{−s}``, ``s = t/T``, with
  ``T = BLEND_TIME``: a critically damped second-order return whose slope is zero at the
  hand-over, so the acceleration changes by only ``½ (Δt/T)²`` of the offset's share in the
  first cycle and smoothly afterwards (:class:`BlendOffset`).

The joint speed and acceleration limits stay with the time scaling
(``egm_dmp.control.timescale``, reset at the hand-over as at any start) and the limiter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import coupling
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.coupling import _left_jacobian_inverse
from egm_dmp.dmp.primitive import DmpParameters

__all__ = [
    "BLEND_TIME",
    "DEFAULT_RADIUS",
    "MAX_OFFSET",
    "MAX_RADIUS",
    "ORIENTATION_LEVER",
    "BlendOffset",
    "BlendStart",
    "blended_start",
    "check_radius",
    "pose_distance",
]

FloatArray = NDArray[np.float64]

#: The blend radius when none is given [m].
DEFAULT_RADIUS = 0.005
#: The largest blend radius accepted [m].
MAX_RADIUS = 0.1
#: The lever [m] an orientation error counts at in the distance to the goal: an angle θ
#: counts as ``ORIENTATION_LEVER · θ`` (a point 10 cm from tool0 moves by that much).
ORIENTATION_LEVER = 0.1
#: Time constant T of the virtual goal's return to the real one [s].
BLEND_TIME = 0.1
#: The largest virtual-goal offset accepted [m, rad]: beyond it the carried state is not one
#: the next DMP can start from (the hand-over falls back to stop-and-go).
MAX_OFFSET = (0.25, 1.0)
#: Newton steps for the virtual goal, and the residual acceleration they aim at [m/s², rad/s²].
_ITERATIONS = 12
_RESIDUAL = 1e-9
#: Where the offset counts as gone (its share φ times its size, in m or ORIENTATION_LEVER rad).
_DONE = 1e-9


def check_radius(radius: float) -> str | None:
    """Why ``radius`` [m] is not a blend radius (None: it is one, ``0 < r ≤ MAX_RADIUS``)."""
    if isinstance(radius, bool) or not isinstance(radius, int | float):
        return f"the blend radius must be a number [m], got {radius!r}"
    if not math.isfinite(radius) or radius <= 0.0 or radius > MAX_RADIUS:
        return f"the blend radius must be in (0, {MAX_RADIUS}] m, got {radius!r}"
    return None


def pose_distance(
    y: FloatArray, q: FloatArray, goal_position: FloatArray, goal_orientation: FloatArray
) -> float:
    """``max(‖y − g‖, ORIENTATION_LEVER · angle(q, q_g))`` [m]: the blend radius's measure."""
    d = float(np.linalg.norm(np.asarray(y) - np.asarray(goal_position)))
    return max(d, ORIENTATION_LEVER * quat.so3_angle(q, goal_orientation))


class BlendOffset:
    """The virtual goal's offset from the real one, returning as ``(1 + s) e^{−s}``.

    Args:
        position: ``r − g`` at the hand-over (3,) [m].
        rotation: ``d(q_r ⊗ q̄_g)`` at the hand-over (3,) [rad].
        time_constant: T [s] (> 0).
    """

    def __init__(
        self, position: FloatArray, rotation: FloatArray, time_constant: float = BLEND_TIME
    ) -> None:
        self.position = np.array(position, dtype=np.float64)
        self.rotation = np.array(rotation, dtype=np.float64)
        self.time_constant = float(time_constant)
        self.elapsed = 0.0
        self._size = max(
            float(np.linalg.norm(self.position)),
            ORIENTATION_LEVER * float(np.linalg.norm(self.rotation)),
        )

    def share(self, t: float) -> float:
        """φ(t) = (1 + t/T) e^{−t/T}: 1 at the hand-over, slope 0 there."""
        s = t / self.time_constant
        return (1.0 + s) * math.exp(-s)

    @property
    def done(self) -> bool:
        """Whether what is left of the offset is negligible."""
        return self.share(self.elapsed) * self._size < _DONE

    def goal(
        self, goal_position: FloatArray, goal_orientation: FloatArray, dt: float
    ) -> tuple[FloatArray, FloatArray]:
        """The virtual goal now (around the real ``goal_*``), then advance by ``dt`` [s]."""
        phi = self.share(self.elapsed)
        self.elapsed += dt
        p = np.asarray(goal_position, dtype=np.float64) + phi * self.position
        q = quat.multiply(quat.exp_difference(phi * self.rotation), goal_orientation)
        return p, q


@dataclass(frozen=True)
class BlendStart:
    """A blended start (:func:`blended_start`).

    Attributes:
        params: The next DMP re-anchored at the pose, its goal the virtual one (the forcing
            term's scale that of the real goal).
        state: Its state at the hand-over (x = 1, the carried velocity, e = 0).
        offset: The virtual goal against the real one.
        residual: What is left of the acceleration mismatch ``(m/s², rad/s²)``.
        tau_a: τ_a of the first cycle [s].
    """

    params: DmpParameters
    state: coupling.LoopState
    offset: BlendOffset
    residual: tuple[float, float]
    tau_a: float


def blended_start(
    params: DmpParameters,
    gains: coupling.CouplingGains,
    pose: tuple[FloatArray, FloatArray],
    twist: FloatArray,
    accel: FloatArray,
    *,
    tau_extra: float = 0.0,
    tau_extra_rate: float = 0.0,
    errors: tuple[FloatArray, FloatArray] | None = None,
    measured: coupling.Measured | None = None,
    dt: float = 0.004,
    substeps: int = 1,
    time_constant: float = BLEND_TIME,
) -> BlendStart | None:
    """The next DMP ``params`` started from the coupled ``pose`` ``(y, q)`` and ``twist``
    ``[v; ω]`` (6,), its first reference acceleration ``accel`` ``[ÿ; ω̇]`` (6,) (module
    docstring).

    ``tau_extra``, ``tau_extra_rate`` are the τ_a term and its rate the first cycle will
    pass to :func:`egm_dmp.dmp.coupling.step`; ``errors`` the filtered errors ``(e_p, e_o)``
    carried over (default zero): with them τ_a, and so a τ_a shared with the other arm,
    stays continuous across the hand-over; ``measured`` the robot state the first cycle's PD
    will close on (default: at ``pose`` with ``twist``, the PD silent). None when no virtual
    goal within :data:`MAX_OFFSET` gives the acceleration (the start is not one the DMP can
    take).
    """
    y, q = np.asarray(pose[0], dtype=np.float64), np.asarray(pose[1], dtype=np.float64)
    twist = np.asarray(twist, dtype=np.float64)
    accel = np.asarray(accel, dtype=np.float64)
    if not (np.all(np.isfinite(twist)) and np.all(np.isfinite(accel))):
        return None
    run = params.with_start(y, q)
    q_c = run.start_orientation  # sign-aligned with the DMP's start
    z3 = np.zeros(3)
    e_p, e_o = (z3, z3) if errors is None else (np.asarray(errors[0]), np.asarray(errors[1]))
    coupled = gains.k_c * float(e_p @ e_p) + gains.k_c_o * float(e_o @ e_o)
    tau_a = run.tau * (1.0 + coupled + tau_extra)
    omega_z = tau_a * twist[3:]
    goal_p = run.goal_position
    goal_q = run.goal_orientation
    state0 = coupling.LoopState(
        t=0.0,
        x=1.0,
        y_c=y.copy(),
        z=tau_a * twist[:3],
        q_c=q_c.copy(),
        omega_z=omega_z,
        e_p=np.array(e_p, dtype=np.float64),
        e_o=np.array(e_o, dtype=np.float64),
        eps_c=quat.difference(q_c, goal_q),
        eta=omega_z.copy(),
    )
    if measured is None:
        measured = coupling.Measured(y.copy(), q_c.copy(), twist[:3].copy(), twist[3:].copy())
    log_linear = run.orientation_form == "log_linear"
    gain = run.alpha_z * run.beta_z
    r_p = goal_p.copy()
    eps = quat.difference(q_c, goal_q)  # d(q_c ⊗ q̄_r), starting at the real goal
    r_q = goal_q
    residual = (math.inf, math.inf)
    moved, state = run, state0
    for _ in range(_ITERATIONS):
        r_q = quat.multiply(quat.exp_difference(-eps), q_c)  # d(q_c ⊗ q̄_r) = ε
        if float(r_q @ goal_q) < 0.0:
            r_q = -r_q
        moved, state = coupling.retarget(run, state0, r_p, r_q)
        out = coupling.step(
            moved, gains, state, measured, dt, substeps=substeps,
            tau_extra=tau_extra, tau_extra_rate=tau_extra_rate,
        )  # fmt: skip
        dp = accel[:3] - out.ydd_r
        do = accel[3:] - out.wd_r
        residual = (float(np.linalg.norm(dp)), float(np.linalg.norm(do)))
        if not all(math.isfinite(r) for r in residual):
            return None
        if max(residual) < _RESIDUAL:
            break
        k = out.tau_a * out.tau_a / gain
        r_p = r_p + k * dp  # ∂ÿ/∂r = α_z β_z/τ_a²: exact in one step
        if log_linear:
            e = eps.tolist()
            d = do.tolist()
            # ω̇ ≈ J(ε) ε̈ and ∂ε̈/∂ε = −α_z β_z/τ_a²: a Newton step (η follows ε)
            newton = _left_jacobian_inverse((e[0], e[1], e[2]), (d[0], d[1], d[2]))
            eps = eps - k * np.asarray(newton)
        else:
            eps = eps - k * do
    if max(residual) > 1e-6:
        return None
    off_p = r_p - goal_p
    off_q = quat.difference(r_q, goal_q)
    if float(np.linalg.norm(off_p)) > MAX_OFFSET[0] or float(np.linalg.norm(off_q)) > MAX_OFFSET[1]:
        return None
    offset = BlendOffset(off_p, off_q, time_constant)
    return BlendStart(moved, state, offset, residual, tau_a)
