"""The compiled twin of :meth:`egm_dmp.control.deviation.MeasuredDeviation.update` (numba;
see :mod:`egm_dmp.dmp.jit`), the fused cycle (:data:`CYCLE`: a running cycle of
:class:`~egm_dmp.control.cycle.ControlCycle` after the model terms in one call; the block
comment before it, and ``docs/control-cycle.md``), and the warm-up of every kernel of the
package.

:data:`DEVIATION` does one whole cycle of the measured deviation in one call: the push
into the ring of references, the cost of every lag, the lag update (its gates, the
weighted mean of the costs, the parabola's vertex), the deviation from the reference
interpolated at the lag, and the filter and the term. It states the reference's
operations in the reference's order; the reference's dot products (NumPy's, which may
hand them to BLAS) are plain loops here, which can change the last bit.
``tests/unit/control/test_deviation_kernel.py`` holds it to the reference, and
``tests/unit/control/test_fused_cycle.py`` the fused cycle to the reference cycle.

Arrays (built by :func:`deviation_params` and :func:`deviation_state`):

* ``params`` (read only): α_e, k_dev, k_dev,o, the two dead bands, ν_max, the weight β
  of a new sample in the costs' mean, the smallest reference step that updates the lag;
* ``state``: the newest ring row, 1.0 while the ring is empty (else 0.0), ν, the updates
  so far, the term and its rate, e_m,p (3), e_m,o (3), δ_p (3), δ_o (3), the previous
  measured joints (7), then the costs' mean (J) and this cycle's costs (J), J the number
  of candidate lags;
* ``ring`` (J + 1 rows): per reference its joints (7), tool position (3) and tool
  orientation (4, wxyz).

:func:`warm_up` compiles (or loads from the cache) and primes this layer's kernels and
those of :func:`egm_dmp.robot.compiled.warm_up` (which includes ``egm_dmp.dmp``'s): the
daemon calls it before its first cycle.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from egm_dmp.control import telemetry
from egm_dmp.control.telemetry import LAYOUT
from egm_dmp.dmp import compiled as dmp_compiled
from egm_dmp.dmp import coupling
from egm_dmp.dmp.compiled import _tick
from egm_dmp.dmp.coupling import NEAR_SINGULAR_MARGIN
from egm_dmp.dmp.jit import Kernel, release_compiler_pages
from egm_dmp.robot import compiled as robot_compiled
from egm_dmp.robot.compiled import _contact, _ik, _observer

__all__ = [
    "CYCLE",
    "DEVIATION",
    "KERNELS",
    "cycle_config",
    "deviation_params",
    "deviation_state",
    "warm_up",
]

FloatArray = NDArray[np.float64]

# Offsets in ``params``.
P_ALPHA, P_K_P, P_K_O, P_BAND_P, P_BAND_O, P_NU_MAX, P_BETA, P_MIN_STEP = range(8)
PARAMS_SIZE = 8
# Offsets in ``state``.
S_HEAD, S_EMPTY, S_NU, S_UPDATES, S_TERM, S_RATE = range(6)
S_E_P, S_E_O, S_DP, S_DO, S_Q_PREV = 6, 9, 12, 15, 18
S_COST_MEAN = 25  # then the costs' mean (J), then this cycle's costs (J)
# Columns of ``ring``.
R_Q, R_Y, R_QUAT = 0, 7, 10
RING_COLUMNS = 14


def deviation_params(
    alpha: float,
    k_p: float,
    k_o: float,
    band_p: float,
    band_o: float,
    nu_max: float,
    beta: float,
    min_step: float,
) -> FloatArray:
    """The ``params`` array of :data:`DEVIATION` (read only)."""
    out = np.array((alpha, k_p, k_o, band_p, band_o, nu_max, beta, min_step), dtype=np.float64)
    out.setflags(write=False)
    return out


def deviation_state(n_lags: int, nu: float) -> tuple[FloatArray, FloatArray]:
    """``(state, ring)`` of :data:`DEVIATION` for ``n_lags`` candidate lags: the ring
    empty, ν at ``nu``, no update yet, the filter at zero."""
    state = np.zeros(S_COST_MEAN + 2 * n_lags)
    state[S_EMPTY] = 1.0
    state[S_NU] = nu
    return state, np.zeros((n_lags + 1, RING_COLUMNS))


# --- helpers (compiled with the kernel) ------------------------------------------------


def _argmin(v: FloatArray, start: int, n: int) -> int:
    """``np.argmin(v[start:start + n])``: the first smallest, or the first NaN."""
    best = 0
    smallest = v[start]
    if smallest != smallest:
        return 0
    for i in range(1, n):
        x = v[start + i]
        if x != x:
            return i
        if x < smallest:
            smallest = x
            best = i
    return best


def _vertex(params: FloatArray, state: FloatArray, n: int) -> float:
    """ν at the minimum of the costs' mean (rows 1..J), by the parabola through three."""
    c0 = S_COST_MEAN
    j = _argmin(state, c0, n)
    i = min(max(j, 1), n - 2)
    a = state[c0 + (i - 1) % n]
    b = state[c0 + i % n]
    c = state[c0 + (i + 1) % n]
    curvature = a - 2.0 * b + c
    nu = float(j + 1)
    if curvature > 0.0:
        nu = i + 1 + 0.5 * (a - c) / curvature
    lo = nu if nu > 1.0 else 1.0  # max(1.0, ν), NaN giving 1.0
    nu_max = params[P_NU_MAX]
    return lo if lo < nu_max else nu_max  # min(ν_max, ·)


