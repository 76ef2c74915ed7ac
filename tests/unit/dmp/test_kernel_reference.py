"""The fast kernel of the coupled loop agrees with the plain NumPy reference.

Random coupled states (seeded) in both orientation forms: rotations to the goal up
to 1.9π, robot errors up to π, non-zero filtered errors e_p, e_o, and a shared-τ
term c with a non-zero rate ċ. Agreement is required to 1e-12, relative to the
largest component of each compared vector, absolute for vectors whose components
are all below 1 (``assert_close``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from coupling_reference import (
    LOG_LINEAR_KEYS,
    PAPER_KEYS,
    State,
    derived_fields,
    left_jacobian,
)
from coupling_reference import rhs as reference_rhs
from coupling_reference import step as reference_step
from demos import synthetic_demo

from egm_dmp.dmp import kernel
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.coupling import CouplingGains, LoopState, Measured, step

TOLERANCE = 1e-12
SAMPLES = 300
FORMS = ("paper", "log_linear")

#: Where each named part of the state sits in the kernel's flat layout.
SLOTS = {
    "x": slice(kernel.X, kernel.X + 1),
    "y_c": kernel.Y_C,
    "z": kernel.Z,
    "e_p": kernel.E_P,
    "e_o": kernel.E_O,
    "omega_z": kernel.RATE,
    "eta": kernel.RATE,
    "q_c": kernel.ORI,
    "eps_c": kernel.ORI,
}


def assert_close(what: str, fast: object, reference: object, tol: float = TOLERANCE) -> None:
    fast_v = np.atleast_1d(np.asarray(fast, dtype=np.float64))
    ref_v = np.atleast_1d(np.asarray(reference, dtype=np.float64))
    assert fast_v.shape == ref_v.shape, what
    scale = max(1.0, float(np.max(np.abs(ref_v))))
    err = float(np.max(np.abs(fast_v - ref_v)))
    assert err <= tol * scale, f"{what}: |kernel - reference| = {err:.3g}, scale {scale:.3g}"


def learn(form: str) -> dmp.DmpParameters:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return dmp.learn(*synthetic_demo(1.9 * math.pi), orientation_form=form)  # type: ignore[arg-type]


def rotation(rng: np.random.Generator, lo: float, hi: float) -> np.ndarray:
    """A rotation vector with a uniform random direction and norm in [lo, hi]."""
    axis = rng.normal(size=3)
    return rng.uniform(lo, hi) * axis / np.linalg.norm(axis)


def random_gains(rng: np.random.Generator) -> CouplingGains:
    return CouplingGains(
        k_v=rng.uniform(0.0, 30.0),
        k_p=rng.uniform(0.0, 200.0),
        k_v_o=rng.uniform(0.0, 30.0),
        k_p_o=rng.uniform(0.0, 200.0),
        alpha_e=rng.uniform(0.5, 20.0),
        k_c=rng.uniform(0.0, 2e4),
        k_c_o=rng.uniform(0.0, 2e4),
    )


def random_case(
    rng: np.random.Generator, params: dmp.DmpParameters
) -> tuple[LoopState, Measured, CouplingGains, float, float]:
    """A coupled state, a robot near it (either sign of q_a), gains, c and ċ."""
    q_g = params.goal_orientation
    eps = rotation(rng, 0.0, 1.9 * math.pi)
    q_c = quat.multiply(quat.exp_difference(eps), q_g)
    rate = rng.normal(scale=2.0, size=3)
    log_linear = params.orientation_form == "log_linear"
    state = LoopState(
        t=rng.uniform(0.0, 5.0),
        x=rng.uniform(0.0, 1.0),
        y_c=params.goal_position + rng.normal(scale=0.2, size=3),
        z=rng.normal(scale=0.5, size=3),
        q_c=q_c,
        omega_z=left_jacobian(eps) @ rate if log_linear else rate,
        e_p=rng.normal(scale=0.01, size=3),
        e_o=rng.normal(scale=0.01, size=3),
        eps_c=eps,
        eta=rate,
    )
    q_a = quat.multiply(quat.exp_difference(rotation(rng, 0.0, math.pi)), q_c)
    measured = Measured(
        y_a=state.y_c + rng.normal(scale=0.01, size=3),
        q_a=q_a * rng.choice([-1.0, 1.0]),
        v_a=rng.normal(scale=0.5, size=3),
        w_a=rng.normal(scale=1.0, size=3),
    )
    return state, measured, random_gains(rng), rng.uniform(0.0, 2.0), rng.uniform(-5.0, 5.0)


def named_state(params: dmp.DmpParameters, loop: LoopState) -> State:
    keys = LOG_LINEAR_KEYS if params.orientation_form == "log_linear" else PAPER_KEYS
    return {k: np.atleast_1d(np.array(getattr(loop, k), dtype=np.float64)) for k in keys}


def flat(s: State) -> list[float]:
    """The kernel's flat state, filled by the named slots."""
    out = [math.nan] * (kernel.ORI.start + len(s["q_c" if "q_c" in s else "eps_c"]))
    for key, value in s.items():
        out[SLOTS[key]] = value.tolist()
    assert not any(math.isnan(v) for v in out)
    return out


