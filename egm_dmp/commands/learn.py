"""``egm-dmp learn DEMO -o DMP.json``: learn a Cartesian DMP from a demonstration.

The demonstration is read by :func:`read_demonstration`, which dispatches on
the file suffix through :data:`READERS`. Each entry names a function
``reader(path) -> (t, positions, quaternions)`` as ``"module:function"``, imported
only when used; another format (e.g. MCAP) plugs in by adding an entry.

The output's directory is created if it does not exist. Exit codes: 0 on success; 2
with one line on stderr for a bad demonstration (missing file, bad header, NaN, too few
rows...) or an unwritable output.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import cast

import numpy as np
from numpy.typing import NDArray

from egm_dmp.errors import DemonstrationError, DmpFileError, EgmDmpError

FloatArray = NDArray[np.float64]
Reader = Callable[[Path], tuple[FloatArray, FloatArray, FloatArray]]

__all__ = ["READERS", "read_demonstration", "register", "run"]

#: Lower-case file suffix -> ``"module:function"`` of its demonstration reader.
READERS: dict[str, str] = {
    ".csv": "egm_dmp.dmp.trajectory_io:read_demo_csv",
    ".mcap": "egm_dmp.offline.demonstration:read_demonstration_mcap",
}


def read_demonstration(path: str | Path) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Read a demonstration, choosing the reader by the file suffix.

    Args:
        path: The demonstration file.

    Returns:
        ``(t, positions, quaternions)``: shapes (n,) [s], (n, 3) [m], (n, 4) wxyz.

    Raises:
        DemonstrationError: unknown suffix, missing file, or whatever the reader rejects.
    """
    p = Path(path)
    target = READERS.get(p.suffix.lower())
    if target is None:
        known = ", ".join(sorted(READERS))
        raise DemonstrationError(f"{p}: unknown demonstration format {p.suffix!r} (known: {known})")
    if not p.is_file():
        raise DemonstrationError(f"{p}: no such file")
    module_name, func_name = target.split(":")
    reader = cast(Reader, getattr(importlib.import_module(module_name), func_name))
    return reader(p)


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp learn``."""
    parser.add_argument("demo", type=Path, help="demonstration (CSV: t,x,y,z,qw,qx,qy,qz)")
    parser.add_argument(
        "-o", "--output", type=Path, required=True, help="DMP JSON to write (directories created)"
    )
    parser.add_argument("--basis", type=int, default=50, help="basis functions (default 50)")
    parser.add_argument(
        "--method", choices=("ridge", "lwr"), default="ridge", help="weight fit (default ridge)"
    )
    parser.add_argument(
        "--scaling",
        choices=("scalar", "per_axis", "none"),
        default="scalar",
        help="forcing-term amplitude scaling (default scalar; per_axis = the paper's)",
    )
    parser.add_argument(
        "--orientation-form",
        choices=("log_linear", "paper"),
        default=None,
        help="orientation spring form (default: the core's default)",
    )
    parser.add_argument("--tau", type=float, default=None, help="time constant τ [s]")


def _fail(message: str) -> int:
    print(f"egm-dmp learn: error: {message}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    """Learn and save; print a one-line summary. Returns the exit code."""
    from egm_dmp.dmp import primitive as dmp
    from egm_dmp.dmp import quaternion as quat

    if args.basis < 2:
        return _fail(f"--basis must be at least 2, got {args.basis}")
    if args.tau is not None and not (math.isfinite(args.tau) and args.tau > 0.0):
        return _fail(f"--tau must be a positive number, got {args.tau}")
    try:
        t, positions, quaternions = read_demonstration(args.demo)
        options: dict[str, object] = {}
        if args.orientation_form is not None:
            options["orientation_form"] = args.orientation_form
        params = dmp.learn(
            t,
            positions,
            quaternions,
            n_basis=args.basis,
            method=args.method,
            scaling=args.scaling,
            tau=args.tau,
            **options,  # type: ignore[arg-type]
        )
    except EgmDmpError as exc:
        return _fail(str(exc))
    try:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        dmp.save(params, args.output)
    except (OSError, DmpFileError) as exc:
        return _fail(f"{args.output}: cannot write ({exc})")
    rotation = float(
        np.linalg.norm(quat.difference(params.goal_orientation, params.start_orientation))
    )
    travel = float(np.linalg.norm(params.goal_position - params.start_position))
    print(
        f"learned {args.output}: {len(t)} samples over {t[-1] - t[0]:.3f} s, "
        f"start-goal {travel * 1e3:.1f} mm and {rotation:.3f} rad, "
        f"{args.basis} basis functions ({args.method}, {args.scaling}), tau {params.tau:.3f} s"
    )
    return 0
