"""Joint friction from constant-speed motion: a per-joint linear least-squares fit (pure).

The contact estimator (:mod:`egm_dmp.robot.wrench`) subtracts a friction allowance
``τ̂_f = F_v q̇ + F_c tanh(q̇ / v_s)`` from the motor torques. This module identifies
``F_v`` and ``F_c`` of each joint from torque readings taken while the arm moves at a few
constant speeds in both directions (:mod:`egm_dmp.control.excitation` plans such a
motion). Per joint ``j`` the model is::

    τ_meas,j − τ_model,j(q, q̇, q̈) = F_v,j q̇_j + F_c,j tanh(q̇_j / v_s) + c_j + s_j (q_j − q̄_j)

with ``τ_model = M(q) q̈ + C(q, q̇) q̇ + g(q)`` the rigid-body inverse dynamics of the arm
model (:meth:`ArmModel.rnea`), ``c_j`` a constant offset (a torque-sensor bias or a
gravity-model error; it is reported, not used by the estimator) and ``s_j`` the slope of
that error along the sweep (``q̄_j`` the mean position of the samples; fitted, not
reported). A robot's gravity differs from its model's by an amount that varies with the
pose; the samples of a pass towards +q lie higher in the sweep than those of the pass
back (each window's start is left out), so without ``s_j`` part of that variation, growing
with the speed, would read as viscous friction (10 % heavier links put ``F_v`` of joint 1
17 % off). ``v_s`` is not fitted: it is the estimator's ``friction_speed_scale``, and the
speeds should be well above it.

Only samples inside constant-speed windows enter the fit (``window ≥ 0``), so the
inertia model, which is the least certain part of a robot description, hardly matters
(``q̈ ≈ 0``; a measured ``q̈`` can be passed but defaults to zero). Within a window the
joint speed is replaced by the window's mean: a finite-difference speed carries the
position noise divided by the period, and noise in a regressor would bias ``F_v``
towards zero; the mean over a window is the chord ``Δq / Δt``, whose noise averages out.

Quality figures per joint:

* ``rms_residual``: RMS of the per-sample residual [N·m] (torque noise plus misfit);
* ``uncertainty``: twice the standard error of the fitted friction torque at the fastest
  window speed [N·m], from the scatter of block means (blocks of ``block`` consecutive
  samples within a window, so that correlated noise is not counted as independent).

A joint is *identified* when it has windows in both directions at two or more distinct
speeds and its ``uncertainty`` is within ``max(relative_tolerance · |τ̂_f(v_max)|,
absolute_tolerance)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from egm_dmp.errors import ConfigError
from egm_dmp.robot.kinematics import ArmModel

__all__ = [
    "FrictionFit",
    "FrictionSamples",
    "JointFriction",
    "fit_friction",
    "samples_from_stream",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Window speeds closer than this fraction count as the same speed (identifiability).
_SAME_SPEED = 0.1


@dataclass(frozen=True)
class FrictionSamples:
    """Torque readings and the joint state they pair with, chain order.

    Attributes:
        q: Positions at which the model is evaluated (N, 7) [rad].
        qd: Joint speeds (N, 7) [rad/s] (e.g. finite differences).
        tau: Measured motor torques (N, 7) [N·m].
        window: Constant-speed window of each joint at each sample (N, 7), -1 outside.
            Samples with the same label for joint ``j`` belong to one window.
        qdd: Joint accelerations (N, 7) [rad/s²], or None for zero (constant speed).
    """

    q: FloatArray
    qd: FloatArray
    tau: FloatArray
    window: IntArray
    qdd: FloatArray | None = None

    def __post_init__(self) -> None:
        n = len(self.q)
        for name in ("q", "qd", "tau", "window") + (("qdd",) if self.qdd is not None else ()):
            arr = np.asarray(getattr(self, name))
            if arr.shape != (n, 7):
                raise ConfigError(f"samples.{name}", arr.shape, f"must have shape ({n}, 7)")
            if name != "window" and not np.isfinite(arr).all():
                raise ConfigError(f"samples.{name}", "non-finite", "must be finite")


@dataclass(frozen=True)
class JointFriction:
    """The fit of one joint.

    Attributes:
        viscous: ``F_v`` [N·m·s/rad] as fitted (may be negative).
        coulomb: ``F_c`` [N·m] as fitted (may be negative).
        offset: ``c`` [N·m].
        rms_residual: RMS of the per-sample residual [N·m].
        uncertainty: Twice the standard error of ``τ̂_f`` at ``speed_max`` [N·m]
            (``inf`` when it cannot be estimated).
        samples: Samples used.
        windows: Windows used.
        speed_min: Smallest ``|q̇|`` of a window [rad/s] (0 without windows).
        speed_max: Largest ``|q̇|`` of a window [rad/s] (0 without windows).
        identified: Whether the fit is usable (module docstring).
        reason: Why not, or ``""``.
    """

    viscous: float
    coulomb: float
    offset: float
    rms_residual: float
    uncertainty: float
    samples: int
    windows: int
    speed_min: float
    speed_max: float
    identified: bool
    reason: str = ""


@dataclass(frozen=True)
class FrictionFit:
    """The fit of all seven joints, chain order.

    Attributes:
        joints: One :class:`JointFriction` per joint.
        speed_scale: The ``v_s`` used [rad/s].
    """

    joints: tuple[JointFriction, ...]
    speed_scale: float

    @property
    def identified(self) -> bool:
        """Whether every joint was identified."""
        return all(j.identified for j in self.joints)

    def clamped(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[str, ...]]:
        """``(F_v, F_c, notes)``: the values clamped to ≥ 0, as the estimator requires, and
        one note per clamped value (``"joint 3 F_c -0.0123 -> 0"``)."""
        viscous: list[float] = []
        coulomb: list[float] = []
        notes: list[str] = []
        for i, joint in enumerate(self.joints):
            for name, value, out in (
                ("F_v", joint.viscous, viscous),
                ("F_c", joint.coulomb, coulomb),
            ):
                if value < 0.0:
                    notes.append(f"joint {i + 1} {name} {value:.4g} -> 0")
                out.append(max(value, 0.0))
        return tuple(viscous), tuple(coulomb), tuple(notes)


def samples_from_stream(
    t: FloatArray,
    q: FloatArray,
    tau: FloatArray,
    window: IntArray,
    *,
    tick_mean: bool,
) -> FrictionSamples:
    """Pair a stream of readings for :func:`fit_friction`.

    Sample ``k ≥ 1`` gets the finite-difference speed ``(q_k − q_{k−1}) / (t_k − t_{k−1})``,
    the speed at the middle of the tick. A torque that is the mean over the tick
    (``tick_mean``) is paired with the mid-tick position ``(q_k + q_{k−1}) / 2``; a reading
    of the end of the tick with ``q_k``. The first sample has no speed and is dropped.

    Args:
        t: Robot clock (N,) [s], strictly increasing.
        q: Measured positions (N, 7) [rad].
        tau: Torque readings (N, 7) [N·m].
        window: Window labels (N, 7) (see :class:`FrictionSamples`).
        tick_mean: Whether a reading is the mean over its tick.

    Raises:
        ConfigError: Shapes differ, or the clock does not increase.
    """
    t_arr = np.asarray(t, dtype=np.float64)
    q_arr = np.asarray(q, dtype=np.float64)
    if t_arr.ndim != 1 or len(t_arr) < 2 or q_arr.shape != (len(t_arr), 7):
        raise ConfigError("samples.t", t_arr.shape, "need N >= 2 times and (N, 7) positions")
    dt = np.diff(t_arr)
    if not (dt > 0.0).all():
        raise ConfigError("samples.t", "not increasing", "the clock must increase strictly")
    qd = np.diff(q_arr, axis=0) / dt[:, None]
    q_model = 0.5 * (q_arr[1:] + q_arr[:-1]) if tick_mean else q_arr[1:]
    return FrictionSamples(
        q=q_model,
        qd=qd,
        tau=np.asarray(tau, dtype=np.float64)[1:],
        window=np.asarray(window, dtype=np.int64)[1:],
    )


def _window_speeds(samples: FrictionSamples) -> FloatArray:
    """Per sample and joint: the window's mean speed inside a window, else the sample's."""
    speed = np.array(samples.qd, dtype=np.float64)
    for j in range(7):
        labels = samples.window[:, j]
        for label in np.unique(labels[labels >= 0]):
            rows = labels == label
            speed[rows, j] = samples.qd[rows, j].mean()
    return speed


def _block_means(
    labels: IntArray, x: FloatArray, y: FloatArray, block: int
) -> tuple[FloatArray, FloatArray]:
    """Means of ``x`` rows and ``y`` over blocks of ``block`` consecutive samples per window
    (a short tail joins the previous block)."""
    xs, ys = [], []
    for label in np.unique(labels):
        rows = np.flatnonzero(labels == label)
        count = max(1, len(rows) // block)
        for chunk in np.array_split(rows, count):
            xs.append(x[chunk].mean(axis=0))
            ys.append(y[chunk].mean())
    return np.array(xs), np.array(ys)


def _distinct_speeds(speeds: list[float]) -> int:
    distinct: list[float] = []
    for v in sorted(speeds):
        if not distinct or v > distinct[-1] * (1.0 + _SAME_SPEED):
            distinct.append(v)
    return len(distinct)


def _fit_joint(
    labels: IntArray,
    speed: FloatArray,
    position: FloatArray,
    y: FloatArray,
    speed_scale: float,
    block: int,
    relative_tolerance: float,
    absolute_tolerance: float,
) -> JointFriction:
    n = len(y)
    if n == 0:
        return JointFriction(0.0, 0.0, 0.0, 0.0, math.inf, 0, 0, 0.0, 0.0, False, "no window")
    window_ids = np.unique(labels)
    window_speed = [float(speed[labels == w][0]) for w in window_ids]
    magnitudes = [abs(v) for v in window_speed]
    v_min, v_max = min(magnitudes), max(magnitudes)
    both_ways = any(v > 0.0 for v in window_speed) and any(v < 0.0 for v in window_speed)
    if not both_ways or _distinct_speeds(magnitudes) < 2:
        reason = "needs windows in both directions at two or more distinct speeds"
        return JointFriction(
            0.0, 0.0, 0.0, 0.0, math.inf, n, len(window_ids), v_min, v_max, False, reason
        )
    x = np.column_stack(
        (speed, np.tanh(speed / speed_scale), np.ones(n), position - position.mean())
    )
    params, *_ = np.linalg.lstsq(x, y, rcond=None)
    viscous, coulomb, offset = (float(p) for p in params[:3])
    residual = y - x @ params
    rms = math.sqrt(float(residual @ residual) / n)
    grad = np.array([v_max, math.tanh(v_max / speed_scale)])
    xb, yb = _block_means(labels, x, y, block)
    dof = len(yb) - x.shape[1]
    gram = xb.T @ xb
    uncertainty = math.inf
    if dof >= 1 and np.linalg.cond(gram) < 1e12:
        rb = yb - xb @ params
        cov = float(rb @ rb) / dof * np.linalg.inv(gram)
        uncertainty = 2.0 * math.sqrt(max(float(grad @ cov[:2, :2] @ grad), 0.0))
    tolerance = max(relative_tolerance * abs(float(grad @ params[:2])), absolute_tolerance)
    ok = uncertainty <= tolerance
    reason = "" if ok else f"too noisy: uncertainty {uncertainty:.3g} N·m > {tolerance:.3g} N·m"
    return JointFriction(
        viscous, coulomb, offset, rms, uncertainty, n, len(window_ids), v_min, v_max, ok, reason
    )


def fit_friction(
    model: ArmModel,
    samples: FrictionSamples,
    speed_scale: float,
    *,
    block: int = 25,
    relative_tolerance: float = 0.1,
    absolute_tolerance: float = 0.01,
) -> FrictionFit:
    """Fit ``F_v``, ``F_c`` and an offset per joint (module docstring).

    Args:
        model: The arm's rigid-body model (inverse dynamics, chain order).
        samples: Readings with window labels.
        speed_scale: ``v_s`` of the tanh Coulomb term [rad/s], > 0.
        block: Samples per block for the uncertainty (100 ms at 4 ms), ≥ 1.
        relative_tolerance: Largest accepted uncertainty as a fraction of the friction
            torque at the fastest window speed.
        absolute_tolerance: Accepted uncertainty whatever the friction [N·m].

    Raises:
        ConfigError: Invalid ``speed_scale``, ``block`` or tolerances.
        ModelError: The model failed.
    """
    if not (math.isfinite(speed_scale) and speed_scale > 0.0):
        raise ConfigError("wrench.friction_speed_scale", speed_scale, "must be finite and > 0")
    if block < 1:
        raise ConfigError("block", block, "must be >= 1")
    for name, value in (
        ("relative_tolerance", relative_tolerance),
        ("absolute_tolerance", absolute_tolerance),
    ):
        if not (math.isfinite(value) and value >= 0.0):
            raise ConfigError(name, value, "must be finite and >= 0")
    labelled = (samples.window >= 0).any(axis=1)
    speed = _window_speeds(samples)
    tau_model = np.zeros((len(samples.q), 7))
    zero = np.zeros(7)
    for i in np.flatnonzero(labelled):
        qdd = zero if samples.qdd is None else samples.qdd[i]
        tau_model[i] = model.rnea(samples.q[i], speed[i], qdd)
    joints = []
    for j in range(7):
        rows = samples.window[:, j] >= 0
        joints.append(
            _fit_joint(
                samples.window[rows, j],
                speed[rows, j],
                samples.q[rows, j],
                samples.tau[rows, j] - tau_model[rows, j],
                speed_scale,
                block,
                relative_tolerance,
                absolute_tolerance,
            )
        )
    return FrictionFit(tuple(joints), float(speed_scale))
