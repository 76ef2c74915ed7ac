"""``egm-dmp plot SESSION.mcap -o DIR``: paper-style figures from a session log.

For every arm with telemetry it writes, into DIR:

* ``<arm>_state_norms.png``: ‖ξ‖ components and τ_a against time, log scale
  (:func:`egm_dmp.offline.figures.plot_state_norms`; contact periods shaded);
* ``<arm>_quaternions.png``: q_c q̄_g and q_a q̄_c projected on S²
  (:func:`egm_dmp.offline.figures.plot_quaternion_spheres`);
* ``<arm>_wrench.png``: the estimated contact force and torque against time;
* ``<arm>_timing.png``: receive-to-send latency and compute time per cycle;
* ``<arm>_limits.png``: τ_a/τ with the limit that binds shaded, and the joint reference's
  speed and acceleration ratios against the limits (``docs/time-scaling.md``).

The last three live here because :mod:`egm_dmp.offline.figures` draws simulation runs,
which have neither a wrench estimate nor wall-clock timing.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from egm_dmp.errors import SessionLogError

__all__ = ["plot_limits", "plot_timing", "plot_wrench", "register", "run"]


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp plot``."""
    parser.add_argument("session", help="session log (.mcap)")
    parser.add_argument("-o", "--output", required=True, help="directory for the PNG files")
    parser.add_argument("--arm", action="append", help="only this arm (repeatable)")
    parser.add_argument(
        "--all-cycles",
        action="store_true",
        help="plot from the first cycle instead of the first running cycle",
    )


def run(args: argparse.Namespace) -> int:
    """Write the figures. Exit code 0, or 2 for a missing/corrupt file, no telemetry or an
    output directory that cannot be created."""
    from egm_dmp.offline import figures
    from egm_dmp.record.reader import figure_series, read_session

    try:
        session = read_session(args.session)
    except SessionLogError as exc:
        print(f"egm-dmp plot: {exc}", file=sys.stderr)
        return 2
    arms = [a for a in session.telemetry if not args.arm or a in args.arm]
    arms = [a for a in arms if len(session.telemetry[a]) > 0]
    if not arms:
        reason = f" ({session.tail_error})" if session.tail_error else ""
        print(f"egm-dmp plot: {args.session}: no telemetry to plot{reason}", file=sys.stderr)
        return 2
    out = Path(args.output)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(
            f"egm-dmp plot: -o {out}: cannot create the directory ({exc.strerror})", file=sys.stderr
        )
        return 2
    for arm in arms:
        series = figure_series(session.telemetry[arm], from_first_run=not args.all_cycles)
        written = [
            figures.plot_state_norms(
                series, out / f"{arm}_state_norms.png", full=True, title=f"{arm} arm"
            ),
            figures.plot_quaternion_spheres(
                series, out / f"{arm}_quaternions.png", title=f"{arm} arm"
            ),
            plot_wrench(series, out / f"{arm}_wrench.png", title=f"{arm} arm"),
            plot_timing(series, out / f"{arm}_timing.png", title=f"{arm} arm"),
            plot_limits(series, out / f"{arm}_limits.png", title=f"{arm} arm"),
        ]
        for path in written:
            print(path)
    return 0


def _save(fig: Figure, path: str | Path) -> Path:
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, dpi=120)
    return target


