"""``egm-dmp run --rws`` against ``egm-sim --rws``: the supervisor starts RAPID, a
supervision fault in the middle of a movement ends the session, the supervisor reads the
cause and restarts RAPID, the daemon serves the new session and the next movement (from
``ctl start``) converges; ``ctl status --json`` shows ``"rws"``; manual mode is refused with
the operator's instruction and nothing is started."""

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

pytestmark = pytest.mark.timeout(180)


def _free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ctl(control: str, *args: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "egm_dmp.cli", "ctl", "--daemon", control, *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=30)


def _status(control: str) -> dict[str, Any]:
    proc = _ctl(control, "status", "--json")
    assert proc.returncode == 0, proc.stderr
    doc: dict[str, Any] = json.loads(proc.stdout)
    return doc


def _until(control: str, test: Any, timeout: float) -> dict[str, Any]:
    end = time.monotonic() + timeout
    while True:
        status = _status(control)
        if test(status):
            return status
        assert time.monotonic() < end, f"timed out; last status {status}"
        time.sleep(0.2)


def test_a_supervision_fault_is_recovered_by_the_daemons_supervisor(tmp_path: Path) -> None:
    port = free_udp_port()
    rws_port = _free_tcp_port()
    control = f"127.0.0.1:{free_udp_port()}"
    password = tmp_path / "rws.pw"
    password.write_text("e2e-secret\n", encoding="utf-8")
    config = tmp_path / "daemon.toml"
    config.write_text(
        '[wrench]\nsource = "none"\n[rws]\nrestart = "on_error"\nbackoff = 0.0\n'
        f'password_file = "{password}"\n',
        encoding="utf-8",
    )
    library = tmp_path / "library"
    library.mkdir()
    learn = subprocess.run(
        egm_dmp("learn", str(REPO / "examples" / "handover.csv"), "-o", str(library / "h.json")),
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert learn.returncode == 0, learn.stderr
    robot = egm_sim(
        "--sensor", f"127.0.0.1:{port}", "--rws", f"127.0.0.1:{rws_port}",
        "--rws-password-file", str(password), "--faults", "supervision@5", "--real-period",
    )  # fmt: skip
    daemon = egm_dmp(
        "run", "--config", str(config), "--arm", "right", "--port", str(port),
        "--control", control, "--rws", f"http://127.0.0.1:{rws_port}",
        "--library", str(library),
    )  # fmt: skip
    assert "e2e-secret" not in " ".join(robot + daemon)
    with running(robot) as sim, running(daemon) as served:
        served.wait_for_stderr("command channel on")
        first = _until(
            control,
            lambda s: (
                s.get("rws", {}).get("state") == "running"
                and s["arms"]["right"]["mode"] == "holding"
            ),
            30.0,
        )
        assert first["rws"]["restarts"] == 0
        started = _ctl(control, "start", "h")  # 4 s long: the fault at 5 s cuts it short
        assert started.returncode == 0, started.stderr
        moving = _status(control)
        assert moving["arms"]["right"]["mode"] in ("holding", "running"), moving
        recovered = _until(control, lambda s: s["rws"]["restarts"] >= 1, 30.0)
        assert recovered["rws"]["last_cause"] == "50204 Motion supervision"
        again = _until(
            control,
            lambda s: (
                s["rws"]["state"] == "running"
                and s["arms"]["right"]["mode"] in ("holding", "running", "converged")
                and s["arms"]["right"]["session"] >= 2
            ),
            30.0,
        )
        assert again["rws"]["restarts"] == 1
        # A movement cut short is held (rws.cut_movement's default, see
        # test_rws_cut_movement_e2e); the next one from ctl start converges.
        assert again["rws"]["cut_movement"]["policy"] == "hold"
        assert _ctl(control, "wait", "--timeout", "60").returncode == 0
        started = _ctl(control, "start", "h")
        assert started.returncode == 0, started.stderr
        waited = _ctl(control, "wait", "--timeout", "60")
        assert waited.returncode == 0, waited.stderr
        done = _status(control)["arms"]["right"]
        assert done["mode"] == "converged" and done["dmp"] == "h"
        table = _ctl(control, "status")
        assert "rws: running, restarts 1, last cause: 50204 Motion supervision" in table.stdout
        restart = _ctl(control, "restart-session")
        assert restart.returncode == 0, restart.stderr
        served.signal(signal.SIGINT)
        assert served.finish(timeout=60.0) == 0, served.stderr_lines
        text = "\n".join(served.stderr_lines)
        assert "last cause: 50204 Motion supervision" in text
        assert "e2e-secret" not in text
        sim.signal(signal.SIGINT)
        sim.finish(timeout=30.0)
        assert "RAPID stopped" in "\n".join(sim.stderr_lines)


def test_manual_mode_is_refused_with_the_instruction_and_nothing_starts(tmp_path: Path) -> None:
    port = free_udp_port()
    rws_port = _free_tcp_port()
    control = f"127.0.0.1:{free_udp_port()}"
    config = tmp_path / "daemon.toml"
    config.write_text('[wrench]\nsource = "none"\n', encoding="utf-8")
    robot = egm_sim(
        "--sensor", f"127.0.0.1:{port}", "--rws", f"127.0.0.1:{rws_port}", "--opmode", "MANR",
    )  # fmt: skip
    daemon = egm_dmp(
        "run", "--config", str(config), "--arm", "right", "--port", str(port),
        "--control", control, "--rws", f"http://127.0.0.1:{rws_port}",
    )  # fmt: skip
    with running(robot) as sim, running(daemon) as served:
        served.wait_for_stderr("command channel on")
        status = _until(control, lambda s: s.get("rws", {}).get("state") == "refused", 30.0)
        assert "turn the key switch on the controller to AUTO" in status["rws"]["last_cause"]
        assert status["arms"]["right"]["session"] == 0
        served.signal(signal.SIGINT)
        assert served.finish(timeout=60.0) == 0, served.stderr_lines
        sim.signal(signal.SIGINT)
        sim.finish(timeout=30.0)
        assert "RAPID running" not in "\n".join(sim.stderr_lines)
