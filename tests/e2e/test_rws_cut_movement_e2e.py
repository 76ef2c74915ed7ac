"""``[rws] cut_movement`` end to end: ``egm-dmp run --rws`` against ``egm-sim --rws`` with a
supervision fault in the middle of a queued movement (``ctl queue slow h``). The supervisor
restarts RAPID; at the new session the daemon holds, restarts or drops the cut movement as
configured, says so in ``ctl status`` (JSON and text), on its status line and in the session
log, and the next movement converges."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from processes import REPO, egm_dmp, egm_sim, free_udp_port, running

from egm_dmp.record.reader import read_session

pytestmark = pytest.mark.timeout(240)

#: The fault's time on the simulator's clock [s], and the slow movement's length [s]: the
#: daemon is up and holding within a few seconds, so the fault falls inside the movement.
FAULT_AT = 12.0
SLOW_TAU = 12.0


def _free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ctl(control: str, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "egm_dmp.cli", "ctl", "--daemon", control, *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout)


def _status(control: str) -> dict[str, Any]:
    proc = _ctl(control, "status", "--json")
    assert proc.returncode == 0, proc.stderr
    doc: dict[str, Any] = json.loads(proc.stdout)
    return doc


def _until(control: str, test: Any, timeout: float, seen: list[dict[str, Any]]) -> dict[str, Any]:
    end = time.monotonic() + timeout
    while True:
        status = _status(control)
        seen.append(status)
        if test(status):
            return status
        assert time.monotonic() < end, f"timed out; last status {status}"
        time.sleep(0.2)


def _learn(library: Path, name: str, *extra: str) -> None:
    demo = str(REPO / "examples" / "handover.csv")
    learn = subprocess.run(
        egm_dmp("learn", demo, "-o", str(library / f"{name}.json"), *extra),
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert learn.returncode == 0, learn.stderr


@pytest.mark.parametrize("policy", ["hold", "restart", "drop"])
def test_a_movement_cut_by_a_fault_is_handled_per_the_policy(tmp_path: Path, policy: str) -> None:
    port = free_udp_port()
    rws_port = _free_tcp_port()
    control = f"127.0.0.1:{free_udp_port()}"
    log = tmp_path / "session.mcap"
    config = tmp_path / "daemon.toml"
    config.write_text(
        f'[daemon]\nlog = "{log}"\n[wrench]\nsource = "none"\n'
        f'[rws]\nrestart = "on_error"\nbackoff = 0.0\ncut_movement = "{policy}"\n',
        encoding="utf-8",
    )
    library = tmp_path / "library"
    library.mkdir()
    _learn(library, "h")
    _learn(library, "slow", "--tau", f"{SLOW_TAU:g}")
    robot = egm_sim(
        "--sensor", f"127.0.0.1:{port}", "--rws", f"127.0.0.1:{rws_port}",
        "--faults", f"supervision@{FAULT_AT:g}", "--real-period",
    )  # fmt: skip
    daemon = egm_dmp(
        "run", "--config", str(config), "--arm", "right", "--port", str(port),
        "--control", control, "--rws", f"http://127.0.0.1:{rws_port}", "--library", str(library),
    )  # fmt: skip
    seen: list[dict[str, Any]] = []
    with running(robot) as sim, running(daemon) as served:
        served.wait_for_stderr("command channel on")
        ready = _until(
            control,
            lambda s: (
                s.get("rws", {}).get("state") == "running"
                and s["arms"]["right"]["mode"] == "holding"
            ),
            30.0,
            seen,
        )
        assert ready["rws"]["cut_movement"] == {
            "policy": policy, "dmp": "", "action": "none", "arms": [], "session": 0,
        }  # fmt: skip
        queued = _ctl(control, "queue", "slow", "h")
        assert queued.returncode == 0, queued.stderr
        after = _until(
            control,
            lambda s: (
                s["rws"]["restarts"] >= 1
                and s["arms"]["right"]["session"] >= 2
                and s["rws"]["cut_movement"]["action"] != "none"
            ),
            40.0,
            seen,
        )
        ran = [s for s in seen if s["arms"]["right"]["session"] == 1]
        assert any(
            s["arms"]["right"]["mode"] == "running" and s["arms"]["right"]["dmp"] == "slow"
            for s in ran
        ), "the slow movement never ran before the fault"
        assert not any(s["arms"]["right"]["mode"] == "converged" for s in ran)
        assert after["rws"]["last_cause"] == "50204 Motion supervision"
        cut = after["rws"]["cut_movement"]
        action = {"hold": "held", "restart": "restarted", "drop": "dropped"}[policy]
        assert cut == {
            "policy": policy, "dmp": "slow", "action": action, "arms": ["right"], "session": 2,
        }  # fmt: skip
        arm = after["arms"]["right"]
        text = _ctl(control, "status").stdout
        assert f"rws cut movement ({policy}): slow on right {action} at session 2" in text
        if policy == "restart":
            assert arm["dmp"] == "slow" and arm["queue"] == ["h"], arm
            moving = _until(control, lambda s: s["arms"]["right"]["mode"] == "running", 10.0, seen)
            assert moving["arms"]["right"]["dmp"] == "slow"
            # From the measured pose: the phase starts over near 1.
            assert moving["arms"]["right"]["phase"] > 0.5, moving["arms"]["right"]
        else:
            assert arm["dmp"] == "" and arm["mode"] == "holding", arm
            assert arm["queue"] == (["h"] if policy == "hold" else []), arm
            time.sleep(1.5)  # nothing moves until the operator says so
            still = _status(control)["arms"]["right"]
            assert still["mode"] == "holding" and still["dmp"] == "", still
            assert still["counters"]["movements"] == arm["counters"]["movements"]
            # A held queue does not block ctl start: the start runs, the queue follows it.
            started = _ctl(control, "start", "h")
            assert started.returncode == 0, started.stderr
        waited = _ctl(control, "wait", "--timeout", "90", timeout=120.0)
        assert waited.returncode == 0, waited.stderr
        done = _status(control)["arms"]["right"]
        assert done["mode"] == "converged" and done["dmp"] == "h" and done["queue"] == [], done
        movements = {"hold": 3, "restart": 2, "drop": 2}[policy]  # slow, (start h), queued h
        assert done["counters"]["movements"] == movements, done
        served.signal(signal.SIGINT)
        assert served.finish(timeout=60.0) == 0, served.stderr_lines
        sim.signal(signal.SIGINT)
        sim.finish(timeout=30.0)
    lines = served.stderr_lines
    assert any(
        "rws running restarts 1 last cause 50204 Motion supervision" in line and " Hz " in line
        for line in lines
    ), "no status line with the supervisor's state"
    events = [e.text for e in read_session(log).events]
    assert any("last cause: 50204 Motion supervision" in e for e in events), events
    assert any(
        e.startswith("right: movement slow cut short by the end of session 1:")
        and f'rws.cut_movement = "{policy}"' in e
        for e in events
    ), events
