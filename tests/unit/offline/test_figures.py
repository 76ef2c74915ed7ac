"""Paper-style figures (egm_dmp.offline.figures): files exist, are PNGs, the projection is right."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from egm_dmp.dmp import primitive as dmp
from egm_dmp.dmp import quaternion as quat
from egm_dmp.offline import figures
from egm_dmp.offline import simulator as offline
from egm_dmp.offline.demos import synthetic_demo

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run() -> tuple[offline.TimeSeries, np.ndarray]:
    t, p, q = synthetic_demo(1.2 * math.pi)
    params = dmp.learn(t, p, q)
    push = offline.LoadDisturbance(1.0, 0.2, np.array([0.0, 2.0, 0.0]), np.array([0.0, 0.0, 3.0]))
    return offline.simulate(params, 6.0, disturbances=(push,)), q


def _is_png(path: Path) -> bool:
    data = path.read_bytes()
    return data[:8] == PNG_MAGIC and len(data) > 10_000


def test_state_norm_figures_from_series_and_mapping(run, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    series, _ = run
    full = figures.plot_state_norms(series, tmp_path / "a" / "full.png", title="t")
    assert _is_png(full)
    mapping = {k: v for k, v in series.as_mapping().items() if k.startswith("norm_") or k == "t"}
    short = figures.plot_state_norms(mapping, tmp_path / "setup1.png", full=False)
    assert _is_png(short)
    with pytest.raises(KeyError, match="tau_a"):
        figures.plot_state_norms(mapping, tmp_path / "x.png", full=True)
    with pytest.raises(TypeError):
        figures.plot_state_norms(42, tmp_path / "y.png")


def test_quaternion_sphere_figure(run, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    series, demo_q = run
    out = figures.plot_quaternion_spheres(series, tmp_path / "s.png", demo_quaternions=demo_q)
    assert _is_png(out)
    bare = figures.plot_quaternion_spheres(series.as_mapping(), tmp_path / "s2.png")
    assert _is_png(bare)


def test_projection_keeps_w_and_has_unit_length() -> None:
    rng = np.random.default_rng(3)
    qs = rng.normal(size=(200, 4))
    qs /= np.linalg.norm(qs, axis=1, keepdims=True)
    pts = figures.project_to_s2(qs)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(pts[:, 2], qs[:, 0])
    # Horizontal direction is that of (x, y).
    ang = np.arctan2(pts[:, 1], pts[:, 0]) - np.arctan2(qs[:, 2], qs[:, 1])
    np.testing.assert_allclose(np.cos(ang), 1.0, atol=1e-9)


def test_projection_of_pure_z_rotation_borrows_a_neighbours_direction() -> None:
    qs = np.array(
        [
            quat.from_axis_angle([0.0, 0.0, 1.0], 1.0),  # (x, y) = 0
            quat.multiply(
                quat.from_axis_angle([0, 0, 1], 1.0), quat.from_axis_angle([0, 1, 0], 0.1)
            ),
        ]
    )
    pts = figures.project_to_s2(qs)
    np.testing.assert_allclose(np.linalg.norm(pts, axis=1), 1.0)
    assert np.all(np.isfinite(pts))
    np.testing.assert_allclose(
        pts[0, :2] / np.linalg.norm(pts[0, :2]), pts[1, :2] / np.linalg.norm(pts[1, :2])
    )


def test_relative_quaternions_of_the_goal_is_identity(run) -> None:  # type: ignore[no-untyped-def]
    series, _ = run
    rel = figures.relative_quaternions(series.q_c[-1:], series.goal_orientation)
    assert quat.so3_angle(rel[0], quat.IDENTITY) < 1e-2
