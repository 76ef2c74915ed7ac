"""First contact: the daemon answers a robot that streams before it starts, whatever the
state of the kernel cache, compiles aside, and says which path its cycles ran.

A stand-in robot (``egm_dmp.tools.first_contact``) in the test process streams ``EgmRobot``
at 250 Hz to the daemon's port from before ``egm-dmp run`` is started.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from processes import egm_dmp

from egm_dmp import Client
from egm_dmp.control import compiled as control_compiled
from egm_dmp.dmp import compiled as dmp_compiled
from egm_dmp.robot import compiled as robot_compiled
from egm_dmp.tools.first_contact import FirstContact, StandInRobot, measure_first_contact
from egm_dmp.tools.processes import READY_PREFIX, StartupError, free_udp_port, wait_for_ready

#: The requirement: the robot's first message is answered within this of the start [s].
FIRST_REPLY_BOUND = 2.0
#: Every compiled kernel of the package.
N_KERNELS = sum(len(layer.KERNELS) for layer in (dmp_compiled, robot_compiled, control_compiled))


def _run_argv(port: int, control: str = "off") -> list[str]:
    return egm_dmp(
        "run", "--port", str(port), "--robot", "127.0.0.1", "--control", control, "--quiet"
    )


def _stop(proc: subprocess.Popen[str]) -> tuple[dict[str, Any], str]:
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60.0)
    assert proc.returncode == 0, err
    return json.loads(out), err


def _env(**extra: str) -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1", **extra}


def test_an_empty_cache_is_answered_at_once_on_the_reference_then_compiled(
    tmp_path: Path,
) -> None:
    """Empty cache: the first reply comes within 2 s and every request is answered while
    the kernels compile in another process; once compiled, the next session runs them."""
    port, control = free_udp_port(), free_udp_port()
    env = _env(NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    first, proc = measure_first_contact(
        _run_argv(port, f"127.0.0.1:{control}"), port, seconds=3.0, env=env
    )
    try:
        assert first.first_reply is not None and first.first_reply < FIRST_REPLY_BOUND
        assert first.sent > 500 and first.unanswered == 0
        # The robot is silent now: the session ends, and the compiled kernels are taken
        # as soon as the compiler is done (polled, with a bound for a hung compiler only).
        with Client(f"127.0.0.1:{control}", timeout=1.0, retries=3) as client:
            assert client.status()["kernels"]["path"] == "reference"  # compiling, or done
        assert _wait_compiled(control)["compile_seconds"] > 0.0
        robot = StandInRobot(port)
        again = FirstContact()
        try:
            robot.stream(1.0, time.monotonic(), again)
        finally:
            robot.close()
        assert again.unanswered == 0
        summary, err = _stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    k = summary["kernels"]
    assert set(k) == {"path", "cycles_compiled", "cycles_reference", "fallbacks", "compile_seconds"}
    assert k["path"] == "compiled"
    assert k["cycles_reference"] >= 500  # the first session, on the reference
    assert k["cycles_compiled"] >= 150  # the second one, compiled
    assert k["fallbacks"] == 0
    assert k["compile_seconds"] > 0.0
    ready = [line for line in err.splitlines() if line.startswith(READY_PREFIX)]
    assert len(ready) == 1
    assert f"right 127.0.0.1:{port}" in ready[0] and f"control 127.0.0.1:{control}" in ready[0]
    assert "kernels reference (compiling)" in ready[0]
    assert sum("kernels: compiled, loaded in" in line for line in err.splitlines()) == 1


def _wait_compiled(control: int, *, compiled: bool = True, bound: float = 240.0) -> dict[str, Any]:
    """Poll the daemon's status until its cycles run compiled (or, with ``compiled``
    False, until its compiler has ended); ``bound`` only guards against a hung compiler."""

    def done(kernels: dict[str, Any]) -> bool:
        if compiled:
            return bool(kernels["path"] == "compiled")
        return kernels["compile_seconds"] is not None

    with Client(f"127.0.0.1:{control}", timeout=1.0, retries=3) as client:
        deadline = time.monotonic() + bound
        while not done(kernels := client.status()["kernels"]):
            assert time.monotonic() < deadline, kernels
            time.sleep(0.2)
    return kernels


def test_a_warm_cache_runs_compiled_from_the_first_message(tmp_path: Path) -> None:
    """After ``egm-dmp warm-up`` the daemon loads the kernels before it binds the robot's
    port: every cycle is compiled, and a robot that already streams at the start is still
    answered within 2 s, none of its requests left unanswered."""
    env = _env(NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    warm = subprocess.run(egm_dmp("warm-up"), env=env, capture_output=True, text=True, timeout=300)
    assert warm.returncode == 0, warm.stderr
    assert f"{N_KERNELS} kernels compiled" in warm.stdout
    again = subprocess.run(egm_dmp("warm-up"), env=env, capture_output=True, text=True)
    assert f"{N_KERNELS} kernels loaded from the cache" in again.stdout
    # The daemon first, then the robot.
    port, control = free_udp_port(), free_udp_port()
    proc = subprocess.Popen(
        _run_argv(port, f"127.0.0.1:{control}"),
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        early = wait_for_ready(proc)
        assert "kernels compiled" in early
        assert _wait_compiled(control)["compile_seconds"] is None  # nothing compiled
        robot = StandInRobot(port)
        seen = FirstContact()
        try:
            robot.stream(1.0, time.monotonic(), seen)
        finally:
            robot.close()
        summary, _err = _stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert seen.unanswered == 0
    k = summary["kernels"]
    assert k["path"] == "compiled" and k["cycles_reference"] == 0
    assert k["cycles_compiled"] >= 150 and k["fallbacks"] == 0
    # The robot first: answered within 2 s, compiled from the first cycle.
    port = free_udp_port()
    first, proc = measure_first_contact(_run_argv(port), port, seconds=3.0, env=env)
    summary, _err = _stop(proc)
    assert first.first_reply is not None and first.first_reply < FIRST_REPLY_BOUND
    assert first.unanswered == 0
    k = summary["kernels"]
    assert k["cycles_reference"] == 0 and k["cycles_compiled"] >= 150
    assert k["path"] == "compiled" and k["fallbacks"] == 0


@pytest.mark.parametrize(
    ("prefix", "reason"),
    [
        ((), "EGM_DMP_KERNELS=reference"),
        (("-c", "import sys; sys.modules['numba'] = None; import egm_dmp.cli as c; "
          "sys.exit(c.main())"), "numba is not installed"),
    ],
    ids=["reference-selected", "numba-missing"],
)  # fmt: skip
def test_without_compiled_kernels_the_reference_runs_and_says_so_once(
    tmp_path: Path, prefix: tuple[str, ...], reason: str
) -> None:
    port = free_udp_port()
    extra = {"EGM_DMP_KERNELS": "reference"} if not prefix else {}
    env = _env(NUMBA_CACHE_DIR=str(tmp_path / "cache"), **extra)
    argv = _run_argv(port)
    if prefix:
        argv = [sys.executable, *prefix, *argv[3:]]
    first, proc = measure_first_contact(argv, port, seconds=2.5, env=env)
    summary, err = _stop(proc)
    assert first.first_reply is not None and first.first_reply < FIRST_REPLY_BOUND
    assert first.unanswered == 0
    k = summary["kernels"]
    assert k["path"] == "reference" and k["cycles_compiled"] == 0
    assert k["cycles_reference"] >= 100 and k["compile_seconds"] is None
    lines = [line for line in err.splitlines() if "kernels: " in line]
    assert lines == [f"egm-dmp: kernels: Python reference path ({reason})"]
    assert not (tmp_path / "cache").exists()  # nothing was compiled


def test_readiness_reaches_a_service_manager(tmp_path: Path) -> None:
    """``READY=1`` arrives on ``$NOTIFY_SOCKET`` once the daemon answers."""
    path = str(tmp_path / "notify")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as manager:
        manager.bind(path)
        manager.settimeout(60.0)
        port = free_udp_port()
        proc = subprocess.Popen(
            _run_argv(port),
            env=_env(NOTIFY_SOCKET=path),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            message = manager.recv(4096)
            assert message == b"READY=1"
            robot = StandInRobot(port)
            seen = FirstContact()
            try:
                robot.stream(0.5, time.monotonic(), seen)
            finally:
                robot.close()
            assert seen.first_reply is not None and seen.first_reply < 0.1  # bound already
        finally:
            _stop(proc)


def test_a_daemon_that_dies_before_it_is_ready_is_one_line(tmp_path: Path) -> None:
    """The port is taken: the waiter names the process, its exit code and its last line."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        proc = subprocess.Popen(
            _run_argv(port), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        with pytest.raises(StartupError) as failed:
            wait_for_ready(proc, log="daemon.log")
    text = str(failed.value)
    assert "\n" not in text
    assert "exited with code 2 before it was ready" in text
    assert "egm-dmp run:" in text and "daemon.log" in text


