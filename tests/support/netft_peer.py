"""Drive a simulated RDT sensor and the client from one single-threaded loop, as the daemon would.

Both sides see the same clock (seconds since the loop was made). Every loop is bounded by a
wall-clock deadline, so a test that waits for something that never comes fails instead of
hanging.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from egm_dmp.sensors.netft import FtSample, NetFtClient, RejectionEvent
from sim_server.netft import SimNetFt


class SensorLoop:
    """One simulated sensor and one client on 127.0.0.1."""

    def __init__(self, server: SimNetFt, client: NetFtClient) -> None:
        self.server = server
        self.client = client
        self._t0 = time.monotonic()
        self.events: list[RejectionEvent] = []
        self._last: FtSample | None = None

    def now(self) -> float:
        return time.monotonic() - self._t0

    def step(self) -> FtSample | None:
        """One iteration: service the sensor, poll the client; a sample not seen before, or None."""
        now = self.now()
        self.server.service(now)
        self.events.extend(self.client.poll(now))
        sample = self.client.latest(now)
        time.sleep(0.0005)
        if sample is None or sample is self._last:
            return None
        self._last = sample
        return sample

    def run_until(self, done: Callable[[], bool], timeout: float = 5.0) -> bool:
        """Step until ``done()`` or ``timeout`` seconds of wall clock; True if done."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.step()
            if done():
                return True
        return False

    def collect(
        self, n: int, accept: Callable[[FtSample], bool] = lambda s: True, timeout: float = 10.0
    ) -> list[FtSample]:
        """The next ``n`` new samples that pass ``accept`` (fewer if ``timeout`` runs out)."""
        out: list[FtSample] = []
        deadline = time.monotonic() + timeout
        while len(out) < n and time.monotonic() < deadline:
            sample = self.step()
            if sample is not None and accept(sample):
                out.append(sample)
        return out