def _deviation(
    params: FloatArray,
    state: FloatArray,
    ring: FloatArray,
    ym: FloatArray,
    qm: FloatArray,
) -> tuple[float, float]:
    """δ_p, δ_o into ``state`` and the filter a tick on; returns (‖δ_p‖, ‖δ_o‖)."""
    n = ring.shape[0] - 1
    rows = n + 1
    head = int(state[S_HEAD])
    nu = state[S_NU]
    j0 = min(int(nu), n - 1)
    f = nu - j0
    r0 = head - (j0 - 1)
    if r0 < 0:
        r0 += rows
    r1 = head - j0
    if r1 < 0:
        r1 += rows
    g = 1.0 - f
    for i in range(3):
        state[S_DP + i] = ym[i] - (g * ring[r0, R_Y + i] + f * ring[r1, R_Y + i])
    o = R_QUAT
    a0, a1, a2, a3 = ring[r0, o], ring[r0, o + 1], ring[r0, o + 2], ring[r0, o + 3]
    b0, b1, b2, b3 = ring[r1, o], ring[r1, o + 1], ring[r1, o + 2], ring[r1, o + 3]
    if a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3 < 0.0:
        f = -f
    w = g * a0 + f * b0
    x = g * a1 + f * b1
    y = g * a2 + f * b2
    z = g * a3 + f * b3
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w1, x1, y1, z1 = w / norm, x / norm, y / norm, z / norm
    # d(q_meas ⊗ r̄), the sign of r chosen so that the angle is at most π.
    w0, x0, y0, z0 = qm[0], qm[1], qm[2], qm[3]
    w = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    x = -w0 * x1 + x0 * w1 - y0 * z1 + z0 * y1
    y = -w0 * y1 + y0 * w1 - z0 * x1 + x0 * z1
    z = -w0 * z1 + z0 * w1 - x0 * y1 + y0 * x1
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n_u = math.sqrt(x * x + y * y + z * z)
    if n_u == 0.0:
        state[S_DO], state[S_DO + 1], state[S_DO + 2] = 0.0, 0.0, 0.0
    else:
        k = 2.0 * math.atan2(n_u, w) / n_u
        state[S_DO], state[S_DO + 1], state[S_DO + 2] = k * x, k * y, k * z
    p0, p1, p2 = state[S_DP], state[S_DP + 1], state[S_DP + 2]
    o0, o1, o2 = state[S_DO], state[S_DO + 1], state[S_DO + 2]
    return math.sqrt(p0 * p0 + p1 * p1 + p2 * p2), math.sqrt(o0 * o0 + o1 * o1 + o2 * o2)


def _filter(params: FloatArray, state: FloatArray, norm_p: float, norm_o: float, dt: float) -> None:
    """The term and its rate at the start of the tick into ``state``, then e_m a tick on."""
    band_p, band_o = params[P_BAND_P], params[P_BAND_O]
    sp = 0.0 if norm_p <= band_p else 1.0 - band_p / norm_p
    so = 0.0 if norm_o <= band_o else 1.0 - band_o / norm_o
    alpha, k_p, k_o = params[P_ALPHA], params[P_K_P], params[P_K_O]
    rate = 0.0
    term = 0.0
    decay = math.exp(-alpha * dt)
    for i in range(3):
        dpi = sp * state[S_DP + i]
        doi = so * state[S_DO + i]
        ep = state[S_E_P + i]
        eo = state[S_E_O + i]
        term += k_p * ep * ep + k_o * eo * eo
        rate += k_p * ep * (dpi - ep) + k_o * eo * (doi - eo)
        # Exact for δ held over the tick.
        state[S_E_P + i] = dpi + (ep - dpi) * decay
        state[S_E_O + i] = doi + (eo - doi) * decay
    state[S_TERM] = term
    state[S_RATE] = 2.0 * alpha * rate


# --- the kernel -----------------------------------------------------------------------


