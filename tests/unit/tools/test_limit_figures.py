"""The measures behind the time scaling's figures: the path deviation is a distance to the
nominal polyline (not to its samples), and the time-optimal bound is the known bang-bang
time on a straight joint path."""

from __future__ import annotations

import numpy as np
import pytest

from egm_dmp.dmp import quaternion as quat
from egm_dmp.tools.limit_figures import (
    orientation_path_deviation,
    path_deviation,
    time_optimal_duration,
)


def test_path_deviation_is_to_the_segments_and_the_orientation_between_samples() -> None:
    y_nom = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    q0 = quat.IDENTITY
    q1 = quat.from_axis_angle([0.0, 0.0, 1.0], 0.2)
    q2 = quat.from_axis_angle([0.0, 0.0, 1.0], 0.4)
    q_nom = np.array([q0, q1, q2])
    # Mid-way along the first segment, 3 mm off it, with the interpolated orientation
    # rotated by a further 0.05 rad.
    y = np.array([[0.5, 0.003, 0.0]])
    q = np.array([quat.from_axis_angle([0.0, 0.0, 1.0], 0.15)])
    dev_p, dev_o = path_deviation(y, q, y_nom, q_nom)
    assert dev_p == pytest.approx(0.003, abs=1e-12)
    assert dev_o == pytest.approx(0.05, abs=1e-3)


def test_orientation_path_deviation_is_to_the_orientation_path_not_at_the_nearest_position() -> (
    None
):
    # A tool turning on the spot (0.4 rad about z) while it moves 1 mm: an arm on that path
    # but late, at 0.1 rad where the position says 0.3 rad, deviates by 0.2 rad read at the
    # nearest position, by nothing on the orientation path.
    angles = np.linspace(0.0, 0.4, 41)
    y_nom = np.stack([np.linspace(0.0, 1e-3, 41), np.zeros(41), np.zeros(41)], axis=1)
    q_nom = np.array([quat.from_axis_angle([0.0, 0.0, 1.0], a) for a in angles])
    q_nom[::2] *= -1.0  # either sign of the samples
    y = np.array([[0.75e-3, 0.0, 0.0]])
    q = np.array([quat.from_axis_angle([0.0, 0.0, 1.0], 0.1)])
    _, dev_o = path_deviation(y, q, y_nom, q_nom)
    assert dev_o == pytest.approx(0.2, abs=1e-6)
    assert orientation_path_deviation(q, q_nom) == pytest.approx(0.0, abs=1e-6)
    # Off the path: 0.05 rad about x from the path's midway orientation.
    off = quat.multiply(quat.from_axis_angle([1.0, 0.0, 0.0], 0.05), q_nom[20])
    assert orientation_path_deviation(off[None, :], q_nom) == pytest.approx(0.05, abs=1e-4)


def test_time_optimal_duration_of_a_straight_path_is_the_bang_bang_time() -> None:
    pytest.importorskip("toppra")
    qs = np.linspace(0.0, 1.0, 200)[:, None] * np.array([1.0, 0.5, 0, 0, 0, 0, 0])
    vmax = np.full(7, 10.0)  # never reached: acceleration bound only
    amax = 2.0
    # Rest to rest over 1 rad on the leading joint: 2 sqrt(d / a).
    assert time_optimal_duration(qs, vmax, amax) == pytest.approx(2.0 * np.sqrt(0.5), rel=0.01)
    vmax = np.full(7, 0.5)  # speed-limited: d/v + v/a
    assert time_optimal_duration(qs, vmax, amax) == pytest.approx(1.0 / 0.5 + 0.5 / 2.0, rel=0.01)
