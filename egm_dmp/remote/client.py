"""A Python client of the daemon's command channel.

>>> from egm_dmp import Client
>>> with Client("127.0.0.1:6600", key="control.key") as daemon:  # doctest: +SKIP
...     daemon.start("reach", arm="right", goal_position=[0.35, -0.2, 0.25])
...     daemon.wait("right", timeout=20.0)

Each call is one request and one answer over UDP. A lost exchange is retried with
the same request ``id``, so the daemon acts on it at most once; after
``retries`` retries without a valid answer the call raises :class:`NoAnswer`.
A refused command raises :class:`CommandRefused` with the daemon's reason (see
:data:`~egm_dmp.remote.wire.REFUSALS`). Vectors are lists of floats, SI units,
quaternions w-first, poses of tool0 in the arm's base frame.
"""

from __future__ import annotations

import secrets
import select
import socket
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from egm_dmp.errors import EgmDmpError
from egm_dmp.remote import control_pb2, wire
from egm_dmp.remote.channel import DEFAULT_ADDRESS, parse_address, read_key, resolve

__all__ = [
    "STATUS_KEYS",
    "Client",
    "CommandRefused",
    "NoAnswer",
    "WaitTimeout",
    "arm_status_dict",
    "dmp_info_dict",
    "kernels_dict",
    "rws_dict",
]

#: The keys of one arm's status dict, in display order.
STATUS_KEYS: tuple[str, ...] = (
    "mode",
    "dmp",
    "phase",
    "tau_ratio",
    "position",
    "orientation",
    "goal_position",
    "goal_orientation",
    "wrench",
    "queue",
    "tau_a",
    "tau",
    "session",
    "converged",
    "counters",
)

_U64 = 1 << 64


class NoAnswer(EgmDmpError):
    """No valid answer arrived after all retries (daemon down, wrong key, lost network).

    Attributes:
        address: The daemon's ``(ip, port)``.
        attempts: Datagrams sent.
    """

    def __init__(self, address: tuple[str, int], attempts: int, detail: str = "") -> None:
        self.address = address
        self.attempts = attempts
        self.detail = detail
        text = f"no answer from {address[0]}:{address[1]} after {attempts} attempts"
        super().__init__(f"{text} ({detail})" if detail else text)


class CommandRefused(EgmDmpError):
    """The daemon answered that it will not carry out the command.

    Attributes:
        reason: One of :data:`~egm_dmp.remote.wire.REFUSALS`, e.g. ``"unknown_dmp"``.
        detail: The daemon's human readable detail.
        response: The whole answer.
    """

    def __init__(
        self, reason: str, detail: str = "", response: control_pb2.Response | None = None
    ) -> None:
        self.reason = reason
        self.detail = detail
        self.response = response
        super().__init__(f"{reason}: {detail}" if detail else reason)


class WaitTimeout(EgmDmpError, TimeoutError):
    """:meth:`Client.wait` gave up before the arm was done.

    Attributes:
        arm: The arm waited for.
        timeout: How long it waited [s].
        last: The last answer as a dict (see :meth:`Client.wait`).
    """

    def __init__(self, arm: str, timeout: float, last: dict[str, Any], what: str = "done") -> None:
        self.arm = arm
        self.timeout = timeout
        self.last = last
        super().__init__(f"{arm}: not {what} after {timeout:g} s")


def arm_status_dict(status: control_pb2.ArmStatus) -> dict[str, Any]:
    """One arm's status as a plain dict with the keys :data:`STATUS_KEYS`."""
    return {
        "mode": status.mode,
        "dmp": status.dmp,
        "phase": status.phase,
        "tau_ratio": status.tau_ratio,
        "position": list(status.position),
        "orientation": list(status.orientation),
        "goal_position": list(status.goal_position),
        "goal_orientation": list(status.goal_orientation),
        "wrench": list(status.wrench),
        "queue": list(status.queue),
        "tau_a": status.tau_a,
        "tau": status.tau,
        "session": status.session,
        "converged": status.converged,
        "counters": dict(status.counters),
    }