def _update(
    params: FloatArray,
    state: FloatArray,
    ring: FloatArray,
    q_ref: FloatArray,
    y_ref: FloatArray,
    quat_ref: FloatArray,
    q_meas: FloatArray,
    y_meas: FloatArray,
    quat_meas: FloatArray,
    dt: float,
) -> tuple[float, float, float, int]:
    """One :meth:`MeasuredDeviation.update` on the arrays: (tracking value, term, its rate,
    updates so far). A tracking value of −1.0: a wrong shape, nothing changed."""
    rows = ring.shape[0]
    n = rows - 1
    if (
        q_ref.size != 7 or y_ref.size != 3 or quat_ref.size != 4 or q_meas.size != 7
        or y_meas.size != 3 or quat_meas.size != 4 or params.size != PARAMS_SIZE
        or ring.shape[1] != RING_COLUMNS or n < 2 or state.size != S_COST_MEAN + 2 * n
    ):  # fmt: skip
        return -1.0, 0.0, 0.0, 0
    # Push the reference (the first one after a restart fills the whole ring).
    if state[S_EMPTY] != 0.0:
        for k in range(7):
            state[S_Q_PREV + k] = q_ref[k]
        for r in range(rows):
            for k in range(7):
                ring[r, R_Q + k] = q_ref[k]
            for k in range(3):
                ring[r, R_Y + k] = y_ref[k]
            for k in range(4):
                ring[r, R_QUAT + k] = quat_ref[k]
        head = 0
        state[S_EMPTY] = 0.0
    else:
        head = int(state[S_HEAD]) + 1
        if head == rows:
            head = 0
        for k in range(7):
            ring[head, R_Q + k] = q_ref[k]
        for k in range(3):
            ring[head, R_Y + k] = y_ref[k]
        for k in range(4):
            ring[head, R_QUAT + k] = quat_ref[k]
    state[S_HEAD] = head

    # The cost of every lag j + 1 (rows), ring row head − j.
    c1 = S_COST_MEAN + n
    for j in range(n):
        r = head - j
        if r < 0:
            r += rows
        s = 0.0
        for k in range(7):
            d = ring[r, R_Q + k] - q_meas[k]
            s += d * d
        state[c1 + j] = s

    # The lag update, behind its gates (the reference's _update_lag).
    j = _argmin(state, c1, n)
    row = head - j
    if row < 0:
        row += rows
    older = row - 1 if row > 0 else rows - 1
    s = 0.0
    for k in range(7):
        d = ring[row, R_Q + k] - ring[older, R_Q + k]
        s += d * d
    ref_step = math.sqrt(s)
    update = not ref_step < params[P_MIN_STEP]
    if update:
        s = 0.0
        for k in range(7):
            d = q_meas[k] - state[S_Q_PREV + k]
            s += d * d
        meas_step = math.sqrt(s)
        update = 0.5 * ref_step <= meas_step <= 2.0 * ref_step
    if update:
        s = 0.0
        for k in range(3):
            d = y_meas[k] - ring[row, R_Y + k]
            s += d * d
        update = not math.sqrt(s) > params[P_BAND_P]
    if update:
        c = 0.0
        for k in range(4):
            c += quat_meas[k] * ring[row, R_QUAT + k]
        c = abs(c)
        angle = 2.0 * math.acos(c if c < 1.0 else 1.0)
        update = not angle > params[P_BAND_O]
    if update:
        c0 = S_COST_MEAN
        if state[S_UPDATES] != 0.0:
            beta = params[P_BETA]
            for k in range(n):
                state[c0 + k] += beta * (state[c1 + k] - state[c0 + k])
        else:
            for k in range(n):
                state[c0 + k] = state[c1 + k]
        state[S_UPDATES] += 1.0
        state[S_NU] = _vertex(params, state, n)
    for k in range(7):
        state[S_Q_PREV + k] = q_meas[k]

    norm_p, norm_o = _deviation(params, state, ring, y_meas, quat_meas)
    _filter(params, state, norm_p, norm_o, dt)
    value = norm_o if norm_o > norm_p else norm_p  # max(‖δ_p‖, ‖δ_o‖)
    return value, state[S_TERM], state[S_RATE], int(state[S_UPDATES])


#: :meth:`egm_dmp.control.deviation.MeasuredDeviation.update`, compiled.
DEVIATION = Kernel(
    _update,
    "(ro1, w1, w2, ro1, ro1, ro1, ro1, ro1, ro1, f8)",
    helpers=(_argmin, _vertex, _deviation, _filter),
)

# --- the fused cycle ------------------------------------------------------------------
#
# :data:`CYCLE` is the arithmetic of one running cycle of
# :meth:`egm_dmp.control.cycle.ControlCycle.cycle` after the model terms, in one call: the
# measured deviation (or the plain tracking error), the contact estimate (momentum observer,
# wrench, stages), the coupled DMP tick, the IK, the command limits and the telemetry. It
# calls the per-stage kernels themselves (:data:`DEVIATION`,
# :data:`egm_dmp.robot.compiled.OBSERVER` and ``CONTACT``, ``IK``,
# :data:`egm_dmp.dmp.compiled.TICK`: ``depends``, so their machine code is reused, not
# compiled again) in the reference's order, and states the limiter and the telemetry as
# :class:`~egm_dmp.control.limiter.CommandLimiter` and
# :class:`~egm_dmp.control.views.TelemetryViews` write them.

#: Offsets in the fused cycle's ``cfg`` (read only, :func:`cycle_config`).
C_K_C, C_K_C_O, C_ALPHA_E, C_K_P, C_K_V, C_K_P_O, C_K_V_O = range(7)
C_SUBSTEPS, C_TOL, C_MAX_POSE_ERROR, C_ACCEL, C_RAMP_TIME = 7, 8, 9, 10, 11
C_DAMPING_SQ, C_USE_DEADZONE, C_SOURCE_TORQUE, C_DEVIATION = 12, 13, 14, 15
C_VMAX, C_LOWER, C_UPPER, C_GAINS, C_DEADZONE, C_STAGES = 16, 23, 30, 37, 44, 51
CYCLE_CONFIG_SIZE = 65

#: The flat DMP state of the fused cycle (:class:`~egm_dmp.dmp.coupling.LoopState`'s
#: fields after ``t``, in their order): x, y_c, z, q_c, ω_z, e_p, e_o, ε_c, η.
L_X, L_Y_C, L_Z, L_Q_C, L_OMEGA_Z, L_E_P, L_E_O, L_EPS_C, L_ETA = 0, 1, 4, 7, 11, 14, 17, 20, 23
LOOP_SIZE = 26

