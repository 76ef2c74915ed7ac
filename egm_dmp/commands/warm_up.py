"""``egm-dmp warm-up``: compile every numba kernel into the on-disk cache, now.

For installers and container images: after it, a daemon's first start loads its
compiled kernels from the cache in well under a second instead of answering on the
Python reference path while a background process compiles them. Nothing depends on it
having run; it only moves the compilation to a moment of the user's choosing.

Exit codes: 0 done (the kernels are cached), 1 they could not be cached (no writable
cache directory: set ``NUMBA_CACHE_DIR``) or compiled kernels are not available at all
(``EGM_DMP_KERNELS=reference`` or numba missing).
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["register", "run"]


def register(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``egm-dmp warm-up``."""
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def run(args: argparse.Namespace) -> int:
    """Compile (or load) the kernels and say how long it took."""
    from egm_dmp.daemon.kernels import compile_report
    from egm_dmp.dmp import jit

    reason = jit.reference_reason()
    if reason is not None:
        print(f"egm-dmp warm-up: no compiled kernels here ({reason})", file=sys.stderr)
        return 1
    report = compile_report()
    if args.json:
        print(json.dumps(report.__dict__, indent=2))
    else:
        if report.loaded == report.kernels:
            what = "loaded from the cache"
        elif report.loaded == 0:
            what = "compiled"
        else:
            what = f"compiled ({report.kernels - report.loaded}; the rest from the cache)"
        print(f"egm-dmp warm-up: {report.kernels} kernels {what} in {report.seconds:.1f} s")
    if not report.cached:
        print(
            "egm-dmp warm-up: the kernels could not be cached (no writable cache "
            "directory; set NUMBA_CACHE_DIR): a daemon will answer on the Python reference",
            file=sys.stderr,
        )
        return 1
    if not args.json:
        print(f"egm-dmp warm-up: marker {report.marker}")
    return 0
