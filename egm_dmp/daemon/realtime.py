"""The daemon's real-time policy: garbage collector, CPU affinity, SCHED_FIFO.

CPython's cyclic garbage collector stops the world for up to milliseconds
when a generation fills. The control loop allocates a few small objects per
cycle, so left alone the collector runs every few hundred cycles and shows up
as latency spikes. The policy here:

* after set-up, :func:`gc.freeze` moves every object built so far (models,
  protobuf classes, numpy) into a permanent generation that no collection
  scans again;
* during the loop, automatic collection is disabled (:class:`GcGuard`), and
  :meth:`GcGuard.collect_if_idle` runs a young-generation collection only when
  the loop has had nothing to do for a poll period (no robot); reference
  counting frees almost everything at once (bench-loop: no GC pause in the
  loop with or without the guard);
* CPU affinity and SCHED_FIFO are requested when configured
  (:func:`egm_dmp.system.scheduling.apply_scheduling`). With policy
  ``"ignore"`` a refusal is reported and the daemon continues (laptops, CI);
  with ``"enforce"`` it raises :class:`~egm_dmp.errors.ConfigError`.
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass

from egm_dmp.config import RealtimeConfig
from egm_dmp.errors import ConfigError
from egm_dmp.system.scheduling import apply_scheduling

__all__ = ["GcGuard", "RealtimeReport", "apply_policy"]


@dataclass(frozen=True)
class RealtimeReport:
    """What :func:`apply_policy` obtained.

    Attributes:
        gc_frozen: Objects moved to the permanent generation.
        affinity: CPUs the process now runs on (empty if not changed).
        fifo_priority: SCHED_FIFO priority granted (0 = normal scheduling).
        refusals: Human-readable reasons for requests that were not granted.
    """

    gc_frozen: int
    affinity: tuple[int, ...]
    fifo_priority: int
    refusals: tuple[str, ...]


def apply_policy(config: RealtimeConfig) -> RealtimeReport:
    """Apply CPU affinity and SCHED_FIFO (if configured), then freeze the GC heap.

    Call once, after every long-lived object was built and before the loop.

    Raises:
        ConfigError: under policy ``"enforce"`` when a request is refused.
    """
    throttled = _rt_throttling() if config.fifo_priority and config.busy_poll else None
    # A SCHED_FIFO task that never sleeps is paused by the kernel's RT throttling for the
    # rest of every period: then FIFO is not requested at all.
    fifo_request = 0 if throttled is not None else config.fifo_priority
    granted = apply_scheduling(config.cpu_affinity, fifo_request)
    refusals = list(granted.refusals)
    if throttled is not None:
        refusals.append(
            f"SCHED_FIFO priority {config.fifo_priority} with busy_poll: RT throttling "
            f"(kernel.sched_rt_runtime_us = {throttled}) would pause the spinning loop "
            "every second; set it to -1 on an isolated CPU, or use only one of the two"
        )
    if refusals and config.policy == "enforce":
        raise ConfigError("realtime.policy", "enforce", "; ".join(refusals))
    frozen = 0
    if config.gc_freeze:
        gc.collect()
        gc.freeze()
        frozen = gc.get_freeze_count()
    return RealtimeReport(
        gc_frozen=frozen,
        affinity=granted.affinity,
        fifo_priority=granted.fifo_priority,
        refusals=tuple(refusals),
    )


def _rt_throttling(path: str = "/proc/sys/kernel/sched_rt_runtime_us") -> int | None:
    """The kernel's RT runtime limit per period [µs], or None if unlimited or unknown."""
    try:
        with open(path, encoding="ascii") as handle:
            value = int(handle.read().strip())
    except (OSError, ValueError):
        return None
    return None if value < 0 else value


class GcGuard:
    """Keeps automatic garbage collection off while the loop runs.

    Use as a context manager around the loop. Reference counting still frees
    acyclic garbage at once; cycles wait for :meth:`collect_if_idle`.

    Args:
        enabled: False makes the guard a no-op (``realtime.gc_freeze = false``).
        min_interval: Least time between idle collections [s].
    """

    def __init__(self, *, enabled: bool = True, min_interval: float = 1.0) -> None:
        self._enabled = enabled
        self._was_enabled = gc.isenabled()
        self._min_interval = min_interval
        self._last = time.monotonic()
        self.collections = 0
        self.pause_ns_total = 0
        self.pause_ns_max = 0

    def __enter__(self) -> GcGuard:
        self._was_enabled = gc.isenabled()
        if self._enabled:
            gc.disable()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._was_enabled:
            gc.enable()

    def collect_if_idle(self, now: float) -> bool:
        """Collect the young generation if enabled and ``min_interval`` passed.

        Args:
            now: :func:`time.monotonic` value [s].

        Returns:
            True if a collection ran (its pause is added to the statistics).
        """
        if not self._enabled or now - self._last < self._min_interval:
            return False
        self._last = now
        start = time.perf_counter_ns()
        gc.collect(0)
        pause = time.perf_counter_ns() - start
        self.collections += 1
        self.pause_ns_total += pause
        self.pause_ns_max = max(self.pause_ns_max, pause)
        return True