#: Offsets in the fused cycle's ``work`` (outputs and scratch, :data:`WORK_SIZE`): the
#: tick's ``out`` (egm_dmp.dmp.compiled), the IK's ``out`` (egm_dmp.robot.compiled), the
#: contact estimate (raw wrench, filtered wrench, disturbance, τ̂_ext, in contact, fit
#: residual, saturated, the hysteresis counters above and below), τ̂_ext scratch, the
#: incoming DMP state, the twist J q̇_r, the ξ norms, [ÿ_r; ω̇_r] + disturbance, scalars,
#: and the measured pose and the reference's.
W_TICK = 0
W_IK = W_TICK + dmp_compiled.OUT_SIZE
W_EST = W_IK + robot_compiled.IK_OUT_SIZE
EST_SIZE = 30
W_TAU_EXT = W_EST + EST_SIZE
W_STATE_IN = W_TAU_EXT + 7
W_TWIST = W_STATE_IN + LOOP_SIZE
W_NORMS = W_TWIST + 6
W_XDD = W_NORMS + 10
W_TRACKING = W_XDD + 6
W_ERR_SQ_P, W_ERR_SQ_O = W_TRACKING + 1, W_TRACKING + 2
W_POSES = W_TRACKING + 3  # y_m (3), q_m (4), y_a (3), q_a (4): the poses, w-first
#: The bounds on the rate of τ_a/τ's added terms (shared, measured deviation, limits) the
#: caller sets (LimitTimeScale.rate_low, rate_high; ±inf: none), the rate the tick ran
#: with, and what the bounds cut off it.
W_RATE_LOW = W_POSES + 14
W_RATE_HIGH, W_RATE_APPLIED, W_RATE_CUT = W_RATE_LOW + 1, W_RATE_LOW + 2, W_RATE_LOW + 3
WORK_SIZE = W_RATE_LOW + 4

#: Status of :data:`CYCLE` below zero: a wrong shape (nothing changed); a contact input that
#: is not finite (nothing changed: the per-stage path rejects it); the tracking error above
#: its limit (only the deviation advanced); the IK or the limits without a finite command
#: (the contact estimate and the DMP advanced, as in the reference); J Jᵀ + λ² I not
#: positive definite (the observer advanced).
CYCLE_BAD_SHAPE, CYCLE_REJECT, CYCLE_TRACKING, CYCLE_IK, CYCLE_LIMIT, CYCLE_SINGULAR = (
    -1, -2, -3, -4, -5, -6
)  # fmt: skip
#: Bits of a status at or above zero.
CYCLE_LIMITED, CYCLE_CONVERGED, CYCLE_DIVERGED = 1, 2, 4


LAYOUT_SIZE = LAYOUT.size


def cycle_config(
    *,
    gains: tuple[float, ...],
    substeps: int,
    tolerance: float,
    max_pose_error: float,
    accel: float,
    ramp_time: float,
    vmax: FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    torque: bool,
    deviation: bool,
    damping_sq: float,
    deadzone: tuple[float, ...] | None,
    observer_gains: FloatArray | None,
    stages: FloatArray | None,
) -> FloatArray:
    """The ``cfg`` array of :data:`CYCLE` (read only): the coupling and PD gains (k_c,
    k_c,o, α_e, k_p, k_v, k_p,o, k_v,o), the DMP's sub-steps, the convergence tolerance,
    the tracking limit, the limiter's acceleration limit, ramp-in time, speed limits and
    position range, whether the contact comes from the torques and whether the measured
    deviation runs, and the torque estimator's λ², joint dead zone, observer gains and
    stage settings (``WrenchStages``' array)."""
    out = np.zeros(CYCLE_CONFIG_SIZE)
    out[C_K_C : C_K_C + 7] = gains
    out[C_SUBSTEPS] = substeps
    out[C_TOL] = tolerance
    out[C_MAX_POSE_ERROR] = max_pose_error
    out[C_ACCEL] = accel
    out[C_RAMP_TIME] = ramp_time
    out[C_VMAX : C_VMAX + 7] = vmax
    out[C_LOWER : C_LOWER + 7] = lower
    out[C_UPPER : C_UPPER + 7] = upper
    out[C_SOURCE_TORQUE] = 1.0 if torque else 0.0
    out[C_DEVIATION] = 1.0 if deviation else 0.0
    out[C_DAMPING_SQ] = damping_sq
    if deadzone is not None:
        out[C_DEADZONE : C_DEADZONE + 7] = deadzone
        out[C_USE_DEADZONE] = 1.0 if any(deadzone) else 0.0
    if observer_gains is not None:
        out[C_GAINS : C_GAINS + 7] = observer_gains
    if stages is not None:
        out[C_STAGES : C_STAGES + 14] = stages
    out.setflags(write=False)
    return out


def _tel(name: str) -> int:
    return int(LAYOUT.slice(name).start)


