"""Learning, reproduction accuracy, generalisation and file I/O of egm_dmp.dmp.primitive."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from demos import demo_orientation, demo_position, min_jerk, synthetic_demo

from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.dmp.basis import PhaseTable, make_basis
from egm_dmp.dmp.coupling import CouplingGains
from egm_dmp.errors import DemonstrationError, DmpFileError
from egm_dmp.offline import simulator as offline

ROTATIONS = [0.5, 0.9, 1.2, 1.5, 1.9]
UNCOUPLED = CouplingGains(k_c=0.0, k_c_o=0.0)
MAX_POS_ERR = 1e-4  # [m]
MAX_ROT_ERR = 1e-3  # [rad]


def learn_quiet(*args: object, **kwargs: object) -> dmp.DmpParameters:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return dmp.learn(*args, **kwargs)  # type: ignore[arg-type]


def so3_errors(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    out: np.ndarray = 2.0 * np.arccos(np.minimum(1.0, np.abs(np.sum(q1 * q2, axis=1))))
    return out


def reproduction_errors(
    params: dmp.DmpParameters, total_rotation: float, dt: float = 0.004, substeps: int = 1
) -> tuple[float, float, offline.TimeSeries]:
    """Max position [m] and SO(3) [rad] error of y_c/q_c against the analytic demo."""
    run = offline.simulate(params, 4.0, gains=UNCOUPLED, dt=dt, substeps=substeps)
    s = min_jerk(run.t, 4.0)
    pos = float(np.max(np.linalg.norm(run.y_c - demo_position(s), axis=1)))
    rot = float(np.max(so3_errors(run.q_c, demo_orientation(s, total_rotation))))
    return pos, rot, run


@pytest.mark.parametrize("turns", ROTATIONS)
@pytest.mark.parametrize("variant", ["uniform", "w_positive", "random_signs", "nonuniform"])
def test_reproduces_demo_within_targets(turns: float, variant: str) -> None:
    t, p, q = synthetic_demo(
        turns * math.pi, flip_signs=variant == "w_positive", nonuniform=variant == "nonuniform"
    )
    if variant == "random_signs":
        q = q * np.random.default_rng(3).choice([-1.0, 1.0], size=(len(q), 1))
    if variant == "random_signs" or (variant == "w_positive" and turns > 1.0):
        assert np.any(np.sum(q[1:] * q[:-1], axis=1) < 0.0)  # the demo really has jumps
    params = learn_quiet(t, p, q, n_basis=50)
    pos, rot, _ = reproduction_errors(params, turns * math.pi)
    assert pos <= MAX_POS_ERR
    assert rot <= MAX_ROT_ERR


def test_reproduction_is_step_size_independent() -> None:
    t, p, q = synthetic_demo(1.5 * math.pi)
    params = dmp.learn(t, p, q)
    coarse = reproduction_errors(params, 1.5 * math.pi, dt=0.004)
    fine = reproduction_errors(params, 1.5 * math.pi, dt=0.001)
    assert abs(coarse[0] - fine[0]) < 1e-5
    assert abs(coarse[1] - fine[1]) < 1e-4


@pytest.mark.parametrize("scaling", ["scalar", "per_axis", "none"])
def test_every_scaling_reproduces(scaling: dmp.Scaling) -> None:
    t, p, q = synthetic_demo(1.2 * math.pi)
    params = dmp.learn(t, p, q, scaling=scaling)
    pos, rot, _ = reproduction_errors(params, 1.2 * math.pi)
    assert pos <= MAX_POS_ERR
    assert rot <= MAX_ROT_ERR


@pytest.mark.parametrize("turns", [0.5, 1.5])
def test_lwr_is_paper_faithful_but_coarser(turns: float) -> None:
    # LWR with 50 Gaussians is limited by its local fits: below 1 mm, but coarser than ridge.
    t, p, q = synthetic_demo(turns * math.pi)
    lwr = dmp.learn(t, p, q, method="lwr")
    pos, rot, _ = reproduction_errors(lwr, turns * math.pi)
    assert pos <= 1e-3
    assert rot <= 1e-2
    ridge_pos, _, _ = reproduction_errors(dmp.learn(t, p, q), turns * math.pi)
    assert ridge_pos < pos


@pytest.mark.parametrize("form", ["paper", "log_linear"])
def test_dmp_ends_at_goal_not_its_antipode(form: dmp.OrientationForm) -> None:
    t, p, q = synthetic_demo(1.5 * math.pi)
    params = dmp.learn(t, p, q, orientation_form=form)
    run = offline.simulate(params, 16.0, gains=UNCOUPLED, substeps=1)
    final = run.final_state
    assert float(np.linalg.norm(quat.difference(final.q_c, params.goal_orientation))) < 1e-4
    assert float(final.q_c @ params.goal_orientation) > 0.0
    assert float(np.linalg.norm(final.y_c - params.goal_position)) < 1e-6


def test_start_and_goal_come_from_the_continuous_demo() -> None:
    t, p, q = synthetic_demo(1.5 * math.pi, flip_signs=True)
    params = dmp.learn(t, p, q)
    assert abs(float(np.linalg.norm(params.rotation_start_to_goal)) - 1.5 * math.pi) < 1e-9
    np.testing.assert_allclose(params.start_orientation, q[0])
    smooth = dmp.learn(*synthetic_demo(1.5 * math.pi))
    np.testing.assert_allclose(params.weights_orientation, smooth.weights_orientation, atol=1e-6)


def test_large_rotation_warns() -> None:
    with pytest.warns(UserWarning, match="1.8"):
        dmp.learn(*synthetic_demo(1.9 * math.pi))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dmp.learn(*synthetic_demo(1.7 * math.pi))


def test_with_goal_reaches_the_new_goal() -> None:
    t, p, q = synthetic_demo(1.2 * math.pi)
    params = dmp.learn(t, p, q)
    new_q = quat.multiply(quat.from_axis_angle([0, 0, 1], 0.5), params.goal_orientation)
    new_p = params.goal_position + np.array([0.05, -0.02, 0.03])
    moved = params.with_goal(new_p, -new_q)  # the sign is aligned with the old goal
    assert float(moved.goal_orientation @ params.goal_orientation) > 0.0
    run = offline.simulate(moved, 16.0, gains=UNCOUPLED, substeps=1)
    assert float(np.linalg.norm(run.final_state.y_c - new_p)) < 1e-5
    assert quat.so3_angle(run.final_state.q_c, new_q) < 1e-4
    assert moved.weights_position is params.weights_position  # a cheap copy
    assert params.goal_position[0] == p[-1, 0]  # the original is untouched


def test_with_start_reanchors() -> None:
    params = dmp.learn(*synthetic_demo(0.9 * math.pi))
    start_q = quat.multiply(quat.from_axis_angle([1, 0, 0], 0.2), params.start_orientation)
    moved = params.with_start(params.start_position + 0.01, -start_q)
    assert float(moved.start_orientation @ params.start_orientation) > 0.0
    run = offline.simulate(moved, 16.0, gains=UNCOUPLED, substeps=1)
    np.testing.assert_allclose(run.y_c[0], params.start_position + 0.01)
    assert quat.so3_angle(run.final_state.q_c, params.goal_orientation) < 1e-4


def test_with_tau_is_a_pure_time_scaling() -> None:
    params = dmp.learn(*synthetic_demo(1.5 * math.pi))
    slow = params.with_tau(2.0 * params.tau)
    fast_run = offline.simulate(params, 4.0, gains=UNCOUPLED, dt=0.002, substeps=1)
    slow_run = offline.simulate(slow, 8.0, gains=UNCOUPLED, dt=0.004, substeps=1)
    np.testing.assert_allclose(slow_run.y_c, fast_run.y_c, atol=1e-8)
    assert float(np.max(so3_errors(slow_run.q_c, fast_run.q_c))) < 1e-7


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda t, p, q: (t[:3], p[:3], q[:3]), "samples"),
        (lambda t, p, q: (t, p[:, :2], q), "positions"),
        (lambda t, p, q: (t, p, q[:-1]), "quaternions"),
        (lambda t, p, q: (t, np.where(np.arange(len(t))[:, None] == 7, np.nan, p), q), "sample 7"),
        (lambda t, p, q: (np.concatenate([t[:10], t[9:-1]]), p, q), "increasing"),
        (lambda t, p, q: (t, p, np.where(np.arange(len(t))[:, None] == 4, 0.0, q)), "norm"),
    ],
)
def test_bad_demonstrations_are_rejected(mutate: object, match: str) -> None:
    t, p, q = synthetic_demo(0.5 * math.pi, n=100)
    with pytest.raises(DemonstrationError, match=match):
        dmp.learn(*mutate(t, p, q))  # type: ignore[operator]


def test_basis_is_safe_outside_its_range() -> None:
    basis = make_basis(50, math.exp(-3.0))
    w = np.random.default_rng(1).normal(size=(3, 50))
    for x in (0.0, 1e-300, 1e-3, 0.5, 1.0):
        avg = basis.weighted_average(x, w)
        assert np.all(np.isfinite(avg))
    # Below the last centre the average holds the last centre's value (no drift).
    np.testing.assert_allclose(
        basis.weighted_average(1e-9, w), basis.weighted_average(basis.centers[-1], w)
    )
    rows = basis.normalized(np.linspace(0.0, 1.0, 101))
    np.testing.assert_allclose(rows.sum(axis=1), 1.0)


def test_phase_table_matches_exact_forcing() -> None:
    params = dmp.learn(*synthetic_demo(1.5 * math.pi))
    table = PhaseTable(
        params.basis, np.vstack([params.weights_position, params.weights_orientation])
    )
    scale = float(np.max(np.abs(params.weights_orientation)))
    for x in np.exp(-np.linspace(0.0, 4.0, 777)):
        exact = np.concatenate(
            [
                params.basis.weighted_average(float(x), params.weights_position),
                params.basis.weighted_average(float(x), params.weights_orientation),
            ]
        )
        assert float(np.max(np.abs(np.array(table.evaluate(float(x))) - exact))) < 1e-9 * scale


def test_save_load_round_trip(tmp_path: Path) -> None:
    params = dmp.learn(*synthetic_demo(1.2 * math.pi), orientation_form="paper", scaling="per_axis")
    path = tmp_path / "dmp.json"
    dmp.save(params, path)
    back = dmp.load(path)
    for name in ("weights_position", "weights_orientation", "goal_orientation", "start_position"):
        np.testing.assert_array_equal(getattr(back, name), getattr(params, name))
    np.testing.assert_array_equal(back.basis.widths, params.basis.widths)
    assert (back.tau, back.scaling, back.orientation_form) == (params.tau, "per_axis", "paper")


def _corrupt(d: dict[str, object], key: str, value: object) -> dict[str, object]:
    out = dict(d)
    out[key] = value
    return out


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: _corrupt(d, "version", 99), "version 99"),
        (lambda d: _corrupt(d, "format", "other"), "format"),
        (lambda d: {k: v for k, v in d.items() if k != "tau"}, "'tau'"),
        (lambda d: _corrupt(d, "weights_position", [[1.0, 2.0]] * 3), "weights_position"),
        (lambda d: _corrupt(d, "goal_position", [0.0, float("nan"), 0.0]), "NaN"),
        (lambda d: _corrupt(d, "tau", -1.0), "'tau'"),
        (lambda d: _corrupt(d, "scaling", "huge"), "scaling"),
        (lambda d: _corrupt(d, "goal_orientation_wxyz", [1.0, 1.0, 0.0, 0.0]), "unit"),
    ],
)
def test_bad_files_are_rejected(tmp_path: Path, edit: object, match: str) -> None:
    params = dmp.learn(*synthetic_demo(0.5 * math.pi, n=200))
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(edit(dmp.to_dict(params))))  # type: ignore[operator]
    with pytest.raises(DmpFileError, match=match) as info:
        dmp.load(path)
    assert info.value.path == str(path)


def test_unreadable_and_non_json_files(tmp_path: Path) -> None:
    with pytest.raises(DmpFileError, match="cannot read"):
        dmp.load(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(DmpFileError, match="JSON"):
        dmp.load(bad)
