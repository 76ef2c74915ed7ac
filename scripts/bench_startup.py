"""Start-up as the robot sees it: time to the first reply, and the replies while compiling.

A stand-in robot (``egm_dmp.tools.first_contact``, in this process) streams ``EgmRobot``
at 250 Hz to a port from before ``egm-dmp run`` is started there (another process, hold
only, default settings), and measures the first reply and every reply's latency, for:

* an empty kernel cache (``NUMBA_CACHE_DIR`` a new empty directory: the daemon answers on
  the Python reference path while a background process compiles) and a warm one (the
  kernels are loaded from the cache right after the sockets are bound);
* a quiet machine and one with a CPU-bound process beside the daemon (``--load``).

It prints one row per case, the daemon's ``kernels`` summary, and the command that
produced them.

Usage::

    python scripts/bench_startup.py [--seconds 25] [--load] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from egm_dmp.tools.first_contact import measure_first_contact
from egm_dmp.tools.processes import free_udp_port


@contextlib.contextmanager
def cpu_hog(on: bool) -> Iterator[None]:
    """A CPU-bound process beside the daemon while the block runs."""
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if on else None
    try:
        yield
    finally:
        if proc is not None:
            proc.kill()
            proc.wait()


def one_case(cache: Path, seconds: float, load: bool) -> dict[str, Any]:
    """Start the daemon on ``cache`` with the robot already streaming."""
    port = free_udp_port()
    argv = [sys.executable, "-m", "egm_dmp.cli", "run", "--port", str(port)]
    argv += ["--robot", "127.0.0.1", "--control", "off", "--quiet"]
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    with cpu_hog(load):
        result, proc = measure_first_contact(argv, port, seconds=seconds, env=env)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60.0)
    if proc.returncode != 0:
        raise RuntimeError(f"the daemon exited {proc.returncode}: {err.strip()[-2000:]}")
    summary = json.loads(out)
    return {**result.figures(), "kernels": summary["kernels"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=25.0, help="streaming per case [s]")
    parser.add_argument("--load", action="store_true", help="also beside a CPU-bound process")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    rows: list[dict[str, Any]] = []
    for load in (False, True) if args.load else (False,):
        with tempfile.TemporaryDirectory(prefix="egm-dmp-cache-") as tmp:
            cache = Path(tmp)
            for state in ("empty", "warm"):  # the empty run fills the cache for the warm one
                row = one_case(cache, args.seconds, load)
                rows.append({"cache": state, "cpu": "loaded" if load else "quiet", **row})
    command = "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *(argv or sys.argv[1:])])
    if args.json:
        print(json.dumps({"command": command, "cases": rows}, indent=2))
        return 0
    print(f"command: {command}")
    print(
        f"{'cache':6s} {'cpu':7s} {'first reply s':>13s} {'p50 ms':>7s} {'p99 ms':>7s} "
        f"{'max ms':>7s} {'>6 ms':>6s} {'sent':>6s} {'missed':>6s}  kernels"
    )
    for r in rows:
        k = r["kernels"]
        compile_s = k["compile_seconds"]
        print(
            f"{r['cache']:6s} {r['cpu']:7s} {r['first_reply_s']:13.3f} {r['p50_ms']:7.3f} "
            f"{r['p99_ms']:7.3f} {r['max_ms']:7.3f} {r['late_over_6ms']:6d} {r['sent']:6d} "
            f"{r['unanswered']:6d}  {k['path']}, cycles compiled {k['cycles_compiled']} "
            f"reference {k['cycles_reference']}, fallbacks {k['fallbacks']}, compile "
            + (f"{compile_s:.1f} s" if compile_s is not None else "-")
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