_T_POS_ERROR, _T_VEL_ERROR, _T_D_AC = _tel("pos_error"), _tel("vel_error"), _tel("d_ac")
_T_ANG_VEL_ERROR, _T_E, _T_X = _tel("ang_vel_error"), _tel("e"), _tel("x")
_T_YC_MINUS_G, _T_Z, _T_D_CG = _tel("yc_minus_g"), _tel("z"), _tel("d_cg")
_T_OMEGA_Z, _T_TAU_A = _tel("omega_z"), _tel("tau_a")
_T_WRENCH, _T_CONTACT, _T_DISTURBANCE = _tel("wrench"), _tel("contact"), _tel("disturbance")
_T_YDD_R, _T_WD_R = _tel("ydd_r"), _tel("wd_r")
_T_Q_REF, _T_QD_REF = _tel("q_ref"), _tel("qd_ref")
_T_Y_A, _T_Q_A, _T_Y_C, _T_Q_C = _tel("y_a"), _tel("q_a"), _tel("y_c"), _tel("q_c")
_T_SATURATED, _T_NEAR_SINGULAR = _tel("saturated"), _tel("near_singular")
_NEAR_SINGULAR = 2.0 * math.pi - NEAR_SINGULAR_MARGIN
_TICK_STATE, _TICK_X, _TICK_TAU = dmp_compiled.STATE_AT, dmp_compiled.X_AT, dmp_compiled.TAU_AT
_TICK_NORM_CG = dmp_compiled.NORM_CG_AT


def _finite(v: FloatArray) -> bool:
    for i in range(v.size):
        x = v[i]
        if x - x != 0.0:
            return False
    return True


def _limit(
    cfg: FloatArray, q: FloatArray, qd: FloatArray, prev_q: FloatArray, prev_qd: FloatArray,
    session_time: float, dt: float, out: FloatArray,
) -> int:  # fmt: skip
    """:meth:`CommandLimiter.limit`: the command into ``out`` (q, q̇); 1 if a clamp acted,
    0 if not, −1 for a command that is not finite."""
    if not (_finite(q) and _finite(qd)):
        return -1
    ramp = 1.0
    ramp_time = cfg[C_RAMP_TIME]
    if ramp_time > 0.0:
        r = session_time / ramp_time
        r = r if r > 0.05 else 0.05
        ramp = r if r < 1.0 else 1.0
    dv_max = cfg[C_ACCEL] * ramp * dt
    worst_dv = 0.0
    ratio = 0.0
    inside = True
    for i in range(7):
        change = abs(qd[i] - prev_qd[i])
        if change > worst_dv:
            worst_dv = change
        r = abs(qd[i]) / cfg[C_VMAX + i]
        if r > ratio:
            ratio = r
        x = q[i]
        if x < cfg[C_LOWER + i] or x > cfg[C_UPPER + i]:
            inside = False
    for i in range(7):
        out[i] = q[i]
        out[7 + i] = qd[i]
    if inside and worst_dv <= dv_max and ratio <= 1.0:
        return 0
    limited = False
    if worst_dv > dv_max:
        scale = dv_max / worst_dv
        for i in range(7):
            out[7 + i] = prev_qd[i] + (qd[i] - prev_qd[i]) * scale
        limited = True
    ratio = abs(out[7]) / cfg[C_VMAX]
    for i in range(1, 7):
        r = abs(out[7 + i]) / cfg[C_VMAX + i]
        if r > ratio:
            ratio = r
    if ratio > 1.0:
        for i in range(7):
            out[7 + i] = out[7 + i] / ratio
        limited = True
    if limited:
        for i in range(7):
            out[i] = prev_q[i] + out[7 + i] * dt
    outside = False
    for i in range(7):
        if out[i] < cfg[C_LOWER + i] or out[i] > cfg[C_UPPER + i]:
            outside = True
    if outside:
        for i in range(7):
            lower, upper, p, x = cfg[C_LOWER + i], cfg[C_UPPER + i], prev_q[i], out[i]
            lo = lower if lower < p else p
            hi = upper if upper > p else p
            if x < lower or x > upper:
                out[7 + i] = 0.0
            x = x if x > lo else lo
            out[i] = x if x < hi else hi
        limited = True
    return 1 if limited else 0


def _pose(xyzquat: FloatArray, out: FloatArray, at: int) -> None:
    """:func:`egm_dmp.robot.kinematics.pose_of` into ``out[at : at + 7]``."""
    for i in range(3):
        out[at + i] = xyzquat[i]
    qx, qy, qz, qw = xyzquat[3], xyzquat[4], xyzquat[5], xyzquat[6]
    if qw < 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    out[at + 3], out[at + 4], out[at + 5], out[at + 6] = qw, qx, qy, qz


def _norm3(a: float, b: float, c: float) -> float:
    return math.sqrt(a * a + b * b + c * c)


