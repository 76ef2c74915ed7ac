"""Readiness for service managers: systemd's ``sd_notify`` protocol, written directly.

A service started with ``Type=notify`` is considered started when it sends the datagram
``READY=1`` to the Unix socket named by ``$NOTIFY_SOCKET`` (a path, or an abstract
socket when the name starts with ``@``). The protocol is one datagram of
newline-separated ``KEY=VALUE`` assignments; nothing is read back. Without the variable
this does nothing, so the same code runs under any other supervisor.
"""

from __future__ import annotations

import os
import socket

__all__ = ["NOTIFY_ENV", "READY_PREFIX", "notify"]

#: The environment variable that names the service manager's socket.
NOTIFY_ENV = "NOTIFY_SOCKET"

#: How the daemon's readiness line on stderr begins (the bound addresses follow).
READY_PREFIX = "egm-dmp: ready: "


def notify(state: str = "READY=1") -> bool:
    """Send ``state`` to ``$NOTIFY_SOCKET``; True if it was sent.

    Never raises: a missing variable, a malformed name or an unreachable socket only
    return False (readiness is an advice to the supervisor, not part of the service).
    """
    name = os.environ.get(NOTIFY_ENV, "")
    if not name or name[0] not in "/@":
        return False
    address = "\0" + name[1:] if name.startswith("@") else name
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.connect(address)
            sock.sendall(state.encode("utf-8"))
    except OSError:
        return False
    return True
