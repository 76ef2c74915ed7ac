"""Seeded fault injection on EGM datagrams: drop, duplicate, delay, reorder, corrupt, silence.

One :class:`FaultInjector` sits on each direction of each channel (robot → sensor and
sensor → robot).

Determinism: the fate of the i-th datagram offered to an injector is decided by the
draws ``[i·D, (i+1)·D)`` of the injector's own random stream (``D`` =
:data:`DRAWS_PER_DATAGRAM`), whatever the datagram's length or content and whatever
happened to earlier datagrams; corruption positions and bytes come from the same
block. So which faults happen is reproducible from the seed, and one direction's traffic
never shifts the other's faults. What a corruption does to a message (whether it still
decodes, which fields survive) depends on the bytes it hits: a byte-identical run also
needs byte-identical messages, i.e. a fixed ``SimConfig.epoch`` (by default the EgmClock
stamps follow the wall clock, and their protobuf encoding even changes length).

Time is the simulator's time [s]: simulated in lock-step (where the driver waits for
one reply per datagram sent, so each reply is offered at the simulated time of the tick
it answers), scheduled in real time. A delayed datagram is released at the first tick
at or after its due time, so a delay is a whole number of periods (rounded up) in both
modes.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Literal

import numpy as np

from egm_dmp.errors import ConfigError

__all__ = ["DRAWS_PER_DATAGRAM", "Direction", "FaultConfig", "FaultInjector", "parse_fault_spec"]

#: Which direction a fault configuration applies to.
Direction = Literal["both", "out", "in"]

#: Most bytes a corruption overwrites.
_MAX_CORRUPT_BYTES = 3
#: Uniform draws per datagram: six decisions, then a position and a value per byte.
DRAWS_PER_DATAGRAM = 6 + 2 * _MAX_CORRUPT_BYTES


@dataclass(frozen=True)
class FaultConfig:
    """Probabilities and windows of injected faults (all off by default).

    Attributes:
        drop: Probability that a datagram is lost.
        duplicate: Probability that a datagram is delivered twice.
        reorder: Probability that a datagram is held back and delivered after the next one.
        delay_prob: Probability of a delay spike.
        delay: Length of a delay spike [s].
        corrupt: Probability that 1-3 bytes are overwritten or the datagram is truncated.
        silence: Windows ``(start, end)`` [s since the simulation start] in which
            nothing passes (the peer "goes silent").
        direction: ``"out"`` (robot → sensor), ``"in"`` (sensor → robot) or ``"both"``.
    """

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_prob: float = 0.0
    delay: float = 0.02
    corrupt: float = 0.0
    silence: tuple[tuple[float, float], ...] = ()
    direction: Direction = "both"

    def __post_init__(self) -> None:
        for name in ("drop", "duplicate", "reorder", "delay_prob", "corrupt"):
            p = getattr(self, name)
            if not (math.isfinite(p) and 0.0 <= p <= 1.0):
                raise ConfigError(f"faults.{name}", p, "must be a probability in [0, 1]")
        if not (math.isfinite(self.delay) and self.delay >= 0.0):
            raise ConfigError("faults.delay", self.delay, "must be finite and >= 0 [s]")
        for window in self.silence:
            if len(window) != 2 or not window[0] < window[1]:
                raise ConfigError("faults.silence", window, "each window needs start < end")
        if self.direction not in ("both", "out", "in"):
            raise ConfigError("faults.direction", self.direction, "'both', 'out' or 'in'")

    @property
    def active(self) -> bool:
        """True if any fault can happen."""
        return bool(
            self.drop or self.duplicate or self.reorder or self.delay_prob or self.corrupt
        ) or bool(self.silence)

    def applies_to(self, direction: Literal["out", "in"]) -> bool:
        """True if this configuration acts on ``direction``."""
        return self.direction in ("both", direction)


def parse_fault_spec(spec: str) -> FaultConfig:
    """Parse the CLI form ``"drop=0.05,duplicate=0.01,delay_prob=0.01,delay=0.02,..."``.

    Keys are the :class:`FaultConfig` attributes; ``silence=START-END`` may repeat, and
    ``direction=out|in|both`` selects the direction. An empty string gives no faults.

    Raises:
        ConfigError: Unknown key or bad value.
    """
    values: dict[str, float] = {}
    windows: list[tuple[float, float]] = []
    direction: Direction = "both"
    for item in filter(None, (part.strip() for part in spec.split(","))):
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep:
            raise ConfigError("faults", item, "expected KEY=VALUE")
        try:
            if key == "silence":
                start, _, end = raw.partition("-")
                windows.append((float(start), float(end)))
            elif key == "direction":
                if raw not in ("both", "out", "in"):
                    raise ConfigError("faults.direction", raw, "'both', 'out' or 'in'")
                direction = raw  # type: ignore[assignment]
            elif key in ("drop", "duplicate", "reorder", "delay_prob", "delay", "corrupt"):
                values[key] = float(raw)
            else:
                raise ConfigError("faults", key, "unknown fault kind")
        except ValueError as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"faults.{key}", raw, "not a number") from None
    return FaultConfig(**values, silence=tuple(windows), direction=direction)


class FaultInjector:
    """Applies a :class:`FaultConfig` to the datagrams of one direction of one channel.

    Use :meth:`submit` for each datagram the channel wants to pass, then
    :meth:`release` to get what is due (in order). Counts land in :attr:`counts`.

    Args:
        config: The faults; ``None`` or an inactive config passes everything through.
        rng: The injector's own random stream.
    """

    def __init__(self, config: FaultConfig | None, rng: np.random.Generator) -> None:
        self._config = config if config is not None and config.active else None
        self._rng = rng
        self._queue: list[tuple[float, int, bytes]] = []
        self._held: bytes | None = None
        self._order = 0
        self.counts: Counter[str] = Counter()

    def submit(self, data: bytes, now: float) -> None:
        """Offer one datagram at time ``now`` [s]."""
        cfg = self._config
        if cfg is None:
            self._push(now, data)
            return
        # A fixed block per datagram: the i-th datagram's fate depends on i only.
        u = self._rng.random(DRAWS_PER_DATAGRAM)
        if any(a <= now < b for a, b in cfg.silence):
            self.counts["silence"] += 1
            return
        if u[0] < cfg.drop:
            self.counts["drop"] += 1
            return
        if u[1] < cfg.corrupt:
            self.counts["corrupt"] += 1
            data = _corrupt(data, u[5:])
        due = now
        if u[2] < cfg.delay_prob:
            self.counts["delay"] += 1
            due = now + cfg.delay
        copies = 2 if u[3] < cfg.duplicate else 1
        if copies == 2:
            self.counts["duplicate"] += 1
        if self._held is None and u[4] < cfg.reorder:
            self.counts["reorder"] += 1
            self._held = data
            return
        for _ in range(copies):
            self._push(due, data)
        if self._held is not None:
            self._push(due, self._held)
            self._held = None

    def release(self, now: float) -> list[bytes]:
        """Datagrams due at or before ``now`` [s], in delivery order."""
        if not self._queue:
            return []
        due = [item for item in self._queue if item[0] <= now]
        if not due:
            return []
        self._queue = [item for item in self._queue if item[0] > now]
        due.sort(key=lambda item: (item[0], item[1]))
        return [item[2] for item in due]

    def flush_held(self) -> None:
        """Drop a datagram held for reordering (e.g. when a session ends)."""
        self._held = None

    @property
    def total(self) -> int:
        """Number of faults injected so far."""
        return sum(self.counts.values())

    def _push(self, due: float, data: bytes) -> None:
        self._queue.append((due, self._order, data))
        self._order += 1


def _corrupt(data: bytes, u: np.ndarray) -> bytes:
    """Truncate ``data`` or overwrite 1-3 of its bytes, from the uniform draws ``u``.

    ``u[0]`` picks the kind (and the truncation length); ``u[1:4]`` the positions and
    ``u[4:7]`` the new byte values, so the draws consumed never depend on the data.
    """
    if not data:
        return b"\xff"
    kind = float(u[0])
    if kind < 0.3:
        return data[: int(kind / 0.3 * len(data))]
    buf = bytearray(data)
    n = 1 + int(kind * 10) % _MAX_CORRUPT_BYTES
    positions = u[1 : 1 + _MAX_CORRUPT_BYTES]
    values = u[1 + _MAX_CORRUPT_BYTES : 1 + 2 * _MAX_CORRUPT_BYTES]
    for k in range(n):
        pos = min(int(positions[k] * len(buf)), len(buf) - 1)
        byte = int(values[k] * 256) & 0xFF
        # Always change the byte: an unchanged "corruption" would not be one.
        buf[pos] = byte ^ 0x5A if buf[pos] == byte else byte
    return bytes(buf)
