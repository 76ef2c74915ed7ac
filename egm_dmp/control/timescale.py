"""Limit-aware time scaling: the DMP slows down so that its joint reference stays feasible.

Every equation of the coupled DMP is divided by the same τ_a, so changing τ_a re-times the
movement along the same path. This module adds a term ``c`` to τ_a (``τ_a = τ(1 + k_c eᵀe +
… + c)``, the hook the shared τ_a uses) and chooses its rate each cycle, in the manner of
Dahlin and Karayiannidis' temporal coupling for velocity and acceleration limits, from the
IK's joint reference of the cycle before the limiter's clamps.

With ``ρ = τ̇_a/τ_a`` contributed by the term, a joint reference ``q̇`` of the DMP gets the
extra acceleration ``−ρ q̇`` (the feedforward's ``−z τ̇_a/τ_a²``). So, per joint, with ``A``
the acceleration the reference had without the term's contribution of the cycle,

* the acceleration limit ``|A − ρ q̇| ≤ m q̈max`` bounds ρ from both sides;
* the speed limit of the next cycle ``|q̇ + (A − ρ q̇) Δt| ≤ m q̇max`` bounds it from below;

(``m = MARGIN``, since the PD's and the IK's share of the acceleration is not scaled). ρ
aims at ``−RECOVERY_RATE c/(1 + c)``, back to the nominal time, plus Dahlin's barrier
``σ = γ Σ ā²/max(1 − ā², γ ε)`` that slows down before the acceleration limit is reached,
with ``ā = max(0, |A|/(m q̈max) − s)/(1 − s)``; ``s = BARRIER_START`` = 0 is theirs
(a later start, tried at 0.25 and 0.5, keeps the nominal timing exactly far from the limits
but lets a large goal change reach 1.16-1.22 of the acceleration limit); the upper bounds
cap it and the lower bounds win a conflict.
When the bounds at the margin leave no room, those at the limits (m = 1) are used: the
margin is given up before a limit is. A bound that only an implausible rate could meet (a
joint at rest) is left to the limiter.

The same bounds hold the whole τ̇_a/τ_a within the cycle: the paper's coupling's
(:func:`coupling_rate`) and the added terms' (the shared term, the measured deviation, this
term), for the next cycle's rates are only known then. :meth:`LimitTimeScale.bound_rate`
cuts their sum to the bounds the latest update left (within ±``MAX_RATE``, where
``−ρ q̇`` is still the braking), and the cut is taken off ``c``: a measured deviation that
rises faster than the limits allow the DMP to brake raises τ_a only as fast as they allow,
and ``c`` goes below 0 for a while (never below the other terms: τ_a ≥ τ), then catches
up at up to ``CATCH_UP_RATE``. Else ``c`` only slows down (it does not recover below 0).

The joint-space limiter (:mod:`egm_dmp.control.limiter`) stays as the last safety net.
``[coupling] limits = "clip"`` turns the term off (the limiter alone, as before); the
ratios are measured either way, for the telemetry (``limit_ratio``, ``limit_bound``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp.kernel import log_of_product

__all__ = [
    "BARRIER_EPSILON",
    "BARRIER_GAIN",
    "BARRIER_START",
    "BOUND_ACCEL",
    "BOUND_NONE",
    "BOUND_SPEED",
    "CATCH_UP_RATE",
    "MARGIN",
    "MAX_RATE",
    "RECOVERY_RATE",
    "LimitTimeScale",
    "coupling_rate",
    "dmp_share",
]

FloatArray = NDArray[np.float64]

#: Share of the limits the reference is kept within [1].
MARGIN = 0.9
#: Rate at which τ_a returns to nominal when no limit binds [1/s].
RECOVERY_RATE = 1.0
#: Dahlin's barrier: gain γ [1/s] and ε [1], and the share of the margin where it starts
#: (0: at once, as theirs).
BARRIER_GAIN = 0.5
BARRIER_EPSILON = 1e-3
BARRIER_START = 0.0
#: Largest ``τ̇_a/τ_a`` the term may contribute [1/s].
MAX_RATE = 100.0
#: Largest ``τ̇_a/τ_a`` at which the term catches up with the others' rise that
#: :meth:`LimitTimeScale.bound_rate` held back [1/s] (4 % of the DMP's speed a cycle).
CATCH_UP_RATE = 10.0
#: Codes of :attr:`LimitTimeScale.bound`: no limit binds (the ratio at most ``MARGIN``),
#: the speed limit, the acceleration limit (the larger of the two ratios).
BOUND_NONE, BOUND_SPEED, BOUND_ACCEL = 0, 1, 2


class LimitTimeScale:
    """The τ_a term of one arm (module docstring).

    Args:
        vmax: Joint speed limits (7,) [rad/s].
        accel: Joint acceleration limit [rad/s²].
        adapts: Whether the term follows the limits (``limits = "time_scale"``); False:
            the ratios are only measured (``"clip"``).

    Attributes:
        term: The current term ``c`` [1].
        term_rate: Its rate of the latest update [1/s].
        ratio: The limit ratio of the latest reference,
            ``max(speed_ratio, sqrt(accel_ratio))`` [1].
        speed_ratio: ``max_i |q̇_i|/q̇max_i`` of the latest reference [1].
        accel_ratio: ``max_i |Δq̇_i|/(q̈max Δt)`` of the latest reference [1].
        bound: Which limit binds (``BOUND_*``).
    """

    def __init__(self, vmax: FloatArray, accel: float, *, adapts: bool = True) -> None:
        self._vmax: list[float] = np.asarray(vmax, dtype=np.float64).tolist()
        self._accel = float(accel)
        self.adapts = adapts
        self.bound = BOUND_NONE
        self.term = 0.0
        self.term_rate = 0.0
        self.ratio = 0.0
        self.speed_ratio = 0.0
        self.accel_ratio = 0.0
        self._rho = 0.0
        self.rate_low = -math.inf
        self.rate_high = math.inf
        self.rate_cut = 0.0
        self.rate_cuts = 0
        self._coupled = 0.0

    def reset(self) -> None:
        """Back to the nominal time (a new movement)."""
        self.term = self.term_rate = self._rho = 0.0
        self.ratio = self.speed_ratio = self.accel_ratio = 0.0
        self.bound = BOUND_NONE
        self.rate_low, self.rate_high = -math.inf, math.inf
        self.rate_cut = self._coupled = 0.0

    def bound_rate(self, rate: float, coupled: float = 0.0) -> float:
        """The sum ``rate`` [1/s] of the rates of τ_a/τ's added terms this cycle (the
        shared term's, the measured deviation's, this term's), bounded so that with the
        paper's coupling's rate ``coupled`` (:func:`coupling_rate`) the whole τ̇_a/τ stays
        within the bounds the latest :meth:`update` left (:attr:`rate_low`,
        :attr:`rate_high`). The cut goes into :attr:`rate_cut`, which the next
        :meth:`update` takes off the term. The fused cycle does the same in its kernel
        (``compiled.W_RATE_LOW``: the bounds less ``coupled``)."""
        self._coupled = coupled
        high = self.rate_high - coupled
        low = self.rate_low - coupled
        if rate > high:
            bounded = high
        elif rate < low:
            bounded = low
        else:
            bounded = rate
        self.rate_cut = rate - bounded
        return bounded

    def update(
        self,
        qd: FloatArray,
        qd_prev: FloatArray | list[float],
        tau_ratio: float,
        dt: float,
        share: float = 1.0,
        accel_share: float = 1.0,
        applied: float | None = None,
    ) -> None:
        """Measure the reference (:meth:`measure`) and, if :attr:`adapts`, choose the
        term's rate and advance it over ``dt``; ``tau_ratio`` is τ_a/τ of the cycle.

        ``share`` [1] is the part of the reference's speed that is the DMP's own
        (:func:`dmp_share`): the term's feedforward brakes ``ẏ_c``, not the PD's catch-up,
        so its contribution to joint ``i`` is ``−ρ share q̇_i``. ``accel_share`` [1] is
        the part of the reference's acceleration that is the DMP's own: only that part
        slows down with τ_a, so only that part feeds the barrier. ``applied`` [1/s] is the
        rate of all the added terms of τ_a/τ (shared, measured deviation, this one) the
        cycle's DMP ran with, after :meth:`bound_rate` (None: this term's rate alone; the
        paper's coupling's rate as :meth:`bound_rate` was given it comes on top);
        :attr:`rate_cut`, what :meth:`bound_rate` took off it, is taken off the term, so
        that τ_a moves only as fast as the feedforward braked."""
        self.measure(qd, qd_prev, dt)
        if not self.adapts:
            return
        cut = self.rate_cut
        self.rate_cut = 0.0
        if abs(cut) > 1e-9 * (1.0 + abs(self.rate_high if cut > 0.0 else self.rate_low)):
            self.rate_cuts += 1  # (not the last bits of a rate the law put at a bound)
        own_rate = self.term_rate
        if applied is None:
            applied = own_rate
        # The whole τ̇_a/τ_a as the cycle ran (the paper's coupling and the added terms),
        # and the others' part of it (assumed to hold over the next cycle; bound_rate
        # catches what it does not).
        coupled = self._coupled  # the paper's coupling's, as bound_rate had it
        self._coupled = 0.0
        rho_added = (applied + coupled) / tau_ratio
        rho_others = (applied + coupled + cut - own_rate) / tau_ratio
        # The bounds on the added terms' ρ at the margin (soft) and at the limits (hard).
        soft = [-math.inf, math.inf]
        hard = [-math.inf, math.inf]
        a_max = self._accel
        a_lim = MARGIN * a_max
        barrier = 0.0
        floor = BARRIER_GAIN * BARRIER_EPSILON
        braked = rho_added * share
        braked_others = rho_others * share
        for v, p, v_max in zip(qd.tolist(), list(qd_prev), self._vmax, strict=True):
            accel = (v - p) / dt + braked * v  # without the added terms' braking
            # The barrier (from BARRIER_START of the margin on), on the acceleration
            # without this term's own braking.
            own = accel_share * abs(accel - braked_others * v)
            used = max(0.0, own / a_lim - BARRIER_START) / (1.0 - BARRIER_START)
            used *= used
            barrier += used / max(1.0 - used, floor)
            lever = share * v  # what ρ brakes of this joint's speed
            speed = abs(v)
            reach = abs(lever)
            if reach * MAX_RATE < 1e-3 * a_lim:
                continue  # (nearly) at rest: ρ cannot change its acceleration
            signed = accel if v > 0.0 else -accel
            for bounds, share_of in ((soft, MARGIN), (hard, 1.0)):
                a_bound = share_of * a_max
                b1 = (accel - a_bound) / lever
                b2 = (accel + a_bound) / lever
                low, high = (b1, b2) if b1 <= b2 else (b2, b1)
                if low <= MAX_RATE:  # else not within reach: left to the limiter
                    bounds[0] = max(bounds[0], low)
                if high >= -MAX_RATE:
                    bounds[1] = min(bounds[1], high)
                # The next cycle's speed within the limit (from below only).
                need = (speed + signed * dt - share_of * v_max) / (reach * dt)
                if need <= MAX_RATE:
                    bounds[0] = max(bounds[0], need)
        # Within the soft bounds if they leave room, else within the hard ones; the lower
        # bounds win a conflict.
        lo, hi = soft if soft[0] <= soft[1] else hard
        if hi < lo:
            hi = lo
        # The cut of the cycle: τ_a moved only as fast as the bounded rate did.
        term = self.term - cut * dt
        if term < 0.0:  # held back below the others' rise: catch up as fast as allowed
            rho = min(-term / (tau_ratio * dt), CATCH_UP_RATE)
        else:
            rho = -RECOVERY_RATE * term / (1.0 + term)
        rho += BARRIER_GAIN * barrier
        rho = max(min(rho, hi - rho_others), lo - rho_others)
        rho = min(rho, MAX_RATE)
        # c = τ_a/τ − (the rest of τ_a/τ), so ċ = ρ τ_a/τ; below 0 only as far as a cut
        # held the others back, and τ_a never below τ.
        new = max(min(0.0, 1.0 + self.term - tau_ratio), term + rho * tau_ratio * dt)
        if term >= 0.0 > new:
            new = 0.0  # the recovery does not cross the nominal time
        self.term_rate = (new - term) / dt
        self.term = new
        self._rho = self.term_rate / tau_ratio
        # The next cycle's bounds on the whole τ̇_a/τ (at this cycle's τ_a/τ).
        # (Within ±MAX_RATE: the bounds are linear in ρ, as −ρ q̇ is only for ρ Δt ≪ 1.)
        self.rate_low = max(lo, -MAX_RATE) * tau_ratio
        self.rate_high = max(min(hi, MAX_RATE), lo) * tau_ratio

    def measure(
        self, qd: FloatArray, qd_prev: FloatArray | list[float], dt: float
    ) -> tuple[float, float]:
        """The ratios of the reference speeds ``qd`` after the previous command's
        ``qd_prev`` (7,) [rad/s] over ``dt`` [s], into the attributes; returns the limit
        ratio and the largest joint speed [rad/s]."""
        speed = 0.0
        change = 0.0
        fastest = 0.0
        for v, p, v_max in zip(qd.tolist(), list(qd_prev), self._vmax, strict=True):
            r = abs(v) / v_max
            if r > speed:
                speed = r
            d = abs(v - p)
            if d > change:
                change = d
            if abs(v) > fastest:
                fastest = abs(v)
        accel = change / (self._accel * dt)
        root = math.sqrt(accel)
        ratio = max(speed, root)
        self.speed_ratio, self.accel_ratio, self.ratio = speed, accel, ratio
        if ratio <= MARGIN:
            self.bound = BOUND_NONE
        else:
            self.bound = BOUND_SPEED if speed >= root else BOUND_ACCEL
        return ratio, fastest


def dmp_share(twist: FloatArray, yd_c: FloatArray, w_c: FloatArray) -> float:
    """The part of the reference's twist ``[ẏ_a; ω_a]`` (6,) that is the coupled DMP's own
    ``[ẏ_c; ω_c]`` [m/s, rad/s], ``⟨v_a, v_c⟩/⟨v_a, v_a⟩`` within [0, 1] (1 at rest); the
    same of the reference's acceleration ``[ÿ_r; ω̇_r]`` (disturbance included) and the
    DMP's ``[ÿ_c; ω̇_c]``.

    The time scaling's feedforward ``−z τ̇_a/τ_a²`` brakes the DMP's velocity; a reference
    that lags the DMP (after a clamp, or a start whose first cycles the limiter ramps in)
    also moves by the PD's catch-up, which no τ_a brakes. Taking that part for the DMP's
    made the law see its own braking as acceleration still to come and raise τ_a without
    end (setup 2 at 4x: τ_a/τ to 3800 in 0.1 s). Likewise only the DMP's acceleration
    slows down with τ_a: the PD's answer to a push fed the barrier, which raised τ_a/τ to
    4.8e7 under a 2 cm push."""
    a = twist.tolist()
    c = yd_c.tolist() + w_c.tolist()
    aa = a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3] + a[4] * a[4] + a[5] * a[5]
    if aa <= 1e-18:
        return 1.0
    ac = a[0] * c[0] + a[1] * c[1] + a[2] * c[2] + a[3] * c[3] + a[4] * c[4] + a[5] * c[5]
    return min(1.0, max(0.0, ac / aa))


def coupling_rate(
    k_c: float,
    k_c_o: float,
    alpha_e: float,
    e_p: FloatArray,
    e_o: FloatArray,
    y_c: FloatArray,
    q_c: FloatArray,
    y_a: FloatArray,
    q_a: FloatArray,
) -> float:
    """The paper's coupling's ``d(k_c e_pᵀe_p + k_c,o e_oᵀe_o)/dt`` [1/s] at the start of a
    tick: ``2(k_c e_pᵀė_p + k_c,o e_oᵀė_o)`` with ``ė_p = α_e(y_a − y_c − e_p)`` and
    ``ė_o = α_e(log(q_a ⊗ q̄_c) − e_o)``, as the tick's τ̇_a has it (q_a sign-aligned
    with q_c; the log-linear form's q_c from its state to the last bits)."""
    qa = q_a.tolist()
    qc = q_c.tolist()
    if qa[0] * qc[0] + qa[1] * qc[1] + qa[2] * qc[2] + qa[3] * qc[3] < 0.0:
        qa = [-qa[0], -qa[1], -qa[2], -qa[3]]
    d = log_of_product(qa, qc)
    ep, eo = e_p.tolist(), e_o.tolist()
    yc, ya = y_c.tolist(), y_a.tolist()
    pos = 0.0
    ori = 0.0
    for i in range(3):
        pos += ep[i] * alpha_e * (ya[i] - yc[i] - ep[i])
        ori += eo[i] * alpha_e * (d[i] - eo[i])
    return 2.0 * (k_c * pos + k_c_o * ori)
