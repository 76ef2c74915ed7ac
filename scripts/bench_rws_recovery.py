"""Recovery through the whole ``egm-dmp run --rws`` path: from an injected controller fault
to the next EGM message the daemon answers.

::

    python scripts/bench_rws_recovery.py [FAULTS] [--rws-version 1|2] [--spacing S]

The simulated controller runs in this process: egm-sim's arm (right, 250 Hz, real time,
its EGM stream only while RAPID runs) and its RWS server on 127.0.0.1. ``egm-dmp run --rws``
runs as its own process (``[rws] restart = "on_error"``, ``backoff = 0``), its supervisor
beside it as in production (RAPID polled every 0.2 s). Every ``--spacing`` seconds (3) plus
a random part of up to 1 s (so that the faults fall at any phase of the polling) a
fault (supervision, collision, joint_range, egm_timeout in turn) stops RAPID and ends the
stream; the daemon's supervisor notices, reads the cause, restarts RAPID, a new session
starts and the daemon answers it.

Measured on the simulator's side: the fault is taken at ``time.time_ns()`` just before
:meth:`sim_server.rws.Controller.fault`; the answer is the kernel's receive timestamp
(``SO_TIMESTAMPNS``, the same clock) of the first reply that arrives after the first
EgmRobot of the new session left (the simulator's event "session N started" marks where in
its sends the new session begins). Prints each recovery, then the median and the max.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sim_server import ArmConfig, SessionConfig, SimConfig, SimRobot
from sim_server.latency_probe import ReplyLatency
from sim_server.rws import Controller, RwsServer, drive_channels

KINDS = ("supervision", "collision", "joint_range", "egm_timeout")


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Sessions:
    """Where in the probe's sends each session began (the simulator's session events)."""

    def __init__(self, probe: ReplyLatency) -> None:
        self.probe = probe
        self.starts: list[int] = []  # index into the sends of each session's first EgmRobot

    def on_event(self, text: str) -> None:
        if " started" in text and ": session " in text:
            self.starts.append(len(self.probe._sent))

    def wait_answer(self, sessions_before: int, timeout: float) -> int | None:
        """The receive time of the first reply to the next session, None after ``timeout``."""
        probe = self.probe
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if len(self.starts) > sessions_before:
                index = self.starts[sessions_before]
                if len(probe._sent) > index:
                    first = probe._sent[index]
                    for rx in list(probe._received):
                        if rx > first:
                            return rx
            time.sleep(0.005)
        return None


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("faults", nargs="?", type=int, default=10)
    p.add_argument("--rws-version", type=int, choices=(1, 2), default=1)
    p.add_argument("--spacing", type=float, default=3.0, help="seconds between faults")
    args = p.parse_args()

    port = _free_udp()
    cfg = SimConfig(
        arms=(ArmConfig("right", ("127.0.0.1", port), local_host="127.0.0.1"),),
        session=SessionConfig(comm_timeout=1e6, auto_start=False),
    )
    probe = ReplyLatency()
    sessions = _Sessions(probe)
    sim = SimRobot(cfg, on_event=sessions.on_event)
    sim.channel("right").attach_latency_probe(probe)
    controller = Controller(on_rapid=drive_channels([sim.channel("right")]))
    server = RwsServer(controller, ("127.0.0.1", 0), version=args.rws_version)
    server.start()
    run_seconds = 30.0 + args.faults * (args.spacing + 5.0)
    sim.start_background(seconds=run_seconds)
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "daemon.toml"
        config.write_text(
            '[daemon]\nquiet = true\n[wrench]\nsource = "none"\n[control]\naddress = "off"\n'
            f'[arms.right]\nport = {port}\nbind = "127.0.0.1"\n'
            '[rws]\nrestart = "on_error"\nmax_restarts = 1000\nbackoff = 0.0\n',
            encoding="utf-8",
        )
        argv = [sys.executable, "-m", "egm_dmp.cli", "run", "--config", str(config)]
        argv += ["--rws", server.url]
        daemon = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        recoveries: list[float] = []
        try:
            end = time.monotonic() + 60.0
            while not probe._received and time.monotonic() < end:
                time.sleep(0.05)
            if not probe._received:
                print("the daemon never answered the first session", file=sys.stderr)
                return 1
            jitter = random.Random(1)
            for i in range(args.faults):
                time.sleep(args.spacing + jitter.uniform(0.0, 1.0))
                kind = KINDS[i % len(KINDS)]
                before = len(sessions.starts)
                t_fault = time.time_ns()
                controller.fault(kind)
                rx = sessions.wait_answer(before, 15.0)
                if rx is None:
                    print(f"fault {i + 1} ({kind}): no answered message within 15 s")
                    return 1
                recoveries.append((rx - t_fault) * 1e-6)
                print(f"fault {i + 1:2d} {kind:12s} -> answered after {recoveries[-1]:6.0f} ms")
        finally:
            daemon.send_signal(signal.SIGINT)
            try:
                daemon.wait(60)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait()
            server.close()
            sim.close()
    print(
        f"recovery fault -> next answered EGM message over {len(recoveries)} faults "
        f"(RWS {args.rws_version}.0, {os.cpu_count()} CPUs): median "
        f"{statistics.median(recoveries):.0f} ms, max {max(recoveries):.0f} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