def _record(
    dmp: FloatArray, work: FloatArray, y_a: FloatArray, y_m: FloatArray, q_m: FloatArray,
    ref: FloatArray, saturated: bool, near_singular: bool, tele: FloatArray,
) -> None:  # fmt: skip
    """:meth:`TelemetryViews.record_step` and the cycle's ``_finish`` into ``tele``; the ξ
    norms into ``work``."""
    s = W_STATE_IN
    t = W_TICK
    tw = W_TWIST
    for i in range(3):
        tele[_T_POS_ERROR + i] = y_a[i] - work[s + L_Y_C + i]
        tele[_T_VEL_ERROR + i] = work[tw + i] - work[t + 6 + i]
        tele[_T_D_AC + i] = work[t + 18 + i]
        tele[_T_ANG_VEL_ERROR + i] = work[tw + 3 + i] - work[t + 9 + i]
        tele[_T_E + i] = work[s + L_E_P + i]
        tele[_T_E + 3 + i] = work[s + L_E_O + i]
        tele[_T_YC_MINUS_G + i] = work[s + L_Y_C + i] - dmp[4 + i]
        tele[_T_Z + i] = work[s + L_Z + i]
        tele[_T_D_CG + i] = work[t + 21 + i]
        tele[_T_OMEGA_Z + i] = work[s + L_OMEGA_Z + i]
        tele[_T_YDD_R + i] = work[t + i]
        tele[_T_WD_R + i] = work[t + 3 + i]
        tele[_T_Y_A + i] = y_m[i]
        tele[_T_Y_C + i] = work[s + L_Y_C + i]
    x = work[s + L_X]
    tele[_T_X] = x
    tele[_T_TAU_A] = work[t + _TICK_TAU]
    c = s + L_Q_C
    n0, n1, n2, n3 = q_m[0], q_m[1], q_m[2], q_m[3]
    if not n0 * work[c] + n1 * work[c + 1] + n2 * work[c + 2] + n3 * work[c + 3] >= 0.0:
        n0, n1, n2, n3 = -n0, -n1, -n2, -n3
    tele[_T_Q_A], tele[_T_Q_A + 1], tele[_T_Q_A + 2], tele[_T_Q_A + 3] = n0, n1, n2, n3
    for i in range(4):
        tele[_T_Q_C + i] = work[c + i]
    tele[_T_SATURATED] = 1.0 if saturated else 0.0
    tele[_T_NEAR_SINGULAR] = 1.0 if near_singular else 0.0
    for i in range(14):
        tele[_T_Q_REF + i] = ref[i]
    e = _T_E
    n = W_NORMS
    work[n] = _norm3(tele[_T_POS_ERROR], tele[_T_POS_ERROR + 1], tele[_T_POS_ERROR + 2])
    work[n + 1] = _norm3(tele[_T_VEL_ERROR], tele[_T_VEL_ERROR + 1], tele[_T_VEL_ERROR + 2])
    work[n + 2] = _norm3(tele[_T_D_AC], tele[_T_D_AC + 1], tele[_T_D_AC + 2])
    work[n + 3] = _norm3(
        tele[_T_ANG_VEL_ERROR], tele[_T_ANG_VEL_ERROR + 1], tele[_T_ANG_VEL_ERROR + 2]
    )
    work[n + 4] = math.sqrt(
        tele[e] * tele[e] + tele[e + 1] * tele[e + 1] + tele[e + 2] * tele[e + 2]
        + tele[e + 3] * tele[e + 3] + tele[e + 4] * tele[e + 4] + tele[e + 5] * tele[e + 5]
    )  # fmt: skip
    work[n + 5] = abs(x)
    work[n + 6] = _norm3(tele[_T_YC_MINUS_G], tele[_T_YC_MINUS_G + 1], tele[_T_YC_MINUS_G + 2])
    work[n + 7] = _norm3(tele[_T_Z], tele[_T_Z + 1], tele[_T_Z + 2])
    work[n + 8] = _norm3(tele[_T_D_CG], tele[_T_D_CG + 1], tele[_T_D_CG + 2])
    work[n + 9] = _norm3(tele[_T_OMEGA_Z], tele[_T_OMEGA_Z + 1], tele[_T_OMEGA_Z + 2])


