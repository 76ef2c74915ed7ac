"""A bare UDP echo server: the latency floor of this machine for ``egm-dmp bench-loop``.

It receives a datagram and sends the same bytes back to its source, nothing else:
no decoding, no computation, no allocation beyond what ``recvfrom`` returns. Measured
the same way as the daemon (``sim_server.latency``), its reply latency is what any
Python process on this machine, under the same load and scheduling, cannot beat.

Run it as its own process::

    python -m egm_dmp.tools.echo_server --port 6512 [--host 127.0.0.1] [--cpu 1] [--fifo 50]

``--cpu`` and ``--fifo`` give it the same CPU affinity and SCHED_FIFO priority as the
daemon it is compared with; it exits with status 2 if either is refused. It stops on SIGINT
or SIGTERM and prints the number of datagrams it echoed.
"""

from __future__ import annotations

import argparse
import signal
import socket
import sys
from collections.abc import Sequence
from types import FrameType

from egm_dmp.system.scheduling import apply_scheduling

__all__ = ["main", "serve"]


class _Stop(Exception):
    """Raised by the signal handler to leave the blocking receive."""


def serve(sock: socket.socket) -> int:
    """Echo every datagram until :class:`KeyboardInterrupt` or a stop signal.

    Args:
        sock: A bound UDP socket in blocking mode.

    Returns:
        The number of datagrams echoed.
    """
    recvfrom, sendto = sock.recvfrom, sock.sendto
    count = 0
    try:
        while True:
            data, address = recvfrom(65536)
            sendto(data, address)
            count += 1
    except (_Stop, KeyboardInterrupt):
        return count


def main(argv: Sequence[str] | None = None) -> int:
    """Run the echo server from the command line.

    Returns:
        0; 2 if the port is taken or the affinity or priority is refused.
    """
    parser = argparse.ArgumentParser(
        prog="python -m egm_dmp.tools.echo_server", description=__doc__
    )
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--cpu", type=int, action="append", default=[], help="pin to this CPU")
    parser.add_argument("--fifo", type=int, default=0, help="SCHED_FIFO priority (0 = normal)")
    args = parser.parse_args(argv)

    def stop(_signum: int, _frame: FrameType | None) -> None:
        raise _Stop

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    refusals = apply_scheduling(args.cpu, args.fifo).refusals
    if refusals:
        # The comparison with the daemon is only fair under the same scheduling.
        print(f"echo_server: {'; '.join(refusals)}", file=sys.stderr)
        return 2
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((args.host, args.port))
    except OSError as exc:
        print(f"echo_server: cannot bind {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    with sock:
        count = serve(sock)
    print(f"echo_server: echoed {count} datagrams", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
