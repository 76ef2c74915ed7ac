"""The daemon's compiled kernels: answer at once, compile aside, switch when it is safe.

Compiling the numba kernels into an empty cache takes 15 to 30 s on a small machine; a
daemon that compiled before it bound its sockets would leave the robot's EGM session
without an answer for that long. So the daemon never compiles in its own process:

* **Warm cache** (:func:`egm_dmp.dmp.jit.cache_is_warm`: the marker of the last
  compilation names every kernel's cache index for today's sources): the kernels are
  loaded in about half a second before the arms' sockets are bound, so that no robot
  datagram can queue up behind the load.
* **Cold cache**: the daemon answers on the Python/NumPy reference path (the same
  numbers, about twice the CPU of the compiled cycle, far inside the 4 ms period) and
  starts a compiler process at the lowest priority (``nice`` 19 and ``SCHED_IDLE``)
  that fills numba's on-disk cache: ``python -m egm_dmp.daemon.kernels``. The loop
  watches its output pipe like any other file descriptor. When it is done, the loop
  loads the kernels from the cache at the first moment no arm has an EGM session
  (before the robot's first message, or between two sessions), so that the load
  never delays a reply; the next session runs compiled.
* **No compiled kernels at all** (``EGM_DMP_KERNELS=reference``, numba missing, or no
  writable cache directory): the reference path, said once at start.

``egm-dmp warm-up`` runs the same compilation in the foreground, for installers and
container images; nothing depends on it having run.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import subprocess
import sys
import time
from typing import Any

from egm_dmp.dmp import jit

__all__ = ["KernelLoader", "compile_report", "main"]

#: The command line of the compiler process.
WORKER = (sys.executable, "-m", "egm_dmp.daemon.kernels")


class KernelLoader:
    """Which path the cycles run, and the compiler process that fills the cache.

    Args:
        background: Compile aside and answer on the reference meanwhile (the command
            line); False compiles or loads in this process at once, before the first
            cycle (in-process embedding and the tests).

    Attributes:
        cycles_compiled: Cycles run on the compiled kernels.
        cycles_reference: Cycles run on the Python/NumPy reference.
        compile_seconds: How long the compiler (or the in-process compilation) took to
            have every kernel ready [s]; None if it did not run or has not finished.
        load_seconds: How long loading the kernels into this process took [s]; None
            before they are loaded.
    """

    def __init__(self, *, background: bool) -> None:
        self._background = background
        self.cycles_compiled = 0
        self.cycles_reference = 0
        self.compile_seconds: float | None = None
        self.load_seconds: float | None = None
        self._worker: subprocess.Popen[bytes] | None = None
        self._output = b""
        self._pending = False
        self._started = 0.0

    # -- state ---------------------------------------------------------------------------

    @property
    def path(self) -> str:
        """``"compiled"`` or ``"reference"``: what the next cycle runs."""
        return "compiled" if jit.use_compiled else "reference"

    @property
    def pending(self) -> bool:
        """The cache is filled; the kernels wait for a moment without a session."""
        return self._pending

    @property
    def compiling(self) -> bool:
        """The compiler process is running."""
        return self._worker is not None

    def fileno(self) -> int | None:
        """The compiler's output pipe, for the loop's selector (None without one)."""
        worker = self._worker
        return None if worker is None or worker.stdout is None else worker.stdout.fileno()

    def summary(self) -> dict[str, Any]:
        """The ``"kernels"`` object of the run summary and of ``ctl status``."""
        return {
            "path": self.path,
            "cycles_compiled": self.cycles_compiled,
            "cycles_reference": self.cycles_reference,
            "fallbacks": jit.FALLBACKS.total,
            "compile_seconds": self.compile_seconds,
        }

    # -- the steps -----------------------------------------------------------------------

    def select(self) -> None:
        """Decide the path before the cycles are built (they read it at construction) and
        before the arms' sockets are bound: a warm cache is loaded now, when no robot can
        be waiting for a reply yet; else the reference, until the kernels are loaded at a
        moment without a session. No kernel is ever compiled inside this process."""
        if jit.reference_reason() is not None:
            jit.use_compiled = False
        elif self._background:
            if jit.cache_is_warm():
                self._load()
            else:
                jit.use_compiled = False
            jit.inline_compile = False

    def begin(self) -> str:
        """Start what :meth:`select` chose, once the sockets are bound (module
        docstring); returns the line to log."""
        reason = jit.reference_reason()
        if reason is not None:
            return f"kernels: Python reference path ({reason})"
        if not self._background:
            t0 = time.perf_counter()
            _warm_up()
            self.compile_seconds = self.load_seconds = time.perf_counter() - t0
            return f"kernels: compiled, ready in {self.load_seconds:.2f} s"
        if self.load_seconds is not None:
            return f"kernels: compiled, loaded from the cache in {self.load_seconds:.2f} s"
        self._started = time.monotonic()
        try:
            self._worker = subprocess.Popen(
                WORKER, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, close_fds=True
            )
        except OSError as exc:
            return f"kernels: Python reference path (cannot start the compiler: {exc})"
        os.set_blocking(self._worker.stdout.fileno(), False)  # type: ignore[union-attr]
        return (
            f"kernels: compiling in a background process (pid {self._worker.pid}, lowest "
            "priority); answering on the Python reference path meanwhile"
        )

    def on_readable(self) -> str | None:
        """Read the compiler's output; at its end, what it did (a line to log)."""
        worker = self._worker
        if worker is None or worker.stdout is None:
            return None
        try:
            chunk = os.read(worker.stdout.fileno(), 65536)
        except BlockingIOError:
            return None
        except OSError:
            chunk = b""
        if chunk:
            self._output += chunk
            return None
        # End of its output: it has exited or is about to.
        worker.stdout.close()
        try:
            code = worker.wait(timeout=1.0)
        except subprocess.TimeoutExpired:
            worker.kill()
            code = worker.wait()
        self._worker = None
        return self._finished(code)

    def _finished(self, code: int) -> str:
        try:
            report = json.loads(self._output.decode("utf-8", "replace").strip().splitlines()[-1])
        except (ValueError, IndexError):
            report = {}
        if code != 0 or not isinstance(report, dict) or "cached" not in report:
            cause = report.get("error") if isinstance(report, dict) else None
            return (
                f"kernels: the compiler process failed (exit code {code}"
                + (f": {cause}" if cause else "")
                + "); staying on the Python reference path"
            )
        self.compile_seconds = float(report.get("seconds", time.monotonic() - self._started))
        if not report.get("cached"):
            return (
                "kernels: no writable cache directory for numba (set NUMBA_CACHE_DIR); "
                "staying on the Python reference path"
            )
        self._pending = True
        return (
            f"kernels: compiled in {self.compile_seconds:.1f} s in the background; "
            "switching when no arm has a session"
        )

    def load_if_idle(self, idle: bool) -> str | None:
        """Load the kernels now if they are ready and ``idle`` (no arm has a session)."""
        if not (self._pending and idle):
            return None
        self._pending = False
        if not jit.cache_is_warm():
            return "kernels: the cache changed since it was filled; staying on the reference"
        self._load()
        return f"kernels: compiled, loaded in {self.load_seconds:.2f} s (from the next session)"

    def _load(self) -> None:
        t0 = time.perf_counter()
        jit.inline_compile = True  # a load from the warm cache, at a moment without replies
        try:
            jit.start_code_generator()  # a lower peak RSS (egm_dmp.dmp.jit, "Memory")
            _warm_up()
        finally:
            jit.inline_compile = False
        jit.use_compiled = True
        self.load_seconds = time.perf_counter() - t0

    def close(self) -> None:
        """Stop the compiler if it still runs (what it compiled so far stays cached)."""
        worker, self._worker = self._worker, None
        if worker is None:
            return
        with contextlib.suppress(OSError):
            worker.terminate()
        try:
            worker.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            worker.kill()
            worker.wait()
        if worker.stdout is not None:
            worker.stdout.close()


