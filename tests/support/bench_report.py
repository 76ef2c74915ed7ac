"""Checks of an ``egm-dmp bench-loop --json`` report that every run must pass, whether or not
its timing targets were met on a shared machine."""

from __future__ import annotations

import math
from typing import Any

import pytest

#: The targets of ``docs/benchmarks.md``: name -> limit.
_TARGETS = {
    "p99 gap to echo [ms]": 0.3,
    "max gap to echo [ms]": 1.0,
    "max latency [ms]": 4.0,
    "missed replies": 0.0,
    "compute median [us]": 150.0,
    "in-daemon median [us]": 150.0,
    "in-daemon p99 [us]": 300.0,
    "CPU [% of one core]": 10.0,
    "peak RSS [MB]": 200.0,
}


def check_targets(report: dict[str, Any], returncode: int) -> None:
    """The report's targets are the documented ones, with finite figures consistent with the
    phases they come from, and the exit code says whether they were all met."""
    targets = {t["name"]: t for t in report["targets"]}
    assert set(targets) == set(_TARGETS)
    for name, limit in _TARGETS.items():
        target = targets[name]
        assert target["limit"] == pytest.approx(limit), name
        assert math.isfinite(target["value"]), name
        assert target["passed"] is (target["value"] <= target["limit"]), name
    echo, daemon = report["echo"], report["daemon"]
    gap = (daemon["latency"]["p99"] - echo["latency"]["p99"]) * 1e3
    assert targets["p99 gap to echo [ms]"]["value"] == pytest.approx(gap)
    assert targets["max latency [ms]"]["value"] == pytest.approx(daemon["latency"]["max"] * 1e3)
    assert targets["missed replies"]["value"] == daemon["unanswered"] == 0
    compute = targets["compute median [us]"]["value"]
    assert compute == pytest.approx(daemon["compute"]["p50"] * 1e6)
    assert 1.0 < compute < 4000.0  # a cycle of real work, within one EGM period
    max_gap = (daemon["latency"]["max"] - echo["latency"]["max"]) * 1e3
    assert targets["max gap to echo [ms]"]["value"] == pytest.approx(max_gap)
    internal = daemon["internal_latency"]
    assert targets["in-daemon median [us]"]["value"] == pytest.approx(internal["p50"] * 1e6)
    assert targets["in-daemon p99 [us]"]["value"] == pytest.approx(internal["p99"] * 1e6)
    assert targets["CPU [% of one core]"]["value"] == pytest.approx(daemon["cpu_percent"])
    assert 0.0 < daemon["cpu_us_per_tick"] < 8000.0  # busy-poll: a whole core, 4000 us
    peak = targets["peak RSS [MB]"]["value"]
    assert peak == pytest.approx(daemon["rss_peak_bytes"] / 2**20)
    assert report["passed"] is all(t["passed"] for t in targets.values())
    # 0 when every target is met, 1 when one is missed (timing on a shared machine).
    assert returncode == (0 if report["passed"] else 1)
