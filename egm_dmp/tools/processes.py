"""Helpers for starting servers as separate processes on 127.0.0.1: free ports, waiting.

Used by ``egm-dmp demo``, ``egm-dmp bench-loop`` and the end-to-end tests, which start
the daemon, egm-sim or the echo server as child processes talking UDP over loopback.
"""

from __future__ import annotations

import shlex
import socket
import subprocess
import time
from collections.abc import Sequence

__all__ = ["LOOPBACK", "StartupError", "free_udp_port", "wait_for_bind"]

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
