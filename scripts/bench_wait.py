"""The daemon's own cost per cycle, in process: the answer alone, or the whole loop and
its wait against a 250 Hz stand-in robot in another process.

Two modes, the DMP of Setup 2 running (the robot follows each reference a cycle late):

* ``hot``: a real loopback socket, one datagram, then :meth:`Daemon.poll_once`: the CPU
  time of serving one datagram (``time.process_time_ns`` around ``poll_once``), with no
  wait at all; what the hot-path changes (decode, session, drain, replies) buy.
* ``stream`` (default): ``Daemon.run`` against a stand-in robot in another process that
  sends on its own absolute 250 Hz clock; the daemon's CPU time over the run per cycle
  (``getrusage``: the loop, its wait and the answers), its receive-to-send latency, and
  the stand-in's reply latency. The CPU per cycle is what to judge the wait by on a
  shared machine: it moves far less with the machine's load than the latencies.

No recorder and no command channel; the kernels are compiled (or loaded) in process.

Usage::

    python scripts/bench_wait.py [--mode stream|hot] [--seconds 8] [--cycles 3000]
        [--realtime '{"wake_early": 0.00015}'] [--repeat 1]

``stream`` runs of more than 16 s report the latencies of their last 16 s only.
"""

from __future__ import annotations

import argparse
import json
import resource
import select
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from egm_dmp.egm import egm_pb2
from egm_dmp.tools.first_contact import robot_datagram

PERIOD = 0.004


def _followed(reply: bytes) -> np.ndarray:
    msg = egm_pb2.EgmSensor.FromString(reply)
    j, e = list(msg.planned.joints.joints), msg.planned.externalJoints.joints[0]
    return np.radians(np.array([j[0], j[1], e, j[2], j[3], j[4], j[5]]))


def _home() -> np.ndarray:
    from egm_dmp.robot.kinematics import HOME_CONFIGURATION

    return np.array(HOME_CONFIGURATION["right"], dtype=np.float64)


def robot(port: int, seconds: float, out: str) -> None:
    """The stand-in: one datagram every 4 ms of its own clock, each reply matched by its
    seqno (a late reply is dropped, not paired with the next request)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    q, latencies, n = _home(), [], int(seconds / PERIOD)
    t0 = time.perf_counter() + 0.2
    for k in range(n):
        due = t0 + k * PERIOD
        while (rest := due - time.perf_counter()) > 0:
            if rest > 0.0005:
                time.sleep(rest - 0.0004)
        sent = time.perf_counter_ns()
        sock.sendto(robot_datagram(k, k * PERIOD, q), ("127.0.0.1", port))
        deadline = sent + 3_000_000
        while (left := deadline - time.perf_counter_ns()) > 0:
            if not select.select([sock], [], [], left * 1e-9)[0]:
                break
            reply = sock.recv(4096)
            if egm_pb2.EgmSensor.FromString(reply).header.seqno == k:
                latencies.append(time.perf_counter_ns() - sent)
                q = _followed(reply)
                break
    lat = np.array(latencies, dtype=np.float64) * 1e-6
    Path(out).write_text(
        json.dumps(
            {
                "sent": n,
                "answered": len(lat),
                "p50_ms": float(np.median(lat)),
                "p99_ms": float(np.percentile(lat, 99)),
                "max_ms": float(lat.max()),
            }
        )
    )


def _daemon(realtime: dict[str, Any]) -> Any:
    from egm_dmp.config import load_config
    from egm_dmp.daemon.loop import Daemon
    from egm_dmp.offline.setups import get_setup
    from egm_dmp.robot.kinematics import ArmModel

    arm = {"port": 0, "bind": "127.0.0.1", "robot": "127.0.0.1"}
    config = load_config(
        data={
            "control": {"address": "off"},
            # No status line: it would restart the latency window every half second.
            "daemon": {"quiet": True, "status_interval": 3600.0},
            "arms": {"right": arm},
            "realtime": realtime,
        }
    )
    return Daemon(config, {"right": get_setup(2).params}, models={"right": ArmModel("right")})


def stream(seconds: float, realtime: dict[str, Any]) -> dict[str, Any]:
    """The loop against the stand-in robot (module docstring)."""
    with _daemon(realtime) as daemon, tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "robot.json")
        port = daemon.local_address("right")[1]
        argv = [sys.executable, __file__, "--robot", str(port), str(seconds), out]
        peer = subprocess.Popen(argv)
        r0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        daemon.run(seconds=seconds + 5.0, should_stop=lambda: peer.poll() is not None)
        r1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
        peer.wait()
        seen = json.loads(Path(out).read_text())
        arm = daemon.arms[0]
    cpu = r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime
    n = min(arm.n_latencies, len(arm.latencies_ns))  # the newest 4096 (16 s)
    lat = arm.latencies_ns[:n] * 1e-3
    return {
        "realtime": realtime,
        "cycles": arm.cycles,
        "cpu_us_per_cycle": round(cpu / max(arm.cycles, 1) * 1e6, 1),
        "cpu_percent": round(100.0 * cpu / (w1 - w0), 2),
        "in_daemon_us": {
            "p50": round(float(np.median(lat)), 1),
            "p99": round(float(np.percentile(lat, 99)), 1),
            "max": round(float(lat.max()), 1),
        },
        "reply_ms": seen,
    }


def hot(cycles: int, warmup: int = 500) -> dict[str, Any]:
    """Serving one datagram at a time with no wait (module docstring)."""
    import gc

    with _daemon({"gc_freeze": True}) as daemon:
        address = daemon.local_address("right")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        q, cpu = _home(), []
        gc.collect()
        gc.freeze()
        gc.disable()
        clock = time.process_time_ns
        try:
            for k in range(warmup + cycles):
                sock.sendto(robot_datagram(k, k * PERIOD, q), address)
                select.select([daemon.arms[0].channel.fileno()], [], [], 0.01)
                c0 = clock()
                daemon.poll_once(0.01)
                c1 = clock()
                q = _followed(sock.recv(4096))
                if k >= warmup:
                    cpu.append(c1 - c0)
        finally:
            gc.enable()
            sock.close()
        mode = daemon.arms[0].mode.name
    us = np.array(cpu, dtype=np.float64) * 1e-3
    return {"mode": mode, "cpu_us_p50": round(float(np.median(us)), 2), "mean": round(us.mean(), 2)}


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--robot":
        robot(int(sys.argv[2]), float(sys.argv[3]), sys.argv[4])
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("stream", "hot"), default="stream")
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--cycles", type=int, default=3000)
    parser.add_argument("--realtime", type=json.loads, default={}, help="[realtime] as JSON")
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args()
    for _ in range(args.repeat):
        result = hot(args.cycles) if args.mode == "hot" else stream(args.seconds, args.realtime)
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
