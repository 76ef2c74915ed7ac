"""Does the suite notice a compiled kernel that stopped running? Break each in turn.

For every kernel of the package, runs the unit tests (``-m "not e2e"``) with that kernel
made to raise ``TypeError`` on every call (``scripts/break_kernel_plugin.py``): its callers
fall back to the Python reference, which the suite makes fatal
(``EGM_DMP_KERNEL_FALLBACK=raise``), so each run must fail. Prints one row per kernel:
failed and errored tests and the files with the most failures; exits 1 if a broken kernel
went unnoticed.

Usage::

    python scripts/check_kernel_fallbacks.py [KERNEL ...]
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import egm_dmp.control.compiled  # noqa: F401  (defines the kernels of every layer)
from egm_dmp.dmp import jit

HERE = Path(__file__).resolve().parent


def run_broken(name: str) -> tuple[int, int, Counter[str]]:
    """(failed, errors, failures per file) of the unit tests with ``name`` broken."""
    env = {**os.environ, "BREAK_KERNEL": name, "PYTHONPATH": str(HERE)}
    argv = [sys.executable, "-m", "pytest", "-q", "-m", "not e2e", "-p", "no:cacheprovider"]
    argv += ["-p", "break_kernel_plugin"]
    done = subprocess.run(argv, cwd=HERE.parent, env=env, capture_output=True, text=True)
    tail = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else ""
    failed = int(m.group(1)) if (m := re.search(r"(\d+) failed", tail)) else 0
    errors = int(m.group(1)) if (m := re.search(r"(\d+) error", tail)) else 0
    files = Counter(
        line.split("::")[0].removeprefix("FAILED ")
        for line in done.stdout.splitlines()
        if line.startswith("FAILED ")
    )
    return failed, errors, files


def main(argv: list[str]) -> int:
    names = argv or sorted(k.name for k in jit.kernels())
    print(f"command: python scripts/check_kernel_fallbacks.py {' '.join(argv)}".rstrip())
    unnoticed = []
    for name in names:
        failed, errors, files = run_broken(name)
        top = ", ".join(f"{Path(f).name} {n}" for f, n in files.most_common(4))
        print(f"{name:10s} {failed:5d} failed {errors:4d} errors   {top}")
        if failed + errors == 0:
            unnoticed.append(name)
    if unnoticed:
        print(f"unnoticed: {', '.join(unnoticed)}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
