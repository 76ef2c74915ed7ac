"""The robot's feedback as the control cycle reads it, and the joint-state estimate.

:class:`Feedback` is a plain value (no protocol types): the daemon builds it from a
decoded ``EgmRobot`` (and the Net F/T client's newest sample), the offline simulator
from its ideal arm, tests by hand.

:class:`FeedbackEstimator` turns consecutive samples into the measured state:

* ``q̇`` is the finite difference of ``q`` over the robot's own clock, optionally
  low-passed by a first-order filter ``q̇ ← q̇ + α (raw − q̇)`` with
  ``α = 1 − exp(−2π f_c dt)`` (``daemon.velocity_cutoff`` = f_c; 0 = raw);
* the clock difference is snapped to whole microseconds (EGM's clock counts them;
  as seconds since 1970 in a double, a difference carries ~2.4e-7 s of rounding),
  and replaced by the nominal period when it is missing or implausible
  (``≤ 0`` or ``≥ 0.1 s``);
* the period handed to the DMP and the IK is that one clamped to
  ``[½, 2] ×`` :data:`NOMINAL_PERIOD`, so that a lost or late datagram does not
  make one integration step arbitrarily long;
* the torque reading is aligned with that ``q̇`` (``daemon.torque_alignment``,
  :meth:`FeedbackEstimator.aligned_torque`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = ["NOMINAL_PERIOD", "Feedback", "FeedbackEstimator", "make_feedback"]

FloatArray = NDArray[np.float64]

#: EGM's cycle at \SampleRate 4 [s].
NOMINAL_PERIOD = 0.004
#: Clock differences at or above this are not a tick (a pause, a clock jump) [s].
_MAX_TICK = 0.1
_MIN_CONTROL_DT = 0.5 * NOMINAL_PERIOD
_MAX_CONTROL_DT = 2.0 * NOMINAL_PERIOD


@dataclass(frozen=True, slots=True)
class Feedback:
    """One feedback sample of one arm (SI units, chain order).

    Attributes:
        q: Measured joint positions (7,) [rad].
        time_s: The robot's clock at the sample [s], or None if the robot sends no
            clock (the nominal period is then assumed).
        seqno: The robot's sequence number (recorded in the telemetry).
        torques: Motor torque reading (7,) [N·m] for the contact estimator, or None.
        force: Force/torque sensor reading ``(fx, fy, fz, tx, ty, tz)`` [N, N·m] in the
            sensor frame, about the sensor origin (EGM ``measuredForce``, or the newest
            valid Net F/T sample), or None when there is none (absent, or stale).
    """

    q: FloatArray
    time_s: float | None = None
    seqno: int = 0
    torques: FloatArray | None = None
    force: FloatArray | None = None


_new_object = object.__new__
_SET_FEEDBACK = tuple(
    getattr(Feedback, name).__set__ for name in ("q", "time_s", "seqno", "torques", "force")
)


def make_feedback(
    q: FloatArray,
    time_s: float | None,
    seqno: int,
    torques: FloatArray | None,
    force: FloatArray | None,
) -> Feedback:
    """``Feedback(q, time_s, seqno, torques, force)``, built in half the time (per cycle).

    A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``;
    this sets the slots directly, with the same result.
    """
    feedback = _new_object(Feedback)
    set_q, set_time, set_seqno, set_torques, set_force = _SET_FEEDBACK
    set_q(feedback, q)
    set_time(feedback, time_s)
    set_seqno(feedback, seqno)
    set_torques(feedback, torques)
    set_force(feedback, force)
    return feedback


class FeedbackEstimator:
    """Measured joint state from consecutive :class:`Feedback` samples (module docstring).

    Args:
        velocity_cutoff: Cut-off of the joint-speed low-pass [Hz]; 0 uses the raw
            finite difference.
        torque_alignment: ``"tick_mean"`` or ``"sample"`` (see :meth:`aligned_torque`).
    """

    def __init__(
        self,
        velocity_cutoff: float = 0.0,
        torque_alignment: Literal["tick_mean", "sample"] = "tick_mean",
    ) -> None:
        self.velocity_cutoff = velocity_cutoff
        self.torque_alignment = torque_alignment
        self._average_torque = torque_alignment != "sample"
        self._q_prev: FloatArray | None = None
        self._t_prev: float | None = None
        self._qd = np.zeros(7)
        self._tau_prev: FloatArray | None = None
        self._tau_mid = np.zeros(7)

    def reset(self, feedback: Feedback) -> None:
        """Start over at ``feedback`` (a new session): at rest, no torque history."""
        self._q_prev = np.array(feedback.q, dtype=np.float64)
        self._t_prev = feedback.time_s
        self._qd = np.zeros(7)
        self._tau_prev = None

    def measure(self, feedback: Feedback) -> tuple[FloatArray, FloatArray, float]:
        """``(q, q̇, dt)`` at ``feedback``: joints [rad], speed [rad/s], and the period
        the DMP and IK integrate over this cycle [s] (clamped, module docstring).

        The returned ``q̇`` may be the estimator's own buffer: read it in this cycle.
        """
        q = np.array(feedback.q, dtype=np.float64)
        t = feedback.time_s
        dt = NOMINAL_PERIOD
        t_prev = self._t_prev
        if t is not None and t_prev is not None:
            measured_dt = round((t - t_prev) * 1e6) * 1e-6
            if 0.0 < measured_dt < _MAX_TICK:
                dt = measured_dt
        if self._q_prev is not None:
            raw = (q - self._q_prev) / dt
            cutoff = self.velocity_cutoff
            if cutoff > 0.0:
                alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff * dt)
                self._qd += alpha * (raw - self._qd)
            else:
                self._qd = raw
        self._q_prev = q
        self._t_prev = t
        return q, self._qd, min(max(dt, _MIN_CONTROL_DT), _MAX_CONTROL_DT)

    def aligned_torque(self, torques: FloatArray) -> FloatArray:
        """The torque reading that pairs with the finite-difference ``q̇`` in the
        contact observer.

        The observer differences the momentum ``M q̇`` of consecutive cycles. With
        ``q̇`` the finite difference over the last tick (the speed at the tick's
        midpoint), that difference spans midpoint to midpoint: half of the previous
        tick and half of the current one. A reading that is the mean over its tick
        (``"tick_mean"``: egm-sim's dynamic plant, a filtered drive reading) is
        therefore averaged with the previous reading, ``½ (τ_k + τ_{k−1})`` (the first
        reading of a session is used as it is); a reading consistent with the end of
        the tick (``"sample"``: egm-sim ``--ideal``) is used as it is.

        Call once per cycle: the previous reading is remembered. The result may be
        the estimator's own buffer: read it in this cycle.
        """
        tau = np.asarray(torques, dtype=np.float64)
        if not self._average_torque:
            return tau
        prev = self._tau_prev
        self._tau_prev = tau
        if prev is None:
            return tau
        mid = self._tau_mid
        np.add(tau, prev, out=mid)
        mid *= 0.5
        return mid

    @property
    def torque_history(self) -> FloatArray | None:
        """The reading :meth:`aligned_torque` averages the next one with (None: the next is
        used as it is). Setting it back to a value read before a call undoes that call: a
        caller that read the torque for a cycle which then held before the contact estimate
        (the fused cycle's tracking check) must leave the history as the cycles that never
        read it do."""
        return self._tau_prev

    @torque_history.setter
    def torque_history(self, value: FloatArray | None) -> None:
        self._tau_prev = value
