"""Acceleration-level inverse kinematics for one redundant 7-dof YuMi arm.

The Cartesian DMP produces a reference acceleration of the TCP (tool0),
``ẍ_r = [ÿ_r; ω̇_r]`` in world-aligned axes (``yumi_body``). EGM wants joint
position and speed references. One cycle of :func:`ik_step` maps the first to
the second:

    q̈  = J#(ẍ_r − J̇q̇) + (I − J#J) q̈₀                                  (1)
    J# = J_sᵀ (J_s J_sᵀ + λ² I₆)⁻¹ S,   J_s = S J,   S = diag(1, 1, 1, L, L, L)
    λ² = λ_max² (1 − (σ_min/ε)²)  if σ_min < ε, else 0                   (2)
    q̈₀ = K_p (q_pref − q) − K_d q̇ − k_H ∇H(q)                           (3)
    q̇_r ← q̇_r + q̈ T,   q_r ← q_r + q̇_r T   (semi-implicit Euler)       (4)

- ``S`` scales the rotational rows by a characteristic length ``L`` so that
  the singular values of ``J_s`` are in metres and ``ε``, ``λ`` are unit
  consistent.
- (2) is the variable damping of Chiaverini, Siciliano and Egeland (1994):
  zero away from singularities, so the task is then realised exactly; near
  them the gain per singular direction σ/(σ² + λ(σ)²) is bounded by
  ``max(1/ε, 1/(2 λ_max))`` (1/ε with the defaults).
- The projector uses the same damped inverse. When λ = 0 it is the exact
  null-space projector ``I − J⁺J``; when λ > 0 its leakage into the task,
  ``λ² (J_s J_sᵀ + λ²)⁻¹ S J q̈₀``, is bounded and the arm is near a
  singularity anyway.
- (3) is a posture PD plus the gradient of Liégeois' joint-range criterion
  ``H = 1/(2n) Σ ((q_i − q̄_i)/(q_max,i − q_min,i))²``, ``q̄`` the mid-range.
- J, J̇q̇ and q̈₀ are evaluated at the internal reference state ``(q_r, q̇_r)``,
  never at the measured state, so EGM's servo lag stays out of the integrator.
  The caller closes the Cartesian loop (the DMP's feedback, or a small
  ``K_P e + K_D ė`` added to ``ẍ_r``).
- After (4), ``q̇_r`` is scaled by one common ratio so that every joint is
  within ``speed_scale`` × its speed limit (direction preserved), then ``q_r``
  is kept within the position limits minus ``limit_margin``; a joint stopped
  at a limit gets zero speed. Either event sets ``saturated``.

Cost: the eigenvalues of the 6×6 ``J_s J_sᵀ`` give σ_min and one Cholesky
factorisation of ``J_s J_sᵀ + λ² I`` gives the damped inverse. By default everything
after the task terms runs as one compiled kernel (:data:`egm_dmp.robot.compiled.IK`);
the code below is its reference (``EGM_DMP_KERNELS=reference``), with both
factorisations through Eigen (eigenpy, which ships with Pinocchio and has less per-call
overhead than numpy.linalg) and the per-joint clamps on Python floats, which beats
numpy ufuncs on seven values. ``scripts/bench_choices.py`` compares those choices and
``scripts/bench_cycle.py`` times the whole step; figures are in ``docs/benchmarks.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import eigenpy  # ships with pin
import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import jit
from egm_dmp.errors import ConfigError, SafetyLimitExceeded
from egm_dmp.robot import compiled
from egm_dmp.robot.kinematics import ArmModel

__all__ = ["IkConfig", "IkResult", "JointReference", "ik_constants", "ik_step"]

FloatArray = NDArray[np.float64]

_ROT = slice(3, 6)
_EIGENVALUES_ONLY = eigenpy.DecompositionOptions.EigenvaluesOnly
_SUCCESS = eigenpy.ComputationInfo.Success
_EYE6 = np.eye(6)
_EYE6.setflags(write=False)


@dataclass(frozen=True)
class IkConfig:
    """Parameters of the acceleration-level IK.

    Attributes:
        damping_max: ``λ_max``, damping at an exact singularity [m/s²-consistent, i.e. m].
        singular_threshold: ``ε``, σ_min below which damping starts [m].
        characteristic_length: ``L``, scale of the rotational rows [m].
        posture_gain: ``K_p`` of the null-space posture PD [1/s²].
        posture_damping: ``K_d`` of the null-space posture PD [1/s].
        limit_gain: ``k_H``, gain on Liégeois' joint-range gradient [rad²/s²].
        limit_margin: Distance kept from each position limit [rad].
        speed_scale: Fraction of the URDF speed limits allowed, in (0, 1].
    """

    damping_max: float = 0.05
    singular_threshold: float = 0.05
    characteristic_length: float = 0.2
    posture_gain: float = 1.0
    posture_damping: float = 2.0
    limit_gain: float = 50.0
    limit_margin: float = 0.05
    speed_scale: float = 1.0

    def __post_init__(self) -> None:
        positive = ("damping_max", "singular_threshold", "characteristic_length")
        non_negative = ("posture_gain", "posture_damping", "limit_gain", "limit_margin")
        for name in (*positive, *non_negative, "speed_scale"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise ConfigError(f"ik.{name}", value, "must be a number")
            if not math.isfinite(value):
                raise ConfigError(f"ik.{name}", value, "must be finite")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"ik.{name}", getattr(self, name), "must be > 0")
        for name in non_negative:
            if getattr(self, name) < 0.0:
                raise ConfigError(f"ik.{name}", getattr(self, name), "must be >= 0")
        if not 0.0 < self.speed_scale <= 1.0:
            raise ConfigError("ik.speed_scale", self.speed_scale, "must be in (0, 1]")
        if self.limit_margin >= 0.5:
            raise ConfigError("ik.limit_margin", self.limit_margin, "must be < 0.5 rad")


@dataclass(frozen=True)
class JointReference:
    """Joint position and speed references, chain order.

    Attributes:
        q: Positions (7,) [rad].
        qd: Speeds (7,) [rad/s].
    """

    q: FloatArray
    qd: FloatArray

    @staticmethod
    def at_rest(q: FloatArray) -> JointReference:
        """A reference standing still at ``q`` (7,) [rad]."""
        return JointReference(np.array(q, dtype=np.float64), np.zeros(7))


@dataclass(frozen=True)
class IkResult:
    """Outcome of one IK cycle.

    Attributes:
        ref: The new joint reference, within the limits.
        qdd: Joint acceleration of Eq. (1), before the clamps (7,) [rad/s²].
        saturated: A speed or position clamp was active this cycle.
        sigma_min: Smallest singular value of the scaled Jacobian ``S J`` at the
            previous reference [m] (per unit joint speed).
        damping: ``λ`` used this cycle [m].
    """

    ref: JointReference
    qdd: FloatArray
    saturated: bool
    sigma_min: float
    damping: float


def ik_step(
    model: ArmModel,
    config: IkConfig,
    ref: JointReference,
    xdd_r: FloatArray,
    dt: float,
    q_pref: FloatArray,
    *,
    task: tuple[FloatArray, FloatArray] | None = None,
) -> IkResult:
    """Advance the joint reference by one cycle towards the Cartesian acceleration.

    Args:
        model: The arm.
        config: IK parameters.
        ref: Current joint reference ``(q_r, q̇_r)``; it should lie within the
            limits minus the margin (a reference outside is not moved further out).
        xdd_r: Reference TCP acceleration ``[ÿ_r (m/s²); ω̇_r (rad/s²)]`` (6,),
            world-aligned axes at tool0.
        dt: Cycle time ``T`` [s], > 0.
        q_pref: Preferred posture for the null space (7,) [rad].
        task: ``(J, J̇q̇)`` at ``ref`` if the caller already has them
            (:meth:`ArmModel.pose_and_task_terms`), else computed here. ``J`` is
            scaled in place: pass an array nobody reads afterwards.

    Returns:
        The new reference and diagnostics.

    Raises:
        SafetyLimitExceeded: ``xdd_r`` or the reference is not finite.
        ConfigError: ``dt`` is not a positive finite number.
        ModelError: Pinocchio failed (wrong shapes).
    """
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ConfigError("dt", dt, "must be a positive finite time [s]")
    q, qd = ref.q, ref.qd
    jac, drift = model.task_terms(q, qd) if task is None else task
    if jit.use_compiled:
        fast = _compiled_ik_step(model, config, q, qd, jac, drift, xdd_r, dt, q_pref)
        if fast is not None:
            return fast
    length = config.characteristic_length

    # Scaled task: rotational rows times L, so J_s and the error are both in metres.
    jac[_ROT] *= length
    err = np.asarray(xdd_r, dtype=np.float64) - drift
    err[_ROT] *= length

    # σ_min² is the smallest eigenvalue of J_s J_sᵀ (Eigen sorts them increasingly).
    gram = jac @ jac.T
    eigval = eigenpy.SelfAdjointEigenSolver(gram, _EIGENVALUES_ONLY).eigenvalues()
    sigma2_min = max(float(eigval[0]), 0.0)
    eps2 = config.singular_threshold**2
    lam2 = config.damping_max**2 * (1.0 - sigma2_min / eps2) if sigma2_min < eps2 else 0.0

    q_list: list[float] = q.tolist()
    qd_list: list[float] = qd.tolist()
    kp, kd, kh = config.posture_gain, config.posture_damping, config.limit_gain / 7.0
    qdd0 = np.array(
        [
            kp * (pref - pos) - kd * vel - kh * (pos - mid) / span_sq
            for pref, pos, vel, mid, span_sq in zip(
                np.asarray(q_pref, dtype=np.float64).tolist(),
                q_list,
                qd_list,
                model.mid_range.tolist(),
                model.range_span_sq.tolist(),
                strict=True,
            )
        ]
    )
    # q̈ = q̈₀ + J_sᵀ (J_s J_sᵀ + λ²)⁻¹ (e_s − J_s q̈₀): Eq. (1) with one solve. The matrix
    # is positive definite (σ_min² ≥ ε² when λ = 0), so a Cholesky factorisation applies.
    rhs = err - jac @ qdd0
    llt = eigenpy.LLT(gram + lam2 * _EYE6 if lam2 > 0.0 else gram)
    if llt.info() != _SUCCESS:
        raise SafetyLimitExceeded("ik.qdd", float("nan"), math.inf)
    qdd = qdd0 + jac.T @ llt.solve(rhs)
    qdd_list: list[float] = qdd.tolist()
    total = sum(qdd_list)
    if total - total != 0.0:  # NaN or ±inf somewhere (or an overflow: no valid q̈ either)
        raise SafetyLimitExceeded("ik.qdd", float("nan"), math.inf)

    # Integration and clamps per joint on floats: the same operations as the vector form,
    # cheaper than numpy ufuncs on seven values.
    qd_new = [vel + acc * dt for vel, acc in zip(qd_list, qdd_list, strict=True)]
    scale = config.speed_scale
    ratio = max(
        [
            abs(vel) / (scale * limit)
            for vel, limit in zip(qd_new, model.velocity_limit.tolist(), strict=True)
        ]
    )
    saturated = ratio > 1.0
    if saturated:
        qd_new = [v / ratio for v in qd_new]
    q_new = [pos + vel * dt for pos, vel in zip(q_list, qd_new, strict=True)]

    # Keep q within [lo, hi], lo = min(lower + margin, q), hi = max(upper − margin, q):
    # a reference already outside may not move further out.
    margin = config.limit_margin
    lower, upper = model.lower.tolist(), model.upper.tolist()
    for i in range(7):
        new, old = q_new[i], q_list[i]
        lo = lower[i] + margin
        hi = upper[i] - margin
        if new < lo and new < old:
            q_new[i] = lo if lo < old else old
            qd_new[i] = 0.0
            saturated = True
        elif new > hi and new > old:
            q_new[i] = hi if hi > old else old
            qd_new[i] = 0.0
            saturated = True
    return IkResult(
        ref=JointReference(np.array(q_new), np.array(qd_new)),
        qdd=qdd,
        saturated=saturated,
        sigma_min=math.sqrt(sigma2_min),
        damping=math.sqrt(lam2),
    )


def _compiled_ik_step(
    model: ArmModel,
    config: IkConfig,
    q: FloatArray,
    qd: FloatArray,
    jac: FloatArray,
    drift: FloatArray,
    xdd_r: FloatArray,
    dt: float,
    q_pref: FloatArray,
) -> IkResult | None:
    """:func:`ik_step` after the task terms, through :data:`egm_dmp.robot.compiled.IK`
    (``J`` is not modified); None for a reference that is not float64 arrays (the
    reference code takes it)."""
    out = np.empty(compiled.IK_OUT_SIZE)
    joints, settings = ik_constants(model, config)
    status = compiled.IK.call(
        jac,
        drift,
        np.asarray(xdd_r, dtype=np.float64),
        q,
        qd,
        np.asarray(q_pref, dtype=np.float64),
        joints,
        settings,
        dt,
        out,
    )
    if status is jit.FALLBACK:
        return None
    if status == compiled.IK_NOT_FINITE:
        raise SafetyLimitExceeded("ik.qdd", float("nan"), math.inf)
    if status != compiled.IK_OK:
        raise ValueError("ik_step: J must be (6, 7), J̇q̇ and xdd_r (6,), q, q̇ and q_pref (7,)")
    # Assembled without the frozen dataclasses' __init__ (egm_dmp.dmp.jit.assemble).
    return jit.assemble(
        IkResult,
        {
            "ref": jit.assemble(JointReference, {"q": out[0:7], "qd": out[7:14]}),
            "qdd": out[14:21],
            "saturated": bool(out[21]),
            "sigma_min": float(out[22]),
            "damping": float(out[23]),
        },
    )


_K = TypeVar("_K")

#: id(ArmModel) -> (model, joints); id(IkConfig) -> (config, settings).
_JOINTS: dict[int, tuple[object, FloatArray]] = {}
_SETTINGS: dict[int, tuple[object, FloatArray]] = {}


def _cached(
    cache: dict[int, tuple[object, FloatArray]],
    key: _K,
    build: Callable[[_K], FloatArray],
) -> FloatArray:
    hit = cache.get(id(key))
    if hit is not None and hit[0] is key:
        return hit[1]
    value = build(key)
    value.setflags(write=False)
    if len(cache) >= 16:
        cache.clear()
    cache[id(key)] = (key, value)
    return value


def _joint_array(model: ArmModel) -> FloatArray:
    return np.array(
        [model.mid_range, model.range_span_sq, model.velocity_limit, model.lower, model.upper]
    )


def _settings_array(config: IkConfig) -> FloatArray:
    return np.array(
        [
            config.damping_max,
            config.singular_threshold,
            config.characteristic_length,
            config.posture_gain,
            config.posture_damping,
            config.limit_gain,
            config.limit_margin,
            config.speed_scale,
        ],
        dtype=np.float64,
    )


def ik_constants(model: ArmModel, config: IkConfig) -> tuple[FloatArray, FloatArray]:
    """``(joints, settings)`` of :data:`egm_dmp.robot.compiled.IK` for one arm model and
    one IK configuration (built once, then kept)."""
    return _cached(_JOINTS, model, _joint_array), _cached(_SETTINGS, config, _settings_array)
