"""The compiled measured deviation gives the numbers of its Python reference.

:class:`egm_dmp.control.deviation.MeasuredDeviation` runs
:data:`egm_dmp.control.compiled.DEVIATION` unless it was built with
``EGM_DMP_KERNELS=reference``. Both are fed the same cycles, with poses from the real
kinematics: a moving reference, a measurement that lags it by a delay that is not a whole
number of cycles, with noise, an arm that is blocked and one that is pushed away, rests,
restarts and resets, quaternions of either sign, late and early cycles. Every cycle's
tracking value, term, rate, lag, deviations and filtered deviations must agree to
1e-12 relative (on this machine they agree to the bit), the update count exactly.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import pytest

from egm_dmp.control import compiled
from egm_dmp.control.deviation import MeasuredDeviation
from egm_dmp.dmp import compiled as dmp_compiled
from egm_dmp.dmp import jit
from egm_dmp.dmp.coupling import CouplingGains
from egm_dmp.robot import compiled as robot_compiled
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel

MODEL = ArmModel("right")
Q_HOME = np.array(HOME_CONFIGURATION["right"])
TOLERANCE = 1e-12


@contextmanager
def kernels(use: bool) -> Iterator[None]:
    """Build within the block with the compiled kernel (True) or the reference (False)."""
    before = jit.use_compiled
    jit.use_compiled = use
    try:
        yield
    finally:
        jit.use_compiled = before


def pair(gains: CouplingGains, period: float) -> tuple[MeasuredDeviation, MeasuredDeviation]:
    """(compiled, reference) deviations with the same settings."""
    with kernels(True):
        fast = MeasuredDeviation(gains, period)
    with kernels(False):
        slow = MeasuredDeviation(gains, period)
    assert fast.uses_kernel and not slow.uses_kernel
    return fast, slow


@dataclass
class Cycle:
    """One cycle's inputs, and what happens before it."""

    q_ref: np.ndarray
    y_ref: np.ndarray
    quat_ref: np.ndarray
    q_meas: np.ndarray
    y_meas: np.ndarray
    quat_meas: np.ndarray
    dt: float
    event: str  # "", "restart" or "reset"


