"""``egm-dmp bench-loop``: reply latency of the daemon against a bare UDP echo, at 250 Hz.

::

    egm-dmp bench-loop [--seconds 60] [--load [--load-procs N]] [--json] [--no-record]
                       [--arms right|both]
                       [--no-gc-freeze] [--daemon-cpu N] [--sim-cpu N] [--fifo PRIO]
                       [--sim-fifo PRIO] [--busy-poll] [--wake-early S] [--awake-limit S]
                       [--keep DIR] [--json-out FILE] [--live]

Runs egm-sim in real time against a bare echo server, then against ``egm-dmp run``
(Setup 2's DMP, then holding at the goal), with identical simulator settings; see
:mod:`egm_dmp.tools.loopbench`. The real-time options set the daemon's ``[realtime]``
configuration (the echo server gets the same affinity and priority). Prints the
latency table, the daemon's compute time, GC pauses, RSS and peak RSS, and whether each target
listed in ``docs/benchmarks.md`` is met; ``--json`` prints the whole report as JSON
instead, ``--json-out FILE`` writes it to a file as well (its directory is created).
``--keep DIR`` keeps the DMP, configs, MCAP log and raw latencies there.

``--live`` serves the live Foxglove view from the daemon's writer process and runs the
daemon phase a second time with one WebSocket client subscribed to every channel: the
two p99 show what a viewer costs the robot. The daemon's CPU share is reported per
phase.

Exit codes: 0 when every target is met, 1 when one is not, 2 for bad arguments or a
run that could not be completed.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path
from types import FrameType

__all__ = ["register", "run"]


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp bench-loop``."""
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each phase [s]")
    parser.add_argument("--load", action="store_true", help="one busy-loop process per core")
    parser.add_argument(
        "--load-procs",
        type=int,
        default=0,
        metavar="N",
        help="with --load: N busy-loop processes instead of one per core",
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--no-record", action="store_true", help="the daemon does not record")
    parser.add_argument("--arms", choices=("right", "both"), default="right")
    parser.add_argument("--no-gc-freeze", action="store_true", help="realtime.gc_freeze = false")
    parser.add_argument(
        "--daemon-cpu", type=int, action="append", default=[], help="realtime.cpu_affinity"
    )
    parser.add_argument("--sim-cpu", type=int, action="append", default=[], help="pin egm-sim")
    parser.add_argument("--fifo", type=int, default=0, help="realtime.fifo_priority")
    parser.add_argument("--sim-fifo", type=int, default=0, help="SCHED_FIFO priority of egm-sim")
    parser.add_argument("--busy-poll", action="store_true", help="realtime.busy_poll = true")
    parser.add_argument(
        "--wake-early",
        type=float,
        default=None,
        metavar="S",
        help="realtime.wake_early (the hybrid wait; 0 = off; default: the configuration's)",
    )
    parser.add_argument(
        "--awake-limit",
        type=float,
        default=None,
        metavar="S",
        help="realtime.awake_limit (the hybrid wait's awake time past the due time)",
    )
    parser.add_argument("--keep", type=Path, default=None, help="keep the run's files here")
    parser.add_argument("--json-out", type=Path, default=None, help="also write the JSON here")
    parser.add_argument(
        "--live",
        action="store_true",
        help="serve the live view; run the daemon phase without, then with a client",
    )


def run(args: argparse.Namespace) -> int:
    """Execute ``egm-dmp bench-loop``; returns the exit code."""
    from egm_dmp.tools.loopbench import BenchSettings, format_report, run_bench

    if not args.seconds > 0 or args.fifo < 0 or args.sim_fifo < 0 or args.load_procs < 0:
        print("egm-dmp bench-loop: error: need --seconds > 0 and priorities >= 0", file=sys.stderr)
        return 2
    if args.json_out is not None:  # refused now, not after the whole run
        try:
            if args.json_out.is_dir():
                raise IsADirectoryError(f"{args.json_out} is a directory")
            args.json_out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"egm-dmp bench-loop: error: --json-out: {exc}", file=sys.stderr)
            return 2
    settings = BenchSettings(
        seconds=args.seconds,
        load=args.load,
        load_procs=args.load_procs,
        record=not args.no_record,
        arms=("right", "left") if args.arms == "both" else ("right",),
        gc_freeze=not args.no_gc_freeze,
        daemon_cpus=tuple(args.daemon_cpu),
        sim_cpus=tuple(args.sim_cpu),
        fifo_priority=args.fifo,
        sim_fifo_priority=args.sim_fifo,
        busy_poll=args.busy_poll,
        wake_early=args.wake_early,
        awake_limit=args.awake_limit,
        live=args.live,
    )

    def progress(text: str) -> None:
        print(f"egm-dmp bench-loop: {text}", file=sys.stderr, flush=True)

    def terminate(_signum: int, _frame: FrameType | None) -> None:
        raise KeyboardInterrupt  # unwinds run_bench, which stops every process it started

    signal.signal(signal.SIGTERM, terminate)
    try:
        report = run_bench(settings, args.keep, progress)
    except (RuntimeError, OSError) as exc:
        print(f"egm-dmp bench-loop: error: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(report.to_dict(), indent=2, allow_nan=False)
    if args.json_out is not None:
        try:
            args.json_out.write_text(text + "\n", encoding="utf-8")
        except OSError as exc:
            print(f"egm-dmp bench-loop: error: --json-out: {exc}", file=sys.stderr)
            return 2
    if args.json:
        print(text)
    else:
        print(format_report(report))
    return 0 if report.passed else 1
