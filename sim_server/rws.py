"""Robot Web Services of the simulated controller: a real HTTP(S) server and a state machine.

:class:`Controller` is the state a dual-arm YuMi controller shows over RWS: operating mode,
controller state (motors), RAPID execution, the two motion tasks ``T_ROB_L``/``T_ROB_R``,
mastership per domain, IO signals and the event log. Starting RAPID switches the EGM stream
of every arm on (as a RAPID ``main`` that runs ``EGMRunJoint``); stopping RAPID or a fault
(:meth:`Controller.fault`) ends it, and a fault writes its event log entry.

:class:`RwsServer` serves the state as RWS 1.0 (HTTP, Digest authentication, JSON with
``?json=1``, XHTML otherwise, actions as ``POST ...?action=``) or as RWS 2.0 (HTTPS with a
self-signed certificate, Basic authentication, ``application/hal+json;v=2.0``, actions as
``POST .../start``). A wrong password gets 401; a refused action gets 400/403 with the
controller's code in the body, as a real controller answers.

The server runs in its own threads; it talks to the EGM channels only through their
thread-safe requests (:meth:`~sim_server.arm_channel.ArmChannel.set_rapid` and friends).
"""

from __future__ import annotations

import hashlib
import html
import json
import math
import os
import secrets
import ssl
import subprocess
import tempfile
import threading
import time
from base64 import b64decode
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Protocol
from urllib.parse import parse_qs, urlsplit

from egm_dmp.errors import ConfigError

__all__ = [
    "CODE_BAD_STATE",
    "CODE_MASTERSHIP_HELD",
    "FAULTS",
    "Controller",
    "FaultTimer",
    "RwsError",
    "RwsServer",
    "drive_channels",
    "split_fault_spec",
]

#: RWS 1.0's code for "held by someone else" (a mastership request refused).
CODE_MASTERSHIP_HELD = -1073445862
#: The code RobotWare 6 answers a RAPID start in the wrong state with.
CODE_BAD_STATE = -1073442809
#: The code of an operation refused in manual mode without remote privileges (simulated).
CODE_MANUAL_MODE = -1073445865

#: Fault kind -> (event log code, title). 50204 is ABB's motion supervision event (a
#: collision trips it too), 41822 the EGM "No data from the UdpUc device" event; 50027 for a
#: joint out of range is taken as ABB's number but not checked against a controller.
FAULTS: dict[str, tuple[int, str]] = {
    "supervision": (50204, "Motion supervision"),
    "collision": (50204, "Motion supervision"),
    "joint_range": (50027, "Joint Out of Range"),
    "egm_timeout": (41822, "No data from the UdpUc device"),
}

#: Event log entries the simulator writes besides the faults (ABB's numbers as far as known;
#: a client must cope with any code anyway).
_MOTORS_ON = (10011, "Motors ON state")
_MOTORS_OFF = (10010, "Motors OFF state")
_PROGRAM_STARTED = (10002, "Program pointer has been reset")
_RAPID_STARTED = (10052, "Regain start")
_RAPID_STOPPED = (10005, "Program stopped")

TASKS = ("T_ROB_L", "T_ROB_R")


class RwsError(Exception):
    """An action the controller refuses: HTTP status, RWS code and message."""

    def __init__(self, status: int, code: int, msg: str) -> None:
        super().__init__(msg)
        self.status = status
        self.code = code
        self.msg = msg


@dataclass
class _Entry:
    seqnum: int
    msgtype: int
    code: int
    title: str
    tstamp: str
    desc: str = ""