def _cycle(
    cfg: FloatArray, joints: FloatArray, ik_settings: FloatArray, dmp: FloatArray,
    nodes: FloatArray, dev_params: FloatArray, dev_state: FloatArray, dev_ring: FloatArray,
    q: FloatArray, qd: FloatArray, tau: FloatArray, pose_m: FloatArray,
    jac_m: FloatArray, mass: FloatArray, coriolis: FloatArray, gravity: FloatArray,
    pose_r: FloatArray, jac_r: FloatArray, drift: FloatArray, twist: FloatArray,
    ref: FloatArray, sent: FloatArray, q_pref: FloatArray, disturbance: FloatArray,
    momentum: FloatArray, residual: FloatArray, lowpass: FloatArray, loop: FloatArray,
    dt: float, session_time: float, extra: float, extra_rate: float,
    work: FloatArray, tele: FloatArray, new_ref: FloatArray,
) -> int:  # fmt: skip
    """One running cycle after the model terms (the block comment above): a status
    (``CYCLE_*``); the new command in ``new_ref`` (q, q̇), the state advanced in place.

    ``pose_m``, ``pose_r``: the tool's pose at the measured joints and at the reference,
    as Pinocchio's ``SE3ToXYZQUAT`` (x, y, z, qx, qy, qz, qw); made w-first with w >= 0
    here (:func:`egm_dmp.robot.kinematics.pose_of`). ``ref`` and ``sent`` (14 each): the
    joint reference the cycle integrates and the command sent last (q, q̇). ``tau`` is
    empty without a torque reading (the estimate is then zero); ``disturbance`` empty or
    the injected (6,).
    """
    if (
        cfg.size != CYCLE_CONFIG_SIZE or q.size != 7 or qd.size != 7 or pose_m.size != 7
        or pose_r.size != 7 or drift.size != 6
        or jac_r.shape[0] != 6 or jac_r.shape[1] != 7 or ref.size != 14 or sent.size != 14
        or q_pref.size != 7 or loop.size != LOOP_SIZE or work.size != WORK_SIZE
        or new_ref.size != 14 or tele.size != LAYOUT_SIZE or nodes.shape[1] != 12
        or (disturbance.size != 0 and disturbance.size != 6) or dmp.size != 27
        or joints.shape[0] != 5 or joints.shape[1] != 7 or ik_settings.size != 8
    ):  # fmt: skip
        return CYCLE_BAD_SHAPE
    torque = cfg[C_SOURCE_TORQUE] != 0.0 and tau.size != 0
    if torque:
        if (
            tau.size != 7 or gravity.size != 7 or jac_m.shape[0] != 6 or jac_m.shape[1] != 7
            or mass.shape[0] != 7 or mass.shape[1] != 7 or coriolis.shape[0] != 7
            or coriolis.shape[1] != 7 or momentum.size != 7 or residual.size != 7
            or lowpass.size != 6
        ):  # fmt: skip
            return CYCLE_BAD_SHAPE
        # ContactEstimator.update's gate: nothing non-finite, dt > 0; else the per-stage
        # path (which rejects the input) takes the cycle.
        if not (dt > 0.0 and _finite(q) and _finite(qd) and _finite(tau)):
            return CYCLE_REJECT
    q_r = ref[0:7]
    qd_r = ref[7:14]
    p = W_POSES
    _pose(pose_m, work, p)
    _pose(pose_r, work, p + 7)
    y_m = work[p : p + 3]
    q_m = work[p + 3 : p + 7]
    y_a = work[p + 7 : p + 10]
    q_a = work[p + 10 : p + 14]

    # The tracking supervision: the measured deviation, or the plain pose error.
    if cfg[C_DEVIATION] != 0.0:
        value, _, _, _ = _update(dev_params, dev_state, dev_ring, q_r, y_a, q_a, q, y_m, q_m, dt)
        if value < 0.0:
            return CYCLE_BAD_SHAPE
        tracking = value
    else:
        d0, d1, d2 = y_m[0] - y_a[0], y_m[1] - y_a[1], y_m[2] - y_a[2]
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        c = abs(q_m[0] * q_a[0] + q_m[1] * q_a[1] + q_m[2] * q_a[2] + q_m[3] * q_a[3])
        angle = 2.0 * math.acos(c if c < 1.0 else 1.0)
        tracking = angle if angle > dist else dist
    work[W_TRACKING] = tracking
    if tracking > cfg[C_MAX_POSE_ERROR]:
        return CYCLE_TRACKING

    # The twist J(q_r) q̇_r the PD closes on: the caller's (NumPy's product, the
    # reference's last bits), else a plain loop.
    if twist.size == 6:
        for i in range(6):
            work[W_TWIST + i] = twist[i]
    else:
        for i in range(6):
            v = 0.0
            for k in range(7):
                v += jac_r[i, k] * qd_r[k]
            work[W_TWIST + i] = v

    # The contact estimate (ContactEstimator.update), into work and the telemetry.
    e = W_EST
    if torque:
        _observer(mass, coriolis, gravity, qd, tau, dt, cfg[C_GAINS : C_GAINS + 7], momentum,
                  residual)  # fmt: skip
        fit, above, below, in_contact, saturated = _contact(
            jac_m, residual, cfg[C_DEADZONE : C_DEADZONE + 7], cfg[C_USE_DEADZONE] != 0.0,
            cfg[C_DAMPING_SQ], work[W_TAU_EXT : W_TAU_EXT + 7], work[e : e + 6], dt,
            cfg[C_STAGES : C_STAGES + 14], lowpass, int(work[e + 28]), int(work[e + 29]),
            work[e + 25] != 0.0, work[e + 6 : e + 25],
        )  # fmt: skip
        if fit < 0.0:
            return CYCLE_SINGULAR
        work[e + 25] = 1.0 if in_contact else 0.0
        work[e + 26] = fit
        work[e + 27] = 1.0 if saturated else 0.0
        work[e + 28] = above
        work[e + 29] = below
        for i in range(6):
            tele[_T_WRENCH + i] = work[e + 6 + i]
            tele[_T_DISTURBANCE + i] = work[e + 12 + i]
        tele[_T_CONTACT] = 1.0 if in_contact else 0.0
    else:
        for i in range(6):
            tele[_T_WRENCH + i] = 0.0
            tele[_T_DISTURBANCE + i] = 0.0
        tele[_T_CONTACT] = 0.0
    if disturbance.size == 6:
        for i in range(6):
            tele[_T_DISTURBANCE + i] = tele[_T_DISTURBANCE + i] + disturbance[i]

    # The coupled DMP tick (coupling.step), from the incoming state kept in work.
    if cfg[C_DEVIATION] != 0.0:
        extra += dev_state[S_TERM]
        extra_rate += dev_state[S_RATE]
    # The limits' time scaling bounds the sum of the rates within the cycle
    # (LimitTimeScale.bound_rate).
    bounded = extra_rate
    if bounded > work[W_RATE_HIGH]:
        bounded = work[W_RATE_HIGH]
    elif bounded < work[W_RATE_LOW]:
        bounded = work[W_RATE_LOW]
    work[W_RATE_CUT] = extra_rate - bounded
    work[W_RATE_APPLIED] = bounded
    extra_rate = bounded
    s = W_STATE_IN
    for i in range(LOOP_SIZE):
        work[s + i] = loop[i]
    ll = dmp[26] != 0.0
    tw = W_TWIST
    ok = _tick(
        dmp, nodes, loop[L_X], loop[L_Y_C : L_Y_C + 3], loop[L_Z : L_Z + 3],
        loop[L_E_P : L_E_P + 3], loop[L_E_O : L_E_O + 3],
        loop[L_ETA : L_ETA + 3] if ll else loop[L_OMEGA_Z : L_OMEGA_Z + 3],
        loop[L_EPS_C : L_EPS_C + 3] if ll else loop[L_Q_C : L_Q_C + 4], loop[L_Q_C : L_Q_C + 4],
        y_a, q_a, work[tw : tw + 3], work[tw + 3 : tw + 6],
        cfg[C_K_C], cfg[C_K_C_O], cfg[C_ALPHA_E], extra, extra_rate,
        cfg[C_K_P], cfg[C_K_V], cfg[C_K_P_O], cfg[C_K_V_O],
        dt, int(cfg[C_SUBSTEPS]), False, False, work[W_TICK : W_TICK + dmp_compiled.OUT_SIZE],
    )  # fmt: skip
    if not ok:
        return CYCLE_BAD_SHAPE
    loop[L_X] = work[W_TICK + _TICK_X]
    for i in range(LOOP_SIZE - 1):
        loop[1 + i] = work[W_TICK + _TICK_STATE + i]
    p0, p1, p2 = loop[L_E_P], loop[L_E_P + 1], loop[L_E_P + 2]
    o0, o1, o2 = loop[L_E_O], loop[L_E_O + 1], loop[L_E_O + 2]
    work[W_ERR_SQ_P] = p0 * p0 + p1 * p1 + p2 * p2
    work[W_ERR_SQ_O] = o0 * o0 + o1 * o1 + o2 * o2

    # [ÿ_r; ω̇_r] + disturbance, the IK, the limits.
    for i in range(6):
        work[W_XDD + i] = work[W_TICK + i] + tele[_T_DISTURBANCE + i]
    k = W_IK
    ik_out = work[k : k + robot_compiled.IK_OUT_SIZE]
    status = _ik(
        jac_r, drift, work[W_XDD : W_XDD + 6], q_r, qd_r, q_pref, joints, ik_settings, dt, ik_out
    )
    if status == robot_compiled.IK_NOT_FINITE:
        return CYCLE_IK
    if status != robot_compiled.IK_OK:
        return CYCLE_BAD_SHAPE
    limited = _limit(
        cfg, ik_out[0:7], ik_out[7:14], sent[0:7], sent[7:14], session_time, dt, new_ref
    )
    if limited < 0:
        return CYCLE_LIMIT

    # Telemetry and ξ at the incoming state; the convergence test on the norms.
    near = work[W_TICK + _TICK_NORM_CG] > _NEAR_SINGULAR or ik_out[23] > 0.0
    _record(dmp, work, y_a, y_m, q_m, new_ref, limited != 0 or ik_out[21] != 0.0, near, tele)
    worst = work[W_NORMS]
    for i in range(1, 10):
        if work[W_NORMS + i] > worst:
            worst = work[W_NORMS + i]
    tol = cfg[C_TOL]
    result = CYCLE_LIMITED if limited != 0 else 0
    if worst < tol:
        result |= CYCLE_CONVERGED
    if worst > 10.0 * tol:
        result |= CYCLE_DIVERGED
    return result