def dmp_info_dict(info: control_pb2.DmpInfo) -> dict[str, Any]:
    """One library entry as a plain dict."""
    return {
        "name": info.name,
        "arm": info.arm,
        "tau": info.tau,
        "start_position": list(info.start_position),
        "start_orientation": list(info.start_orientation),
        "goal_position": list(info.goal_position),
        "goal_orientation": list(info.goal_orientation),
    }


def kernels_dict(response: control_pb2.Response) -> dict[str, Any]:
    """The ``"kernels"`` object of a status answer (the run summary's names); empty
    when the daemon did not send one."""
    if not response.HasField("kernels"):
        return {}
    k = response.kernels
    return {
        "path": k.path,
        "cycles_compiled": k.cycles_compiled,
        "cycles_reference": k.cycles_reference,
        "fallbacks": k.fallbacks,
        "compile_seconds": k.compile_seconds if k.HasField("compile_seconds") else None,
    }


def rws_dict(response: control_pb2.Response) -> dict[str, Any]:
    """The ``"rws"`` object of a status answer (``state``, ``restarts``, ``last_cause``,
    and ``cut_movement``: ``policy``, ``dmp``, ``action``, ``arms``, ``session``); empty
    when the daemon runs no RWS supervisor."""
    if not response.HasField("rws"):
        return {}
    r = response.rws
    out: dict[str, Any] = {
        "state": r.state,
        "restarts": r.restarts,
        "last_cause": r.last_cause or None,
    }
    if r.HasField("cut_movement"):
        c = r.cut_movement
        out["cut_movement"] = {
            "policy": c.policy,
            "dmp": c.dmp,
            "action": c.action,
            "arms": list(c.arms),
            "session": c.session,
        }
    return out


def _answer_dict(response: control_pb2.Response) -> dict[str, Any]:
    return {
        "arms": {status.arm: arm_status_dict(status) for status in response.arms},
        "counters": dict(response.counters),
        "done": response.done,
        "detail": response.detail,
    }


def _floats(values: Iterable[float] | None) -> list[float]:
    return [] if values is None else [float(v) for v in values]


