"""A Robot Web Services client for the controller session: RWS 1.0 (IRC5) and 2.0 (OmniCore).

RWS 1.0 is plain HTTP with Digest authentication, JSON on ``?json=1`` (``_embedded._state``)
and actions as ``POST <resource>?action=<name>``. RWS 2.0 is HTTPS (self-signed certificate,
not verified) with Basic authentication, ``Accept: application/hal+json;v=2.0`` (a top-level
``state`` list) and actions as ``POST <resource>/<name>``. The session cookies the controller
sets are kept and sent back, so one client is one controller session.

Every call has a timeout (:attr:`RwsClient.timeout`); a 503 (session pool full), a dropped
connection or a timed-out read is retried a bounded number of times, each retry counted in
:attr:`RwsClient.retries` and logged; anything else becomes an :class:`RwsError` whose text
is one line an operator can act on. The password is kept in the client only; it is never
part of an error, a log line or ``repr``.

For the dual-arm YuMi :meth:`RwsClient.start` starts both motion tasks together and never
deactivates a task: it refuses to start when a configured task is inactive and says so.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from typing import Any, Literal
from urllib.parse import parse_qsl, urlsplit

import httpx

__all__ = [
    "CODE_MASTERSHIP_HELD",
    "DEFAULT_TASKS",
    "ElogEntry",
    "RwsClient",
    "RwsError",
    "RwsStatus",
    "TaskState",
]

_log = logging.getLogger(__name__)

#: RWS's code for a mastership request refused because someone else holds it.
CODE_MASTERSHIP_HELD = -1073445862
#: The YuMi's two motion tasks.
DEFAULT_TASKS = ("T_ROB_L", "T_ROB_R")

Version = Literal[1, 2]

#: What the operator must do, per refusal.
_MANUAL = (
    "the controller is in manual mode ({mode}): turn the key switch on the controller to AUTO "
    "and acknowledge the change on the FlexPendant"
)
_HELD = (
    "{domain} mastership is held by someone else (the FlexPendant or another RWS client): "
    "release it there (FlexPendant: close the program editor or press 'Release'), then retry"
)


class RwsError(Exception):
    """A refused or failed RWS call, as one line for the operator.

    Attributes:
        status: The HTTP status (0: no answer at all).
        code: The controller's RWS code, or None.
    """

    def __init__(self, message: str, status: int = 0, code: int | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.code = code


@dataclass(frozen=True)
class TaskState:
    name: str
    active: bool
    excstate: str
    motiontask: bool


@dataclass(frozen=True)
class ElogEntry:
    seqnum: int
    msgtype: int
    code: int
    title: str
    tstamp: str
    desc: str

    @property
    def severity(self) -> str:
        return {1: "info", 2: "warning", 3: "error"}.get(self.msgtype, "unknown")


@dataclass(frozen=True)
class RwsStatus:
    opmode: str
    ctrlstate: str
    execution: str
    tasks: tuple[TaskState, ...]


class RwsClient:
    """One RWS session with one controller.

    Args:
        url: ``http://HOST[:PORT]`` (RWS 1.0) or ``https://HOST[:PORT]`` (RWS 2.0).
        user: The RWS user (``Default User`` by default).
        password: Its password; read it from a file or the environment, never a command line.
        version: 1, 2 or None (detected: ``https`` means 2, ``http`` means 1).
        timeout: Seconds for one HTTP call (connect, read, write each).
        attempts: Tries per call on a 503, a dropped connection or a timed-out read.
        tasks: The motion tasks to start.
    """

    def __init__(
        self,
        url: str,
        *,
        user: str = "Default User",
        password: str = "robotics",
        version: int | None = None,
        timeout: float = 2.0,
        attempts: int = 3,
        tasks: Sequence[str] = DEFAULT_TASKS,
    ) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(
                f"RWS URL must be http://HOST[:PORT] or https://HOST[:PORT], not {url!r}"
            )
        if version is None:
            version = 2 if parts.scheme == "https" else 1
        if version not in (1, 2):
            raise ValueError(f"RWS version must be 1 or 2, not {version}")
        if timeout <= 0.0:
            raise ValueError(f"RWS timeout must be > 0 s, not {timeout}")
        self.url = url.rstrip("/")
        self.version: Version = 1 if version == 1 else 2
        self.timeout = timeout
        self.attempts = max(1, attempts)
        self.tasks = tuple(tasks)
        #: Retried calls (503, dropped connection, timeout) since the client was made.
        self.retries = 0
        auth: httpx.Auth = (
            httpx.DigestAuth(user, password)
            if self.version == 1
            else httpx.BasicAuth(user, password)
        )
        headers = {"Accept": "application/hal+json;v=2.0"} if self.version == 2 else {}
        self._http = httpx.Client(
            base_url=self.url,
            auth=auth,
            timeout=httpx.Timeout(timeout),
            verify=False,  # controllers have self-signed certificates
            headers=headers,
        )

    def __repr__(self) -> str:
        return f"RwsClient({self.url!r}, version={self.version})"

    def close(self) -> None:
        """Log out (best effort, short) and close the HTTP session."""
        with suppress(httpx.HTTPError):
            self._http.get("/logout", timeout=min(self.timeout, 1.0))
        self._http.close()

    def __enter__(self) -> RwsClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- HTTP -------------------------------------------------------------------------

    def _call(
        self, method: str, path: str, what: str, form: dict[str, str] | None = None
    ) -> list[dict[str, Any]]:
        path, _, query = path.partition("?")
        params = dict(parse_qsl(query))
        if self.version == 1:
            params["json"] = "1"
        headers = (
            {"Content-Type": "application/x-www-form-urlencoded;v=2.0"}
            if self.version == 2 and method == "POST"
            else None
        )
        last = ""
        for attempt in range(1, self.attempts + 1):
            try:
                resp = self._http.request(method, path, params=params, data=form, headers=headers)
            except httpx.ConnectError as exc:
                raise RwsError(
                    f"{what}: controller at {self.url} unreachable ({_short(exc)}); check the "
                    "cable, the address and that the controller is on"
                ) from None
            except (httpx.TimeoutException, httpx.RemoteProtocolError, httpx.ReadError) as exc:
                last = (
                    f"no answer within {self.timeout:g} s"
                    if isinstance(exc, httpx.TimeoutException)
                    else f"connection dropped ({_short(exc)})"
                )
                self._retry(what, attempt, last)
                continue
            if resp.status_code == 503:
                last = "HTTP 503 (controller busy or session pool full)"
                self._retry(what, attempt, last)
                continue
            return self._answer(resp, what)
        raise RwsError(f"{what}: {last}, {self.attempts} attempts; controller at {self.url}")

    def _retry(self, what: str, attempt: int, why: str) -> None:
        if attempt >= self.attempts:
            return
        self.retries += 1
        _log.warning("RWS %s: %s; retry %d of %d", what, why, attempt, self.attempts - 1)
        time.sleep(min(0.2 * attempt, 1.0))

    def _answer(self, resp: httpx.Response, what: str) -> list[dict[str, Any]]:
        status = resp.status_code
        if status == 401:
            raise RwsError(
                f"{what}: the controller refused the user name or password (HTTP 401); "
                "check the user and the password file",
                401,
            )
        if status in (200, 201, 202, 204):
            if status == 204 or not resp.content:
                return []
            doc = _json(resp, what)
            states = doc.get("state") if self.version == 2 else None
            if states is None:
                embedded = doc.get("_embedded")
                states = embedded.get("_state") if isinstance(embedded, dict) else None
            if not isinstance(states, list) or not all(isinstance(s, dict) for s in states):
                raise RwsError(
                    f"{what}: malformed answer from the controller (no state list)", status
                )
            return states
        code, msg = None, ""
        try:
            doc = json.loads(resp.content)
            err = doc.get("status") if isinstance(doc, dict) else None
            if err is None and isinstance(doc, dict) and isinstance(doc.get("_embedded"), dict):
                err = doc["_embedded"].get("status")
            if isinstance(err, dict):
                code = int(err["code"]) if "code" in err else None
                msg = str(err.get("msg", ""))
        except (ValueError, TypeError, KeyError):
            pass
        detail = f"HTTP {status}" + (f", code {code}" if code is not None else "")
        detail += f": {msg}" if msg else ""
        if code == CODE_MASTERSHIP_HELD:
            raise RwsError(f"{what}: {detail}; " + _HELD.format(domain="the"), status, code)
        if status >= 500:
            raise RwsError(f"{what}: controller error ({detail}); see its event log", status, code)
        raise RwsError(f"{what}: refused ({detail})", status, code)

    def _one(self, path: str, key: str, what: str) -> str:
        states = self._call("GET", path, what)
        for state in states:
            if key in state:
                return str(state[key])
        raise RwsError(f"{what}: malformed answer from the controller (no {key!r})")

    def _action(
        self, path: str, action: str, what: str, form: dict[str, str] | None = None
    ) -> None:
        if self.version == 1:
            self._call("POST", f"{path}?action={action}", what, form or {})
        else:
            self._call("POST", f"{path}/{action}", what, form or {})

    # --- reads ------------------------------------------------------------------------

    def opmode(self) -> str:
        """``AUTO``, ``MANR``, ``MANF``, ... ."""
        return self._one("/rw/panel/opmode", "opmode", "operating mode")

    def ctrlstate(self) -> str:
        """``motoron``, ``motoroff``, ``guardstop``, ``emergencystop``, ... ."""
        path = "/rw/panel/ctrlstate" if self.version == 1 else "/rw/panel/ctrl-state"
        return self._one(path, "ctrlstate", "controller state")

    def execution(self) -> str:
        """``running`` or ``stopped``."""
        return self._one("/rw/rapid/execution", "ctrlexecstate", "RAPID execution state")

    def task_states(self) -> tuple[TaskState, ...]:
        out = []
        for s in self._call("GET", "/rw/rapid/tasks", "RAPID tasks"):
            if "name" not in s:
                continue
            out.append(
                TaskState(
                    name=str(s["name"]),
                    active=str(s.get("active", "")).lower() == "on",
                    excstate=str(s.get("excstate", "")),
                    motiontask=str(s.get("motiontask", "")).upper() == "TRUE",
                )
            )
        return tuple(out)

    def status(self) -> RwsStatus:
        return RwsStatus(self.opmode(), self.ctrlstate(), self.execution(), self.task_states())

    def elog(self, domain: int = 0, limit: int = 20) -> list[ElogEntry]:
        """The newest ``limit`` entries of an event log domain, newest first.

        Entries with codes this client does not know are kept as they are; an entry whose
        fields do not parse is skipped and logged.
        """
        path = f"/rw/elog/{domain}" + ("?lang=en" if self.version == 1 else "")
        states = self._call("GET", path, "event log")
        out: list[ElogEntry] = []
        for s in states:
            try:
                out.append(
                    ElogEntry(
                        seqnum=int(str(s.get("_title", "")).rsplit("/", 1)[-1]),
                        msgtype=int(s.get("msgtype", 0)),
                        code=int(s["code"]),
                        title=str(s.get("title", "")),
                        tstamp=str(s.get("tstamp", "")),
                        desc=str(s.get("desc", "")),
                    )
                )
            except (KeyError, ValueError, TypeError):
                _log.warning("RWS event log: skipped an entry that does not parse")
        out.sort(key=lambda e: e.seqnum, reverse=True)
        return out[:limit]

    def signal(self, name: str) -> str:
        return self._one(f"/rw/iosystem/signals/{name}", "lvalue", f"signal {name}")

    # --- actions ----------------------------------------------------------------------

    def _refuse_manual(self, what: str) -> None:
        mode = self.opmode()
        if mode != "AUTO":
            raise RwsError(f"{what}: " + _MANUAL.format(mode=mode))

    @contextmanager
    def mastership(self, domain: str, what: str) -> Iterator[None]:
        """Hold ``domain`` mastership for the block, and always release it."""
        base = f"/rw/mastership/{domain}"
        try:
            self._action(base, "request", f"{what} ({domain} mastership)")
        except RwsError as exc:
            if exc.code == CODE_MASTERSHIP_HELD or exc.status == 403:
                raise RwsError(
                    f"{what}: " + _HELD.format(domain=domain), exc.status, exc.code
                ) from None
            raise
        try:
            yield
        finally:
            try:
                self._action(base, "release", f"release {domain} mastership")
            except RwsError as exc:
                _log.warning("RWS: %s", exc)

    def motors(self, on: bool) -> None:
        what = "motors on" if on else "motors off"
        self._refuse_manual(what)
        state = self.ctrlstate()
        if on and state in ("emergencystop", "guardstop", "emergencystopreset"):
            raise RwsError(
                f"{what}: the controller is in {state}: release the emergency stop or close the "
                "guard, reset it on the controller, then retry"
            )
        path = "/rw/panel/ctrlstate" if self.version == 1 else "/rw/panel/ctrl-state"
        form = {"ctrl-state": "motoron" if on else "motoroff"}
        with self.mastership("motion", what):
            if self.version == 1:
                self._call("POST", f"{path}?action=setctrlstate", what, form)
            else:
                self._call("POST", path, what, form)

    def pp_to_main(self) -> None:
        what = "PP to main"
        self._refuse_manual(what)
        if self.execution() == "running":
            raise RwsError(f"{what}: RAPID is running; stop it first (egm-dmp rws stop)")
        with self.mastership("rapid" if self.version == 1 else "edit", what):
            self._action("/rw/rapid/execution", "resetpp", what)

    def start(self) -> None:
        """Start RAPID with every configured task; refuse if one is inactive or unknown."""
        what = "RAPID start"
        self._refuse_manual(what)
        if self.execution() == "running":
            raise RwsError(
                f"{what}: RAPID is already running; stop it first if you mean to restart"
            )
        if self.ctrlstate() != "motoron":
            raise RwsError(f"{what}: the motors are off; switch them on (egm-dmp rws motors on)")
        tasks = {t.name: t for t in self.task_states()}
        missing = [t for t in self.tasks if t not in tasks]
        if missing:
            raise RwsError(f"{what}: the controller has no task {', '.join(missing)}")
        inactive = [t for t in self.tasks if not tasks[t].active]
        if inactive:
            raise RwsError(
                f"{what}: task {', '.join(inactive)} is deactivated; activate it on the "
                "FlexPendant (Task selection panel); this client never changes task activation"
            )
        form = {
            "regain": "continue",
            "execmode": "continue",
            "cycle": "forever",
            "condition": "none",
            "stopatbp": "disabled",
            "alltaskbytsp": "true",
        }
        with self.mastership("rapid" if self.version == 1 else "edit", what):
            self._action("/rw/rapid/execution", "start", what, form)

    def stop(self) -> None:
        what = "RAPID stop"
        form = {"stopmode": "stop", "usetsp": "normal"}
        with self.mastership("rapid" if self.version == 1 else "edit", what):
            self._action("/rw/rapid/execution", "stop", what, form)

    def set_signal(self, name: str, value: str) -> None:
        what = f"signal {name}"
        if self.version == 1:
            self._call("POST", f"/rw/iosystem/signals/{name}?action=set", what, {"lvalue": value})
        else:
            self._call("POST", f"/rw/iosystem/signals/{name}/set-value", what, {"lvalue": value})


def _json(resp: httpx.Response, what: str) -> dict[str, Any]:
    try:
        doc = json.loads(resp.content)
    except ValueError:
        ctype = resp.headers.get("Content-Type", "?")
        raise RwsError(
            f"{what}: malformed answer from the controller (not JSON, {ctype}, "
            f"{len(resp.content)} bytes)",
            resp.status_code,
        ) from None
    if not isinstance(doc, dict):
        raise RwsError(f"{what}: malformed answer from the controller (not an object)")
    return doc


def _short(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text.splitlines()[0][:120]