@dataclass
class Controller:
    """The controller state machine behind the RWS server (thread-safe).

    Args:
        opmode: ``"AUTO"`` or ``"MANR"`` (manual reduced speed: remote writes are refused).
        on_rapid: Called with True when RAPID starts, False when it stops (both arms'
            EGM streams follow it).
    """

    opmode: str = "AUTO"
    on_rapid: Callable[[bool], None] | None = None
    ctrlstate: str = "motoroff"
    running: bool = False
    cycle: str = "forever"
    pp_at_main: bool = True
    active: dict[str, bool] = field(default_factory=lambda: dict.fromkeys(TASKS, True))
    mastership: dict[str, str] = field(
        default_factory=lambda: {"cfg": "", "motion": "", "rapid": "", "edit": ""}
    )
    signals: dict[str, str] = field(
        default_factory=lambda: {"EGM_START_JOINT": "0", "EGM_STOP": "0", "OUTPUT_STATIONARY": "1"}
    )
    elog: list[_Entry] = field(default_factory=list)
    _lock: threading.RLock = field(default_factory=threading.RLock)

    # --- state changes ----------------------------------------------------------------

    def log(self, code: int, title: str, msgtype: int = 1, desc: str = "") -> None:
        """Append an event log entry (newest last internally; served newest first)."""
        with self._lock:
            seq = self.elog[-1].seqnum + 1 if self.elog else 1
            stamp = time.strftime("%Y-%m-%d T %H:%M:%S", time.gmtime())
            self.elog.append(_Entry(seq, msgtype, code, title, stamp, desc))
            del self.elog[:-200]

    def _check_master(self, domain: str, session: str) -> None:
        holder = self.mastership.get(domain, "")
        if holder and holder != session:
            raise RwsError(403, CODE_MASTERSHIP_HELD, f"{domain} mastership held by someone else")

    def _check_auto(self, what: str) -> None:
        if self.opmode != "AUTO":
            raise RwsError(
                403, CODE_MANUAL_MODE, f"{what} refused: operating mode {self.opmode}, not AUTO"
            )

    def set_motors(self, on: bool, session: str = "") -> None:
        with self._lock:
            self._check_auto("motors on" if on else "motors off")
            self._check_master("motion", session)
            if self.ctrlstate in ("emergencystop", "guardstop") and on:
                raise RwsError(400, CODE_BAD_STATE, f"motors on refused: {self.ctrlstate}")
            new = "motoron" if on else "motoroff"
            if new != self.ctrlstate:
                self.ctrlstate = new
                self.log(*(_MOTORS_ON if on else _MOTORS_OFF))
            if not on and self.running:
                self._stop_rapid()

    def emergency_stop(self) -> None:
        """An emergency stop: motors off, RAPID stopped, the stream ends (not over RWS)."""
        with self._lock:
            self.ctrlstate = "emergencystop"
            self.log(10013, "Emergency stop state", msgtype=3)
            if self.running:
                self._stop_rapid()

    def start(self, session: str = "") -> None:
        with self._lock:
            self._check_auto("RAPID start")
            self._check_master("rapid", session)
            if self.ctrlstate != "motoron":
                raise RwsError(400, CODE_BAD_STATE, "RAPID start refused: motors are off")
            if self.running:
                raise RwsError(400, CODE_BAD_STATE, "RAPID start refused: already running")
            if not any(self.active.values()):
                raise RwsError(400, CODE_BAD_STATE, "RAPID start refused: no task is active")
            self.running = True
            self.pp_at_main = False
            self.log(*_RAPID_STARTED)
        if self.on_rapid is not None:
            self.on_rapid(True)

    def _stop_rapid(self, notify: bool = True) -> None:
        self.running = False
        self.log(*_RAPID_STOPPED)
        if notify and self.on_rapid is not None:
            self.on_rapid(False)

    def stop(self, session: str = "") -> None:
        with self._lock:
            self._check_master("rapid", session)
            if self.running:
                self._stop_rapid()

    def resetpp(self, session: str = "") -> None:
        with self._lock:
            self._check_auto("PP to main")
            self._check_master("rapid", session)
            if self.running:
                raise RwsError(400, CODE_BAD_STATE, "PP to main refused: RAPID is running")
            self.pp_at_main = True
            self.log(*_PROGRAM_STARTED)

    def activate(self, task: str, on: bool, session: str = "") -> None:
        with self._lock:
            if task not in self.active:
                raise RwsError(404, -1073442800, f"no task {task}")
            self._check_master("rapid", session)
            if self.running:
                raise RwsError(400, CODE_BAD_STATE, "task change refused: RAPID is running")
            self.active[task] = on

    def request_mastership(self, domain: str, session: str) -> None:
        with self._lock:
            if domain not in self.mastership:
                raise RwsError(404, -1073442800, f"no mastership domain {domain}")
            if self.opmode != "AUTO":
                # In manual mode the FlexPendant holds mastership.
                raise RwsError(
                    403, CODE_MASTERSHIP_HELD, f"{domain} mastership held by the FlexPendant"
                )
            self._check_master(domain, session)
            self.mastership[domain] = session

    def release_mastership(self, domain: str, session: str) -> None:
        with self._lock:
            if self.mastership.get(domain) == session:
                self.mastership[domain] = ""

    def set_signal(self, name: str, value: str, session: str = "") -> None:
        with self._lock:
            if name not in self.signals:
                raise RwsError(404, -1073442800, f"no signal {name}")
            self.signals[name] = value

    def fault(self, kind: str) -> None:
        """A fault (``FAULTS``): RAPID stops, the stream ends, the event log says why."""
        code, title = FAULTS[kind]
        with self._lock:
            self.log(code, title, msgtype=3, desc=f"simulated {kind}")
            if self.running:
                self._stop_rapid()

    # --- views ------------------------------------------------------------------------

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {
                "opmode": self.opmode,
                "ctrlstate": self.ctrlstate,
                "running": self.running,
                "active": dict(self.active),
                "elog": list(self.elog),
            }


