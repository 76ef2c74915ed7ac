"""``egm-dmp bench [--json]``: learning time, step time and reproduction accuracy.

See :mod:`egm_dmp.tools.bench`. Prints a text report, or the raw results as JSON.
movement_primitives is compared against when it is importable.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["register", "run"]


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp bench``."""
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--repeats", type=int, default=21, help="repetitions of each timing")
    parser.add_argument("--steps", type=int, default=10_000, help="closed-loop steps timed")
    parser.add_argument(
        "--no-compare", action="store_true", help="skip movement_primitives even if installed"
    )


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print it. Returns 0, or 2 for bad arguments."""
    from egm_dmp.tools import bench

    if args.repeats < 1 or args.steps < 10:
        print("egm-dmp bench: error: need --repeats >= 1 and --steps >= 10", file=sys.stderr)
        return 2
    result = bench.run_benchmark(
        repeats=args.repeats, n_steps=args.steps, compare=not args.no_compare
    )
    print(json.dumps(result, indent=1) if args.json else bench.format_report(result))
    return 0
