"""The paper's three setups in the offline simulation (issue #2 part 7)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline import setups
from egm_dmp.offline import simulator as offline

N_TRIALS = 100
BATCH = 25


@pytest.fixture(scope="module")
def setup1() -> list[setups.Setup]:
    return setups.setup1_trials(N_TRIALS, seed=0)


def _check_exponential_decay(series: offline.TimeSeries) -> None:
    t = series.t
    for name, norm in series.norms.items():
        peak = float(np.max(norm))
        if peak < 1e-12:
            continue  # the converged DMP's own states stay exactly at rest
        k_peak = int(np.argmax(norm))
        assert norm[-1] < 1e-3 * peak, name
        # Envelope: after its peak every component stays below C·peak·exp(−λ(t − t_peak)).
        after = t[k_peak:] - t[k_peak]
        bound = 3.0 * peak * np.exp(-2.5 * after)
        assert np.all(norm[k_peak:] <= bound), name
        # And the log-norm falls at more than 2.5 /s over the second half.
        half = t >= 0.5 * t[-1]
        slope = np.polyfit(t[half], np.log(norm[half]), 1)[0]
        assert slope < -2.5, (name, slope)


@pytest.mark.parametrize("batch", range(N_TRIALS // BATCH))
def test_setup1_every_release_decays_exponentially(setup1, batch: int) -> None:  # type: ignore[no-untyped-def]
    for trial in setup1[batch * BATCH : (batch + 1) * BATCH]:
        offset = np.linalg.norm(trial.robot.y - trial.params.goal_position)
        angle = np.linalg.norm(quat.difference(trial.robot.q, trial.params.goal_orientation))
        assert 0.0 < offset <= setups.SETUP1_MAX_OFFSET
        assert 0.0 < angle <= setups.SETUP1_MAX_ANGLE + 1e-12
        series = trial.run()
        assert series.norms["pos_error"][0] == pytest.approx(offset)
        assert series.norms["d_ac"][0] == pytest.approx(angle)
        _check_exponential_decay(series)
        for name in ("x", "yc_minus_g", "z", "omega_z", "d_cg"):
            assert np.max(series.norms[name]) < 1e-9


def test_setup1_offsets_are_seeded(setup1) -> None:  # type: ignore[no-untyped-def]
    again = setups.setup1_trials(3, seed=0)
    other = setups.setup1_trials(3, seed=1)
    np.testing.assert_array_equal(again[2].robot.y, setup1[2].robot.y)
    assert not np.allclose(other[2].robot.y, setup1[2].robot.y)


@pytest.fixture(scope="module")
def setup2_run() -> tuple[setups.Setup, offline.TimeSeries]:
    s = setups.setup2()
    return s, s.run()


def test_setup2_each_push_slows_the_movement(setup2_run) -> None:  # type: ignore[no-untyped-def]
    s, series = setup2_run
    assert len(s.disturbances) == 2
    first = s.disturbances[0].start
    assert np.max(series.tau_a[series.t < first]) / series.tau < 1.02
    for push in s.disturbances:
        window = (series.t >= push.start) & (series.t < push.start + push.duration)
        assert np.all(series.pushed[window] == 1.0)
        assert np.max(series.tau_a[window]) / series.tau > 1.5  # measured 2.1 and 1.7
        assert np.max(series.norms["pos_error"][window]) > 1e-3
        # The push acts during the motion, not after it.
        assert series.x[window][0] > 0.05


def test_setup2_reaches_the_goal_afterwards(setup2_run) -> None:  # type: ignore[no-untyped-def]
    s, series = setup2_run
    assert offline.converged(series, 1e-4)
    assert np.linalg.norm(series.y_a[-1] - s.params.goal_position) < 1e-4
    assert np.linalg.norm(quat.difference(series.q_a[-1], s.params.goal_orientation)) < 1e-4
    assert np.all(np.diff(series.x) <= 0.0)
    assert np.all(np.isfinite(series.tau_a))


@pytest.fixture(scope="module")
def setup3_run() -> tuple[setups.Setup, offline.TimeSeries]:
    s = setups.setup3()
    return s, s.run()


def test_setup3_rotates_more_than_pi(setup3_run) -> None:  # type: ignore[no-untyped-def]
    s, series = setup3_run
    assert series.norms["d_cg"][0] > math.pi
    # Both halves of S³ are used: the real part of q_c q̄_g changes sign.
    w_rel = [quat.multiply(q, quat.conjugate(s.params.goal_orientation))[0] for q in series.q_c]
    assert min(w_rel) < -0.5 and max(w_rel) > 0.99


def test_setup3_sideways_push_while_more_than_pi_remains(setup3_run) -> None:  # type: ignore[no-untyped-def]
    s, series = setup3_run
    axis = s.params.rotation_start_to_goal / np.linalg.norm(s.params.rotation_start_to_goal)
    sideways = s.disturbances[0]
    assert abs(float(sideways.angular @ axis)) < 1e-6 * np.linalg.norm(sideways.angular)
    window = (series.t >= sideways.start) & (series.t < sideways.start + sideways.duration)
    assert np.min(series.norms["d_cg"][window]) > math.pi
    assert np.max(series.norms["d_ac"][window]) > 0.01


def test_setup3_is_continuous_and_converges(setup3_run) -> None:  # type: ignore[no-untyped-def]
    s, series = setup3_run
    bound = 0.5 * 0.004 * float(np.max(np.linalg.norm(series.w_c, axis=1))) * 1.5
    assert series.max_qc_step() <= bound  # measured 4.4e-3
    assert offline.converged(series, 1e-4)
    assert np.linalg.norm(quat.difference(series.q_a[-1], s.params.goal_orientation)) < 1e-4


def test_setups_without_perturbation_converge() -> None:
    for number in (1, 3):
        series = setups.get_setup(number).run(perturb=False)
        assert offline.converged(series)
        # dmp.md §5: unperturbed tracking within 0.1 mm (measured 0.03 mm at 1.5π).
        assert np.max(series.norms["pos_error"]) < 1e-4


def test_unknown_setup_is_rejected() -> None:
    with pytest.raises(ValueError):
        setups.get_setup(4)
