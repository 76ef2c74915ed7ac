"""The daemon's reply latency with and without the RWS supervisor beside it.

::

    python scripts/bench_rws_supervisor.py [SECONDS] [without,with,without,with]

Each phase runs ``egm-dmp run`` (one arm, holding) against ``python -m sim_server.latency``
at 250 Hz for SECONDS (30). In a ``with`` phase the daemon also runs ``--rws`` against a
stand-in controller (egm-sim's RWS server in its own process at nice 10) that injects a
supervision fault every 3 s, so the supervisor restarts RAPID about every 3 s. Prints p50,
p99, p99.9, max and unanswered requests per phase.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CONTROLLER = """
import sys, time
from sim_server.rws import Controller, RwsServer
c = Controller()
RwsServer(c, ("127.0.0.1", int(sys.argv[1]))).start()
while True:
    time.sleep(3.0)
    c.fault("supervision")
"""


def _free(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def phase(name: str, seconds: float, work: Path) -> dict[str, float]:
    py = sys.executable
    port = _free(socket.SOCK_DGRAM)
    config = work / f"{name}.toml"
    rws = '[rws]\nrestart = "always"\nmax_restarts = 1000\nbackoff = 0.0\n'
    config.write_text(
        '[daemon]\nquiet = true\n[wrench]\nsource = "none"\n[control]\naddress = "127.0.0.1:0"\n'
        f'[arms.right]\nport = {port}\nbind = "127.0.0.1"\n' + (rws if name == "with" else ""),
        encoding="utf-8",
    )
    argv = [py, "-m", "egm_dmp.cli", "run", "--config", str(config)]
    controller = None
    if name == "with":
        rws_port = _free(socket.SOCK_STREAM)
        controller = subprocess.Popen(["nice", "-n", "10", py, "-c", CONTROLLER, str(rws_port)])
        time.sleep(1.5)
        argv += ["--rws", f"http://127.0.0.1:{rws_port}"]
    daemon = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        time.sleep(3.0)
        out = work / f"{name}-{time.monotonic_ns()}.json"
        subprocess.run(
            [
                *(py, "-m", "sim_server.latency", "--sensor-right", f"127.0.0.1:{port}"),
                *("--seconds", f"{seconds:g}", "--comm-timeout", "1e6", "--out", str(out)),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
            timeout=seconds + 60,
        )
    finally:
        daemon.send_signal(2)
        daemon.wait(60)
        if controller is not None:
            controller.kill()
            controller.wait(10)
    arm = json.loads(out.read_text())["arms"]["right"]
    lat = np.array(arm["latencies_ns"], dtype=float) / 1e6
    p50, p99, p999 = np.percentile(lat, [50.0, 99.0, 99.9])
    return {
        "n": float(lat.size),
        "p50": float(p50),
        "p99": float(p99),
        "p999": float(p999),
        "max": float(lat.max()),
        "unanswered": float(arm["unanswered"]),
    }


def main() -> int:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 30.0
    phases = (sys.argv[2] if len(sys.argv) > 2 else "without,with,without,with").split(",")
    with tempfile.TemporaryDirectory() as tmp:
        for name in phases:
            r = phase(name, seconds, Path(tmp))
            print(
                f"{name:8s} n={r['n']:.0f} p50 {r['p50']:.3f} p99 {r['p99']:.3f} "
                f"p99.9 {r['p999']:.3f} max {r['max']:.3f} ms, unanswered {r['unanswered']:.0f}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
