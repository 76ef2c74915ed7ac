"""The fixed per-cycle telemetry record shared by the daemon and the recorder.

The control loop must not build objects per cycle, so one cycle's telemetry is a
flat ``float64`` vector with named slices. The loop preallocates it once with
:meth:`TelemetryLayout.new_buffer` and fills it in place
(``buf[LAYOUT.slice("pos_error")] = y_a - y_c``); the recorder copies the vector
into shared memory, and the writer process turns it into the named protobuf
message ``egm_dmp.log.CycleTelemetry`` (field names equal the slice names).

The state vector of the paper (Karlsson et al., section "state vector")

    ξ = (y_a − y_c, ẏ_a − ẏ_c, d_ac, ω_a − ω_c, e, x, y_c − g, z, d_cg, ω_z)

occupies the slices listed in :data:`XI_COMPONENTS`, in that order. Integer
quantities (sequence numbers, counters, codes) are stored as exact float64
values, which is exact up to 2**53.

Quaternions are w-first ``(w, x, y, z)``; all quantities SI.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import numpy.typing as npt

__all__ = [
    "ARM_NAMES",
    "DEFAULT_FIELDS",
    "LAYOUT",
    "XI_COMPONENTS",
    "Mode",
    "TelemetryField",
    "TelemetryLayout",
]

#: Arm index (telemetry slot ``arm``) -> arm name used in topics and config.
ARM_NAMES: tuple[str, ...] = ("right", "left")


class Mode(IntEnum):
    """Mode codes of the daemon's mode machine (telemetry slot ``mode``)."""

    WAITING = 0
    """No robot: no valid datagram within the watchdog period."""
    HOLDING = 1
    """Session started; holding the measured pose (also motors off, RAPID stopped)."""
    RUNNING = 2
    """The DMP is executing."""
    CONVERGED = 3
    """ξ is below tolerance; holding at the goal."""
    STOPPING = 4
    """SIGINT/SIGTERM received; sending hold references before exit."""


@dataclass(frozen=True)
class TelemetryField:
    """One named slice of the telemetry vector.

    Attributes:
        name: Slice name, also the field name in ``egm_dmp.log.CycleTelemetry``.
        size: Number of float64 entries.
        unit: SI unit, or "" for codes and counts.
        description: What the entries are.
    """

    name: str
    size: int
    unit: str = ""
    description: str = ""


#: The default field list. Append new fields at the end; never reorder, so that
#: older logs stay readable (the layout is also stored in each log's metadata).
DEFAULT_FIELDS: tuple[TelemetryField, ...] = (
    TelemetryField("t_robot", 1, "s", "robot time from the EGM feedback clock"),
    TelemetryField("seqno", 1, "", "EGM header seqno of the robot datagram"),
    TelemetryField("arm", 1, "", "arm index into ARM_NAMES"),
    TelemetryField("mode", 1, "", "Mode code"),
    TelemetryField("cycle", 1, "", "control cycle index since daemon start"),
    TelemetryField("latency", 1, "s", "robot datagram received -> reply sent"),
    TelemetryField("compute_time", 1, "s", "time spent in the control cycle"),
    TelemetryField("rx_interval", 1, "s", "time since the previous robot datagram"),
    TelemetryField("pos_error", 3, "m", "y_a - y_c"),
    TelemetryField("vel_error", 3, "m/s", "dy_a - dy_c"),
    TelemetryField("d_ac", 3, "rad", "d(q_a conj(q_c)), orientation error"),
    TelemetryField("ang_vel_error", 3, "rad/s", "omega_a - omega_c"),
    TelemetryField("e", 6, "m, rad", "low-pass filtered error [pos; orient]"),
    TelemetryField("x", 1, "", "phase variable"),
    TelemetryField("yc_minus_g", 3, "m", "y_c - g"),
    TelemetryField("z", 3, "m", "scaled velocity z = tau_a dy_c"),
    TelemetryField("d_cg", 3, "rad", "d(q_c conj(q_g))"),
    TelemetryField("omega_z", 3, "rad", "scaled angular velocity omega_z = tau_a omega_c"),
    TelemetryField("tau_a", 1, "s", "adaptive time constant tau (1 + k_c e'e)"),
    TelemetryField("wrench", 6, "N, N m", "estimated contact wrench at the TCP [f; m] in base"),
    TelemetryField("contact", 1, "", "1 if a contact is detected"),
    TelemetryField("disturbance", 6, "m/s^2, rad/s^2", "load-disturbance acceleration"),
    TelemetryField("ydd_r", 3, "m/s^2", "reference linear acceleration"),
    TelemetryField("wd_r", 3, "rad/s^2", "reference angular acceleration"),
    TelemetryField("q_ref", 7, "rad", "joint position reference sent, chain order"),
    TelemetryField("qd_ref", 7, "rad/s", "joint velocity reference sent"),
    TelemetryField("q_meas", 7, "rad", "measured joint positions"),
    TelemetryField("y_a", 3, "m", "measured TCP position in base"),
    TelemetryField("q_a", 4, "", "measured TCP orientation (w, x, y, z)"),
    TelemetryField("y_c", 3, "m", "coupled DMP position"),
    TelemetryField("q_c", 4, "", "coupled DMP orientation (w, x, y, z)"),
    TelemetryField("saturated", 1, "", "1 if a command limit clamped this cycle"),
    TelemetryField("near_singular", 1, "", "1 if the IK is near a singularity"),
    TelemetryField("rejected_count", 1, "", "invalid datagrams so far (cumulative)"),
    TelemetryField("late_count", 1, "", "late or missing datagrams so far (cumulative)"),
    TelemetryField("watchdog_count", 1, "", "watchdog expiries so far (cumulative)"),
    TelemetryField("kernels_compiled", 1, "", "1 if the cycle ran the compiled kernels"),
    TelemetryField("kernel_fallbacks", 1, "", "compiled-kernel fallbacks so far (cumulative)"),
    TelemetryField(
        "limit_ratio", 2, "", "max |qd_r|/qd_max, max |qdd_r|/qdd_max, IK reference before clamps"
    ),
    TelemetryField("limit_bound", 1, "", "limit that binds: 0 none, 1 speed, 2 acceleration"),
    TelemetryField("tau_ratio", 1, "", "tau_a / tau of the running movement (0 holding)"),
    TelemetryField("torque", 7, "N m", "joint torques the controller reports, NaN if none"),
)