def scenario(
    rng: np.random.Generator, n: int, period: float, max_lag: float, delay_cycles: float = 0.0
) -> list[Cycle]:
    """A reference that moves (sinusoids per joint) and rests, a measurement delayed by
    a random lag with noise, blocked in some windows and pushed away in others, moving
    at 1-3 rad/s at most. The delay is ``delay_cycles`` (0: random within ``max_lag``)."""
    amplitude = rng.uniform(0.1, 0.5, 7)
    frequency = rng.uniform(0.2, 0.8, 7)
    phase = rng.uniform(0.0, 2.0 * math.pi, 7)

    def windows(length: int) -> np.ndarray:
        """Three windows of up to ``length`` cycles."""
        mask = np.zeros(n, dtype=bool)
        for start in rng.integers(100, n - 100, 3):
            mask[start : start + rng.integers(length // 2, length)] = True
        return mask

    resting, blocked, pushed = windows(150), windows(120), windows(100)
    t = np.cumsum(np.where(resting, 0.0, period))  # the movement's time stops at rest
    q_ref = Q_HOME + amplitude * np.sin(2.0 * math.pi * np.outer(t, frequency) + phase)
    # The delay in cycles, not whole; in one window it grows beyond the longest lag
    # considered (the arm slower than the reference) and shrinks back (faster).
    nu_max = max_lag / period
    base = delay_cycles or rng.uniform(1.0, nu_max - 1.0)
    delay = np.full(n, base)
    k, d, rate = int(rng.integers(n // 8, n // 3)), base, rng.uniform(0.5, 0.6)
    for target in (nu_max + 2.0, base):
        while d != target:
            d += float(np.clip(target - d, -rate, rate))
            delay[k] = d
            k += 1
        delay[k : k + 60] = d
        k += 60
    push = rng.normal(scale=0.05, size=7)
    max_step = rng.uniform(1.0, 3.0) * period
    q_arm = q_ref[0].copy()
    cycles = []
    for k in range(n):
        x = max(0.0, k - delay[k])
        i = min(int(x), n - 2)
        f = x - i
        target = (1.0 - f) * q_ref[i] + f * q_ref[i + 1]
        if not blocked[k]:  # it follows, at a bounded speed (catching up after a stop)
            step = target + (push if pushed[k] else 0.0) - q_arm
            ratio = float(np.max(np.abs(step))) / max_step
            q_arm = q_arm + (step / ratio if ratio > 1.0 else step)
        q_meas = q_arm + rng.normal(scale=2e-5, size=7)
        y_r, r_r = MODEL.fk(q_ref[k])
        y_m, r_m = MODEL.fk(q_meas)
        if rng.random() < 0.2:  # the same orientation, the other sign
            r_r = -r_r
        if rng.random() < 0.2:
            r_m = -r_m
        if rng.random() < 0.1:  # a strided, read-only view
            q_meas = np.repeat(q_meas, 2)[::2]
            q_meas.setflags(write=False)
        u = rng.random()
        event = "restart" if u < 0.004 else "reset" if u < 0.006 else ""
        dt = period if rng.random() < 0.9 else float(rng.uniform(0.5, 3.0) * period)
        cycles.append(Cycle(q_ref[k], y_r, r_r, q_meas, y_m, r_m, dt, event))
    return cycles


def assert_close(what: str, fast: object, reference: object) -> None:
    """Equal to 1e-12 relative to the larger magnitude (NaN only where both are)."""
    a = np.atleast_1d(np.asarray(fast, dtype=np.float64))
    b = np.atleast_1d(np.asarray(reference, dtype=np.float64))
    assert a.shape == b.shape, what
    nan = np.isnan(b)
    assert np.array_equal(np.isnan(a), nan), f"{what}: {a} vs {b}"
    a, b = a[~nan], b[~nan]
    err = np.abs(a - b)
    scale = np.maximum(np.abs(a), np.abs(b))
    assert np.all(err <= TOLERANCE * scale), f"{what}: kernel {a}, reference {b}"


def run_both(
    fast: MeasuredDeviation, slow: MeasuredDeviation, cycles: list[Cycle]
) -> dict[str, int]:
    """Feed both the cycles, comparing after each; counts of what happened."""
    seen = {"term": 0, "restart": 0, "reset": 0, "first": 0}
    first = True
    for k, c in enumerate(cycles):
        if c.event:
            seen[c.event] += 1
            for d in (fast, slow):
                getattr(d, c.event)()
            first = True
        args = (c.q_ref, c.y_ref, c.quat_ref, c.q_meas, c.y_meas, c.quat_meas, c.dt)
        a = fast.update(*args)
        b = slow.update(*args)
        seen["first"] += first
        first = False
        try:
            assert_close("value", a, b)
            assert_close("term", fast.term, slow.term)
            assert_close("term_rate", fast.term_rate, slow.term_rate)
            assert_close("lag", fast.lag, slow.lag)
            assert_close("e_p", fast.filtered[0], slow.filtered[0])
            assert_close("e_o", fast.filtered[1], slow.filtered[1])
            assert_close("delta_p", fast.position_deviation, slow.position_deviation)
            assert_close("delta_o", fast.orientation_deviation, slow.orientation_deviation)
            assert fast.updates == slow.updates
            assert isinstance(a, float) and isinstance(fast.term, float)
        except AssertionError as exc:
            raise AssertionError(f"cycle {k}: {exc}") from None
        seen["term"] += slow.term > 0.0
    return seen


@pytest.mark.parametrize(
    ("seed", "period", "max_lag", "band", "delay"),
    [
        (1, 0.004, 0.05, (0.002, 0.01), 6.3),
        (2, 0.004, 0.2, (0.001, 0.005), 31.7),
        (3, 0.003, 0.02, (0.004, 0.02), 2.6),
        (4, 0.004, 0.013, (0.0015, 0.004), 4.1),  # longer than max_lag: ν at its bound
    ],
)
def test_compiled_deviation_matches_the_reference(
    seed: int, period: float, max_lag: float, band: tuple[float, float], delay: float
) -> None:
    """``delay`` [cycles]: the arm's delay outside the window where it drifts."""
    rng = np.random.default_rng(seed)
    gains = CouplingGains(max_lag=max_lag, deviation_deadband=band)
    fast, slow = pair(gains, period)
    n = 2500
    seen = run_both(fast, slow, scenario(rng, n, period, max_lag, delay))
    # Every part was exercised: the lag learnt and gated, the term on, restarts, resets.
    assert 100 < slow.updates < n
    assert seen["term"] > 100
    assert seen["restart"] > 0 and seen["reset"] > 0 and seen["first"] > 2


def test_nan_measurement_then_reset_agree() -> None:
    """A NaN in the measurement poisons the filter alike; a reset clears both."""
    rng = np.random.default_rng(9)
    fast, slow = pair(CouplingGains(), 0.004)
    cycles = scenario(rng, 400, 0.004, 0.05)
    for k in (150, 151, 260):
        c = cycles[k]
        c.q_meas = np.full(7, math.nan)
        c.y_meas = np.full(3, math.nan)
        c.quat_meas = np.full(4, math.nan)
    cycles[200].event = "reset"
    cycles[300].event = "reset"
    run_both(fast, slow, cycles)
    assert math.isfinite(fast.term) and fast.updates == slow.updates > 0


def test_lists_and_integer_arrays_are_taken_as_the_reference_takes_them() -> None:
    fast, slow = pair(CouplingGains(), 0.004)
    q = np.array(Q_HOME)
    y, r = MODEL.fk(q)
    args = (q.tolist(), y.tolist(), r.tolist(), q, y, r, 0.004)
    assert fast.update(*args) == slow.update(*args)
    ints = (np.zeros(7, dtype=int), np.zeros(3, dtype=int), np.array([1, 0, 0, 0]))
    assert fast.update(*ints, *ints, 0.004) == slow.update(*ints, *ints, 0.004)
    assert fast.filtered == slow.filtered


def test_wrong_lengths_raise_and_change_nothing() -> None:
    fast, _ = pair(CouplingGains(), 0.004)
    q = np.array(Q_HOME)
    y, r = MODEL.fk(q)
    fast.update(q, y, r, q, y + 0.01, r, 0.004)
    before = (fast.term, fast.term_rate, fast.filtered, fast.lag, fast.updates)
    for bad in ((q[:6], y, r, q, y, r), (q, y, r, q, y, r[:3]), (q, y, r, q, np.zeros((3, 1)), r)):
        with pytest.raises(ValueError, match="must be"):
            fast.update(*bad, 0.004)
    assert (fast.term, fast.term_rate, fast.filtered, fast.lag, fast.updates) == before


def test_reference_switch_is_read_at_construction() -> None:
    """A deviation keeps the path it was built with when the switch changes later."""
    fast, slow = pair(CouplingGains(), 0.004)
    cycles = scenario(np.random.default_rng(11), 300, 0.004, 0.05)
    with kernels(False):
        run_both(fast, slow, cycles[:150])
    with kernels(True):
        run_both(fast, slow, cycles[150:])
    assert fast.uses_kernel and not slow.uses_kernel


def test_warm_up_loads_every_kernel_of_the_package() -> None:
    compiled.warm_up(release=False)
    every = compiled.KERNELS + robot_compiled.KERNELS + dmp_compiled.KERNELS
    assert all(k.compiled for k in every)
