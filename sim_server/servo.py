"""ABB-style handling of the EGM joint reference, ahead of the joint servo.

The ABB manual (*Application manual – Externally Guided Motion*, 3HAC073318-001) states
only ``speed = k · (pos_ref − pos) + speed_ref`` with a low-pass filter, a ramp-in and a
speed-change limit; where each acts is not documented. This module fixes one reading,
with every constant in :class:`sim_server.config.ServoConfig`:

1. first-order low-pass at ``lp_filter_hz`` on the reference and its speed feed-forward,
   ``x_f ← x_f + α (x − x_f)``, ``α = 1 − exp(−2π f_c T)`` (0.395 at 20 Hz, 4 ms);
2. ``v = r(t) · (k · PosCorrGain · (q_ref_f − q_c) + v_ref_f)``, where ``q_c`` is the
   controller's own joint position reference (not the measured angle: a push deflects the
   arm, not the controller's plan) and ``r`` ramps from 0 to 1 over RampInTime;
3. the change of ``v`` per tick limited to MaxSpeedDeviation, all joints scaled by one
   ratio; then ``|v|`` limited to the joint speed limits, again by one ratio;
4. ``q_c ← clip(q_c + v T)`` to the axis ranges; ``(q_c, v)`` goes to the servo, after an
   optional transport delay of ``delay_ticks``.

In "hold" (motors off, RAPID stopped, session ended, or before any reference) ``q_c``
stays where it is and ``v = 0``.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

from .config import ServoConfig

__all__ = ["ReferenceHandler"]

FloatArray = NDArray[np.float64]


class ReferenceHandler:
    """Turns the newest sensor reference into servo references, one tick at a time.

    Args:
        config: Gains and limits.
        period: Tick T [s].
        q0: Start position [rad], shape (7,).
        velocity_limit: Joint speed limits [rad/s], shape (7,).
        lower: Lower axis limits [rad], shape (7,).
        upper: Upper axis limits [rad], shape (7,).
        ramp_in_time: RampInTime [s].
    """

    def __init__(
        self,
        config: ServoConfig,
        period: float,
        q0: FloatArray,
        velocity_limit: FloatArray,
        lower: FloatArray,
        upper: FloatArray,
        ramp_in_time: float,
    ) -> None:
        self._cfg = config
        self._period = period
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * config.lp_filter_hz * period)
        self._gain = config.k * config.pos_corr_gain
        msd = config.max_speed_deviation_deg_s
        self._max_dv = None if msd is None else math.radians(msd)
        self._vmax = velocity_limit
        self._lower, self._upper = lower, upper
        self._ramp = ramp_in_time
        self._delay: deque[tuple[FloatArray, FloatArray]] = deque()
        self.q_c = np.array(q0, dtype=np.float64)
        self.v = np.zeros(7)
        self._qf = self.q_c.copy()
        self._vf = np.zeros(7)
        self._t_start = 0.0

    @property
    def alpha(self) -> float:
        """Low-pass coefficient per tick."""
        return self._alpha

    def restart(self, q_now: FloatArray, t: float) -> None:
        """Start (or resume) motion at ``q_now`` [rad]: filters reset, ramp-in from ``t`` [s]."""
        self.q_c = np.array(q_now, dtype=np.float64)
        self.v = np.zeros(7)
        self._qf = self.q_c.copy()
        self._vf = np.zeros(7)
        self._delay.clear()
        self._t_start = t

    def step(self, q_ref: FloatArray, v_ref: FloatArray, t: float) -> tuple[FloatArray, FloatArray]:
        """One tick of reference handling.

        Args:
            q_ref: Newest sensor position reference [rad], shape (7,).
            v_ref: Its speed feed-forward [rad/s] (zeros if none), shape (7,).
            t: Time at the end of the tick [s] (for the ramp-in).

        Returns:
            ``(q_d, v_d)``: servo position [rad] and speed [rad/s] references.
        """
        a = self._alpha
        self._qf += a * (q_ref - self._qf)
        self._vf += a * (v_ref - self._vf)
        ramp = 1.0 if self._ramp <= 0.0 else min(1.0, max(0.0, (t - self._t_start) / self._ramp))
        v_target = ramp * (self._gain * (self._qf - self.q_c) + self._vf)
        dv = v_target - self.v
        if self._max_dv is not None:
            peak = float(np.max(np.abs(dv)))
            if peak > self._max_dv:
                dv *= self._max_dv / peak
        v = self.v + dv
        ratio = float(np.max(np.abs(v) / self._vmax))
        if ratio > 1.0:
            v /= ratio
        self.q_c = np.clip(self.q_c + v * self._period, self._lower, self._upper)
        self.v = v
        return self._delayed(self.q_c.copy(), v.copy())

    def hold(self) -> tuple[FloatArray, FloatArray]:
        """A tick without motion: ``q_c`` stays, speed zero."""
        self.v = np.zeros(7)
        return self._delayed(self.q_c.copy(), np.zeros(7))

    def _delayed(self, q: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        n = self._cfg.delay_ticks
        if n == 0:
            return q, v
        self._delay.append((q, v))
        if len(self._delay) <= n:
            return self._delay[0]
        return self._delay.popleft()
