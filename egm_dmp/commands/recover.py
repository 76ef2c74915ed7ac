"""``egm-dmp recover BROKEN.mcap -o FIXED.mcap``: rescue a session log cut short by a crash.

A recorder killed without finishing its file (SIGKILL, power loss) leaves an
MCAP file without summary and footer; most readers refuse it. This command
streams every complete record into a new, finished and indexed file (see
:func:`egm_dmp.record.reader.recover`) and prints how much it saved.
"""

from __future__ import annotations

import argparse
import sys

from egm_dmp.errors import SessionLogError

__all__ = ["register", "run"]


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp recover``."""
    parser.add_argument("input", help="truncated or damaged .mcap file")
    parser.add_argument("-o", "--output", required=True, help="recovered .mcap file to write")


def run(args: argparse.Namespace) -> int:
    """Recover ``args.input`` into ``args.output``. Exit code 0, or 2 on an unreadable file."""
    from egm_dmp.record.reader import recover

    try:
        report = recover(args.input, args.output)
    except SessionLogError as exc:
        print(f"egm-dmp recover: {exc}", file=sys.stderr)
        return 2
    state = "was complete" if report.source_complete else f"truncated ({report.tail_error})"
    print(f"source {args.input}: {state}")
    print(
        f"recovered {report.messages} messages on {report.channels} channels "
        f"({report.schemas} schemas, {report.metadata} metadata, "
        f"{report.attachments} attachments) -> {args.output}"
    )
    for topic, count in sorted(report.topic_counts.items()):
        print(f"  {topic:<28} {count:>9}")
    if report.skipped:
        print(f"skipped {report.skipped} messages of unknown channels")
    return 0
