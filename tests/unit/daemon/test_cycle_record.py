"""The daemon's telemetry fields are written by index into the layout's fields of the
same names, in the units the layout documents."""

from __future__ import annotations

import numpy as np

from egm_dmp.control.telemetry import LAYOUT
from egm_dmp.daemon.cycle_record import CycleRecord


def test_each_value_lands_in_its_named_field() -> None:
    row = LAYOUT.new_buffer()
    CycleRecord().write(
        row,
        cycle=7,
        latency_ns=250_000,
        compute_ns=120_000,
        rx_interval_ns=4_000_000,
        rejected=3,
        late=2,
        watchdogs=1,
        compiled=True,
        fallbacks=5,
    )
    expected = {
        "cycle": 7.0,
        "latency": 250e-6,
        "compute_time": 120e-6,
        "rx_interval": 4e-3,
        "rejected_count": 3.0,
        "late_count": 2.0,
        "watchdog_count": 1.0,
        "kernels_compiled": 1.0,
        "kernel_fallbacks": 5.0,
    }
    for name, value in expected.items():
        assert row[LAYOUT.index(name)] == value, name
    others = np.delete(row, [LAYOUT.index(n) for n in expected])
    assert not others.any()  # nothing else written
    assert CycleRecord().seqno == LAYOUT.index("seqno")
