"""``python -m egm_dmp.tools.ros_bench [--seconds S] [--out DIR]``: what the ROS 2 bridge
costs the loop, and the rates a subscriber sees.

Two holding sessions of egm-sim and ``egm-dmp run`` on loopback, S seconds each: one
without the bridge, one with ``--ros`` and a ROS 2 subscriber in a process of its own
(every topic of one arm, plus ``/joint_states`` and ``/diagnostics``). Prints the loop's
reply latency (robot datagram in, reply out: the telemetry's ``latency``) p50/p99/max of
both sessions from their logs, and the subscriber's message rate per topic. The ROS graph
is localhost only, on ``ROS_DOMAIN_ID`` (default here 91). Needs the ``ros`` extra.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["SUBSCRIBER", "main", "measure"]

#: The subscriber, run as ``python -c SUBSCRIBER SECONDS NS``; prints topic -> rate [Hz].
SUBSCRIBER = r"""
import json, sys, time
import rclpy
from rclpy.qos import qos_profile_sensor_data
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from sensor_msgs.msg import JointState
seconds, ns = float(sys.argv[1]), sys.argv[2]
rclpy.init()
node = rclpy.create_node("egm_dmp_rate_probe")
times = {}
def count(topic):
    times[topic] = []
    return lambda m: times[topic].append(time.monotonic())
for topic, kind in (("/joint_states", JointState), (f"/{ns}/right/joint_reference", JointState),
                    (f"/{ns}/right/tcp_pose", PoseStamped), (f"/{ns}/right/goal_pose", PoseStamped),
                    (f"/{ns}/right/wrench", WrenchStamped), ("/diagnostics", DiagnosticArray)):
    node.create_subscription(kind, topic, count(topic), qos_profile_sensor_data)
end = time.monotonic() + 30
while not times["/joint_states"] and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
for t in times.values():
    t.clear()
end = time.monotonic() + seconds
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.01)
rates = {k: (len(v) - 1) / (v[-1] - v[0]) if len(v) > 1 else 0.0 for k, v in times.items()}
print(json.dumps(rates))
"""


def _latency(log: Path, skip: float = 2.0) -> dict[str, float]:
    from egm_dmp.control.telemetry import Mode
    from egm_dmp.record.reader import read_session

    arm = read_session(log).telemetry["right"]
    t = arm.time()
    keep = (t > skip) & (arm.series("mode") == Mode.HOLDING)
    lat = arm.series("latency")[keep] * 1e3
    return {
        "cycles": int(np.count_nonzero(keep)),
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": float(np.percentile(lat, 99)),
        "max_ms": float(np.max(lat)),
    }


def _session(out: Path, seconds: float, ros: bool) -> dict[str, Any]:
    from egm_dmp.tools.command_figures import library
    from egm_dmp.tools.loopback import LoopbackSession

    session = LoopbackSession(
        out,
        library(2.0),
        config='[wrench]\nsource = "none"\n',
        daemon_args=["--ros"] if ros else [],
    )
    rates: dict[str, float] = {}
    with session:
        if ros:
            probe = subprocess.run(
                [sys.executable, "-c", SUBSCRIBER, str(seconds), "egm_dmp"],
                capture_output=True,
                text=True,
                timeout=seconds + 60,
            )
            rates = json.loads(probe.stdout.strip().splitlines()[-1])
        else:
            time.sleep(seconds + 3.0)
    return {"latency": _latency(session.log), "rates": rates}


def measure(out: Path, seconds: float) -> dict[str, Any]:
    """Both sessions' figures."""
    return {
        "without_bridge": _session(out / "plain", seconds, ros=False),
        "with_bridge": _session(out / "ros", seconds, ros=True),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m egm_dmp.tools.ros_bench")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_DOMAIN_ID", "91")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = args.out or Path(tempfile.mkdtemp(prefix="egm-dmp-ros-bench-"))
    print(json.dumps(measure(out, args.seconds), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
