"""The blended start (egm_dmp.control.blend): the carried velocity, the first cycle's
acceleration equal to the one given, the virtual goal's return, the radius checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egm_dmp.control import blend
from egm_dmp.dmp import coupling
from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline.demos import min_jerk

Z = np.array([0.0, 0.0, 1.0])


def _dmp(rotation: float, form: dmp.OrientationForm = "log_linear") -> dmp.DmpParameters:
    t = np.linspace(0.0, 2.0, 201)
    s = min_jerk(t, 2.0)
    p = np.array([0.4, -0.2, 0.3]) + np.outer(s, [0.0, 0.0, 0.06])
    q0 = np.array([0.0, 1.0, 0.0, 0.0])
    qs = quat.make_continuous(
        np.array([quat.multiply(quat.from_axis_angle(Z, rotation * v), q0) for v in s])
    )
    return dmp.learn(t, p, qs, n_basis=20, orientation_form=form)


@pytest.mark.parametrize("form", ["log_linear", "paper"])
@pytest.mark.parametrize("rotation", [0.0, 0.5 * math.pi, 1.1 * math.pi])
def test_the_first_cycle_takes_the_given_acceleration(
    form: dmp.OrientationForm, rotation: float
) -> None:
    params = _dmp(rotation, form)
    gains = coupling.CouplingGains()
    y = params.start_position + np.array([0.002, -0.001, 0.0])
    q = quat.multiply(quat.from_axis_angle([1.0, 0.0, 0.0], 0.02), params.start_orientation)
    twist = np.array([0.05, 0.0, 0.01, 0.0, 0.1, 0.3])
    accel = np.array([-0.3, 0.1, 0.2, 0.5, -0.2, 0.4])
    e_p, e_o = np.array([1e-3, 0.0, 0.0]), np.array([0.0, 2e-3, 0.0])
    start = blend.blended_start(
        params, gains, (y, q), twist, accel, tau_extra=0.1, errors=(e_p, e_o)
    )
    assert start is not None
    state = start.state
    # Velocity and filtered errors carried: z = τ_a v, ω_z = τ_a ω, with
    # τ_a = τ (1 + k_c e_pᵀe_p + k_c,o e_oᵀe_o + c).
    assert start.tau_a == pytest.approx(params.tau * (1.0 + 1e4 * 1e-6 + 1e4 * 4e-6 + 0.1))
    assert np.allclose(state.z, start.tau_a * twist[:3])
    assert np.allclose(state.omega_z, start.tau_a * twist[3:])
    assert state.x == 1.0 and np.array_equal(state.e_p, e_p) and np.array_equal(state.e_o, e_o)
    assert np.allclose(state.y_c, y) and quat.so3_angle(state.q_c, q) < 1e-12
    # The first cycle's reference acceleration is the one given.
    measured = coupling.Measured(y, state.q_c, twist[:3], twist[3:])
    out = coupling.step(start.params, gains, state, measured, 0.004, tau_extra=0.1)
    assert np.allclose(out.ydd_r, accel[:3], atol=1e-8)
    assert np.allclose(out.wd_r, accel[3:], atol=1e-8)
    # The goal is the virtual one, the offset from the real goal recorded.
    assert np.allclose(start.params.goal_position, params.goal_position + start.offset.position)
    # The forcing term keeps the real movement's scale.
    real = params.with_start(y, q)
    assert np.allclose(start.params.position_scale, real.position_scale)


def test_without_the_virtual_goal_the_acceleration_would_jump() -> None:
    """The carried velocity alone (goal at the real one) does not give the acceleration."""
    params = _dmp(0.0)
    gains = coupling.CouplingGains()
    y, q = params.start_position, params.start_orientation
    twist = np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    start = blend.blended_start(params, gains, (y, q), twist, np.zeros(6))
    assert start is not None
    assert float(np.linalg.norm(start.offset.position)) > 1e-3  # a real correction
    run = params.with_start(y, q)
    plain = coupling.initial_state(run)
    plain = coupling.LoopState(**{**plain.__dict__, "z": params.tau * twist[:3]})
    out = coupling.step(run, gains, plain, coupling.Measured(y, q, twist[:3], twist[3:]), 0.004)
    assert float(np.linalg.norm(out.ydd_r)) > 0.1


def test_an_offset_beyond_the_bound_is_no_start(monkeypatch: pytest.MonkeyPatch) -> None:
    params = _dmp(0.0)
    pose = (params.start_position, params.start_orientation)
    twist = np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert blend.blended_start(params, coupling.CouplingGains(), pose, twist, np.zeros(6))
    monkeypatch.setattr(blend, "MAX_OFFSET", (1e-6, 1e-6))
    assert blend.blended_start(params, coupling.CouplingGains(), pose, twist, np.zeros(6)) is None
    bad = np.array([math.nan, 0, 0, 0, 0, 0])
    assert blend.blended_start(params, coupling.CouplingGains(), pose, bad, np.zeros(6)) is None


def test_the_offset_returns_with_zero_slope_and_ends() -> None:
    off = blend.BlendOffset(np.array([0.01, 0.0, 0.0]), np.array([0.0, 0.0, 0.2]), 0.1)
    assert off.share(0.0) == 1.0
    h = 1e-6
    assert (off.share(h) - 1.0) / h == pytest.approx(0.0, abs=1e-4)
    assert off.share(0.1) == pytest.approx(2.0 / math.e)
    g = np.array([0.4, 0.0, 0.3])
    qg = np.array([1.0, 0.0, 0.0, 0.0])
    p, q = off.goal(g, qg, 0.004)
    assert np.allclose(p, g + np.array([0.01, 0.0, 0.0]))
    assert quat.so3_angle(q, qg) == pytest.approx(0.2)
    steps = 0
    while not off.done:
        p, q = off.goal(g, qg, 0.004)
        steps += 1
    assert np.allclose(p, g, atol=1e-8) and quat.so3_angle(q, qg) < 1e-7
    assert 100 < steps < 2000


@pytest.mark.parametrize("radius", [-1e-3, 0.0, math.nan, math.inf, 0.2, True, "5"])
def test_bad_radii(radius: object) -> None:
    assert blend.check_radius(radius) is not None  # type: ignore[arg-type]


def test_good_radii() -> None:
    assert blend.check_radius(blend.DEFAULT_RADIUS) is None
    assert blend.check_radius(blend.MAX_RADIUS) is None


def test_the_distance_counts_the_orientation_at_its_lever() -> None:
    g, qg = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    q = quat.from_axis_angle(Z, 0.03)
    assert blend.pose_distance(np.array([0.001, 0, 0]), q, g, qg) == pytest.approx(
        blend.ORIENTATION_LEVER * 0.03
    )
    assert blend.pose_distance(np.array([0.01, 0, 0]), q, g, qg) == pytest.approx(0.01)
