"""egm_dmp.tools.processes with real child processes and real UDP sockets on 127.0.0.1."""

from __future__ import annotations

import subprocess
import sys

import pytest

from egm_dmp.tools.processes import StartupError, free_udp_port, wait_for_bind

pytestmark = pytest.mark.timeout(60)

_BIND_THEN_WAIT = """
import socket, sys, time
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
time.sleep(0.3)
sock.bind(("127.0.0.1", int(sys.argv[1])))
print("bound", flush=True)
time.sleep(30)
"""


def _python(code: str, *args: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-c", code, *args]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_returns_once_the_server_holds_every_port() -> None:
    ports = [free_udp_port(), free_udp_port()]
    servers = [_python(_BIND_THEN_WAIT, str(p)) for p in ports]
    try:
        for proc, port in zip(servers, ports, strict=True):
            wait_for_bind(proc, [port], timeout=20.0)
            assert proc.poll() is None
            assert proc.stdout is not None and proc.stdout.readline() == "bound\n"
    finally:
        for proc in servers:
            proc.kill()
            proc.communicate()


def test_a_server_that_dies_first_is_reported_with_its_stderr() -> None:
    proc = _python("import sys; sys.exit('cannot bind: port in use')")
    with pytest.raises(StartupError, match="cannot bind: port in use"):
        wait_for_bind(proc, [free_udp_port()], timeout=20.0)
    assert proc.returncode == 1


def test_a_server_that_never_binds_times_out() -> None:
    proc = _python("import time; time.sleep(30)")
    try:
        with pytest.raises(StartupError, match="did not bind"):
            wait_for_bind(proc, [free_udp_port()], timeout=0.3)
    finally:
        proc.kill()
        proc.communicate()


def test_a_free_port_can_be_bound() -> None:
    import socket

    port = free_udp_port()
    assert 1 <= port <= 65535
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", port))
