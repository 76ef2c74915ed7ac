"""Helpers for starting servers as separate processes on 127.0.0.1: free ports, waiting.

Used by ``egm-dmp demo``, ``egm-dmp bench-loop`` and the end-to-end tests, which start
the daemon, egm-sim or the echo server as child processes talking UDP over loopback.
"""

from __future__ import annotations

import os
import selectors
import shlex
import socket
import subprocess
import sys
import time
from collections.abc import Sequence

from egm_dmp.system.notify import READY_PREFIX

__all__ = [
    "LOOPBACK",
    "READY_PREFIX",
    "StartupError",
    "free_udp_port",
    "wait_for_bind",
    "wait_for_ready",
]

#: The only address these helpers use.
LOOPBACK = "127.0.0.1"


class StartupError(RuntimeError):
    """A server exited before binding its ports, or did not bind them in time."""


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now (the kernel's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((LOOPBACK, 0))
        return int(sock.getsockname()[1])


def _is_bound(port: int) -> bool:
    """Whether some socket holds UDP ``port`` on 127.0.0.1 (binding it ourselves fails)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind((LOOPBACK, port))
        except OSError:
            return True
    return False


def _name(proc: subprocess.Popen[str] | subprocess.Popen[bytes]) -> str:
    args = proc.args
    text = args if isinstance(args, str) else shlex.join(str(a) for a in args)  # type: ignore[union-attr]
    return f"'{text[:200]}'"


def wait_for_bind(
    proc: subprocess.Popen[str] | subprocess.Popen[bytes],
    ports: Sequence[int],
    timeout: float = 30.0,
    poll: float = 0.02,
) -> None:
    """Wait until the server ``proc`` has bound every UDP port in ``ports`` on 127.0.0.1.

    Args:
        proc: The server process.
        ports: Its ports.
        timeout: How long to wait [s].
        poll: Pause between checks [s].

    Raises:
        StartupError: ``proc`` exited first (with the tail of its stderr, if piped),
            or the ports were not all bound within ``timeout``.
    """
    deadline = time.monotonic() + timeout
    pending = list(ports)
    while pending:
        if proc.poll() is not None:
            err = proc.communicate()[1] if proc.stderr is not None else ""
            text = err.decode("utf-8", "replace") if isinstance(err, bytes) else err or ""
            raise StartupError(
                f"{_name(proc)} exited early ({proc.returncode}): {text.strip()[-2000:]}"
            )
        if _is_bound(pending[0]):
            pending.pop(0)
            continue
        if time.monotonic() > deadline:
            raise StartupError(f"{_name(proc)} did not bind UDP port(s) {pending} in {timeout:g} s")
        time.sleep(poll)


def wait_for_ready(
    proc: subprocess.Popen[str],
    *,
    timeout: float = 120.0,
    echo: bool = False,
    log: str | None = None,
) -> str:
    """Wait for an ``egm-dmp`` process's readiness line (``egm-dmp: ready: ...``).

    The process must have been started with ``stderr=subprocess.PIPE`` and
    ``text=True``. Its stderr is read up to and including that line, which a daemon
    prints once its sockets are bound and it answers (within about a second; the
    kernels are compiled aside). ``timeout`` only guards against a hung process.

    Args:
        proc: The process.
        timeout: The longest wait [s].
        echo: Copy what is read to this process's stderr.
        log: Where the caller keeps the process's output, named in the error.

    Returns:
        What the process wrote on stderr so far, the readiness line included (the
        caller reads the rest later, e.g. with ``communicate``).

    Raises:
        StartupError: the process exited first, or was not ready within ``timeout``:
            one line naming the process, its exit code and its last line of output.
    """
    assert proc.stderr is not None, "start the process with stderr=subprocess.PIPE"
    fd = proc.stderr.fileno()
    seen = b""
    deadline = time.monotonic() + timeout
    where = f"; its output is in {log}" if log else ""
    with selectors.DefaultSelector() as selector:
        selector.register(fd, selectors.EVENT_READ)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise StartupError(
                    f"{_name(proc)} was not ready within {timeout:g} s{_last_line(seen)}{where}"
                )
            if not selector.select(min(remaining, 0.5)):
                continue
            chunk = os.read(fd, 65536)
            if chunk:
                if echo:
                    sys.stderr.write(chunk.decode("utf-8", "replace"))
                    sys.stderr.flush()
                seen += chunk
                lines = seen.split(b"\n")
                if any(line.startswith(READY_PREFIX.encode()) for line in lines[:-1]):
                    return seen.decode("utf-8", "replace")
                continue
            try:  # end of its stderr: it has exited
                code = proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                code = None
            raise StartupError(
                f"{_name(proc)} exited with code {code} before it was ready"
                f"{_last_line(seen)}{where}"
            )


def _last_line(seen: bytes) -> str:
    lines = [line for line in seen.decode("utf-8", "replace").splitlines() if line.strip()]
    return f": {lines[-1].strip()[:300]}" if lines else ""
