"""Discrete generalised-momentum observer of the external joint torques of one arm.

The paper perturbs the robot by hand and turns the estimated contact torques into a load
disturbance (Section "Experiments": "estimating joint torques induced by the contact"). It does
not say how the torques were estimated; this module uses the generalised-momentum observer of
De Luca and Mattone (2003), in the discrete form below, because it needs no joint acceleration.

Model and signs::

    M(q) q̈ + C(q, q̇) q̇ + g(q) = τ + τ_ext,      τ = τ_m − τ̂_f(q̇),   τ_ext = Jᵀ F

with ``F`` the wrench the environment applies **on** the robot. Momentum ``p = M q̇`` obeys
``ṗ = τ − β + τ_ext`` with ``β = g − Cᵀ q̇`` (because ``Ṁ = C + Cᵀ``). The textbook discrete
observer (rectangle rule, as KDL's ``ChainExternalWrenchEstimator``) is::

    I_k = I_{k−1} + (τ_k − β_k + r_{k−1}) T_k
    r_k = K_O (p_k − I_k − p_0)

Differencing the second line for a constant ``K_O`` gives the algebraically identical increment
form that is implemented here::

    r_k = r_{k−1} + K_O [ p_k − p_{k−1} − (τ_k − β_k + r_{k−1}) T_k ]
        = (1 − K_O T_k) r_{k−1} + K_O T_k τ̃_k,      τ̃_k = (p_k − p_{k−1}) / T_k − τ_k + β_k

so each ``r_i`` is a first-order low-pass of ``τ_ext,i`` (time constant ≈ 1/k_i). The increment
form keeps no growing integral, and it lets a late cycle (a long ``T_k``) be handled without
breaking the equivalence: the per-cycle gain ``a_i = k_i T_k`` is capped at 1 (dead-beat), so a
late sample can never make the observer ring or diverge. A gap longer than ``max_gap`` re-anchors
the momentum and clears ``r`` (see :meth:`MomentumObserver.update`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import jit
from egm_dmp.robot import compiled
from egm_dmp.robot.kinematics import ArmModel

__all__ = ["MomentumObserver"]

FloatArray = NDArray[np.float64]


class MomentumObserver:
    """External joint torques ``r ≈ τ_ext`` (7,) [N·m] from torques, positions and speeds.

    Not thread safe; one instance per arm. The residual returned by :meth:`update` is a read-only
    view of an internal buffer that the next call overwrites: copy it to keep it.

    Args:
        model: The arm's rigid-body model (``M``, ``C``, ``g``), chain order.
        gains: Observer gains ``K_O`` (7,) [1/s], all > 0.
        max_gap: Longest cycle time treated as a normal (possibly late) cycle [s]; a longer
            one re-anchors the observer.
    """

    def __init__(self, model: ArmModel, gains: FloatArray, max_gap: float) -> None:
        self._model = model
        self._gains = np.array(gains, dtype=np.float64).reshape(7)
        self._max_gap = float(max_gap)
        self._momentum_prev = np.zeros(7)
        self._residual = np.zeros(7)
        self._view = self._residual.view()
        self._view.setflags(write=False)
        self._step = np.empty(7)
        # Per-cycle gain a = min(K_O T, 1), cached for the last T (usually constant).
        self._gain_dt = 0.0
        self._gain_step = np.zeros(7)
        self._initialised = False

    @property
    def initialised(self) -> bool:
        """Whether a reference momentum ``p_{k−1}`` exists (after :meth:`reset`)."""
        return self._initialised

    @property
    def residual(self) -> FloatArray:
        """The latest residual ``r_k`` (7,) [N·m] (read-only view)."""
        return self._view

    def momentum(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """Generalised momentum ``p = M(q) q̇`` (7,) [kg·m²/s]."""
        result: FloatArray = self._model.mass_matrix(q) @ qd
        return result

    def reset(self, q: FloatArray, qd: FloatArray) -> None:
        """Start over from the state ``(q, q̇)``: ``p_0 = M(q) q̇``, ``r = 0``.

        Args:
            q: Joint positions (7,) [rad].
            qd: Joint speeds (7,) [rad/s].
        """
        self._momentum_prev[:] = self.momentum(q, qd)
        self._residual[:] = 0.0
        self._initialised = True

    def update(self, q: FloatArray, qd: FloatArray, tau: FloatArray, dt: float) -> bool:
        """Advance one cycle.

        Args:
            q: Joint positions (7,) [rad], finite.
            qd: Joint speeds (7,) [rad/s], finite.
            tau: Joint torque acting besides the external one, ``τ_m − τ̂_f`` (7,) [N·m].
            dt: Time since the previous sample [s], > 0.

        Returns:
            ``True`` if the residual was updated; ``False`` if the observer was (re-)anchored
            instead (first call, or ``dt > max_gap``), in which case ``r`` is zero.
        """
        if not self._initialised or dt > self._max_gap:
            self.reset(q, qd)
            return False
        if jit.use_compiled and self._compiled_update(q, qd, tau, dt):
            return True
        momentum, beta = self._model.momentum_terms(q, qd)
        step = self._step
        # τ̃_k − r_{k−1}: the raw momentum-balance torque minus what r already explains.
        np.subtract(momentum, self._momentum_prev, out=step)
        step /= dt
        step -= tau
        step += beta
        step -= self._residual
        # a = min(K_O T, 1): the textbook gain, capped so a late cycle stays monotone.
        if dt != self._gain_dt:
            np.minimum(self._gains * dt, 1.0, out=self._gain_step)
            self._gain_dt = dt
        step *= self._gain_step
        self._residual += step
        self._momentum_prev[:] = momentum
        return True

    def _compiled_update(self, q: FloatArray, qd: FloatArray, tau: FloatArray, dt: float) -> bool:
        """The update after the model's three terms in one compiled call
        (:data:`egm_dmp.robot.compiled.OBSERVER`); False (nothing changed) for inputs that
        are not float64 arrays, which the NumPy code then takes."""
        model = self._model
        coriolis = model.coriolis_matrix(q, qd)
        gravity = model.gravity(q)
        mass = model.mass_matrix(q)
        ok = compiled.OBSERVER.call(
            mass, coriolis, gravity, qd, tau, dt, self._gains, self._momentum_prev,
            self._residual,
        )  # fmt: skip
        if ok is jit.FALLBACK:
            return False
        if not ok:
            raise ValueError("q, qd and tau must be (7,) vectors")
        return True
