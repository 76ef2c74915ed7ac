"""The daemon and egm-sim as two processes on 127.0.0.1, with a DMP library and the
command channel: what the command-channel figures and end-to-end tests drive.

::

    with LoopbackSession(out_dir, library={"right": {"reach": params}}) as session:
        with Client(session.control) as client:
            client.start("reach")
            client.wait()
    summary = session.summary        # the daemon's JSON summary, after the stop

The session writes ``out_dir/library/<arm>/<name>.json`` and ``out_dir/daemon.toml``,
starts ``egm-dmp run --library ... --log out_dir/session.mcap`` on free ports, waits
until it has bound them, then starts egm-sim streaming to it. Leaving the block stops
the daemon gracefully (SIGINT; the robot keeps streaming until it has exited, so the
stop's hold replies are answered) and then the simulator; both are killed if they
do not exit in time.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from egm_dmp.dmp import primitive as dmp
from egm_dmp.tools.processes import LOOPBACK, free_udp_port, wait_for_ready

__all__ = ["LoopbackSession"]


class LoopbackSession:
    """egm-sim and ``egm-dmp run`` with a library, over loopback (module docstring).

    Args:
        out_dir: Where the library, configuration and log go.
        library: DMPs by arm and name; the arms served are its keys.
        config: Extra TOML for the daemon (sections other than ``[arms.*]`` and
            ``[control]``, which the session writes).
        control: TOML lines of the ``[control]`` section besides ``address``.
        sim_args: Extra egm-sim arguments (scenario, ``--home``, ...).
        daemon_args: Extra ``egm-dmp run`` arguments.
        start_sim: Start egm-sim (False: the caller plays the robot).

    Attributes:
        ports: The EGM port of each arm.
        control: The command channel's ``HOST:PORT``.
        log: The session log.
        summary: The daemon's JSON summary (after the stop; None before).
        daemon_stderr: What the daemon wrote on stderr (after the stop).
    """

    def __init__(
        self,
        out_dir: Path,
        library: Mapping[str, Mapping[str, dmp.DmpParameters]],
        *,
        config: str = "",
        control: str = "",
        sim_args: Sequence[str] = (),
        daemon_args: Sequence[str] = (),
        start_sim: bool = True,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.arms = tuple(a for a in ("right", "left") if a in library)
        self.ports = {arm: free_udp_port() for arm in self.arms}
        self.control = f"{LOOPBACK}:{free_udp_port()}"
        self.log = self.out_dir / "session.mcap"
        self.summary: dict[str, Any] | None = None
        self.daemon_stderr = ""
        self._early = ""
        self.sim_stderr = ""
        self._library = library
        self._config = config
        self._control_extra = control
        self._sim_args = tuple(sim_args)
        self._daemon_args = tuple(daemon_args)
        self._start_sim = start_sim
        self.daemon: subprocess.Popen[str] | None = None
        self.sim: subprocess.Popen[str] | None = None

    def _write(self) -> Path:
        for arm, dmps in self._library.items():
            folder = self.out_dir / "library" / arm
            folder.mkdir(parents=True, exist_ok=True)
            for name, params in dmps.items():
                dmp.save(params, folder / f"{name}.json")
        text = self._config.rstrip("\n") + "\n" if self._config else ""
        text += f'[control]\naddress = "{self.control}"\n{self._control_extra}\n'
        for arm, port in self.ports.items():
            text += f"[arms.{arm}]\nport = {port}\n"
        path = self.out_dir / "daemon.toml"
        path.write_text(text, encoding="utf-8")
        return path

    def start(self) -> LoopbackSession:
        """Start the daemon, wait for its ports, start the simulator."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        config = self._write()
        argv = [sys.executable, "-m", "egm_dmp.cli", "run", "--config", str(config)]
        argv += ["--library", str(self.out_dir / "library"), "--log", str(self.log), "--quiet"]
        argv += list(self._daemon_args)
        env = dict(os.environ)
        self.daemon = subprocess.Popen(
            argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        self._early = wait_for_ready(self.daemon)
        if self._start_sim:
            sim = [sys.executable, "-m", "sim_server"]
            for arm, port in self.ports.items():
                flag = "--sensor" if arm == self.arms[0] else f"--sensor-{arm}"
                if arm != "right" and flag == "--sensor":
                    sim += ["--arm", arm]
                sim += [flag, f"{LOOPBACK}:{port}"]
            sim += list(self._sim_args)
            self.sim = subprocess.Popen(
                sim, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
        return self

    def stop(self, timeout: float = 30.0) -> dict[str, Any] | None:
        """Stop the daemon gracefully, then the simulator; the daemon's summary."""
        daemon, sim = self.daemon, self.sim
        try:
            if daemon is not None and daemon.poll() is None:
                daemon.send_signal(signal.SIGINT)
            if daemon is not None:
                out, rest = daemon.communicate(timeout=timeout)
                self.daemon_stderr = self._early + rest
                try:
                    self.summary = json.loads(out) if out.strip() else None
                except json.JSONDecodeError:
                    self.summary = None
            if sim is not None:
                if sim.poll() is None:
                    sim.send_signal(signal.SIGINT)
                _, self.sim_stderr = sim.communicate(timeout=timeout)
        finally:
            for proc in (daemon, sim):
                if proc is not None and proc.poll() is None:
                    proc.kill()
                    proc.wait()
        return self.summary

    def __enter__(self) -> LoopbackSession:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.stop()