# --- HTTP ---------------------------------------------------------------------------------


def _self_signed(directory: str) -> tuple[str, str]:
    cert = os.path.join(directory, "rws.crt")
    key = os.path.join(directory, "rws.key")
    subprocess.run(
        [
            *("openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", key),
            *("-out", cert, "-days", "2", "-subj", "/CN=127.0.0.1"),
        ],
        check=True,
        capture_output=True,
        timeout=30,
    )
    return cert, key


class RwsServer:
    """Serve a :class:`Controller` over RWS 1.0 (``version=1``) or 2.0 (``version=2``).

    Args:
        controller: The state machine.
        address: ``(host, port)`` to bind (port 0: any free port).
        version: 1 (HTTP, Digest) or 2 (HTTPS, Basic).
        user, password: The one account the controller knows.
        delay: Seconds every answer waits (a slow controller), 0 by default.
    """

    REALM = "validusers@robapi.abb"

    def __init__(
        self,
        controller: Controller,
        address: tuple[str, int],
        *,
        version: int = 1,
        user: str = "Default User",
        password: str = "robotics",
        delay: float = 0.0,
    ) -> None:
        if version not in (1, 2):
            raise ValueError(f"RWS version must be 1 or 2, not {version}")
        self.controller = controller
        self.version = version
        self.user = user
        self.password = password
        self.delay = delay
        self.sessions: set[str] = set()
        self._nonces: set[str] = set()
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        outer = self

        class Handler(_Handler):
            server_ref = outer

        self._httpd = ThreadingHTTPServer(address, Handler)
        self._httpd.daemon_threads = True
        if version == 2:
            self._tmp = tempfile.TemporaryDirectory(prefix="egm-sim-rws-")
            cert, key = _self_signed(self._tmp.name)
            context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
            context.load_cert_chain(cert, key)
            self._httpd.socket = context.wrap_socket(self._httpd.socket, server_side=True)
        self._thread: threading.Thread | None = None

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._httpd.server_address[:2]
        return str(host), int(port)

    @property
    def url(self) -> str:
        host, port = self.address
        return f"{'https' if self.version == 2 else 'http'}://{host}:{port}"

    def start(self) -> None:
        self._thread = threading.Thread(
            target=self._httpd.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True
        )
        self._thread.start()

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        if self._thread is not None:
            self._thread.join(2.0)
        if self._tmp is not None:
            self._tmp.cleanup()

    def __enter__(self) -> RwsServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- authentication ---------------------------------------------------------------

    def new_nonce(self) -> str:
        nonce = secrets.token_hex(16)
        self._nonces.add(nonce)
        return nonce

    def check_digest(self, header: str, method: str) -> bool:
        fields = _parse_digest(header)
        if fields.get("username") != self.user or fields.get("nonce") not in self._nonces:
            return False

        def md5(text: str) -> str:
            return hashlib.md5(text.encode()).hexdigest()

        ha1 = md5(f"{self.user}:{fields.get('realm', '')}:{self.password}")
        ha2 = md5(f"{method}:{fields.get('uri', '')}")
        if fields.get("qop"):
            expected = md5(
                f"{ha1}:{fields['nonce']}:{fields.get('nc', '')}:{fields.get('cnonce', '')}:"
                f"{fields['qop']}:{ha2}"
            )
        else:
            expected = md5(f"{ha1}:{fields['nonce']}:{ha2}")
        return secrets.compare_digest(expected.encode(), fields.get("response", "").encode())

    def check_basic(self, header: str) -> bool:
        try:
            user, _, password = b64decode(header.split(" ", 1)[1]).decode().partition(":")
        except (ValueError, IndexError, UnicodeDecodeError):
            return False
        return user == self.user and secrets.compare_digest(
            password.encode(), self.password.encode()
        )