def plot_wrench(series: Mapping[str, Any], path: str | Path, *, title: str | None = None) -> Path:
    """Estimated contact force and torque against time.

    Args:
        series: Mapping with ``t`` (n,) [s], ``wrench`` (n, 6) [N, N·m] (force
            then torque, base frame) and optionally ``pushed`` (n,) contact flag.
        path: Output PNG; parent directories are created.
        title: Optional figure title.

    Returns:
        The written path.
    """
    t = np.asarray(series["t"], dtype=np.float64)
    wrench = np.asarray(series["wrench"], dtype=np.float64).reshape(len(t), 6)
    contact = np.asarray(series.get("pushed", np.zeros(len(t))), dtype=np.float64)
    fig = Figure(figsize=(7.0, 5.0), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for ax, block, unit, label in (
        (axes[0], wrench[:, :3], "N", "f"),
        (axes[1], wrench[:, 3:], "N m", "m"),
    ):
        if np.any(contact > 0.5):
            ax.fill_between(
                t, 0, 1, where=contact > 0.5, color="0.88", transform=ax.get_xaxis_transform()
            )
        for k, axis in enumerate("xyz"):
            ax.plot(t, block[:, k], lw=1.0, label=f"${label}_{axis}$")
        ax.plot(t, np.linalg.norm(block, axis=1), "k--", lw=0.8, label=f"$\\Vert {label} \\Vert$")
        ax.set_ylabel(f"[{unit}]")
        ax.grid(True, alpha=0.4)
        ax.legend(fontsize=7, ncols=4, loc="upper right")
    axes[0].set_title("estimated contact wrench (base frame; shaded: contact)", fontsize=9)
    axes[1].set_xlabel("time [s]")
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_timing(series: Mapping[str, Any], path: str | Path, *, title: str | None = None) -> Path:
    """Receive-to-send latency and compute time of every cycle.

    Args:
        series: Mapping with ``t`` (n,) [s], ``latency`` and ``compute_time`` (n,) [s].
        path: Output PNG; parent directories are created.
        title: Optional figure title.

    Returns:
        The written path.
    """
    t = np.asarray(series["t"], dtype=np.float64)
    fig = Figure(figsize=(7.0, 3.2), layout="constrained")
    ax = fig.subplots()
    for key, label in (("latency", "rx -> tx latency"), ("compute_time", "compute time")):
        ax.plot(t, 1e3 * np.asarray(series[key], dtype=np.float64), lw=0.8, label=label)
    ax.axhline(4.0, color="r", lw=0.8, ls=":", label="4 ms cycle")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("[ms]")
    ax.grid(True, alpha=0.4)
    ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_limits(series: Mapping[str, Any], path: str | Path, *, title: str | None = None) -> Path:
    """τ_a/τ with the binding limit shaded, and the limit ratios, against time.

    Args:
        series: Mapping with ``t`` (n,) [s], ``tau_ratio`` (n,), ``limit_ratio`` (n, 2)
            (speed, acceleration) and ``limit_bound`` (n,) (0 none, 1 speed, 2
            acceleration); NaN where the log has none.
        path: Output PNG; parent directories are created.
        title: Optional figure title.

    Returns:
        The written path.
    """
    t = np.asarray(series["t"], dtype=np.float64)
    ratio = np.asarray(series["tau_ratio"], dtype=np.float64)
    limits = np.asarray(series["limit_ratio"], dtype=np.float64).reshape(len(t), 2)
    bound = np.asarray(series["limit_bound"], dtype=np.float64)
    fig = Figure(figsize=(7.0, 5.0), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for ax in axes:
        for code, color, label in ((1.0, "tab:orange", "speed"), (2.0, "tab:red", "accel.")):
            where = bound == code
            if np.any(where):
                ax.fill_between(
                    t,
                    0,
                    1,
                    where=where,
                    color=color,
                    alpha=0.18,
                    lw=0,
                    transform=ax.get_xaxis_transform(),
                    label=f"{label} limit binds",
                )
        ax.grid(True, alpha=0.4)
    axes[0].plot(t, ratio, "k", lw=1.0, label=r"$\tau_a/\tau$")
    axes[0].set_ylabel(r"$\tau_a/\tau$")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[0].set_title("time scaling (shaded: the limit that binds)", fontsize=9)
    axes[1].plot(t, limits[:, 0], lw=1.0, label=r"max $|\dot q_r|/\dot q_{max}$")
    axes[1].plot(t, limits[:, 1], lw=1.0, label=r"max $|\ddot q_r|/\ddot q_{max}$")
    axes[1].axhline(1.0, color="r", lw=0.8, ls=":", label="limit")
    axes[1].set_ylabel("limit ratio")
    axes[1].set_xlabel("time [s]")
    axes[1].legend(fontsize=7, loc="upper right")
    axes[1].set_title("the IK's joint reference against the limits (before the clamps)", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)
