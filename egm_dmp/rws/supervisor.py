"""The controller session supervisor: start RAPID, watch it, read why it stopped, restart.

One supervisor per controller serves both EGM channels (both arms' tasks start and stop
together). It is meant to run in its own process beside the 250 Hz loop: every method
here may wait on HTTP (each call bounded by the client's timeout), which the loop's
process must never do. ``python -m egm_dmp.rws.supervisor`` runs it as such a process: it
reads one JSON command per line on standard input (``{"cmd": "restart"}``,
``{"cmd": "session_ended"}``, ``{"cmd": "stop"}``) and writes one JSON state per line on
standard output (``{"state", "restarts", "last_cause"}``), the password coming from the
environment (``EGM_DMP_RWS_PASSWORD``), never from its command line.

States: ``starting`` → ``running`` → (RAPID stopped by a fault) ``recovering`` →
``running`` ..., or ``refused`` (manual mode, mastership held, ...: the operator must act),
``given_up`` (the policy allows no more restarts), ``stopped`` (after :meth:`stop`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

from egm_dmp.rws.client import ElogEntry, RwsClient, RwsError

__all__ = ["RestartPolicy", "SessionSupervisor", "main"]

Restart = Literal["never", "always", "on_error"]


@dataclass(frozen=True)
class RestartPolicy:
    """When a session that ended is restarted.

    Attributes:
        restart: ``"never"``, ``"always"``, or ``"on_error"`` (only when the event log
            holds an error since the start).
        max_restarts: At most this many restarts ...
        window_s: ... in this many seconds (the rest: ``given_up``).
        backoff_s: Wait before the first restart; doubled per restart in the window,
            at most ``backoff_max_s``.
        backoff_max_s: Longest wait [s].
    """

    restart: Restart = "on_error"
    max_restarts: int = 5
    window_s: float = 600.0
    backoff_s: float = 0.5
    backoff_max_s: float = 10.0

    def __post_init__(self) -> None:
        if self.restart not in ("never", "always", "on_error"):
            raise ValueError(f"restart must be never, always or on_error, not {self.restart!r}")
        if self.max_restarts < 0 or not self.window_s > 0.0:
            raise ValueError("max_restarts must be >= 0 and window_s > 0")
        if not (0.0 <= self.backoff_s <= self.backoff_max_s):
            raise ValueError("need 0 <= backoff_s <= backoff_max_s")


class SessionSupervisor:
    """Drives one controller's RAPID session per :class:`RestartPolicy`.

    Args:
        client: The RWS session with the controller.
        policy: The restart policy.
        clock, sleep: For the restart window and the back-off (monotonic seconds).
    """

    def __init__(
        self,
        client: RwsClient,
        policy: RestartPolicy,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.client = client
        self.policy = policy
        self.state = "idle"
        self.restarts = 0
        self.last_cause: str | None = None
        self._clock = clock
        self._sleep = sleep
        self._recent: deque[float] = deque()
        self._seq_at_start = 0

    def snapshot(self) -> dict[str, Any]:
        """The ``"rws"`` object of a status: ``state``, ``restarts``, ``last_cause``."""
        return {"state": self.state, "restarts": self.restarts, "last_cause": self.last_cause}

    def begin(self) -> bool:
        """Check AUTO, motors on, PP to main, start RAPID. False (state ``refused``) if the
        controller refuses; ``last_cause`` then says what the operator must do."""
        self.state = "starting"
        try:
            mode = self.client.opmode()
            if mode != "AUTO":
                raise RwsError(
                    f"the controller is in manual mode ({mode}): turn the key switch on the "
                    "controller to AUTO and acknowledge the change on the FlexPendant"
                )
            newest = self.client.elog(limit=1)
            self._seq_at_start = newest[0].seqnum if newest else 0
            if self.client.execution() == "running":
                self.client.stop()
            if self.client.ctrlstate() != "motoron":
                self.client.motors(True)
            self.client.pp_to_main()
            self.client.start()
        except RwsError as exc:
            self.state = "refused"
            self.last_cause = str(exc)
            return False
        self.state = "running"
        return True

    def cause(self) -> ElogEntry | None:
        """The newest error (else warning) of the event log since the last start."""
        entries = [e for e in self.client.elog(limit=20) if e.seqnum > self._seq_at_start]
        for severity in (3, 2):
            for e in entries:
                if e.msgtype == severity:
                    return e
        return None

    def session_ended(self) -> bool:
        """RAPID or the EGM session stopped: record the cause, restart per the policy.

        Returns:
            True if RAPID runs again.
        """
        try:
            entry = self.cause()
        except RwsError as exc:
            entry = None
            self.last_cause = f"unknown (event log unreadable: {exc})"
        else:
            self.last_cause = (
                f"{entry.code} {entry.title}" if entry is not None else "no error in the event log"
            )
        if self.policy.restart == "never" or (self.policy.restart == "on_error" and entry is None):
            self.state = "ended"
            return False
        now = self._clock()
        while self._recent and now - self._recent[0] > self.policy.window_s:
            self._recent.popleft()
        if len(self._recent) >= self.policy.max_restarts:
            self.state = "given_up"
            return False
        self.state = "recovering"
        delay = min(self.policy.backoff_s * 2 ** len(self._recent), self.policy.backoff_max_s)
        if delay > 0.0:
            self._sleep(delay)
        self._recent.append(self._clock())
        cause = self.last_cause
        ok = self.begin()
        if ok:
            self.restarts += 1
            self.last_cause = cause
        return ok

    def restart(self) -> bool:
        """An operator's restart (``restart_session``): outside the policy's count."""
        return self.begin()

    def watch(self) -> bool:
        """Poll once: if RAPID stopped while it should run, handle it as a session end.

        Returns:
            True if the session ended (and was handled).
        """
        if self.state != "running":
            return False
        try:
            running = self.client.execution() == "running"
        except RwsError:
            return False  # a counted retry already happened in the client; look again later
        if running:
            return False
        self.session_ended()
        return True

    def stop(self) -> None:
        """Stop RAPID (after the arm has been braked by the loop)."""
        try:
            if self.client.execution() == "running":
                self.client.stop()
        except RwsError as exc:
            self.last_cause = str(exc)
        self.state = "stopped"


def main(argv: list[str] | None = None) -> int:
    """The supervisor process (module docstring)."""
    p = argparse.ArgumentParser(prog="python -m egm_dmp.rws.supervisor")
    p.add_argument("--url", required=True)
    p.add_argument("--user", default="Default User")
    p.add_argument("--version", type=int, choices=(1, 2))
    p.add_argument("--tasks", default="T_ROB_L,T_ROB_R")
    p.add_argument("--restart", default="on_error", choices=("never", "always", "on_error"))
    p.add_argument("--max-restarts", type=int, default=5)
    p.add_argument("--window", type=float, default=600.0)
    p.add_argument("--backoff", type=float, default=0.5)
    p.add_argument("--poll", type=float, default=0.2)
    p.add_argument("--timeout", type=float, default=2.0)
    p.add_argument("--nice", type=int, default=10, help="lower this process's priority by N")
    args = p.parse_args(argv)
    if args.nice > 0:
        # Beside a 250 Hz loop on the same machine: never compete with it for a core.
        with contextlib.suppress(OSError):
            os.nice(args.nice)
    client = RwsClient(
        args.url,
        user=args.user,
        password=os.environ.get("EGM_DMP_RWS_PASSWORD", "robotics"),
        version=args.version,
        tasks=[t for t in args.tasks.split(",") if t],
        timeout=args.timeout,
    )
    sup = SessionSupervisor(
        client,
        RestartPolicy(args.restart, args.max_restarts, args.window, args.backoff),
    )

    def say() -> None:
        sys.stdout.write(json.dumps(sup.snapshot()) + "\n")
        sys.stdout.flush()

    sup.begin()
    say()
    with client:
        while True:
            ready, _, _ = select.select([sys.stdin], [], [], args.poll)
            if ready:
                line = sys.stdin.readline()
                if not line:
                    sup.stop()
                    say()
                    return 0
                try:
                    cmd = json.loads(line).get("cmd")
                except (ValueError, AttributeError):
                    continue
                if cmd == "stop":
                    sup.stop()
                    say()
                    return 0
                if cmd == "restart":
                    sup.restart()
                elif cmd == "session_ended" and sup.state == "running":
                    sup.session_ended()
                say()
            elif sup.watch():
                say()


if __name__ == "__main__":
    raise SystemExit(main())
