"""The measured deviation of the arm from its delayed reference, for the temporal coupling.

With ``daemon.pd_state = "reference"`` the coupled loop closes on the joint reference
the cycle integrates, so the paper's error ``e`` cannot see an arm that does not follow
(a servo stalled against an obstacle, a person holding the arm). This module compares
what the robot reports with what it was told to do, allowing for the time the
controller takes to get there:

1. **Lag.** A ring keeps the last references sent (joints and their FK pose). The lag
   ``L = ν T`` (``T`` the nominal period, ``ν`` ≥ 1 in ring rows) is the one that
   minimises an exponentially weighted mean of ``‖q_meas − q_ref(t − L)‖²`` over
   ``L ∈ [T, coupling.max_lag]``: one cost per row, the vertex of the parabola through
   the three costs around the smallest. A sample updates the costs only when the
   reference moved (at rest every lag fits) and when some lag explains it within the
   dead band (a blocked or pushed arm says nothing about the lag).
2. **Deviation.** ``δ_p = y_meas − ỹ_r``, ``δ_o = d(q_meas ⊗ q̃_r⁻¹)``, with
   ``ỹ_r, q̃_r`` the reference pose interpolated at ``t − L̂``; each shrunk by its dead
   band (``coupling.deviation_deadband``).
3. **Term.** Filtered like the paper's error, ``ė_m = α_e (δ − e_m)``, and entering τ_a
   as ``c_m = k_dev e_m,pᵀe_m,p + k_dev,o e_m,oᵀe_m,o`` through
   :func:`egm_dmp.dmp.coupling.step`'s ``tau_extra`` with its rate ``ċ_m``.

``docs/control-cycle.md`` has the equations and the choices behind them.

The whole of :meth:`MeasuredDeviation.update` also exists compiled
(:data:`egm_dmp.control.compiled.DEVIATION`, one call per cycle on state held in NumPy
arrays); a deviation uses it unless ``EGM_DMP_KERNELS=reference`` (:mod:`egm_dmp.dmp.jit`)
when it is constructed. The Python code below is the reference it is held to
(``tests/unit/control/test_deviation_kernel.py``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from egm_dmp.control import compiled
from egm_dmp.control.feedback import NOMINAL_PERIOD
from egm_dmp.dmp import jit
from egm_dmp.dmp.coupling import CouplingGains
from egm_dmp.dmp.quaternion import so3_angle

__all__ = ["LAG_TIME_CONSTANT", "MIN_REFERENCE_SPEED", "MeasuredDeviation"]

FloatArray = NDArray[np.float64]

#: Time constant of the lag costs' weighted mean, counted in samples that update it [s].
LAG_TIME_CONSTANT = 0.5
#: Joint speed of the delayed reference (norm over the 7 joints) below which a sample
#: does not update the lag [rad/s].
MIN_REFERENCE_SPEED = 0.02


class MeasuredDeviation:
    """Lag estimate, measured deviation and its term in τ_a, for one arm.

    Args:
        gains: The coupling gains (``alpha_e``, ``k_dev``, ``k_dev_o``,
            ``deviation_deadband``, ``max_lag``).
        period: The nominal control period ``T`` [s]; lags are counted in it.

    Attributes:
        term: ``c_m`` at the start of the latest cycle [1].
        term_rate: ``ċ_m`` at the start of the latest cycle [1/s].
        updates: Samples that updated the lag estimate so far.

    Whether :meth:`update` runs the compiled kernel or the Python reference is decided
    here, at construction (``EGM_DMP_KERNELS``); the two keep their state apart.
    """

    def __init__(self, gains: CouplingGains, period: float = NOMINAL_PERIOD) -> None:
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"period must be finite and > 0, got {period!r}")
        self._period = period
        self._alpha = gains.alpha_e
        self._k_p = gains.k_dev
        self._k_o = gains.k_dev_o
        self._band_p, self._band_o = gains.deviation_deadband
        self._nu_max = max(1.0, gains.max_lag / period)
        # Candidate lags 1..J rows; one more row so that ν = J can be interpolated.
        self._n_lags = math.ceil(self._nu_max) + 1
        rows = self._n_lags + 1
        self._rows = rows
        self._q = np.zeros((rows, 7))
        self._y = np.zeros((rows, 3))
        self._quat = np.zeros((rows, 4))
        self._q_prev = np.zeros(7)
        # _order[h][j - 1] is the ring row of lag j when the newest row is h.
        self._order = [
            np.array([(h - j + 1) % rows for j in range(1, self._n_lags + 1)]) for h in range(rows)
        ]
        self._head = 0
        self._empty = True
        self._cost = np.zeros(self._n_lags)
        self._beta = min(1.0, period / LAG_TIME_CONSTANT)
        self._min_step = MIN_REFERENCE_SPEED * period
        self._nu = min(self._nu_max, max(1.0, 0.5 * self._nu_max))
        self._e_p = [0.0, 0.0, 0.0]
        self._e_o = [0.0, 0.0, 0.0]
        self.term = 0.0
        self.term_rate = 0.0
        self._dp = [0.0, 0.0, 0.0]
        self._do = [0.0, 0.0, 0.0]
        self.updates = 0
        # The compiled twin's state (egm_dmp.control.compiled), unused by the reference.
        self._compiled = jit.use_compiled
        self._k_params = compiled.deviation_params(
            self._alpha,
            self._k_p,
            self._k_o,
            self._band_p,
            self._band_o,
            self._nu_max,
            self._beta,
            self._min_step,
        )
        self._k_state, self._k_ring = compiled.deviation_state(self._n_lags, self._nu)

    @property
    def uses_kernel(self) -> bool:
        """Whether :meth:`update` runs the compiled kernel (``egm_dmp.dmp.jit.use_compiled``
        at construction, or :meth:`use_kernel`)."""
        return self._compiled

    @property
    def lag(self) -> float:
        """The estimated lag ``L̂`` [s]."""
        if self._compiled:
            return float(self._k_state[compiled.S_NU]) * self._period
        return self._nu * self._period

    @property
    def position_deviation(self) -> FloatArray:
        """``δ_p`` before the dead band, latest cycle (3,) [m]."""
        if self._compiled:
            return self._k_state[compiled.S_DP : compiled.S_DP + 3].copy()
        return np.array(self._dp)

    @property
    def orientation_deviation(self) -> FloatArray:
        """``δ_o`` before the dead band, latest cycle (3,) [rad]."""
        if self._compiled:
            return self._k_state[compiled.S_DO : compiled.S_DO + 3].copy()
        return np.array(self._do)

    @property
    def filtered(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The filtered deviation ``(e_m,p, e_m,o)`` [m], [rad]."""
        if self._compiled:
            state = self._k_state
            e_p = state[compiled.S_E_P : compiled.S_E_P + 3].tolist()
            e_o = state[compiled.S_E_O : compiled.S_E_O + 3].tolist()
            return tuple(e_p), tuple(e_o)
        return tuple(self._e_p), tuple(self._e_o)

    def kernel_arrays(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(params, state, ring)`` of the compiled twin, for a kernel that runs its update
        itself (``egm_dmp.control.compiled.CYCLE``; then :meth:`take_kernel_state`)."""
        return self._k_params, self._k_state, self._k_ring

    def take_kernel_state(self) -> None:
        """The term, its rate and the updates after an update made on :meth:`kernel_arrays`."""
        state = self._k_state
        self.term = float(state[compiled.S_TERM])
        self.term_rate = float(state[compiled.S_RATE])
        self.updates = int(state[compiled.S_UPDATES])

    def restart(self) -> None:
        """Forget the references: the next one fills the whole ring (the arm was held)."""
        self._empty = True
        self._k_state[compiled.S_EMPTY] = 1.0

    def use_kernel(self, use: bool) -> None:
        """Run the compiled kernel (True) or the reference from now on, keeping the lag
        estimate; the other state restarts as after :meth:`reset`. A daemon that loaded
        its kernels between two sessions calls it at the next session's start."""
        if use != self._compiled:
            if use:
                self._k_state[compiled.S_NU] = self._nu
            else:
                self._nu = float(self._k_state[compiled.S_NU])
            self._compiled = use
        self.reset()

    def reset(self) -> None:
        """A new session: forget the references and the filtered deviation; keep the lag."""
        self._empty = True
        self._e_p = [0.0, 0.0, 0.0]
        self._e_o = [0.0, 0.0, 0.0]
        self.term = 0.0
        self.term_rate = 0.0
        state = self._k_state
        state[compiled.S_EMPTY] = 1.0
        state[compiled.S_E_P : compiled.S_E_O + 3] = 0.0
        state[compiled.S_TERM] = 0.0
        state[compiled.S_RATE] = 0.0

    def update(
        self,
        q_ref: FloatArray,
        y_ref: FloatArray,
        quat_ref: FloatArray,
        q_meas: FloatArray,
        y_meas: FloatArray,
        quat_meas: FloatArray,
        dt: float,
    ) -> float:
        """Take one cycle: the reference the cycle starts from and the measurement.

        Args:
            q_ref: The joints of the reference sent in the previous cycle (7,) [rad].
            y_ref: Its tool position (3,) [m].
            quat_ref: Its tool orientation (4,), wxyz.
            q_meas: The measured joints of this cycle (7,) [rad].
            y_meas: Their tool position (3,) [m].
            quat_meas: Their tool orientation (4,), wxyz.
            dt: This cycle's period [s].

        Returns:
            The larger of ``‖δ_p‖`` [m] and ``‖δ_o‖`` [rad], before the dead band: the
            tracking error that the controller's lag does not explain. :attr:`term`
            and :attr:`term_rate` hold the contribution to τ_a.

        Raises:
            ValueError: A vector of the wrong length (compiled path).
        """
        if self._compiled:
            value: float
            try:
                value, self.term, self.term_rate, self.updates = compiled.DEVIATION.fn(
                    self._k_params, self._k_state, self._k_ring,
                    q_ref, y_ref, quat_ref, q_meas, y_meas, quat_meas, dt,
                )  # fmt: skip
            except TypeError:  # not float64 vectors (lists, integer arrays): converted
                value = self._update_converted(
                    q_ref, y_ref, quat_ref, q_meas, y_meas, quat_meas, dt
                )
            if value < 0.0:
                raise ValueError("q_ref, q_meas must be (7,), y_ref, y_meas (3,), quat (4,)")
            return value
        self._push(q_ref, y_ref, quat_ref)
        order = self._order[self._head]
        rows = self._q[order]
        rows -= q_meas
        rows *= rows
        cost = rows.sum(axis=1)
        self._update_lag(order, cost, q_meas, y_meas, quat_meas)
        self._q_prev[:] = q_meas
        dp, do = self._deviation(order, y_meas, quat_meas)
        return self._filter(dp, do, dt)

    # -- parts ---------------------------------------------------------------------------

    def _update_converted(self, *args: Any) -> float:
        """The compiled update on inputs converted to float64 vectors."""
        *vectors, dt = args
        arrays = [np.asarray(v, dtype=np.float64) for v in vectors]
        if any(a.ndim != 1 for a in arrays):
            raise ValueError("the joints and poses must be vectors")
        value, self.term, self.term_rate, self.updates = compiled.DEVIATION.fn(
            self._k_params, self._k_state, self._k_ring, *arrays, float(dt)
        )
        return float(value)

    def _push(self, q_ref: FloatArray, y_ref: FloatArray, quat_ref: FloatArray) -> None:
        if self._empty:
            self._q_prev[:] = q_ref
            self._q[:] = q_ref
            self._y[:] = y_ref
            self._quat[:] = quat_ref
            self._head = 0
            self._empty = False
            return
        h = self._head + 1
        if h == self._rows:
            h = 0
        self._head = h
        self._q[h] = q_ref
        self._y[h] = y_ref
        self._quat[h] = quat_ref

    def _update_lag(
        self,
        order: NDArray[np.intp],
        cost: FloatArray,
        q_meas: FloatArray,
        y_meas: FloatArray,
        quat_meas: FloatArray,
    ) -> None:
        j = int(np.argmin(cost))  # lag j + 1 rows
        # The reference must have moved at that lag (at rest every lag fits), and the
        # arm must have moved as much (a stalled or held arm says nothing about the lag).
        row = int(order[j])
        step = self._q[row] - self._q[row - 1]  # the next older row (index -1 wraps)
        ref_step = float(np.sqrt(step @ step))
        if ref_step < self._min_step:
            return
        moved = q_meas - self._q_prev
        meas_step = float(np.sqrt(moved @ moved))
        if not 0.5 * ref_step <= meas_step <= 2.0 * ref_step:
            return
        # The best lag must explain the measurement within the dead band.
        if _dist3(y_meas, self._y[row]) > self._band_p:
            return
        if so3_angle(quat_meas, self._quat[row]) > self._band_o:
            return
        cost_mean = self._cost
        if self.updates:
            cost_mean += self._beta * (cost - cost_mean)
        else:
            cost_mean[:] = cost
        self.updates += 1
        self._nu = self._vertex(cost_mean)

    def _vertex(self, cost: FloatArray) -> float:
        """ν at the minimum of the costs (rows 1..J), by the parabola through three."""
        j = int(np.argmin(cost))
        i = min(max(j, 1), self._n_lags - 2)
        a, b, c = float(cost[i - 1]), float(cost[i]), float(cost[i + 1])
        curvature = a - 2.0 * b + c
        nu = float(j + 1)
        if curvature > 0.0:
            nu = i + 1 + 0.5 * (a - c) / curvature
        return min(self._nu_max, max(1.0, nu))

    def _deviation(
        self, order: NDArray[np.intp], y_meas: FloatArray, quat_meas: FloatArray
    ) -> tuple[list[float], list[float]]:
        nu = self._nu
        j0 = min(int(nu), self._n_lags - 1)
        f = nu - j0
        r0, r1 = order[j0 - 1], order[j0]
        y0, y1 = self._y[r0].tolist(), self._y[r1].tolist()
        ym = y_meas.tolist()
        g = 1.0 - f
        dp = [ym[i] - (g * y0[i] + f * y1[i]) for i in range(3)]
        q0, q1 = self._quat[r0].tolist(), self._quat[r1].tolist()
        if q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3] < 0.0:
            f = -f
        w, x, y, z = (g * q0[i] + f * q1[i] for i in range(4))
        n = math.sqrt(w * w + x * x + y * y + z * z)
        do = _rotation_vector(quat_meas.tolist(), [w / n, x / n, y / n, z / n])
        self._dp, self._do = dp, do
        return dp, do

    def _filter(self, dp: list[float], do: list[float], dt: float) -> float:
        norm_p = math.sqrt(dp[0] * dp[0] + dp[1] * dp[1] + dp[2] * dp[2])
        norm_o = math.sqrt(do[0] * do[0] + do[1] * do[1] + do[2] * do[2])
        sp = _shrink(norm_p, self._band_p)
        so = _shrink(norm_o, self._band_o)
        alpha = self._alpha
        ep, eo = self._e_p, self._e_o
        rate = 0.0
        term = 0.0
        decay = math.exp(-alpha * dt)
        for i in range(3):
            dpi, doi = sp * dp[i], so * do[i]
            term += self._k_p * ep[i] * ep[i] + self._k_o * eo[i] * eo[i]
            rate += self._k_p * ep[i] * (dpi - ep[i]) + self._k_o * eo[i] * (doi - eo[i])
            # Exact for δ held over the tick.
            ep[i] = dpi + (ep[i] - dpi) * decay
            eo[i] = doi + (eo[i] - doi) * decay
        self.term = term
        self.term_rate = 2.0 * alpha * rate
        return max(norm_p, norm_o)


def _shrink(norm: float, band: float) -> float:
    """The factor ``max(0, 1 − band/‖v‖)`` of the radial dead zone."""
    return 0.0 if norm <= band else 1.0 - band / norm


def _dist3(a: FloatArray, b: FloatArray) -> float:
    d = a - b
    return float(math.sqrt(d @ d))


def _rotation_vector(q: list[float], r: list[float]) -> list[float]:
    """``d(q ⊗ r̄)`` with the sign of ``r`` chosen so that the angle is at most π."""
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = r
    # q ⊗ r̄, r̄ = (w1, −x1, −y1, −z1)
    w = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    x = -w0 * x1 + x0 * w1 - y0 * z1 + z0 * y1
    y = -w0 * y1 + y0 * w1 - z0 * x1 + x0 * z1
    z = -w0 * z1 + z0 * w1 - x0 * y1 + y0 * x1
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    if n == 0.0:
        return [0.0, 0.0, 0.0]
    k = 2.0 * math.atan2(n, w) / n
    return [k * x, k * y, k * z]