#: Slices that form the paper's state vector ξ, in the paper's order.
XI_COMPONENTS: tuple[str, ...] = (
    "pos_error",
    "vel_error",
    "d_ac",
    "ang_vel_error",
    "e",
    "x",
    "yc_minus_g",
    "z",
    "d_cg",
    "omega_z",
)


@dataclass(frozen=True)
class TelemetryLayout:
    """Named slices of the flat per-cycle telemetry vector.

    Attributes:
        fields: The fields in vector order.
    """

    fields: tuple[TelemetryField, ...] = DEFAULT_FIELDS
    _slices: dict[str, slice] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        slices: dict[str, slice] = {}
        offset = 0
        for f in self.fields:
            if f.size < 1:
                raise ValueError(f"telemetry field {f.name!r}: size must be >= 1, got {f.size}")
            if f.name in slices:
                raise ValueError(f"telemetry field {f.name!r} appears twice")
            slices[f.name] = slice(offset, offset + f.size)
            offset += f.size
        object.__setattr__(self, "_slices", slices)

    @property
    def size(self) -> int:
        """Length of the vector [entries]."""
        return sum(f.size for f in self.fields)

    @property
    def names(self) -> tuple[str, ...]:
        """Field names in vector order."""
        return tuple(f.name for f in self.fields)

    def slice(self, name: str) -> slice:
        """The slice of field ``name``.

        Raises:
            KeyError: If there is no such field.
        """
        return self._slices[name]

    def index(self, name: str) -> int:
        """The index of the single-entry field ``name``.

        Raises:
            KeyError: If there is no such field.
            ValueError: If the field has more than one entry.
        """
        s = self._slices[name]
        if s.stop - s.start != 1:
            raise ValueError(f"telemetry field {name!r} has {s.stop - s.start} entries")
        return int(s.start)

    def field_of(self, name: str) -> TelemetryField:
        """The :class:`TelemetryField` called ``name``."""
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    def new_buffer(self) -> npt.NDArray[np.float64]:
        """A zeroed vector of shape (size,), to be preallocated once and reused."""
        return np.zeros(self.size, dtype=np.float64)

    def to_json(self) -> str:
        """Serialise the layout (stored in every log's metadata)."""
        return json.dumps([[f.name, f.size, f.unit] for f in self.fields])

    @classmethod
    def from_json(cls, text: str) -> TelemetryLayout:
        """Inverse of :meth:`to_json`.

        Raises:
            ValueError: If ``text`` is not a layout.
        """
        try:
            items = json.loads(text)
            fields = tuple(TelemetryField(str(n), int(s), str(u)) for n, s, u in items)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"not a telemetry layout: {exc}") from exc
        return cls(fields)


#: The layout used by this version of egm-dmp.
LAYOUT = TelemetryLayout()
