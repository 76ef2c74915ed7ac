"""``egm-dmp run --ros`` without the ROS 2 wheels: one line that says what to install."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(60)]

#: ``egm-dmp run --ros`` in an interpreter where rclpy cannot be imported (as without the
#: extra: ``sys.modules[name] = None`` makes every import of it fail).
WITHOUT_RCLPY = (
    "import sys; sys.modules['rclpy'] = None; from egm_dmp.cli import main; "
    "sys.exit(main(['run', '--ros', '--log', sys.argv[1]]))"
)


def test_without_the_extra_ros_is_one_line_saying_what_to_install(tmp_path: Path) -> None:
    log = f"{tmp_path}/s.mcap"
    done = subprocess.run(
        [sys.executable, "-c", WITHOUT_RCLPY, log], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "rclpy" in lines[0] and "pip install" in lines[0] and "[ros]" in lines[0]