def _read_only(paths: list[Path], argv: list[str]) -> list[str]:
    """``argv`` in a private mount namespace where ``paths`` are read-only bind mounts."""
    mounts = " && ".join(
        f"mount --bind {p} {p} && mount -o remount,bind,ro {p}" for p in map(str, paths)
    )
    return ["unshare", "-m", "--", "sh", "-c", f'{mounts} && exec "$@"', "sh", *argv]


def _can_mount_read_only(tmp_path: Path) -> bool:
    probe = tmp_path / "probe"
    probe.mkdir()
    try:
        done = subprocess.run(
            _read_only([probe], ["sh", "-c", f"! touch {probe}/x 2>/dev/null"]),
            capture_output=True,
            timeout=30,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


@pytest.mark.parametrize("user_cache_writable", [True, False], ids=["user-cache", "no-cache"])
def test_a_read_only_installation_still_answers(tmp_path: Path, user_cache_writable: bool) -> None:
    """The package directory is read-only (numba cannot cache beside the sources): with a
    writable user cache the kernels go there and the daemon runs compiled from its next
    session; with none the daemon stays on the reference and says so once."""
    if not _can_mount_read_only(tmp_path):
        pytest.skip("needs unshare and mount (root in a mount namespace) for a read-only bind")
    import egm_dmp

    package = Path(egm_dmp.__file__).resolve().parent
    xdg = tmp_path / "xdg"
    xdg.mkdir()
    read_only = [package] if user_cache_writable else [package, xdg]
    env = {k: v for k, v in _env(XDG_CACHE_HOME=str(xdg)).items() if k != "NUMBA_CACHE_DIR"}
    port, control = free_udp_port(), free_udp_port()
    argv = _read_only(read_only, _run_argv(port, f"127.0.0.1:{control}"))
    first, proc = measure_first_contact(argv, port, seconds=3.0, env=env)
    try:
        assert first.first_reply is not None and first.first_reply < FIRST_REPLY_BOUND
        assert first.unanswered == 0
        kernels = _wait_compiled(control, compiled=user_cache_writable)
        assert kernels["compile_seconds"] > 0.0
        summary, err = _stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    k = summary["kernels"]
    assert k["fallbacks"] == 0 and k["cycles_reference"] >= 150
    if user_cache_writable:
        assert k["path"] == "compiled"
        assert list((xdg / "numba").rglob("*.nbi"))  # the kernels were cached there
    else:
        assert k["path"] == "reference"
        notes = [line for line in err.splitlines() if "no writable cache directory" in line]
        assert len(notes) == 1


@pytest.mark.parametrize("delay", [0.2, 0.6])
def test_ctrl_c_during_the_start_is_one_line_not_a_traceback(delay: float) -> None:
    """SIGINT while the daemon is still importing or loading: exit 130, one line."""
    proc = subprocess.Popen(
        _run_argv(free_udp_port()), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    _out, err = proc.communicate(timeout=60)
    assert "Traceback" not in err
    if proc.returncode == 130:  # interrupted before the daemon's own handling
        assert err.strip().splitlines()[-1] == "egm-dmp run: interrupted"
    else:  # it was serving already: a graceful stop
        assert proc.returncode == 0, err
