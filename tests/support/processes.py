"""Starting and stopping egm-dmp / egm-sim processes in tests (always reaped)."""

from __future__ import annotations

import contextlib
import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from egm_dmp.tools.processes import free_udp_port

__all__ = ["REPO", "Process", "egm_dmp", "egm_sim", "free_udp_port", "running"]

REPO = Path(__file__).resolve().parents[2]


def egm_dmp(*args: str) -> list[str]:
    """argv of ``egm-dmp ARGS`` with this interpreter."""
    return [sys.executable, "-m", "egm_dmp.cli", *args]


def egm_sim(*args: str) -> list[str]:
    """argv of ``egm-sim ARGS`` with this interpreter."""
    return [sys.executable, "-m", "sim_server", *args]


class Process:
    """A child process whose stderr is read line by line (kept in :attr:`stderr_lines`)."""

    def __init__(self, argv: list[str]) -> None:
        self.argv = argv
        self.popen = subprocess.Popen(
            argv,
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.stderr_lines: list[str] = []
        self.stdout = ""

    def wait_for_stderr(self, needle: str, timeout: float = 20.0) -> str:
        """Read stderr until a line containing ``needle``; fail after ``timeout`` [s]."""
        assert self.popen.stderr is not None
        with selectors.DefaultSelector() as sel:
            sel.register(self.popen.stderr, selectors.EVENT_READ)
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                if not sel.select(end - time.monotonic()):
                    break
                line = self.popen.stderr.readline()
                if not line:
                    break
                self.stderr_lines.append(line.rstrip("\n"))
                if needle in line:
                    return line
        raise AssertionError(f"no {needle!r} on stderr of {self.argv}: {self.stderr_lines}")

    def signal(self, signum: signal.Signals) -> None:
        """Send a signal."""
        self.popen.send_signal(signum)

    def finish(self, timeout: float = 15.0) -> int:
        """Wait for the exit, collect the output; returns the exit code."""
        out, err = self.popen.communicate(timeout=timeout)
        self.stdout = out
        self.stderr_lines += err.splitlines()
        return int(self.popen.returncode)

    def kill(self) -> None:
        """Kill the process if it still runs, and reap it."""
        if self.popen.poll() is None:
            self.popen.kill()
        with contextlib.suppress(Exception):
            self.popen.communicate(timeout=5.0)


@contextlib.contextmanager
def running(argv: list[str]) -> Iterator[Process]:
    """A :class:`Process` that is killed on the way out, whatever happened."""
    proc = Process(argv)
    try:
        yield proc
    finally:
        proc.kill()