def compare_rhs(
    params: dmp.DmpParameters,
    state: LoopState,
    robot: Measured,
    gains: CouplingGains,
    extra: float,
) -> None:
    s = named_state(params, state)
    k = kernel.constants(params.step_constants, gains.k_c, gains.k_c_o, gains.alpha_e, extra)
    ds, tau_a, d_ac, d_cg = kernel.rhs(k, flat(s), robot.y_a.tolist(), robot.q_a.tolist())
    ref_ds, ref_tau_a, ref_d_ac, ref_d_cg = reference_rhs(
        params, gains, s, robot.y_a, robot.q_a, extra
    )
    assert sorted(ref_ds) == sorted(s)
    for key, value in ref_ds.items():
        assert_close(f"d{key}/dt", ds[SLOTS[key]], value)
    assert_close("tau_a", tau_a, ref_tau_a)
    assert_close("d_ac", d_ac, ref_d_ac)
    assert_close("d_cg", d_cg, ref_d_cg)


@pytest.mark.parametrize("form", FORMS)
def test_kernel_rhs_matches_the_reference(form: str) -> None:
    params = learn(form)
    rng = np.random.default_rng(20 if form == "paper" else 21)
    for i in range(SAMPLES):
        state, robot, gains, extra, _ = random_case(rng, params)
        try:
            compare_rhs(params, state, robot, gains, extra)
        except AssertionError as exc:
            raise AssertionError(f"sample {i}: {exc}") from None


@pytest.mark.parametrize("form", FORMS)
def test_kernel_rhs_matches_the_reference_at_the_edges(form: str) -> None:
    """Phase 0 and 1, the robot within 1e-10 rad of q_c, and (paper form) q_c
    within 1e-10 rad of −q_g, where the difference map takes its fallback axis."""
    params = learn(form)
    rng = np.random.default_rng(22)
    q_g = params.goal_orientation
    for x in (0.0, 1.0):
        state, robot, gains, extra, _ = random_case(rng, params)
        near = quat.multiply(quat.exp_difference(rotation(rng, 1e-10, 3e-10)), state.q_c)
        robot = Measured(robot.y_a, near, robot.v_a, robot.w_a)
        state = LoopState(
            state.t, x, state.y_c, state.z, state.q_c, state.omega_z, state.e_p,
            state.e_o, state.eps_c, state.eta,
        )  # fmt: skip
        compare_rhs(params, state, robot, gains, extra)
    if form == "paper":
        minus_g = quat.multiply(quat.exp_difference(rotation(rng, 1e-10, 3e-10)), -q_g)
        state, robot, gains, extra, _ = random_case(rng, params)
        state = LoopState(
            state.t, state.x, state.y_c, state.z, minus_g, state.omega_z, state.e_p,
            state.e_o, state.eps_c, state.eta,
        )  # fmt: skip
        compare_rhs(params, state, robot, gains, extra)
        d_cg = kernel.log_of_product(minus_g.tolist(), q_g.tolist())
        assert d_cg[1] == d_cg[2] == 0.0  # the fallback axis x
        assert 2.0 * math.pi - 1e-9 < d_cg[0] < 2.0 * math.pi


SETTINGS = [
    (1, "midpoint", "double_integrator"),
    (4, "midpoint", "double_integrator"),
    (1, "rk4", "double_integrator"),
    (3, "rk4", "hold"),
    (2, "midpoint", "hold"),
]


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize(("substeps", "integrator", "robot_model"), SETTINGS)
def test_step_matches_an_integration_of_the_reference(
    form: str, substeps: int, integrator: str, robot_model: str
) -> None:
    params = learn(form)
    rng = np.random.default_rng(substeps + 10 * len(integrator) + 100 * len(robot_model))
    dt = 0.004
    for i in range(SAMPLES // 5):
        state, robot, gains, extra, extra_rate = random_case(rng, params)
        kwargs = {
            "substeps": substeps,
            "integrator": integrator,
            "robot_model": robot_model,
            "tau_extra": extra,
            "tau_extra_rate": extra_rate,
        }
        fast = step(params, gains, state, robot, dt, **kwargs)  # type: ignore[arg-type]
        ref = reference_step(params, gains, state, robot, dt, **kwargs)  # type: ignore[arg-type]
        try:
            for name in ("ydd_r", "wd_r", "yd_c", "w_c", "ydd_c", "wd_c", "tau_a", "d_ac", "d_cg"):
                assert_close(name, getattr(fast, name), getattr(ref, name))
            assert_close("state.t", fast.state.t, state.t + dt)
            for key, value in ref.state.items():
                assert_close(f"state.{key}", getattr(fast.state, key), value)
            for key, value in derived_fields(params, ref.state).items():
                assert_close(f"state.{key}", getattr(fast.state, key), value)
        except AssertionError as exc:
            raise AssertionError(f"sample {i}: {exc}") from None
