"""A small, safe joint excitation for friction identification (pure; no I/O).

The friction fit (:mod:`egm_dmp.robot.friction`) needs the arm at a few constant joint
speeds in both directions. This module plans such a motion around the current pose
``q0``, as a sequence of synchronised trapezoidal segments (every moving joint starts
and stops together, accelerates for the same time ``t_r`` and cruises at its own
constant speed in between):

1. hold ``q0`` for ``hold_time``;
2. move to the low end of the sweep, ``lo = max(q0 − A_j, lower + margin)``;
3. for each speed ``v`` in ``speeds``: ``repeats · round(v / v_min)`` pairs of passes
   ``lo → hi`` and ``hi → lo``, ``hi = min(q0 + A_j, upper − margin)``; the cruise phase of
   each pass is a labelled constant-speed :class:`Window`. A pass at a faster speed is
   shorter, so it is run more often: every speed gets about the same cruise time, which
   keeps the spread of the speeds (what separates ``F_v`` from ``F_c``) large;
4. move back to ``q0`` (exactly: the last sample is ``q0`` at zero speed) and hold it for
   ``final_hold``.

With ``simultaneous = True`` all joints sweep together (one set of passes); otherwise the
joints sweep one after the other, each returning to ``q0`` before the next starts.

Per joint, ``joint_scale`` ``s_j`` stretches the motion: joint ``j`` sweeps
``A_j = s_j · amplitude`` at ``s_j`` times each nominal speed (and ``move_speed``), with
``s_j`` times the ramp acceleration, so that with the default factors every joint's
passes take the same time. The wrist (chain joints 5-7, ABB axes 4-6) has the smallest
friction, a few hundredths of a N·m, and its rotation moves the tool least (axis 6 not
at all); at the base speeds the spread of its friction torques across the speeds, which
is what separates ``F_v`` from ``F_c``, is a few thousandths of a N·m, below a
``torqueRef`` noise of a few hundredths averaged over the run. Its default factor 4
widens that spread fourfold at the same run length.

Limits that every sample respects (the tests check them exactly):

* ``|q − q0| ≤ s_j · amplitude`` and ``lower + margin ≤ q ≤ upper − margin`` (the sweep of a
  joint is clipped to its range; a joint with less than ``min_sweep`` of room is not
  moved and has no window);
* ``|q̇| ≤ min(s_j · v_nominal, joint_speed_scale · velocity_limit)`` per joint;
* ``|q̈| ≤ min(s_j · max_accel, limits.joint_accel_limit)`` per joint: the speed is
  piecewise linear in time, so its difference between samples is bounded by the same
  number times the period;
* a speed whose cruise phase would be shorter than ``min_window`` is left out (listed in
  :attr:`Excitation.skipped_speeds`).

Speeds: the tanh Coulomb term of the model is saturated only for ``|q̇| ≫ v_s``, so the
defaults stay at or above 0.15 rad/s; a slower window mostly measures ``v_s``, which the
fit does not estimate.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from egm_dmp.config import LimitsConfig
from egm_dmp.errors import ConfigError, IdentificationError

__all__ = [
    "Excitation",
    "ExcitationConfig",
    "ExcitationTick",
    "Segment",
    "Window",
    "plan_excitation",
]

FloatArray = NDArray[np.float64]

#: EGM's cycle [s].
TICK = 0.004


def _finite_positive(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"excitation.{name}", value, "must be a number")
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f"excitation.{name}", value, "must be finite and > 0")


@dataclass(frozen=True)
class ExcitationConfig:
    """Shape of the excitation (SI units).

    Attributes:
        amplitude: Largest excursion of a joint from the start pose ``A`` [rad].
        speeds: Nominal cruise speeds of the passes [rad/s], each > 0; each is run in
            both directions.
        repeats: Pairs of passes at the slowest speed (faster speeds get proportionally
            more, see the module docstring), ≥ 1.
        max_accel: Acceleration of the ramps [rad/s²]; the smaller of this and
            ``limits.joint_accel_limit`` is used.
        move_speed: Speed of the unlabelled moves to and from the sweep [rad/s].
        min_window: Shortest cruise phase worth a window [s].
        min_sweep: A joint with less room than this between its limits is not moved [rad].
        hold_time: Hold of ``q0`` before the motion [s].
        final_hold: Hold of ``q0`` after the motion [s].
        simultaneous: All joints sweep together (True) or one after the other (False).
        joints: Chain indices of the joints to excite.
        joint_scale: Per joint (chain order), the factor ``s_j`` > 0 on ``amplitude``, the
            speeds, ``move_speed`` and ``max_accel`` (module docstring); the limits still
            bound the result.
    """

    amplitude: float = 0.15
    speeds: tuple[float, ...] = (0.15, 0.25, 0.4)
    repeats: int = 2
    max_accel: float = 2.0
    move_speed: float = 0.2
    min_window: float = 0.35
    min_sweep: float = 0.05
    hold_time: float = 0.5
    final_hold: float = 0.5
    simultaneous: bool = True
    joints: tuple[int, ...] = (0, 1, 2, 3, 4, 5, 6)
    joint_scale: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 3.0, 3.0, 3.0)
    accel_limit: float = 4.0

    def __post_init__(self) -> None:
        for name in (
            "amplitude",
            "max_accel",
            "accel_limit",
            "move_speed",
            "min_window",
            "min_sweep",
        ):
            _finite_positive(name, getattr(self, name))
        for name in ("hold_time", "final_hold"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"excitation.{name}", value, "must be finite and >= 0")
        if not self.speeds:
            raise ConfigError("excitation.speeds", self.speeds, "needs at least one speed")
        for v in self.speeds:
            _finite_positive("speeds", v)
        if isinstance(self.repeats, bool) or not isinstance(self.repeats, int) or self.repeats < 1:
            raise ConfigError("excitation.repeats", self.repeats, "must be an integer >= 1")
        if not self.joints or any(
            isinstance(j, bool) or not isinstance(j, int) or not 0 <= j < 7 for j in self.joints
        ):
            raise ConfigError("excitation.joints", self.joints, "must be chain indices 0..6")
        if len(set(self.joints)) != len(self.joints):
            raise ConfigError("excitation.joints", self.joints, "each joint may appear once")
        scale = self.joint_scale
        if (
            not isinstance(scale, tuple)
            or len(scale) != 7
            or any(isinstance(s, bool) or not isinstance(s, int | float) for s in scale)
            or not all(math.isfinite(s) and s > 0.0 for s in scale)
        ):
            raise ConfigError(
                "excitation.joint_scale", scale, "must be 7 finite numbers > 0 (chain order)"
            )


@dataclass(frozen=True)
class Segment:
    """One synchronised trapezoidal move from ``q_start`` to ``q_end``.

    Every joint accelerates uniformly for ``ramp``, cruises at ``speed`` and decelerates
    uniformly for ``ramp``, ending at rest exactly at ``q_end`` after ``duration``
    (``ramp ≤ duration / 2``; a hold has ``q_start == q_end``).

    Attributes:
        start: Start time from the beginning of the excitation [s].
        duration: Length [s].
        ramp: Acceleration (and deceleration) time ``t_r`` [s].
        q_start: Positions at the start (7,) [rad].
        q_end: Positions at the end (7,) [rad].
        speed: Cruise speed per joint (7,) [rad/s] (signed; 0 for a joint at rest).
        window: Index of the segment's constant-speed :class:`Window`, or -1.
    """

    start: float
    duration: float
    ramp: float
    q_start: FloatArray
    q_end: FloatArray
    speed: FloatArray
    window: int

    @property
    def end(self) -> float:
        """End time [s]."""
        return self.start + self.duration

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """``(q, q̇)`` at time ``t`` (clamped to the segment)."""
        s = min(max(t - self.start, 0.0), self.duration)
        v = self.speed
        ramp = self.ramp
        if ramp <= 0.0 or not v.any():
            return self.q_start.copy(), np.zeros(7)
        accel = v / ramp
        # The phase is chosen on the absolute time, computed as the window's bounds are
        # (``start + ramp``, ``start + duration - ramp``), so a tick on a bound of a window
        # gets the window's speed exactly.
        if t < self.start + ramp:
            return self.q_start + 0.5 * accel * s * s, accel * s
        if t > self.start + self.duration - ramp:
            rest = self.duration - s
            return self.q_end - 0.5 * accel * rest * rest, accel * rest
        return self.q_start + v * (s - 0.5 * ramp), v.copy()


@dataclass(frozen=True)
class Window:
    """A constant-speed phase of the excitation.

    Attributes:
        index: Its number (position in :attr:`Excitation.windows`).
        start: Start of the cruise phase [s].
        end: End of the cruise phase [s].
        speed: Commanded speed per joint (7,) [rad/s].
        joints: Which joints move at constant speed in it (7,) bool.
        nominal_speed: The entry of ``speeds`` this pass runs at [rad/s] (unsigned; joint
            ``j`` cruises at ``joint_scale[j]`` times it, within its speed limit).
    """

    index: int
    start: float
    end: float
    speed: FloatArray
    joints: NDArray[np.bool_]
    nominal_speed: float


@dataclass(frozen=True)
class ExcitationTick:
    """One reference sample.

    Attributes:
        t: Time from the start of the excitation [s].
        q: Joint position reference (7,) [rad].
        qd: Joint speed reference (7,) [rad/s].
        window: Index of the constant-speed window ``t`` lies in, or -1.
    """

    t: float
    q: FloatArray
    qd: FloatArray
    window: int


@dataclass(frozen=True)
class Excitation:
    """A planned excitation (see the module docstring); immutable.

    Attributes:
        q0: Start (and end) pose (7,) [rad].
        segments: The moves and holds, contiguous in time.
        windows: The constant-speed phases.
        low, high: Sweep range per joint (7,) [rad] (equal for a joint that is not moved).
        speed_cap: Largest commanded speed per joint (7,) [rad/s].
        accel: Ramp acceleration bound per joint (7,) [rad/s²].
        skipped_speeds: Nominal speeds left out because their cruise would be too short.
        excited: Which joints move (7,) bool.
    """

    q0: FloatArray
    segments: tuple[Segment, ...]
    windows: tuple[Window, ...]
    low: FloatArray
    high: FloatArray
    speed_cap: FloatArray
    accel: FloatArray
    skipped_speeds: tuple[float, ...]
    excited: NDArray[np.bool_]

    @property
    def duration(self) -> float:
        """Total length [s]."""
        return self.segments[-1].end if self.segments else 0.0

    def window_at(self, t: float) -> int:
        """Index of the constant-speed window that contains ``t``, or -1."""
        for window in self.windows:
            if window.start <= t <= window.end:
                return window.index
        return -1

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """``(q, q̇)`` at time ``t`` [s]; ``q0`` at rest before 0 and after the end."""
        if t <= 0.0 or not self.segments:
            return self.q0.copy(), np.zeros(7)
        for segment in self.segments:
            if t < segment.end:
                return segment.sample(t)
        return self.q0.copy(), np.zeros(7)

    def ticks(self, period: float = TICK) -> Iterator[ExcitationTick]:
        """The references at ``t = k · period``, ``k = 0 … ⌈duration / period⌉``.

        The last tick is at or after the end: ``q0`` at zero speed.
        """
        n = math.ceil(self.duration / period - 1e-9)
        index = 0
        segments = self.segments
        for k in range(n + 1):
            t = k * period
            while index < len(segments) and t >= segments[index].end:
                index += 1
            if index >= len(segments):
                q, qd = self.q0.copy(), np.zeros(7)
            else:
                q, qd = segments[index].sample(t)
            yield ExcitationTick(t, q, qd, self.window_at(t))


def _timing(distance: FloatArray, cap: FloatArray, accel: FloatArray) -> tuple[float, float]:
    """``(duration, ramp)`` of a synchronised trapezoid over ``|distance|`` per joint.

    The joint with the longest ``|d_j| / cap_j`` cruises at its cap for ``L = T − t_r``; every
    other joint's cruise speed ``|d_j| / L`` is below its own cap, and the ramp time
    ``t_r = max_j |v_j| / accel_j`` keeps every acceleration within its bound. When the
    distance is too short for a cruise (``L < t_r``), the profile is a triangle
    (``T = 2 t_r``, ``v_j = d_j / t_r``, ``a_j = d_j / t_r²``), still within both bounds.
    """
    d = np.abs(distance)
    cruise = float(np.max(d / cap))
    ramp = float(np.max(d / accel)) / cruise
    if cruise >= ramp:
        return cruise + ramp, ramp
    ramp = max(math.sqrt(float(np.max(d / accel))), cruise)
    return 2.0 * ramp, ramp


def plan_excitation(
    q0: Sequence[float] | FloatArray,
    lower: FloatArray,
    upper: FloatArray,
    velocity_limit: FloatArray,
    limits: LimitsConfig,
    config: ExcitationConfig | None = None,
) -> Excitation:
    """Plan the excitation around ``q0`` (module docstring).

    Args:
        q0: Start pose (7,) [rad], chain order.
        lower, upper: Position limits (7,) [rad] (e.g. :attr:`ArmModel.lower`).
        velocity_limit: Speed limits (7,) [rad/s] (e.g. :attr:`ArmModel.velocity_limit`).
        limits: The daemon's limits: ``joint_speed_scale``, ``joint_accel_limit``,
            ``position_margin``.
        config: Shape; default :class:`ExcitationConfig`.

    Returns:
        The plan.

    Raises:
        IdentificationError: ``start_outside_limits`` if ``q0`` is not within the
            position limits minus the margin; ``no_excitation`` if no joint can move or
            no speed leaves a cruise phase of ``min_window``.
        ConfigError: ``q0`` or the limits are not finite (7,) vectors.
    """
    cfg = ExcitationConfig() if config is None else config
    q_start = np.array(q0, dtype=np.float64)
    lo_lim = np.asarray(lower, dtype=np.float64)
    hi_lim = np.asarray(upper, dtype=np.float64)
    vel = np.asarray(velocity_limit, dtype=np.float64)
    for name, arr in (("q0", q_start), ("lower", lo_lim), ("upper", hi_lim), ("velocity", vel)):
        if arr.shape != (7,) or not np.isfinite(arr).all():
            raise ConfigError(f"excitation.{name}", arr.tolist(), "must be 7 finite values")
    margin = limits.position_margin
    inner_lo, inner_hi = lo_lim + margin, hi_lim - margin
    outside = np.flatnonzero((q_start < inner_lo) | (q_start > inner_hi))
    if outside.size:
        j = int(outside[0])
        raise IdentificationError(
            "start_outside_limits",
            f"joint {j + 1} (chain order) is at {q_start[j]:.4f} rad, outside "
            f"[{inner_lo[j]:.4f}, {inner_hi[j]:.4f}] (limits minus {margin:g} rad)",
        )
    selected = np.zeros(7, dtype=bool)
    selected[list(cfg.joints)] = True
    scale = np.array(cfg.joint_scale, dtype=np.float64)
    reach = scale * cfg.amplitude
    low = np.where(selected, np.maximum(q_start - reach, inner_lo), q_start)
    high = np.where(selected, np.minimum(q_start + reach, inner_hi), q_start)
    excited = selected & (high - low >= cfg.min_sweep)
    low = np.where(excited, low, q_start)
    high = np.where(excited, high, q_start)
    if not excited.any():
        raise IdentificationError(
            "no_excitation", f"no joint has {cfg.min_sweep:g} rad of room around the start pose"
        )
    speed_limit = limits.joint_speed_scale * vel
    accel = np.minimum(scale * cfg.max_accel, min(cfg.accel_limit, limits.joint_accel_limit))

    segments: list[Segment] = []
    windows: list[Window] = []
    skipped: set[float] = set()
    clock = 0.0

    def add(q_from: FloatArray, q_to: FloatArray, nominal: float, labelled: bool) -> None:
        nonlocal clock
        distance = q_to - q_from
        if not distance.any():
            return
        duration, ramp = _timing(distance, np.minimum(scale * nominal, speed_limit), accel)
        speed = distance / (duration - ramp)
        window = -1
        if labelled:
            window = len(windows)
            windows.append(
                Window(
                    index=window,
                    start=clock + ramp,
                    end=clock + duration - ramp,
                    speed=speed,
                    joints=distance != 0.0,
                    nominal_speed=nominal,
                )
            )
        segments.append(Segment(clock, duration, ramp, q_from, q_to, speed, window))
        clock += duration

    def hold(duration: float) -> None:
        nonlocal clock
        if duration > 0.0:
            segments.append(
                Segment(clock, duration, 0.0, q_start.copy(), q_start.copy(), np.zeros(7), -1)
            )
            clock += duration

    def usable(distance: FloatArray, nominal: float) -> bool:
        duration, ramp = _timing(distance, np.minimum(scale * nominal, speed_limit), accel)
        return duration - 2.0 * ramp >= cfg.min_window

    groups = [excited] if cfg.simultaneous else [np.arange(7) == j for j in np.flatnonzero(excited)]
    hold(cfg.hold_time)
    for group in groups:
        g_low = np.where(group, low, q_start)
        g_high = np.where(group, high, q_start)
        speeds = [v for v in cfg.speeds if usable(g_high - g_low, v)]
        skipped.update(v for v in cfg.speeds if v not in speeds)
        if not speeds:
            continue
        add(q_start, g_low, cfg.move_speed, labelled=False)
        slowest = min(speeds)
        for v in speeds:
            for _ in range(cfg.repeats * max(1, round(v / slowest))):
                add(g_low, g_high, v, labelled=True)
                add(g_high, g_low, v, labelled=True)
        add(g_low, q_start, cfg.move_speed, labelled=False)
    if not windows:
        raise IdentificationError(
            "no_excitation",
            f"no speed of {list(cfg.speeds)} leaves a cruise of {cfg.min_window:g} s within "
            f"±{cfg.amplitude:g} rad at {float(accel.min()):g} rad/s²",
        )
    hold(cfg.final_hold)
    for arr in (q_start, low, high, accel):
        arr.setflags(write=False)
    cap_used = np.zeros(7)
    for segment in segments:
        cap_used = np.maximum(cap_used, np.abs(segment.speed))
    return Excitation(
        q0=q_start,
        segments=tuple(segments),
        windows=tuple(windows),
        low=low,
        high=high,
        speed_cap=cap_used,
        accel=accel,
        skipped_speeds=tuple(sorted(skipped)),
        excited=excited,
    )
