"""The Robot Web Services supervisor beside the loop: its own process, a pipe each way.

Nothing HTTP runs in the loop's process. With ``[rws] url`` set (``egm-dmp run --rws``)
the daemon starts ``python -m egm_dmp.rws.supervisor`` (:mod:`egm_dmp.rws.supervisor`):
it checks AUTO, switches the motors on, moves the program pointer to main, starts RAPID,
watches it and restarts it per ``[rws] restart``. The loop watches its output pipe in its
selector like the kernel compiler's (:mod:`egm_dmp.daemon.kernels`): a readable pipe is
read without blocking, each complete line is a state ``{"state", "restarts",
"last_cause"}``. Requests to it (``restart_session``, an EGM session that ended, stop)
are single lines written without blocking; a full pipe drops the request and says so.

The password is read from ``[rws] password_file`` (or inherited as
``$EGM_DMP_RWS_PASSWORD``) and handed to the process in its environment, never on its
command line.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from typing import Any

from egm_dmp.config import RwsConfig

__all__ = ["RwsLink"]

_PASSWORD_ENV = "EGM_DMP_RWS_PASSWORD"


class RwsLink:
    """The supervisor process and what it last said.

    Args:
        config: The ``[rws]`` section (``url`` set).
    """

    def __init__(self, config: RwsConfig) -> None:
        self.config = config
        self.state: dict[str, Any] = {"state": "idle", "restarts": 0, "last_cause": None}
        #: State lines received, requests dropped on a full pipe.
        self.lines = 0
        self.dropped = 0
        self._proc: subprocess.Popen[bytes] | None = None
        self._ended: subprocess.Popen[bytes] | None = None
        self._buffer = b""

    def command_line(self) -> list[str]:
        c = self.config
        cmd = [sys.executable, "-m", "egm_dmp.rws.supervisor", "--url", c.url, "--user", c.user]
        if c.version:
            cmd += ["--version", str(c.version)]
        cmd += [
            *("--tasks", ",".join(c.tasks), "--restart", c.restart),
            *("--max-restarts", str(c.max_restarts), "--window", f"{c.window_minutes * 60.0:g}"),
            *("--backoff", f"{c.backoff:g}", "--timeout", f"{c.timeout:g}"),
        ]
        return cmd

    def begin(self) -> str:
        """Start the process; the line to log.

        Raises:
            OSError: The password file cannot be read or the process cannot start.
        """
        env = dict(os.environ)
        if self.config.password_file:
            with open(self.config.password_file, encoding="utf-8") as f:
                env[_PASSWORD_ENV] = f.readline().rstrip("\r\n")
        self._proc = subprocess.Popen(
            self.command_line(),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            close_fds=True,
            env=env,
        )
        assert self._proc.stdout is not None and self._proc.stdin is not None
        os.set_blocking(self._proc.stdout.fileno(), False)
        os.set_blocking(self._proc.stdin.fileno(), False)
        self.state["state"] = "starting"
        return f"rws: supervisor for {self.config.url} started (pid {self._proc.pid})"

    def fileno(self) -> int | None:
        proc = self._proc
        return None if proc is None or proc.stdout is None else proc.stdout.fileno()

    def snapshot(self) -> dict[str, Any]:
        """The ``"rws"`` object of a status."""
        return dict(self.state)

    def on_readable(self) -> list[str]:
        """Read what the process wrote; one line to log per state change (``"rws: ..."``).

        At the end of its output (it exited) the state becomes ``failed`` unless it
        was ``stopped``.
        """
        proc = self._proc
        if proc is None or proc.stdout is None:
            return []
        try:
            chunk = os.read(proc.stdout.fileno(), 65536)
        except BlockingIOError:
            return []
        except OSError:
            chunk = b""
        out: list[str] = []
        if not chunk:
            proc.stdout.close()
            self._proc, self._ended = None, proc
            if self.state.get("state") != "stopped":
                self.state["state"] = "failed"
                out.append(f"rws: the supervisor process ended (exit code {proc.poll()})")
            return out
        self._buffer += chunk
        *lines, self._buffer = self._buffer.split(b"\n")
        for raw in lines:
            try:
                doc = json.loads(raw)
            except ValueError:
                continue
            if not isinstance(doc, dict) or "state" not in doc:
                continue
            self.lines += 1
            before = self.state
            self.state = {
                "state": str(doc["state"]),
                "restarts": int(doc.get("restarts") or 0),
                "last_cause": doc.get("last_cause"),
            }
            if self.state != before:
                cause = self.state["last_cause"]
                out.append(
                    f"rws: {self.state['state']}, restarts {self.state['restarts']}"
                    + (f", last cause: {cause}" if cause else "")
                )
        return out

    def request(self, cmd: str) -> bool:
        """Send ``{"cmd": cmd}`` without blocking; False if there is no process or the pipe
        is full (counted in :attr:`dropped`)."""
        proc = self._proc
        if proc is None or proc.stdin is None or proc.stdin.closed:
            return False
        try:
            os.write(proc.stdin.fileno(), (json.dumps({"cmd": cmd}) + "\n").encode())
        except (BlockingIOError, BrokenPipeError, OSError):
            self.dropped += 1
            return False
        return True

    def close(self, timeout: float = 10.0) -> None:
        """Stop RAPID through the supervisor (after the loop braked the arms) and wait for
        the process at most ``timeout`` seconds; then it is killed."""
        proc = self._proc or self._ended
        if proc is None:
            return
        self.request("stop")
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            for _line in self.on_readable():
                pass
            time.sleep(0.02)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for stream in (proc.stdin, proc.stdout):
            if stream is not None and not stream.closed:
                stream.close()
        self._proc = self._ended = None