def _parse_digest(header: str) -> dict[str, str]:
    if not header.lower().startswith("digest "):
        return {}
    out: dict[str, str] = {}
    rest = header[7:]
    while rest:
        rest = rest.lstrip(" ,")
        key, eq, rest = rest.partition("=")
        if not eq:
            break
        if rest.startswith('"'):
            value, _, rest = rest[1:].partition('"')
        else:
            value, _, rest = rest.partition(",")
        out[key.strip()] = value.strip()
    return out


class _Handler(BaseHTTPRequestHandler):
    server_ref: RwsServer
    protocol_version = "HTTP/1.1"
    # The headers and the body leave in two writes: with Nagle's algorithm the body would
    # wait for the client's delayed ACK of the headers (40 ms on Linux) on every answer, a
    # stall of the simulator's own, not a controller's (``delay`` models a slow one).
    disable_nagle_algorithm = True

    def log_message(self, format: str, *args: Any) -> None:
        del format, args

    # --- plumbing ---------------------------------------------------------------------

    def do_GET(self) -> None:
        self._serve("GET")

    def do_POST(self) -> None:
        self._serve("POST")

    def _session(self) -> str | None:
        cookies = self.headers.get("Cookie", "")
        for part in cookies.split(";"):
            name, _, value = part.strip().partition("=")
            if name in ("-http-session-", "ABBCX") and value in self.server_ref.sessions:
                return value
        return None

    def _authenticate(self, method: str) -> tuple[str | None, bool]:
        """(session, new) or (None, False) after a 401 was sent."""
        srv = self.server_ref
        header = self.headers.get("Authorization", "")
        if header:
            ok = srv.check_digest(header, method) if srv.version == 1 else srv.check_basic(header)
            if ok:
                session = self._session()
                if session is not None:
                    return session, False
                session = secrets.token_hex(12)
                srv.sessions.add(session)
                return session, True
        else:
            session = self._session()
            if session is not None:
                return session, False
        self._drain()
        challenge = (
            f'Digest realm="{srv.REALM}", qop="auth", nonce="{srv.new_nonce()}", algorithm=MD5'
            if srv.version == 1
            else f'Basic realm="{srv.REALM}"'
        )
        self._send(401, b"", "text/plain", {"WWW-Authenticate": challenge})
        return None, False

    def _drain(self) -> bytes:
        length = int(self.headers.get("Content-Length") or 0)
        return self.rfile.read(length) if length > 0 else b""

    def _send(
        self,
        status: int,
        body: bytes,
        content_type: str,
        headers: dict[str, str] | None = None,
        cookies: str | None = None,
    ) -> None:
        self.send_response(status)
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        if cookies is not None:
            self.send_header("Set-Cookie", f"-http-session-={cookies}; Path=/")
            self.send_header("Set-Cookie", f"ABBCX={cookies}; Path=/")
        if status != 204:
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if status != 204 and body:
            self.wfile.write(body)

    def _serve(self, method: str) -> None:
        srv = self.server_ref
        if srv.delay > 0.0:
            time.sleep(srv.delay)
        session, new = self._authenticate(method)
        if session is None:
            return
        parts = urlsplit(self.path)
        query = {k: v[-1] for k, v in parse_qs(parts.query, keep_blank_values=True).items()}
        body = self._drain().decode("utf-8", "replace") if method == "POST" else ""
        form = {k: v[-1] for k, v in parse_qs(body, keep_blank_values=True).items()}
        path = "/" + "/".join(p for p in parts.path.split("/") if p)
        cookie = session if new else None
        try:
            if srv.version == 1:
                result = _route_v1(srv.controller, method, path, query, form, session)
            else:
                result = _route_v2(srv.controller, method, path, query, form, session)
        except RwsError as exc:
            self._error(exc.status, exc.code, exc.msg, query, cookie)
            return
        if path == "/logout":
            srv.sessions.discard(session)
        if result is None:
            self._send(204, b"", "", cookies=cookie)
        elif isinstance(result, str):
            self._error(404, -1073442800, f"no resource {path}", query, cookie)
        else:
            self._state(result, query, cookie)

    def _wants_json(self, query: dict[str, str]) -> bool:
        if self.server_ref.version == 2:
            return "json" in self.headers.get("Accept", "")
        return query.get("json") == "1"

    def _state(
        self, states: list[dict[str, str]], query: dict[str, str], cookie: str | None
    ) -> None:
        srv = self.server_ref
        if self._wants_json(query):
            if srv.version == 1:
                doc: dict[str, Any] = {"_links": {"base": {"href": srv.url + "/"}}}
                doc["_embedded"] = {"_state": states}
                ctype = "application/json"
            else:
                doc = {"_links": {"base": {"href": srv.url + "/"}}, "state": states}
                ctype = "application/hal+json;v=2.0"
            self._send(200, json.dumps(doc).encode(), ctype, cookies=cookie)
        else:
            items = []
            for st in states:
                spans = "".join(
                    f'<span class="{html.escape(k)}">{html.escape(str(v))}</span>'
                    for k, v in st.items()
                    if not k.startswith("_")
                )
                items.append(
                    f'<li class="{html.escape(st["_type"])}" title="{html.escape(st["_title"])}">'
                    f"{spans}</li>"
                )
            page = (
                '<?xml version="1.0" encoding="utf-8"?><html xmlns="http://www.w3.org/1999/xhtml">'
                f'<body><div class="state"><ul>{"".join(items)}</ul></div></body></html>'
            )
            ctype = "application/xhtml+xml" + (";v=2.0" if srv.version == 2 else "")
            self._send(200, page.encode(), ctype, cookies=cookie)

    def _error(
        self, status: int, code: int, msg: str, query: dict[str, str], cookie: str | None
    ) -> None:
        srv = self.server_ref
        err = {"code": code, "msg": msg}
        if srv.version == 1:
            doc: dict[str, Any] = {"_embedded": {"status": err, "_state": []}}
            ctype = "application/json"
        else:
            doc = {"status": err}
            ctype = "application/hal+json;v=2.0"
        self._send(status, json.dumps(doc).encode(), ctype, cookies=cookie)


