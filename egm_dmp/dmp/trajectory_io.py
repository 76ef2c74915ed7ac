"""CSV files for demonstrations and simulated trajectories.

Two formats, both plain comma-separated text with one header row:

* **Demonstration** (input of ``egm-dmp learn``): exactly the columns
  ``t,x,y,z,qw,qx,qy,qz``: time [s], position [m], unit quaternion (w first).
  Quaternion signs may flip between rows (the learner makes them continuous).
* **Trajectory** (output of ``egm-dmp simulate``): any set of named numeric
  columns, all of the same length; see :meth:`egm_dmp.offline.simulator.TimeSeries.columns`
  for the names the simulator writes.

Readers validate once, at this boundary, and raise
:class:`~egm_dmp.errors.DemonstrationError` with a one-line message that names
the file and the problem (missing file, wrong header, non-numeric or
non-finite value with its row, too few rows, time not increasing, bad
quaternion norm).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from egm_dmp.errors import DemonstrationError

FloatArray = NDArray[np.float64]

__all__ = [
    "DEMO_COLUMNS",
    "MIN_DEMO_ROWS",
    "QUATERNION_NORM_TOLERANCE",
    "read_columns_csv",
    "read_demo_csv",
    "write_columns_csv",
    "write_demo_csv",
]

#: Header of a demonstration CSV, in this order.
DEMO_COLUMNS: tuple[str, ...] = ("t", "x", "y", "z", "qw", "qx", "qy", "qz")

#: Fewest samples a demonstration may have (start, goal and some shape).
MIN_DEMO_ROWS = 10

#: Accepted deviation of a quaternion's norm from 1 before it is normalised;
#: CSV rounding and recorders that print few digits stay well inside it.
QUATERNION_NORM_TOLERANCE = 1e-2


def _read_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    if not path.is_file():
        raise DemonstrationError(f"{path}: no such file")
    try:
        with path.open(newline="", encoding="utf-8") as handle:
            rows = [row for row in csv.reader(handle) if row and any(c.strip() for c in row)]
    except (OSError, UnicodeDecodeError) as exc:
        raise DemonstrationError(f"{path}: cannot read ({exc})") from exc
    if not rows:
        raise DemonstrationError(f"{path}: empty file (expected a header row)")
    header = [c.strip() for c in rows[0]]
    return header, rows[1:]


def _parse_matrix(path: Path, header: list[str], rows: list[list[str]]) -> FloatArray:
    data = np.empty((len(rows), len(header)))
    for k, row in enumerate(rows):
        line = k + 2  # 1-based, after the header
        if len(row) != len(header):
            raise DemonstrationError(
                f"{path}: line {line} has {len(row)} fields, expected {len(header)}"
            )
        for j, cell in enumerate(row):
            try:
                value = float(cell)
            except ValueError:
                raise DemonstrationError(
                    f"{path}: line {line}, column {header[j]!r}: not a number ({cell.strip()!r})"
                ) from None
            if not math.isfinite(value):
                raise DemonstrationError(
                    f"{path}: line {line}, column {header[j]!r}: non-finite value {cell.strip()}"
                )
            data[k, j] = value
    return data


def read_columns_csv(path: str | Path) -> dict[str, FloatArray]:
    """Read a numeric CSV with a header row into ``{column: values}``.

    Args:
        path: The file.

    Returns:
        One array of shape (n,) per column, in header order.

    Raises:
        DemonstrationError: missing/unreadable file, duplicate or empty column
            names, ragged rows, non-numeric or non-finite cells.
    """
    p = Path(path)
    header, rows = _read_rows(p)
    if any(not name for name in header) or len(set(header)) != len(header):
        raise DemonstrationError(f"{p}: header has empty or duplicate column names: {header}")
    data = _parse_matrix(p, header, rows)
    return {name: data[:, j].copy() for j, name in enumerate(header)}


def read_demo_csv(path: str | Path) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Read a demonstration CSV (columns ``t,x,y,z,qw,qx,qy,qz``).

    Args:
        path: The file.

    Returns:
        ``(t, positions, quaternions)``: shapes (n,) [s], (n, 3) [m] and
        (n, 4) (w, x, y, z), each quaternion normalised; signs as in the file.

    Raises:
        DemonstrationError: see the module docstring.
    """
    p = Path(path)
    header, rows = _read_rows(p)
    if tuple(header) != DEMO_COLUMNS:
        raise DemonstrationError(
            f"{p}: bad header {','.join(header)!r}, expected {','.join(DEMO_COLUMNS)!r}"
        )
    if len(rows) < MIN_DEMO_ROWS:
        raise DemonstrationError(
            f"{p}: too few rows ({len(rows)}), a demonstration needs at least {MIN_DEMO_ROWS}"
        )
    data = _parse_matrix(p, header, rows)
    t = data[:, 0].copy()
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        row = int(np.argmax(steps <= 0.0))  # the first row followed by no later time
        raise DemonstrationError(
            f"{p}: time not strictly increasing at line {row + 3} "
            f"(t = {t[row + 1]:.9g} after {t[row]:.9g})"
        )
    quaternions = data[:, 4:8].copy()
    norms = np.linalg.norm(quaternions, axis=1)
    bad = np.abs(norms - 1.0) > QUATERNION_NORM_TOLERANCE
    if np.any(bad):
        row = int(np.argmax(bad))
        raise DemonstrationError(
            f"{p}: line {row + 2}: quaternion norm {norms[row]:.6g} is not 1 "
            f"(tolerance {QUATERNION_NORM_TOLERANCE})"
        )
    return t, data[:, 1:4].copy(), quaternions / norms[:, None]


def write_columns_csv(path: str | Path, columns: Mapping[str, ArrayLike]) -> None:
    """Write named columns of equal length as a CSV with a header row.

    Values are written with 12 significant digits (sub-micrometre for
    positions, ~1e-12 for quaternion components).

    Args:
        path: Target file; parent directories are created.
        columns: ``{name: values of shape (n,)}``, in output order.

    Raises:
        ValueError: if the columns are not 1-D or differ in length.
    """
    names = list(columns)
    arrays = [np.asarray(columns[name], dtype=np.float64) for name in names]
    if not arrays:
        raise ValueError("no columns to write")
    shape = arrays[0].shape
    for name, arr in zip(names, arrays, strict=True):
        if arr.ndim != 1 or arr.shape != shape:
            raise ValueError(f"column {name!r} has shape {arr.shape}, expected {shape}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    matrix = np.column_stack(arrays)
    np.savetxt(p, matrix, fmt="%.12g", delimiter=",", header=",".join(names), comments="")


def write_demo_csv(
    path: str | Path, t: ArrayLike, positions: ArrayLike, quaternions: ArrayLike
) -> None:
    """Write a demonstration CSV that :func:`read_demo_csv` accepts.

    Args:
        path: Target file.
        t: Times [s], shape (n,).
        positions: [m], shape (n, 3).
        quaternions: (w, x, y, z), shape (n, 4).
    """
    t_arr = np.asarray(t, dtype=np.float64)
    p_arr = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    q_arr = np.asarray(quaternions, dtype=np.float64).reshape(-1, 4)
    values = [t_arr, *p_arr.T, *q_arr.T]
    write_columns_csv(path, dict(zip(DEMO_COLUMNS, values, strict=True)))