#: One running cycle of :class:`~egm_dmp.control.cycle.ControlCycle` after the model terms.
CYCLE = Kernel(
    _cycle,
    "i8(ro1, ro2, ro1, ro1, ro2, ro1, w1, w2, ro1, ro1, ro1, ro1, ro2, ro2, ro2, ro1,"
    " ro1, ro2, ro1, ro1, ro1, ro1, ro1, ro1, w1, w1, w1, w1, f8, f8, f8, f8, w1, w1, w1)",
    helpers=(_finite, _limit, _pose, _norm3, _record),
    depends=(DEVIATION, dmp_compiled.TICK, robot_compiled.IK, robot_compiled.OBSERVER,
             robot_compiled.CONTACT),
    sources=(telemetry.__file__, coupling.__file__),
)  # fmt: skip

#: Every kernel of this layer.
KERNELS: tuple[Kernel, ...] = (DEVIATION, CYCLE)


def warm_up(*, release: bool = True) -> None:
    """Compile or load from the cache, and prime (:meth:`egm_dmp.dmp.jit.Kernel.prime`),
    every kernel of ``egm_dmp`` (this layer's and :func:`egm_dmp.robot.compiled.warm_up`'s)
    before the first cycle (idempotent).

    Args:
        release: Then let Linux reclaim the compiler's resident pages
            (:func:`egm_dmp.dmp.jit.release_compiler_pages`); every kernel is loaded by then.
    """
    robot_compiled.warm_up(release=False)
    for kernel in KERNELS:
        kernel.compile()
        kernel.prime()
    if release:
        release_compiler_pages()
