"""The daemon's part of a cycle's telemetry row: the fields it writes, by index.

The control cycle writes its own fields; the daemon adds what only it knows (the cycle
count, the latency, the counters) just before the row goes to the session log, and each
reply's ``seqno``. The indices are looked up in the layout once, so that the cycle writes
plain integers, and a field that is renamed or widened fails at start, not in the loop.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from egm_dmp.control.telemetry import LAYOUT, TelemetryLayout

__all__ = ["CycleRecord"]


class CycleRecord:
    """Indices of the single-entry telemetry fields the daemon writes.

    Args:
        layout: The telemetry layout of the rows written.
    """

    __slots__ = (
        "compute_time",
        "cycle",
        "kernel_fallbacks",
        "kernels_compiled",
        "late_count",
        "latency",
        "rejected_count",
        "rx_interval",
        "seqno",
        "watchdog_count",
    )

    def __init__(self, layout: TelemetryLayout = LAYOUT) -> None:
        self.seqno = layout.index("seqno")
        self.cycle = layout.index("cycle")
        self.latency = layout.index("latency")
        self.compute_time = layout.index("compute_time")
        self.rx_interval = layout.index("rx_interval")
        self.rejected_count = layout.index("rejected_count")
        self.late_count = layout.index("late_count")
        self.watchdog_count = layout.index("watchdog_count")
        self.kernels_compiled = layout.index("kernels_compiled")
        self.kernel_fallbacks = layout.index("kernel_fallbacks")

    def write(
        self,
        row: NDArray[np.float64],
        *,
        cycle: int,
        latency_ns: int,
        compute_ns: int,
        rx_interval_ns: int,
        rejected: int,
        late: int,
        watchdogs: int,
        compiled: bool,
        fallbacks: int,
    ) -> None:
        """Write the daemon's fields of one cycle into ``row`` (times in ns, stored in s)."""
        row[self.cycle] = cycle
        row[self.latency] = latency_ns * 1e-9
        row[self.compute_time] = compute_ns * 1e-9
        row[self.rx_interval] = rx_interval_ns * 1e-9
        row[self.rejected_count] = rejected
        row[self.late_count] = late
        row[self.watchdog_count] = watchdogs
        row[self.kernels_compiled] = 1.0 if compiled else 0.0
        row[self.kernel_fallbacks] = fallbacks