def _warm_up() -> None:
    from egm_dmp.control.compiled import warm_up

    warm_up()


def compile_report() -> jit.CacheReport:
    """Compile (or load) every kernel of the package into numba's cache, one process at
    a time per machine (a lock file beside the marker), and write the marker."""
    import egm_dmp.control.compiled  # noqa: F401  (defines the kernels of every layer)

    lock_path = jit.cache_marker().with_suffix(".lock")
    lock = None
    with contextlib.suppress(OSError):
        lock_path.parent.mkdir(parents=True, exist_ok=True)
        lock = open(lock_path, "w")  # noqa: SIM115  (held until the end)
        fcntl.flock(lock, fcntl.LOCK_EX)
    try:
        return jit.compile_into_cache()
    finally:
        if lock is not None:
            lock.close()


def _lowest_priority() -> None:
    with contextlib.suppress(OSError, AttributeError):
        os.nice(19)
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


def main() -> int:
    """The compiler process: lowest priority, fill the cache, one JSON line on stdout."""
    _lowest_priority()
    try:
        report = compile_report()
    except Exception as exc:  # reported to the daemon, which stays on the reference
        print(json.dumps({"error": f"{type(exc).__name__}: {exc}"}), flush=True)
        return 1
    print(
        json.dumps(
            {
                "kernels": report.kernels,
                "loaded": report.loaded,
                "seconds": report.seconds,
                "cached": report.cached,
                "marker": report.marker,
            }
        ),
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