# --- routes ---------------------------------------------------------------------------------

Route = list[dict[str, str]] | str | None


def _ctrlstate(c: Controller) -> list[dict[str, str]]:
    return [{"_type": "pnl-ctrlstate", "_title": "ctrlstate", "ctrlstate": c.ctrlstate}]


def _opmode(c: Controller) -> list[dict[str, str]]:
    return [{"_type": "pnl-opmode", "_title": "opmode", "opmode": c.opmode}]


def _execution(c: Controller) -> list[dict[str, str]]:
    state = "running" if c.running else "stopped"
    return [
        {"_type": "rap-execution", "_title": "execution", "ctrlexecstate": state, "cycle": c.cycle}
    ]


def _tasks(c: Controller) -> list[dict[str, str]]:
    return [
        {
            "_type": "rap-task-li",
            "_title": name,
            "name": name,
            "type": "norm",
            "taskstate": "linked",
            "excstate": ("star" if c.running else "read") if on else "stop",
            "active": "On" if on else "Off",
            "motiontask": "TRUE",
        }
        for name, on in c.active.items()
    ]


def _signal(c: Controller, name: str, title: str) -> list[dict[str, str]]:
    if name not in c.signals:
        raise RwsError(404, -1073442800, f"no signal {name}")
    return [
        {
            "_type": "ios-signal",
            "_title": title,
            "name": name,
            "type": "DI",
            "lvalue": c.signals[name],
            "lstate": "not simulated",
        }
    ]


