"""The supervisor as its own process: JSON lines in and out, the password from the
environment, ten injected faults each recovered (fault -> next EGM message from the arm)."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

from egm_peer import EgmPeer

from sim_server import ArmConfig, SessionConfig, SimConfig, SimRobot
from sim_server.rws import Controller, RwsServer, drive_channels

SECRET = "only-in-the-environment"


def test_ten_faults_are_recovered_by_the_supervisor_process() -> None:
    peer = EgmPeer()
    cfg = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        session=SessionConfig(comm_timeout=30.0, auto_start=False),
    )
    sim = SimRobot(cfg)
    controller = Controller(on_rapid=drive_channels([sim.channel("right")]))
    server = RwsServer(controller, ("127.0.0.1", 0), password=SECRET)
    server.start()
    sim.start_background(seconds=90.0)
    cmd = [
        sys.executable, "-m", "egm_dmp.rws.supervisor", "--url", server.url,
        "--restart", "on_error", "--max-restarts", "20", "--backoff", "0", "--poll", "0.05",
    ]  # fmt: skip
    env = dict(os.environ, EGM_DMP_RWS_PASSWORD=SECRET)
    proc = subprocess.Popen(
        cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env=env,
    )  # fmt: skip
    assert proc.stdin is not None
    assert proc.stdout is not None
    try:
        assert json.loads(proc.stdout.readline())["state"] == "running"
        assert SECRET not in " ".join(cmd)
        assert peer.receive(3.0) is not None
        recoveries = []
        for i in range(10):
            kind = ("supervision", "collision", "joint_range", "egm_timeout")[i % 4]
            t0 = time.monotonic()
            controller.fault(kind)
            state = json.loads(proc.stdout.readline())
            assert state["state"] == "running", state
            assert state["restarts"] == i + 1
            # The first message of the new session (seqno restarts at 0).
            while True:
                msg = peer.receive(3.0)
                assert msg is not None, "no EGM message after the restart"
                if msg.header.seqno < 3:
                    break
            recoveries.append(time.monotonic() - t0)
        print(
            f"\nrecovery fault -> next EGM message over 10 faults: median "
            f"{statistics.median(recoveries) * 1e3:.0f} ms, max {max(recoveries) * 1e3:.0f} ms"
        )
        assert max(recoveries) < 3.0
        proc.stdin.write(json.dumps({"cmd": "stop"}) + "\n")
        proc.stdin.flush()
        assert json.loads(proc.stdout.readline())["state"] == "stopped"
        assert proc.wait(timeout=10) == 0
        assert not controller.running
        _, err = proc.communicate(timeout=5)
        assert SECRET not in err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=5)
        server.close()
        sim.close()
        peer.close()