class Client:
    """Commands to a running daemon.

    Args:
        address: The daemon's ``"HOST:PORT"`` or ``(host, port)``.
        key: The shared key as bytes, or the path of a key file (``str`` or
            ``Path``); None when the daemon runs without a key.
        timeout: How long to wait for each answer [s].
        retries: Retries after the first attempt before :class:`NoAnswer`.

    Raises:
        ConfigError: for a malformed address or an unreadable key file.
        ValueError: for a negative timeout or retry count.
    """

    def __init__(
        self,
        address: str | tuple[str, int] = DEFAULT_ADDRESS,
        key: bytes | str | Path | None = None,
        *,
        timeout: float = 0.5,
        retries: int = 3,
    ) -> None:
        if not timeout > 0 or retries < 0:
            raise ValueError(f"timeout must be > 0 and retries >= 0, not {timeout}, {retries}")
        if isinstance(address, str):
            host, port = parse_address(address, "address", need_port=True)
            assert port is not None
        else:
            host, port = address
        if not 1 <= int(port) <= 65535:
            raise ValueError(f"daemon port must be in 1..65535, not {port}")
        self.address: tuple[str, int] = (resolve(host), int(port))
        if isinstance(key, str | Path):
            self._key: bytes | None = read_key(key, "key")
        else:
            self._key = key or None
        self.timeout = float(timeout)
        self.retries = int(retries)
        self._next_id = secrets.randbits(64)
        self._last_counter = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # A connected socket: the kernel drops datagrams from anyone but the daemon.
        self._sock.connect(self.address)
        self._sock.setblocking(False)

    # -- low level --------------------------------------------------------------------

    def _counter(self) -> int:
        self._last_counter = max(time.time_ns(), self._last_counter + 1) % _U64
        return self._last_counter

    def request(self, req: control_pb2.Request) -> control_pb2.Response:
        """Send one request and return its answer.

        Fills ``req.id`` (one per call) and ``req.counter`` (one per datagram,
        strictly increasing), signs, and retries with the same id. Answers that do
        not carry a valid MAC or the request's id are ignored.

        Raises:
            NoAnswer: after ``retries`` retries without a valid answer.
            CommandRefused: when the answer's ``ok`` is false.
            ValueError: when the request does not fit in one datagram.
        """
        req.id = self._next_id
        self._next_id = (self._next_id + 1) % _U64
        detail = ""
        attempts = 0
        for _ in range(1 + self.retries):
            req.counter = self._counter()
            data = wire.encode(req, self._key)
            attempts += 1
            try:
                self._sock.send(data)
            except ConnectionRefusedError:
                detail = "connection refused: is the daemon running?"
                continue
            response, problem = self._await(req.id)
            detail = problem or detail
            if response is not None:
                if not response.ok:
                    raise CommandRefused(response.reason, response.detail, response)
                return response
        raise NoAnswer(self.address, attempts, detail)

    def _await(self, request_id: int) -> tuple[control_pb2.Response | None, str]:
        """Wait up to ``timeout`` for the answer to ``request_id``; (answer, problem)."""
        deadline = time.monotonic() + self.timeout
        problem = ""
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None, problem
            readable, _, _ = select.select([self._sock], [], [], remaining)
            if not readable:
                continue
            try:
                data = self._sock.recv(wire.MAX_DATAGRAM + 1)
            except (BlockingIOError, InterruptedError):
                continue
            except ConnectionRefusedError:
                return None, "connection refused: is the daemon running?"
            try:
                response = wire.parse_response(wire.decode(data, self._key))
            except wire.Rejected as exc:
                problem = f"ignored an answer: {exc.reason}"
                continue
            if response.id == request_id:
                return response, ""

    def _call(self, arm: str, **command: Any) -> control_pb2.Response:
        req = control_pb2.Request(arm=wire.arm_value(arm), **command)
        return self.request(req)

    # -- commands ---------------------------------------------------------------------

    def status(self, arm: str = "both") -> dict[str, Any]:
        """The state of one or both arms.

        Returns:
            ``{"arms": {"right": {...}, "left": {...}}, "counters": {...}, "kernels":
            {...}}``; each arm's dict has the keys :data:`STATUS_KEYS`; ``counters`` are
            the channel's; ``kernels`` says which path the cycles run (``path``,
            ``cycles_compiled``, ``cycles_reference``, ``fallbacks``,
            ``compile_seconds``), as in the run summary. A daemon with an RWS supervisor
            (``egm-dmp run --rws``) adds ``"rws": {"state", "restarts", "last_cause",
            "cut_movement"}``.
        """
        response = self._call(arm, status=control_pb2.Status())
        answer = _answer_dict(response)
        status = {
            "arms": answer["arms"],
            "counters": answer["counters"],
            "kernels": kernels_dict(response),
        }
        if rws := rws_dict(response):
            status["rws"] = rws
        return status

    def restart_session(self) -> dict[str, Any]:
        """Ask the daemon's RWS supervisor to start RAPID again (stop, PP to main, start).

        Returns:
            ``{"rws": {...}}``: the supervisor's state when the request was taken (the
            restart itself follows; poll :meth:`status`).

        Raises:
            Refused: ``no_rws`` when the daemon runs no supervisor.
        """
        response = self._call("both", restart_session=control_pb2.RestartSession())
        return {"rws": rws_dict(response)}

    def list(self) -> list[dict[str, Any]]:
        """The DMPs the daemon can run: name, arm, tau, start and goal poses (one entry
        per arm and DMP)."""
        response = self._call("right", list=control_pb2.List())
        return [dmp_info_dict(info) for info in response.library]

    def start(
        self,
        name: str,
        *,
        arm: str = "right",
        goal_position: Sequence[float] | None = None,
        goal_orientation: Sequence[float] | None = None,
        duration: float | None = None,
    ) -> dict[str, Any]:
        """Start the DMP ``name``, optionally towards another goal or with another τ [s].

        Returns:
            The answer: ``{"arms": {...}, "counters": {...}, "done": bool, "detail": str}``.
        """
        start = control_pb2.Start(
            name=name,
            goal_position=_floats(goal_position),
            goal_orientation=_floats(goal_orientation),
            duration=0.0 if duration is None else float(duration),
        )
        return _answer_dict(self._call(arm, start=start))

    def goal(
        self,
        *,
        arm: str = "right",
        position: Sequence[float] | None = None,
        orientation: Sequence[float] | None = None,
    ) -> dict[str, Any]:
        """Move the running DMP's goal; a part left None stays as it is."""
        goal = control_pb2.Goal(position=_floats(position), orientation=_floats(orientation))
        return _answer_dict(self._call(arm, goal=goal))

    def stop(self, arm: str = "right") -> dict[str, Any]:
        """Stop the movement and hold; the queue is cleared."""
        return _answer_dict(self._call(arm, stop=control_pb2.Stop()))

    def queue(
        self, names: Sequence[str], *, arm: str = "right", blend: float | bool | None = None
    ) -> dict[str, Any]:
        """Run these DMPs one after the other after the current one.

        Args:
            names: The DMPs, in order.
            arm: ``right``, ``left`` or ``both``.
            blend: None or False: each starts once the one before has converged. A radius
                [m] (True or 0: the daemon's default, 5 mm): each starts as soon as the one
                before is within the radius of its goal, from the pose, velocity and
                acceleration of the reference (``docs/blending.md``). The daemon refuses a
                radius that is negative, not finite or above 0.1 m (``bad_value``).
        """
        if isinstance(names, str):
            raise ValueError("names must be a sequence of DMP names, not one string")
        request = control_pb2.Queue(names=list(names))
        if blend is True:
            request.blend = 0.0
        elif blend is not None and blend is not False:
            request.blend = float(blend)
        return _answer_dict(self._call(arm, queue=request))

    def wait(self, arm: str = "right", timeout: float = 30.0, poll: float = 0.02) -> dict[str, Any]:
        """Ask every ``poll`` seconds until the arm is done (converged, nothing queued).

        Returns:
            The answer that said done (as :meth:`start` returns it).

        Raises:
            WaitTimeout: when the arm is not done within ``timeout`` [s].
        """
        deadline = time.monotonic() + timeout
        while True:
            answer = _answer_dict(self._call(arm, wait=control_pb2.Wait()))
            if answer["done"]:
                return answer
            if time.monotonic() >= deadline:
                raise WaitTimeout(arm, timeout, answer)
            time.sleep(max(0.0, min(poll, deadline - time.monotonic())))

    def wait_ready(
        self, arm: str = "right", timeout: float = 30.0, poll: float = 0.05
    ) -> dict[str, Any]:
        """Wait until the daemon answers and the arm's robot streams (``both``: both arms):
        the moment a ``start`` can be accepted. A daemon that does not answer yet (still
        starting) is asked again until ``timeout``.

        Returns:
            The status that said ready (as :meth:`status` returns it).

        Raises:
            WaitTimeout: when the arm has no robot session within ``timeout`` [s].
        """
        deadline = time.monotonic() + timeout
        last: dict[str, Any] = {}
        while True:
            try:
                last = self.status(arm)
            except NoAnswer:
                pass
            else:
                modes = [a["mode"] for a in last["arms"].values()]
                if modes and all(m not in ("", "waiting") for m in modes):
                    return last
            if time.monotonic() >= deadline:
                raise WaitTimeout(arm, timeout, last, "ready")
            time.sleep(max(0.0, min(poll, deadline - time.monotonic())))

    # -- lifetime ---------------------------------------------------------------------

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
