"""``egm-dmp bench-loop --live``: the daemon phase without and with a live-view client."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from bench_report import check_targets

_SECONDS = 3.0


@pytest.mark.timeout(150)
def test_bench_loop_live_runs_the_daemon_phase_with_and_without_a_client(tmp_path: Path) -> None:
    proc = subprocess.run(
        [
            *(sys.executable, "-m", "egm_dmp.cli", "bench-loop", "--live"),
            *("--seconds", f"{_SECONDS:g}", "--json", "--keep", str(tmp_path)),
        ],
        capture_output=True,
        text=True,
        timeout=140,
        check=False,
    )
    assert proc.returncode in (0, 1), proc.stderr
    report = json.loads(proc.stdout)
    check_targets(report, proc.returncode)
    assert report["command"].endswith("--live")
    without, with_client = report["daemon"], report["daemon_live_client"]
    for phase in (without, with_client):
        assert phase["unanswered"] == 0
        assert phase["latency"]["count"] == phase["sent"] > 0.7 * 250 * _SECONDS
        assert 0.0 < phase["cpu_percent"] < 200.0
        assert phase["helper_cpu_percent"] is not None
        assert phase["recorder"]["dropped"] == 0 and phase["recorder"]["lost"] == 0
        assert 0.0 < phase["latency"]["p50"] <= phase["latency"]["p99"] <= phase["latency"]["max"]
        assert phase["latency"]["max"] < 0.5  # only a hang or a lost reply gets here
        assert 0.0 < phase["compute"]["p50"] < 0.004
        assert 10 * 2**20 < phase["rss_bytes"] <= phase["rss_peak_bytes"] < 2048 * 2**20
    assert without["live_messages"] is None
    # Every channel at about the loop rate: several messages per cycle reached the client.
    assert with_client["live_messages"] > with_client["sent"]