def _elog(c: Controller, domain: str) -> list[dict[str, str]]:
    with c._lock:
        entries = list(reversed(c.elog))
    return [
        {
            "_type": "elog-message-li",
            "_title": f"/rw/elog/{domain}/{e.seqnum}",
            "msgtype": str(e.msgtype),
            "code": str(e.code),
            "tstamp": e.tstamp,
            "title": e.title,
            "desc": e.desc,
            "conseqs": "",
            "causes": "",
            "actions": "",
            "argc": "0",
        }
        for e in entries
    ]


def _mastership(c: Controller, domain: str, session: str) -> list[dict[str, str]]:
    who = "remote" if c.mastership.get(domain, "") else "nomaster"
    if c.opmode != "AUTO":
        who = "local"
    return [{"_type": "msh-domain", "_title": domain, "mastership": who}]


def _route_common(c: Controller, method: str, path: str) -> Route:
    if method == "GET":
        if path == "/rw/panel/opmode":
            return _opmode(c)
        if path == "/rw/rapid/execution":
            return _execution(c)
        if path == "/rw/rapid/tasks":
            return _tasks(c)
        if path.startswith("/rw/elog/"):
            return _elog(c, path.split("/")[3])
        if path == "/logout":
            return []
    return "404"


def _route_v1(
    c: Controller, method: str, path: str, q: dict[str, str], f: dict[str, str], session: str
) -> Route:
    action = q.get("action")
    segs = path.split("/")
    if method == "GET" and path == "/rw/panel/ctrlstate":
        return _ctrlstate(c)
    if method == "GET" and path.startswith("/rw/iosystem/signals/"):
        return _signal(c, segs[-1], "/".join(segs[4:]))
    if method == "GET" and path.startswith("/rw/mastership/"):
        return _mastership(c, segs[3], session)
    if method == "POST":
        if path == "/rw/panel/ctrlstate" and action == "setctrlstate":
            c.set_motors(f.get("ctrl-state") == "motoron", session)
            return None
        if path == "/rw/rapid/execution":
            if action == "start":
                for key in ("regain", "execmode", "cycle", "condition", "stopatbp", "alltaskbytsp"):
                    if key not in f:
                        raise RwsError(400, -1073445859, f"missing field {key}")
                c.start(session)
                return None
            if action == "stop":
                c.stop(session)
                return None
            if action == "resetpp":
                c.resetpp(session)
                return None
        if path.startswith("/rw/rapid/tasks/") and action in ("activate", "deactivate"):
            c.activate(segs[4], action == "activate", session)
            return None
        if path.startswith("/rw/iosystem/signals/") and action == "set":
            c.set_signal(segs[-1], f.get("lvalue", ""), session)
            return None
        if path.startswith("/rw/mastership/") and action in ("request", "release"):
            if action == "request":
                c.request_mastership(segs[3], session)
            else:
                c.release_mastership(segs[3], session)
            return None
    return _route_common(c, method, path)


