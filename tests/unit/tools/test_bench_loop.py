"""Smoke test of ``egm-dmp bench-loop`` (a few seconds at 250 Hz) and its target checks.

The real benchmark (60 s, with and without load) and the soak are in
``docs/benchmarks.md`` and ``scripts/soak_loop.sh``; CI only checks that a short run
completes, that every EgmRobot got its reply in both phases, that the daemon ran
the full cycle and that the report has the documented shape. Timing bounds here are
loose on purpose: CI machines are shared.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bench_report import check_targets

from egm_dmp.tools.loopbench import (
    DEADLINE,
    LatencySummary,
    PhaseResult,
    evaluate_targets,
    summarize,
)

_SECONDS = 3.0
_LATENCY_KEYS = {"count", "p50", "p99", "p999", "max", "over_deadline"}


def _phase(
    name: str, p99: float, mx: float, unanswered: int = 0, peak_mb: float = 150.0
) -> PhaseResult:
    lat = LatencySummary(1000, p99 / 3, p99, mx, mx, int(mx > DEADLINE))
    compute = LatencySummary(1000, 100e-6, 200e-6, 300e-6, 400e-6, 0)
    return PhaseResult(
        name,
        lat,
        1000,
        unanswered,
        unanswered == 0,
        {},
        compute=compute,
        rss_bytes=100 * 2**20,
        rss_peak_bytes=int(peak_mb * 2**20),
    )


def test_summarize_matches_numpy_percentiles_and_counts_deadline_misses() -> None:
    rng = np.random.default_rng(5)
    values = rng.exponential(0.5e-3, 10_000)
    values[:7] = 5e-3
    s = summarize(values)
    assert s.count == 10_000
    assert s.p50 == pytest.approx(float(np.median(values)))
    assert s.p999 == pytest.approx(float(np.percentile(values, 99.9)))
    assert s.max == pytest.approx(5e-3)
    assert s.over_deadline == int(np.count_nonzero(values > DEADLINE))
    assert s.over_deadline >= 7
    assert summarize([]).count == 0


def test_targets_flag_a_p99_gap_a_late_reply_and_a_missed_reply() -> None:
    echo = _phase("echo", 0.6e-3, 1.0e-3)
    good = evaluate_targets(echo, _phase("daemon", 0.8e-3, 2.0e-3))
    assert all(t.passed for t in good)
    names = {t.name: t for t in evaluate_targets(echo, _phase("daemon", 1.0e-3, 4.5e-3, 2))}
    assert not names["p99 gap to echo [ms]"].passed
    assert not names["max latency [ms]"].passed
    assert not names["missed replies"].passed
    assert names["compute median [us]"].passed
    assert names["peak RSS [MB]"].passed


def test_the_cpu_target_is_10_percent_for_one_arm_and_15_for_two() -> None:
    echo = _phase("echo", 0.6e-3, 1.0e-3)
    daemon = dataclasses.replace(_phase("daemon", 0.8e-3, 1.5e-3), cpu_percent=12.0)
    one = {t.name: t for t in evaluate_targets(echo, daemon)}
    two = {t.name: t for t in evaluate_targets(echo, daemon, arms=2)}
    assert not one["CPU [% of one core]"].passed and one["CPU [% of one core]"].limit == 10.0
    assert two["CPU [% of one core]"].passed and two["CPU [% of one core]"].limit == 15.0
    assert one["max gap to echo [ms]"].value == pytest.approx(0.5)


def test_the_in_daemon_targets_flag_a_slow_median_and_a_long_tail() -> None:
    echo = _phase("echo", 0.6e-3, 1.0e-3)
    internal = LatencySummary(1000, 160e-6, 320e-6, 400e-6, 500e-6, 0)
    daemon = dataclasses.replace(_phase("daemon", 0.8e-3, 2.5e-3), internal_latency=internal)
    names = {t.name: t for t in evaluate_targets(echo, daemon)}
    assert not names["in-daemon median [us]"].passed
    assert not names["in-daemon p99 [us]"].passed
    assert not names["max gap to echo [ms]"].passed  # 1.5 ms past the echo's max


def test_the_rss_target_is_checked_on_the_peak_not_on_the_final_rss() -> None:
    echo = _phase("echo", 0.6e-3, 1.0e-3)
    # 100 MB at the end of the phase, but 232 MB at its peak (the kernels' warm-up).
    daemon = _phase("daemon", 0.8e-3, 2.0e-3, peak_mb=232.0)
    rss = {t.name: t for t in evaluate_targets(echo, daemon)}["peak RSS [MB]"]
    assert not rss.passed
    assert rss.value == pytest.approx(232.0)
    assert rss.limit == 200.0


@pytest.mark.timeout(90)
@pytest.mark.parametrize("policy", [(), ("--busy-poll",)], ids=["blocking", "busy-poll"])
def test_short_run_answers_every_message_in_both_phases(
    tmp_path: Path, policy: tuple[str, ...]
) -> None:
    proc = subprocess.run(
        [
            *(sys.executable, "-m", "egm_dmp.cli", "bench-loop"),
            *("--seconds", f"{_SECONDS:g}", "--json", "--keep", str(tmp_path), *policy),
        ],
        capture_output=True,
        text=True,
        timeout=85,
        check=False,
    )
    assert proc.returncode in (0, 1), proc.stderr
    report = json.loads(proc.stdout)
    check_targets(report, proc.returncode)
    assert report["command"].startswith("egm-dmp bench-loop --seconds 3")
    for name in ("echo", "daemon"):
        phase = report[name]
        assert set(phase["latency"]) == _LATENCY_KEYS
        # About 250 Hz for the run length; a loaded runner may skip a few slots.
        assert 0.7 * 250 * _SECONDS <= phase["sent"] <= 250 * _SECONDS + 2
        assert phase["unanswered"] == 0
        assert phase["exact_matching"]
        assert phase["latency"]["count"] == phase["sent"]
        assert 0.0 < phase["latency"]["p50"] <= phase["latency"]["p99"] <= phase["latency"]["max"]
        assert phase["latency"]["max"] < 0.5  # loose: only a hang or a lost reply gets here
    daemon = report["daemon"]
    assert daemon["full_cycle_fraction"] > 0.5  # the DMP ran: decode, wrench, DMP, IK, encode
    assert daemon["compute"]["count"] > 0
    assert 0.0 < daemon["compute"]["p50"] < 0.004
    assert daemon["recorder"]["lost"] == 0
    assert 10 * 2**20 < daemon["rss_bytes"] <= daemon["rss_peak_bytes"] < 2048 * 2**20
    # The MCAP writer process: a Python interpreter with the protobuf and MCAP modules.
    assert 10 * 2**20 < daemon["helper_rss_bytes"] <= daemon["helper_rss_peak_bytes"]
    assert daemon["helper_rss_peak_bytes"] < 2048 * 2**20
    assert daemon["gc_pauses"] is not None
    assert (tmp_path / "session.mcap").exists()
