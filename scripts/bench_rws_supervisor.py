"""The daemon's reply latency with and without the RWS supervisor beside it.

::

    python scripts/bench_rws_supervisor.py [SECONDS] [PHASES] [--rounds N]

Each phase runs ``egm-dmp run`` (one arm, holding) against ``python -m sim_server.latency``
at 250 Hz for SECONDS (30). PHASES (``without,with,slow``) are run in ``--rounds`` rounds
(3), the order rotated from one round to the next, so that each round is one interleaved
set of phases on a machine whose load drifts. In a ``with`` phase the daemon also runs
``--rws`` against a stand-in controller (egm-sim's RWS server in its own process at nice 10)
that injects a supervision fault every 3 s, so the supervisor restarts RAPID about every
3 s. In a ``slow`` phase that controller answers every call after 5 s (``[rws] timeout =
10``): the supervisor spends the phase waiting on HTTP. Prints p50, p99, p99.9, max and
unanswered requests per phase, then per phase kind the median of its p99s and the median
over the rounds of its p99 minus the same round's ``without`` p99.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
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
RwsServer(c, ("127.0.0.1", int(sys.argv[1])), delay=float(sys.argv[2])).start()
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
    supervised = name in ("with", "slow")
    rws = '[rws]\nrestart = "always"\nmax_restarts = 1000\nbackoff = 0.0\n'
    if name == "slow":
        rws += "timeout = 10.0\n"
    config.write_text(
        '[daemon]\nquiet = true\n[wrench]\nsource = "none"\n[control]\naddress = "127.0.0.1:0"\n'
        f'[arms.right]\nport = {port}\nbind = "127.0.0.1"\n' + (rws if supervised else ""),
        encoding="utf-8",
    )
    argv = [py, "-m", "egm_dmp.cli", "run", "--config", str(config)]
    controller = None
    if supervised:
        rws_port = _free(socket.SOCK_STREAM)
        delay = "5.0" if name == "slow" else "0.0"
        controller = subprocess.Popen(
            ["nice", "-n", "10", py, "-c", CONTROLLER, str(rws_port), delay]
        )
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
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("seconds", nargs="?", type=float, default=30.0)
    p.add_argument("phases", nargs="?", default="without,with,slow")
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    kinds = args.phases.split(",")
    for kind in kinds:
        if kind not in ("without", "with", "slow"):
            p.error(f"unknown phase {kind!r} (without, with, slow)")
    p99: dict[str, list[float]] = {k: [] for k in kinds}
    rounds: list[dict[str, float]] = []
    print(f"load average at the start: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.rounds):
            order = kinds[i % len(kinds) :] + kinds[: i % len(kinds)]
            this: dict[str, float] = {}
            for name in order:
                r = phase(name, args.seconds, Path(tmp))
                print(
                    f"round {i + 1} {name:8s} n={r['n']:.0f} p50 {r['p50']:.3f} "
                    f"p99 {r['p99']:.3f} p99.9 {r['p999']:.3f} max {r['max']:.3f} ms, "
                    f"unanswered {r['unanswered']:.0f}",
                    flush=True,
                )
                p99[name].append(r["p99"])
                this[name] = r["p99"]
            rounds.append(this)
    print(f"load average at the end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    for kind in kinds:
        line = f"{kind:8s} median p99 {statistics.median(p99[kind]):.3f} ms"
        if kind != "without" and "without" in kinds:
            diff = statistics.median(r[kind] - r["without"] for r in rounds)
            line += f", median of the rounds' p99 - without's p99 {diff:+.3f} ms"
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
