"""``egm-dmp export --rosbag2 S.mcap -o DIR``: a session log as a rosbag2 directory.

The bag uses MCAP storage and ROS 2 message types (the live bridge's topics), so
``ros2 bag play DIR`` and ``rosbags`` read it. Needs the ``ros`` extra (``rosbags``).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys

from egm_dmp.errors import SessionLogError

__all__ = ["register", "run"]


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp export``."""
    parser.add_argument(
        "--rosbag2", required=True, metavar="SESSION", help="session log (.mcap) to export"
    )
    parser.add_argument("-o", "--output", required=True, help="rosbag2 directory to create")
    parser.add_argument(
        "--namespace", default="egm_dmp", help="namespace of the per-arm topics (default egm_dmp)"
    )


def run(args: argparse.Namespace) -> int:
    """Export; exit code 0, or 2 on an unreadable log, an existing output or no extra."""
    from egm_dmp.ros.naming import INSTALL_HINT

    if importlib.util.find_spec("rosbags") is None:
        print(f"egm-dmp export: --rosbag2 needs the ros extra: {INSTALL_HINT}", file=sys.stderr)
        return 2
    from egm_dmp.ros.bag import export_rosbag2

    try:
        report = export_rosbag2(args.rosbag2, args.output, namespace=args.namespace)
    except SessionLogError as exc:
        print(f"egm-dmp export: {exc}", file=sys.stderr)
        return 2
    total = sum(report.topic_counts.values())
    print(f"wrote {total} messages -> {report.directory} (rosbag2, MCAP storage)")
    for topic, count in sorted(report.topic_counts.items()):
        print(f"  {topic:<32} {count:>9}")
    return 0