def _route_v2(
    c: Controller, method: str, path: str, q: dict[str, str], f: dict[str, str], session: str
) -> Route:
    segs = path.split("/")
    if method == "GET" and path == "/rw/panel/ctrl-state":
        return _ctrlstate(c)
    if method == "GET" and path.startswith("/rw/iosystem/signals/"):
        return _signal(c, segs[-1], "/".join(segs[4:]))
    if method == "GET" and path.startswith("/rw/mastership/"):
        return _mastership(c, segs[3], session)
    if method == "POST":
        implicit = q.get("mastership") == "implicit"
        if path == "/rw/panel/ctrl-state":
            c.set_motors(f.get("ctrl-state") == "motoron", session)
            return None
        if path.startswith("/rw/rapid/execution/"):
            op = segs[-1]
            if op in ("start", "stop", "resetpp"):
                holder = "" if implicit else session
                if op == "start":
                    c.start(holder or session)
                elif op == "stop":
                    c.stop(holder or session)
                else:
                    c.resetpp(holder or session)
                return None
        if path in ("/rw/rapid/tasks/activate", "/rw/rapid/tasks/deactivate"):
            c.activate(f.get("task", ""), segs[-1] == "activate", session)
            return None
        if path.startswith("/rw/iosystem/signals/") and segs[-1] == "set-value":
            c.set_signal(segs[-2], f.get("lvalue", ""), session)
            return None
        if path in ("/rw/mastership/request", "/rw/mastership/release"):
            # Every domain at once (what rwswrap, a RobotWare 7 client, sends); unverified
            # on a controller beyond that client.
            for domain in _V2_DOMAINS:
                if segs[-1] == "request":
                    c.request_mastership(domain, session)
                else:
                    c.release_mastership(domain, session)
            return None
        if path.startswith("/rw/mastership/") and segs[-1] in ("request", "release"):
            if segs[-1] == "request":
                c.request_mastership(segs[3], session)
            else:
                c.release_mastership(segs[3], session)
            return None
    return _route_common(c, method, path)


#: The mastership domains of RWS 2.0.
_V2_DOMAINS = ("edit", "motion")


# --- glue to the simulator ------------------------------------------------------------------


class _Channel(Protocol):
    def set_motors(self, on: bool) -> None: ...
    def set_rapid(self, running: bool) -> None: ...
    def start_session(self) -> None: ...
    def end_session(self, reason: str = "api") -> None: ...


def drive_channels(channels: Sequence[_Channel]) -> Callable[[bool], None]:
    """The :attr:`Controller.on_rapid` that starts and ends every arm's EGM session."""

    def on_rapid(running: bool) -> None:
        for ch in channels:
            if running:
                ch.set_motors(True)
                ch.set_rapid(True)
                ch.start_session()
            else:
                ch.set_rapid(False)
                ch.end_session("rapid_stopped")

    return on_rapid


def split_fault_spec(spec: str) -> tuple[str, list[tuple[str, float]]]:
    """Take the controller faults (``supervision@T``, ...) out of a ``--faults`` spec.

    Returns the rest of the spec (for the datagram faults) and ``(kind, T)`` pairs, ``T`` in
    seconds of simulated time since the start.

    Raises:
        ConfigError: An unknown kind or a bad time.
    """
    rest: list[str] = []
    faults: list[tuple[str, float]] = []
    for item in (part.strip() for part in spec.split(",")):
        if "@" not in item:
            if item:
                rest.append(item)
            continue
        kind, _, when = item.partition("@")
        if kind not in FAULTS:
            raise ConfigError(
                "faults", item, f"unknown controller fault; known: {', '.join(FAULTS)}"
            )
        try:
            t = float(when)
        except ValueError:
            raise ConfigError("faults", item, "the time after @ must be seconds") from None
        if not (math.isfinite(t) and t >= 0.0):
            raise ConfigError("faults", item, "the time after @ must be finite and >= 0")
        faults.append((kind, t))
    return ",".join(rest), sorted(faults, key=lambda f: f[1])


class FaultTimer:
    """Fire controller faults at simulated times (a daemon thread polling every 5 ms)."""

    def __init__(
        self, controller: Controller, clock: Callable[[], float], faults: list[tuple[str, float]]
    ) -> None:
        self._controller = controller
        self._clock = clock
        self._faults = list(faults)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="egm-sim-faults", daemon=True)

    def start(self) -> None:
        if self._faults:
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(1.0)

    def _run(self) -> None:
        while self._faults and not self._stop.wait(0.005):
            if self._clock() >= self._faults[0][1]:
                kind, _ = self._faults.pop(0)
                self._controller.fault(kind)
