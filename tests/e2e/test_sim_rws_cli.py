"""``egm-sim --rws`` as a process: RWS 1.0 on the command line's address, a timed controller
fault that stops RAPID and the EGM stream and writes ABB's event code."""

from __future__ import annotations

import subprocess
import sys
import time

from abb_robot_client.rws import RWS
from egm_peer import EgmPeer

YUMI_TASKS = ["T_ROB_L", "T_ROB_R"]


def test_egm_sim_serves_rws_and_fires_a_supervision_fault() -> None:
    peer = EgmPeer()
    cmd = [
        sys.executable, "-m", "sim_server", "--sensor", f"127.0.0.1:{peer.address[1]}",
        "--rws", "127.0.0.1:0", "--faults", "supervision@1.5", "--seconds", "6",
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        url = line.rsplit("; rws 1 ", 1)[1].split()[0]
        rws = RWS(url)
        rws.set_controller_state("motoron")
        rws.start(cycle="forever", tasks=YUMI_TASKS)
        assert peer.receive(2.0) is not None
        deadline = time.monotonic() + 4.0
        while rws.get_execution_state().ctrlexecstate == "running":
            assert time.monotonic() < deadline, "the fault did not stop RAPID"
            time.sleep(0.05)
        assert next(e.code for e in rws.read_event_log() if e.msgtype == 3) == 50204
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
        peer.close()
