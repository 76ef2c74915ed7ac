"""Paper-style figures of a closed-loop run (PNG, matplotlib's Agg renderer).

Functions take a recorded run either as an :class:`egm_dmp.offline.simulator.TimeSeries`
or as a plain mapping of arrays with the same keys, so that a log reader
(MCAP) can build the mapping itself and reuse them. Keys used:

* :func:`plot_state_norms`: ``t`` (n,) [s] and ``norm_<c>`` (n,) for the ξ
  components of :data:`egm_dmp.offline.simulator.XI_COMPONENTS` that the layout shows;
  the full layout also needs ``tau_a`` (n,) [s]; ``pushed`` (n,) (1 while a
  disturbance acts) is optional and shades the push windows.
* :func:`plot_quaternion_spheres`: ``q_c``, ``q_a`` (n, 4) wxyz and
  ``goal_orientation`` (4,); the demonstration is passed separately.

No pyplot: figures are built on :class:`matplotlib.figure.Figure` directly, so
nothing global (backend, current figure) is touched.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from egm_dmp.dmp import quaternion as quat

FloatArray = NDArray[np.float64]

__all__ = [
    "LOG_FLOOR",
    "plot_quaternion_spheres",
    "plot_state_norms",
    "project_to_s2",
    "relative_quaternions",
]

#: Values below this are drawn at this level on the log-scale plots.
LOG_FLOOR = 1e-9

_UPPER = (
    ("norm_pos_error", r"$\Vert y_a - y_c \Vert$ [m]"),
    ("norm_vel_error", r"$\Vert \dot y_a - \dot y_c \Vert$ [m/s]"),
    ("norm_d_ac", r"$\Vert d_{ac} \Vert$ [rad]"),
    ("norm_ang_vel_error", r"$\Vert \omega_a - \omega_c \Vert$ [rad/s]"),
    ("norm_e", r"$\Vert e \Vert$ [m, rad]"),
)
_LOWER = (
    ("norm_x", r"$x$ [1]"),
    ("norm_yc_minus_g", r"$\Vert y_c - g \Vert$ [m]"),
    ("norm_z", r"$\Vert z \Vert$ [m]"),
    ("norm_d_cg", r"$\Vert d_{cg} \Vert$ [rad]"),
    ("norm_omega_z", r"$\Vert \omega_z \Vert$ [rad]"),
)


def _mapping(series: Any) -> Mapping[str, Any]:
    if isinstance(series, Mapping):
        return series
    as_mapping = getattr(series, "as_mapping", None)
    if as_mapping is None:
        raise TypeError(f"expected a TimeSeries or a mapping, got {type(series).__name__}")
    result: Mapping[str, Any] = as_mapping()
    return result


def _require(data: Mapping[str, Any], keys: Sequence[str]) -> None:
    missing = [k for k in keys if k not in data]
    if missing:
        raise KeyError(f"time series lacks keys {missing}")


def _shade_pushes(ax: Axes, t: FloatArray, pushed: FloatArray | None) -> None:
    if pushed is None or not np.any(pushed > 0.5):
        return
    on = np.asarray(pushed, dtype=np.float64) > 0.5
    edges = np.flatnonzero(np.diff(np.concatenate(([0], on.astype(np.int8), [0]))))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(float(t[start]), float(t[min(stop, len(t) - 1)]), color="0.85", lw=0)


def _plot_log(
    ax: Axes, t: FloatArray, data: Mapping[str, Any], rows: Sequence[tuple[str, str]]
) -> None:
    for key, label in rows:
        values = np.maximum(np.abs(np.asarray(data[key], dtype=np.float64)), LOG_FLOOR)
        ax.semilogy(t, values, label=label, lw=1.2)
    ax.grid(True, which="major", alpha=0.4)
    ax.set_xlim(float(t[0]), float(t[-1]))


def plot_state_norms(
    series: Any,
    path: str | Path,
    *,
    full: bool | None = None,
    title: str | None = None,
) -> Path:
    """Norms of the ξ components against time, log scale (the paper's state plots).

    The Setup 1 layout (one panel) shows ‖y_a − y_c‖, ‖ẏ_a − ẏ_c‖, ‖d_ac‖,
    ‖ω_a − ω_c‖ and ‖e‖. The full layout (Setups 2 and 3) adds a lower panel
    with x, ‖y_c − g‖, ‖z‖, ‖d_cg‖, ‖ω_z‖ and τ_a.

    Args:
        series: A :class:`~egm_dmp.offline.simulator.TimeSeries` or a mapping with the
            keys listed in the module docstring.
        path: Output PNG; parent directories are created.
        full: Layout; default: full when the phase starts above 1e-6 (the DMP
            moves), Setup 1 layout otherwise.
        title: Optional figure title.

    Returns:
        The written path.
    """
    data = _mapping(series)
    _require(data, ["t", *(k for k, _ in _UPPER)])
    t = np.asarray(data["t"], dtype=np.float64)
    pushed = data.get("pushed")
    if full is None:
        full = "norm_x" in data and float(np.asarray(data["norm_x"])[0]) > 1e-6
    if full:
        _require(data, [*(k for k, _ in _LOWER), "tau_a"])
    fig = Figure(figsize=(7.0, 6.5 if full else 3.6), layout="constrained")
    axes = fig.subplots(2 if full else 1, 1, sharex=True, squeeze=False)[:, 0]
    upper = axes[0]
    _shade_pushes(upper, t, pushed)
    _plot_log(upper, t, data, _UPPER)
    upper.legend(fontsize=7, ncols=3, loc="upper right")
    if full:
        lower = axes[1]
        _shade_pushes(lower, t, pushed)
        _plot_log(lower, t, data, _LOWER)
        lower.semilogy(
            t, np.asarray(data["tau_a"], dtype=np.float64), "k--", lw=1.0, label=r"$\tau_a$ [s]"
        )
        lower.legend(fontsize=7, ncols=3, loc="lower left")
    axes[-1].set_xlabel("time [s]")
    if title:
        fig.suptitle(title, fontsize=10)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    return out


def relative_quaternions(q: ArrayLike, reference: ArrayLike) -> FloatArray:
    """``q_k ⊗ q̄_ref,k`` for every sample.

    Args:
        q: Shape (n, 4) wxyz.
        reference: Shape (4,) (one reference) or (n, 4) (per sample).

    Returns:
        Shape (n, 4).
    """
    qs = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    refs = np.asarray(reference, dtype=np.float64)
    refs = np.broadcast_to(refs.reshape(-1, 4), qs.shape) if refs.ndim == 1 else refs
    return np.array([quat.multiply(a, quat.conjugate(b)) for a, b in zip(qs, refs, strict=True)])


def project_to_s2(q: ArrayLike) -> FloatArray:
    """Project unit quaternions on S² as in the paper's last figure.

    The vertical coordinate is the real part w; the horizontal ones are the
    first two imaginary parts (x, y), rescaled to length ``sqrt(1 − w²)`` so
    that the projected point has unit norm. Where (x, y) vanishes, the
    direction is taken from the nearest sample where it does not (so a path
    stays connected); if it vanishes everywhere, the x direction is used.

    Args:
        q: Shape (n, 4) wxyz.

    Returns:
        Points (horizontal 1, horizontal 2, w), shape (n, 3).
    """
    qs = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    w = np.clip(qs[:, 0], -1.0, 1.0)
    xy = qs[:, 1:3]
    xy_norm = np.linalg.norm(xy, axis=1)
    valid = xy_norm > 1e-9
    direction = np.zeros_like(xy)
    direction[valid] = xy[valid] / xy_norm[valid, None]
    if not np.any(valid):
        direction[:, 0] = 1.0
    elif not np.all(valid):
        valid_at = np.flatnonzero(valid)
        samples = np.arange(len(qs))
        after = valid_at[np.clip(np.searchsorted(valid_at, samples), 0, len(valid_at) - 1)]
        before = valid_at[np.clip(np.searchsorted(valid_at, samples) - 1, 0, len(valid_at) - 1)]
        nearest = np.where(np.abs(before - samples) < np.abs(after - samples), before, after)
        direction[~valid] = direction[nearest[~valid]]
    radius = np.sqrt(np.maximum(0.0, 1.0 - w * w))
    return np.column_stack([direction * radius[:, None], w])


def _sphere_panel(ax: Any, points: FloatArray, title: str) -> None:
    u = np.linspace(0.0, 2.0 * np.pi, 37)
    v = np.linspace(0.0, np.pi, 19)
    ax.plot_wireframe(
        np.outer(np.cos(u), np.sin(v)),
        np.outer(np.sin(u), np.sin(v)),
        np.outer(np.ones_like(u), np.cos(v)),
        color="0.85",
        lw=0.4,
    )
    ax.plot(points[:, 0], points[:, 1], points[:, 2], "b-", lw=1.5)
    ax.scatter(*points[0], color="g", s=14, label="start")
    ax.scatter(*points[-1], color="r", s=14, label="end")
    ax.set_title(title, fontsize=9)
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.set_zlim(-1, 1)
    ax.set_box_aspect((1, 1, 1))
    ax.set_zlabel("w", fontsize=8)
    ax.tick_params(labelsize=6)


def _top_panel(ax: Axes, points: FloatArray) -> None:
    circle = np.linspace(0.0, 2.0 * np.pi, 200)
    ax.plot(np.cos(circle), np.sin(circle), color="0.7", lw=0.8)
    upper = np.where(points[:, 2] >= 0.0, points[:, 0], np.nan)
    lower = np.where(points[:, 2] < 0.0, points[:, 0], np.nan)
    ax.plot(upper, points[:, 1], "b-", lw=1.2, label="w ≥ 0")
    ax.plot(lower, points[:, 1], "m--", lw=1.2, label="w < 0")
    ax.set_aspect("equal")
    # A path that stays near the pole (e.g. a small tracking error) would be a
    # dot at full scale, so zoom in on it.
    extent = float(np.max(np.abs(points[:, :2]))) if len(points) else 0.0
    limit = 1.05 if extent > 0.2 else max(1.2 * extent, 1e-6)
    ax.set_xlim(-limit, limit)
    ax.set_ylim(-limit, limit)
    if limit < 1.0:
        ax.set_title(f"top view, zoomed to ±{limit:.2g}", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.legend(fontsize=6, loc="lower right")


def plot_quaternion_spheres(
    series: Any,
    path: str | Path,
    *,
    demo_quaternions: ArrayLike | None = None,
    title: str | None = None,
) -> Path:
    """Quaternion paths projected on S² (the paper's last figure), with top views.

    Panels, left to right: the demonstration ``q_d q̄_g`` (omitted when
    ``demo_quaternions`` is None), the coupled orientation ``q_c q̄_g``, and
    the tracking error ``q_a q̄_c``. The upper row shows the sphere with the
    real part w up; the lower row shows the same paths seen from above (w out
    of the page), solid on the upper half sphere and dashed on the lower.

    Args:
        series: A :class:`~egm_dmp.offline.simulator.TimeSeries` or a mapping with
            ``q_c``, ``q_a`` (n, 4) and ``goal_orientation`` (4,).
        path: Output PNG; parent directories are created.
        demo_quaternions: Demonstrated orientations q_d, shape (m, 4).
        title: Optional figure title.

    Returns:
        The written path.
    """
    data = _mapping(series)
    _require(data, ["q_c", "q_a", "goal_orientation"])
    q_g = np.asarray(data["goal_orientation"], dtype=np.float64)
    q_c = np.asarray(data["q_c"], dtype=np.float64)
    panels: list[tuple[str, FloatArray]] = []
    if demo_quaternions is not None:
        demo = quat.make_continuous(np.asarray(demo_quaternions, dtype=np.float64))
        if float(demo[-1] @ q_g) < 0.0:
            demo = -demo
        panels.append((r"$q_d \bar q_g$ (demo)", relative_quaternions(demo, q_g)))
    panels.append((r"$q_c \bar q_g$ (coupled)", relative_quaternions(q_c, q_g)))
    panels.append((r"$q_a \bar q_c$ (actual)", relative_quaternions(data["q_a"], q_c)))

    fig = Figure(figsize=(3.2 * len(panels), 6.4), layout="constrained")
    for j, (label, rel) in enumerate(panels):
        points = project_to_s2(rel)
        _sphere_panel(fig.add_subplot(2, len(panels), j + 1, projection="3d"), points, label)
        _top_panel(fig.add_subplot(2, len(panels), len(panels) + j + 1), points)
    if title:
        fig.suptitle(title, fontsize=10)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out
