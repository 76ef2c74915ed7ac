"""``egm-dmp inspect SESSION.mcap``: a text summary of a session log.

Prints the duration, the cycles per arm, topics and message counts, what the
recorder dropped or lost, the mode timeline, receive-to-send latency and
compute time statistics, the final pose errors and ‖ξ‖ components, and whether
the DMP converged. Exit code 2 with a one-line error for a missing or corrupt file.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from egm_dmp.control.telemetry import XI_COMPONENTS, Mode
from egm_dmp.errors import SessionLogError
from egm_dmp.record.reader import SessionData, read_session

__all__ = ["register", "run", "summarize"]


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp inspect``."""
    parser.add_argument("session", help="session log (.mcap)")
    parser.add_argument("--events", type=int, default=10, help="show the last N events")


def run(args: argparse.Namespace) -> int:
    """Print the summary. Exit code 0, or 2 for a missing or corrupt file."""
    if args.events < 0:
        print(f"egm-dmp inspect: --events must be >= 0, got {args.events}", file=sys.stderr)
        return 2
    try:
        session = read_session(args.session)
    except SessionLogError as exc:
        print(f"egm-dmp inspect: {exc}", file=sys.stderr)
        return 2
    if session.message_count == 0 and not session.complete:
        reason = session.tail_error or "no records"
        print(f"egm-dmp inspect: {args.session}: no complete records ({reason})", file=sys.stderr)
        return 2
    print("\n".join(summarize(session, last_events=args.events)))
    return 0


def _stats(x: npt.NDArray[np.float64]) -> str:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return "n/a"
    ms = 1e3 * x
    return (
        f"median {np.median(ms):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms, "
        f"max {np.max(ms):.3f} ms"
    )


def _mode_timeline(t: npt.NDArray[np.float64], mode: npt.NDArray[np.float64]) -> str:
    changes = np.flatnonzero(np.diff(mode) != 0) + 1
    starts = np.concatenate(([0], changes))
    parts = []
    for i in starts[:20]:
        code = int(mode[i])
        name = Mode(code).name.lower() if code in Mode._value2member_map_ else str(code)
        parts.append(f"{t[i]:.2f}s {name}")
    more = f" ... (+{len(starts) - 20} changes)" if len(starts) > 20 else ""
    return " -> ".join(parts) + more


def summarize(session: SessionData, *, last_events: int = 10) -> list[str]:
    """Lines of the summary of a :class:`~egm_dmp.record.reader.SessionData`."""
    lines = [f"file      {session.path} ({os.path.getsize(session.path) / 1e6:.2f} MB)"]
    if session.complete:
        lines.append("state     complete")
    else:
        lines.append(f"state     TRUNCATED ({session.tail_error}); try `egm-dmp recover`")
    lines.append(f"duration  {session.duration:.3f} s, {session.message_count} messages")
    stats: Mapping[str, Any] = session.recorder_stats or {}
    if stats:
        lines.append(
            "recorder  recorded {recorded}, written {written}, dropped {dropped}, "
            "rejected {rejected}, lost {lost}, ring high water {ring_high_water}/"
            "{ring_capacity}, max flush {max_flush_time:.4f} s".format(**stats)
        )
        if stats.get("last_error"):
            lines.append(f"          last error: {stats['last_error']}")
    lines.append("topics")
    for topic in sorted(session.topic_counts):
        schema = session.topic_schemas.get(topic, "?")
        lines.append(f"  {topic:<26} {session.topic_counts[topic]:>9}  {schema}")
    t0 = session.start_ns
    for name, arm in session.telemetry.items():
        lines.append(f"arm {name}: {len(arm)} cycles")
        if len(arm) == 0:
            continue
        t = arm.time(t0)
        cycle = arm.series("cycle")
        gaps = int(np.sum(np.clip(np.diff(cycle) - 1, 0, None))) if len(arm) > 1 else 0
        lines.append(f"  cycle index gaps      {gaps} cycles missing from the log")
        lines.append(f"  modes                 {_mode_timeline(t, arm.series('mode'))}")
        lines.append(f"  latency rx->tx        {_stats(arm.series('latency'))}")
        lines.append(f"  compute time          {_stats(arm.series('compute_time'))}")
        last = arm.data[-1]
        norms = {c: float(np.linalg.norm(last[arm.layout.slice(c)])) for c in XI_COMPONENTS}
        lines.append(
            f"  final pose error      |y_a - y_c| {norms['pos_error']:.3e} m, "
            f"|d_ac| {norms['d_ac']:.3e} rad, |y_c - g| {norms['yc_minus_g']:.3e} m, "
            f"|d_cg| {norms['d_cg']:.3e} rad"
        )
        lines.append(
            "  final |xi| parts      " + ", ".join(f"{c} {v:.2e}" for c, v in norms.items())
        )
        xi = float(np.sqrt(sum(v * v for v in norms.values())))
        lines.append(f"  final |xi|            {xi:.3e}")
        mode = arm.series("mode")
        converged = bool(mode[-1] == Mode.CONVERGED)
        ever = bool(np.any(mode == Mode.CONVERGED))
        verdict = "yes" if converged else ("earlier, not at the end" if ever else "no")
        lines.append(f"  converged             {verdict}")
    if session.events:
        shown = min(last_events, len(session.events))
        lines.append(f"events    {len(session.events)} (last {shown})")
        for event in session.events[-last_events:]:
            level = {1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}.get(
                event.level, "?"
            )
            lines.append(f"  {(event.log_time_ns - t0) * 1e-9:9.3f}s {level:<7} {event.text}")
    return lines
