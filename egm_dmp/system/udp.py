"""A bound, non-blocking UDP socket: the one way the loop's sockets are opened."""

from __future__ import annotations

import socket

__all__ = ["open_udp"]


def open_udp(host: str, port: int, receive_buffer: int = 0) -> socket.socket:
    """Bind an IPv4 UDP socket to ``(host, port)`` and make it non-blocking.

    Args:
        host: Local address to bind.
        port: Local port; 0 lets the system pick a free one.
        receive_buffer: ``SO_RCVBUF`` to request [bytes]; 0 keeps the system's default.

    Raises:
        OSError: when the address cannot be bound (the socket is closed first).
    """
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        if receive_buffer > 0:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
        sock.bind((host, port))
        sock.setblocking(False)
    except OSError:
        sock.close()
        raise
    return sock
