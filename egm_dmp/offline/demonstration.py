"""A demonstration from an MCAP session log: the measured TCP path of one arm.

``egm-dmp record`` writes a normal session log while a human leads the arm
(the daemon only holds). :func:`read_demonstration_mcap` turns such a log, or
any session log of the daemon, into the ``(t, positions, quaternions)`` that
:func:`egm_dmp.dmp.primitive.learn` takes, and is the ``.mcap`` entry of
:data:`egm_dmp.commands.learn.READERS`. The choices it makes:

* **Poses from the measured joints.** Every recorded cycle carries ``q_meas``
  in every mode, whereas ``y_a``/``q_a`` are only filled by cycles that
  compute them. The pose is therefore FK of ``q_meas`` with our model, built
  from the URDF attached to the log (``yumi.urdf``) when there is one, so the
  demonstration is the pose the log's own model saw.
* **The robot's clock.** Time is the telemetry's ``t_robot`` (EGM feedback
  clock), not the log time, so daemon scheduling jitter does not enter the
  demonstration's velocities. Rows repeating a robot time (several queued
  datagrams answered by one cycle) are dropped. If the robot clock goes back
  (a new session after a controller restart), the longest monotonic segment
  is used. A log without robot time (``t_robot`` all zero) falls back to the
  log time.
* **Trimming the stationary hold.** Recordings start and end with the arm at
  rest. The TCP speed is estimated by finite differences over the robot
  clock, smoothed with a centred moving average over
  :data:`SPEED_WINDOW`; the arm *moves* where the linear speed exceeds
  :data:`LINEAR_SPEED_THRESHOLD` or the angular speed exceeds
  :data:`ANGULAR_SPEED_THRESHOLD`. The demonstration runs from the first to
  the last moving sample, extended by :data:`REST_MARGIN` of rest on each
  side (so that it starts and ends at zero velocity, as a DMP does).
* **Sign-continuous quaternions** (:func:`egm_dmp.dmp.quaternion.make_continuous`),
  w-first.

Truncated logs (a crash) are read up to their last complete chunk by
:func:`egm_dmp.record.reader.read_session`.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from egm_dmp.dmp import quaternion as quat
from egm_dmp.errors import DemonstrationError, EgmDmpError, ModelError
from egm_dmp.record.reader import ArmTelemetry, SessionData, read_session

__all__ = [
    "ANGULAR_SPEED_THRESHOLD",
    "LINEAR_SPEED_THRESHOLD",
    "REST_MARGIN",
    "SPEED_WINDOW",
    "RecordedPath",
    "motion_span",
    "read_demonstration_mcap",
    "recorded_path",
]

FloatArray = NDArray[np.float64]

#: TCP linear speed above which the arm counts as moving [m/s].
LINEAR_SPEED_THRESHOLD = 0.005
#: TCP angular speed above which the arm counts as moving [rad/s].
ANGULAR_SPEED_THRESHOLD = 0.05
#: Width of the centred moving average applied to the speeds [s].
SPEED_WINDOW = 0.05
#: Rest kept before the first and after the last moving sample [s].
REST_MARGIN = 0.1
#: Fewest samples a trimmed demonstration must have.
MIN_SAMPLES = 10


@dataclass(frozen=True)
class RecordedPath:
    """The measured TCP path of one arm in a session log (untrimmed).

    Attributes:
        arm: Arm name.
        t: Robot time since the first kept sample, shape (n,) [s], strictly increasing.
        positions: tool0 positions in the base frame, shape (n, 3) [m].
        quaternions: tool0 orientations (w, x, y, z), sign-continuous, shape (n, 4).
        q: Measured joints, chain order, shape (n, 7) [rad].
    """

    arm: str
    t: FloatArray
    positions: FloatArray
    quaternions: FloatArray
    q: FloatArray


def _robot_clock(arm: ArmTelemetry) -> tuple[FloatArray, NDArray[np.intp]]:
    """Strictly increasing time [s] and the row indices it belongs to."""
    t_robot = arm.series("t_robot")
    if not np.any(t_robot != 0.0) or not np.all(np.isfinite(t_robot)):
        t_robot = (arm.log_time_ns - arm.log_time_ns[0]).astype(np.float64) * 1e-9
    # Segments of non-decreasing time; a decrease is a clock restart (new session).
    breaks = np.flatnonzero(np.diff(t_robot) < 0.0) + 1
    bounds = np.concatenate(([0], breaks, [len(t_robot)]))
    spans = [
        (float(t_robot[b - 1] - t_robot[a]), int(a), int(b))
        for a, b in itertools.pairwise(bounds)
        if b > a
    ]
    _, a, b = max(spans)
    seg = t_robot[a:b]
    keep = np.concatenate(([True], np.diff(seg) > 0.0))
    rows = np.arange(a, b)[keep]
    return t_robot[rows] - t_robot[rows[0]], rows


def recorded_path(data: SessionData, arm: str) -> RecordedPath:
    """FK of the measured joints of ``arm`` over the robot clock (see the module docstring).

    Raises:
        DemonstrationError: no such arm, no cycles, or joints that are not finite.
    """
    from egm_dmp.robot.kinematics import ArmModel

    if arm not in data.telemetry or len(data.telemetry[arm]) == 0:
        known = ", ".join(sorted(data.telemetry)) or "none"
        raise DemonstrationError(f"{data.path}: no telemetry of the {arm} arm (arms: {known})")
    telemetry = data.telemetry[arm]
    t, rows = _robot_clock(telemetry)
    q = np.ascontiguousarray(telemetry.series("q_meas")[rows])
    if not np.all(np.isfinite(q)):
        raise DemonstrationError(f"{data.path}: the {arm} arm's measured joints are not finite")
    urdf = next((a.data for a in data.attachments if a.name == "yumi.urdf"), None)
    try:
        model = ArmModel(arm, None if urdf is None else urdf.decode("utf-8"))  # type: ignore[arg-type]
    except (ModelError, UnicodeDecodeError):
        model = ArmModel(arm)  # type: ignore[arg-type]
    positions = np.empty((len(q), 3))
    quaternions = np.empty((len(q), 4))
    for i, joints in enumerate(q):
        positions[i], quaternions[i] = model.fk(joints)
    return RecordedPath(arm, t, positions, quat.make_continuous(quaternions), q)


def _smooth(values: FloatArray, t: FloatArray, window: float) -> FloatArray:
    """Centred moving average over about ``window`` seconds of samples."""
    if len(t) < 2:
        return values
    period = float(np.median(np.diff(t)))
    width = max(1, round(window / period)) if period > 0 else 1
    if width <= 1 or len(values) < width:
        return values
    equal_weights = np.full(width, 1.0 / width)
    return np.convolve(values, equal_weights, mode="same")


def motion_span(
    t: FloatArray,
    positions: FloatArray,
    quaternions: FloatArray,
    *,
    linear_threshold: float = LINEAR_SPEED_THRESHOLD,
    angular_threshold: float = ANGULAR_SPEED_THRESHOLD,
    window: float = SPEED_WINDOW,
    margin: float = REST_MARGIN,
) -> tuple[int, int]:
    """Index range ``[start, stop)`` of the movement, with ``margin`` of rest either side.

    Args:
        t: Sample times, shape (n,) [s], strictly increasing.
        positions: Shape (n, 3) [m].
        quaternions: Shape (n, 4), sign-continuous.
        linear_threshold: Moving above this TCP speed [m/s].
        angular_threshold: Moving above this TCP angular speed [rad/s].
        window: Moving-average width of the speeds [s].
        margin: Rest kept before and after the movement [s].

    Raises:
        DemonstrationError: the arm never moves above the thresholds.
    """
    dt = np.diff(t)
    linear = np.linalg.norm(np.diff(positions, axis=0), axis=1) / dt
    # Rotation angle between consecutive orientations over their time step.
    angular = np.empty(len(dt))
    for k in range(len(dt)):
        angular[k] = quat.so3_angle(quaternions[k + 1], quaternions[k]) / dt[k]
    moving = (_smooth(linear, t[1:], window) > linear_threshold) | (
        _smooth(angular, t[1:], window) > angular_threshold
    )
    hits = np.flatnonzero(moving)
    if hits.size == 0:
        raise DemonstrationError(
            f"the arm never moves: TCP speed stays below {linear_threshold * 1e3:g} mm/s and "
            f"{angular_threshold:g} rad/s (peak {float(linear.max(initial=0.0)) * 1e3:.2f} mm/s, "
            f"{float(angular.max(initial=0.0)):.3f} rad/s)"
        )
    # Speed sample k spans samples k..k+1.
    t_first, t_last = t[hits[0]] - margin, t[hits[-1] + 1] + margin
    start = int(np.searchsorted(t, t_first, side="left"))
    stop = int(np.searchsorted(t, t_last, side="right"))
    return start, stop


def read_demonstration_mcap(
    path: str | os.PathLike[str], arm: str | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Read a lead-through demonstration from a session log.

    Args:
        path: The ``.mcap`` session log (finished or truncated).
        arm: ``"right"`` or ``"left"``; None takes the only arm of the log, or,
            with two arms, the one whose TCP travelled farther.

    Returns:
        ``(t, positions, quaternions)``: shapes (n,) [s] from 0 on the robot
        clock, (n, 3) [m] in the base frame, (n, 4) w-first and sign-continuous.

    Raises:
        DemonstrationError: unreadable log, no such arm, no movement, too few samples.
    """
    try:
        data = read_session(Path(path))
    except EgmDmpError as exc:
        raise DemonstrationError(str(exc)) from exc
    if not data.telemetry:
        tail = f" ({data.tail_error})" if data.tail_error else ""
        raise DemonstrationError(f"{path}: the log holds no telemetry{tail}")
    if arm is None:
        paths = [recorded_path(data, name) for name in sorted(data.telemetry)]
        chosen = max(paths, key=lambda p: float(np.abs(np.diff(p.positions, axis=0)).sum()))
    else:
        chosen = recorded_path(data, arm)
    t, positions, quaternions = chosen.t, chosen.positions, chosen.quaternions
    if len(t) < MIN_SAMPLES:
        raise DemonstrationError(f"{path}: only {len(t)} samples of the {chosen.arm} arm")
    try:
        start, stop = motion_span(t, positions, quaternions)
    except DemonstrationError as exc:
        raise DemonstrationError(f"{path}: {chosen.arm} arm: {exc}") from None
    if stop - start < MIN_SAMPLES:
        raise DemonstrationError(
            f"{path}: the movement of the {chosen.arm} arm has only {stop - start} samples"
        )
    t_out = t[start:stop] - t[start]
    return t_out, positions[start:stop].copy(), quaternions[start:stop].copy()
