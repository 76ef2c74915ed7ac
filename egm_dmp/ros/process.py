"""Start and stop the ROS 2 bridge process for ``egm-dmp run --ros`` (no ROS import)."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import socket
import subprocess
import sys
from typing import Any

from egm_dmp.control.telemetry import LAYOUT
from egm_dmp.ros.bridge import BridgeSettings
from egm_dmp.ros.naming import INSTALL_HINT

__all__ = ["BridgeProcess", "missing_extra"]


def missing_extra() -> str | None:
    """None if the ``ros`` extra is importable, else the one-line error for ``--ros``."""
    for module in ("rclpy", "sensor_msgs", "geometry_msgs", "std_srvs", "diagnostic_msgs"):
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            return f"--ros needs the ROS 2 wheels ({module} is missing): {INSTALL_HINT}"
    return None


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class BridgeProcess:
    """The bridge as a child interpreter; :attr:`feed` is where the writer sends to."""

    def __init__(self, config: Any, control_address: tuple[str, int] | None) -> None:
        import robot_description

        ros = config.ros
        self.feed: tuple[str, int] = ("127.0.0.1", _free_udp_port())
        address = ""
        if control_address is not None:
            address = f"{control_address[0]}:{control_address[1]}"
        settings = BridgeSettings(
            feed_port=self.feed[1],
            parent_pid=os.getpid(),
            layout_json=LAYOUT.to_json(),
            arms=tuple(config.arms),
            urdf=robot_description.urdf_text(),
            namespace=ros.namespace.strip("/"),
            domain_id=ros.domain_id,
            localhost_only=ros.localhost_only,
            joint_states_rate=ros.joint_states_rate,
            pose_rate=ros.pose_rate,
            diagnostics_rate=ros.diagnostics_rate,
            contact_source=str(config.wrench.source),
            control_address=address,
            control_key=config.control.key_file if address else "",
        )
        self.process = subprocess.Popen(
            [sys.executable, "-m", "egm_dmp.ros.bridge"], stdin=subprocess.PIPE
        )
        assert self.process.stdin is not None
        self.process.stdin.write(settings.to_json().encode())
        self.process.stdin.close()

    def close(self, timeout: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout``; the exit code."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(OSError):
                    self.process.kill()
                self.process.wait()
        return self.process.returncode
