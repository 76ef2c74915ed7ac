"""The RWS client against the simulated controller (RWS 1.0 and 2.0) and a hostile server.

Every server here is a real HTTP server on 127.0.0.1; nothing of the client is replaced.
"""

from __future__ import annotations

import collections.abc
import json
import logging
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import ClassVar

import pytest

from egm_dmp.rws import RwsClient, RwsError
from sim_server.rws import Controller, RwsServer

PASSWORD = "pa55-Wörd"


@pytest.fixture(params=[1, 2], ids=["rws1", "rws2"])
def controller(
    request: pytest.FixtureRequest,
) -> collections.abc.Iterator[tuple[Controller, RwsServer]]:
    c = Controller()
    with RwsServer(c, ("127.0.0.1", 0), version=request.param, password=PASSWORD) as server:
        yield c, server


def _client(server: RwsServer, **kw: object) -> RwsClient:
    return RwsClient(server.url, password=PASSWORD, timeout=5.0, **kw)  # type: ignore[arg-type]


def test_the_operator_sequence_on_both_versions(controller: tuple[Controller, RwsServer]) -> None:
    c, server = controller
    with _client(server) as rws:
        assert rws.version == server.version  # detected from the scheme
        st = rws.status()
        assert (st.opmode, st.ctrlstate, st.execution) == ("AUTO", "motoroff", "stopped")
        assert [t.name for t in st.tasks] == ["T_ROB_L", "T_ROB_R"]
        with pytest.raises(RwsError, match="motors are off"):
            rws.start()
        rws.motors(True)
        rws.pp_to_main()
        rws.start()
        assert rws.execution() == "running"
        assert c.running
        assert all(t.excstate == "star" for t in rws.task_states())
        with pytest.raises(RwsError, match="already running"):
            rws.start()
        with pytest.raises(RwsError, match="stop it first"):
            rws.pp_to_main()
        rws.set_signal("EGM_START_JOINT", "1")
        assert rws.signal("EGM_START_JOINT") == "1"
        rws.stop()
        assert rws.execution() == "stopped"
        log = rws.elog(limit=3)
        assert [e.code for e in log] == [10005, 10052, 10002]  # newest first
        assert log[0].seqnum > log[1].seqnum > log[2].seqnum
    assert all(holder == "" for holder in c.mastership.values()), "mastership released"


def test_a_deactivated_task_is_reported_never_changed(
    controller: tuple[Controller, RwsServer],
) -> None:
    c, server = controller
    c.active["T_ROB_R"] = False
    with _client(server) as rws:
        rws.motors(True)
        with pytest.raises(RwsError, match="T_ROB_R is deactivated"):
            rws.start()
    assert c.active == {"T_ROB_L": True, "T_ROB_R": False}
    assert not c.running


def test_an_unknown_task_is_refused(controller: tuple[Controller, RwsServer]) -> None:
    c, server = controller
    with _client(server, tasks=["T_ROB1"]) as rws:
        rws.motors(True)
        with pytest.raises(RwsError, match="no task T_ROB1"):
            rws.start()
    assert not c.running


def test_mastership_held_elsewhere_is_one_line_that_says_what_to_do(
    controller: tuple[Controller, RwsServer],
) -> None:
    c, server = controller
    c.ctrlstate = "motoron"
    c.mastership["rapid"] = c.mastership["edit"] = "pendant"
    with _client(server) as rws, pytest.raises(RwsError) as info:
        rws.start()
    text = str(info.value)
    assert "mastership is held by someone else" in text
    assert "release it" in text
    assert "\n" not in text
    assert not c.running
    assert c.mastership["rapid"] == "pendant", "someone else's mastership is not released"


def test_manual_mode_is_refused_before_anything_is_sent(
    controller: tuple[Controller, RwsServer],
) -> None:
    c, server = controller
    c.opmode = "MANR"
    with _client(server) as rws:
        for action in (rws.start, rws.pp_to_main, lambda: rws.motors(True)):
            with pytest.raises(RwsError, match=r"manual mode \(MANR\).*to AUTO"):
                action()
    assert c.ctrlstate == "motoroff"
    assert not c.running


def test_an_emergency_stop_tells_the_operator_to_reset_it(
    controller: tuple[Controller, RwsServer],
) -> None:
    c, server = controller
    c.emergency_stop()
    with _client(server) as rws, pytest.raises(RwsError, match="emergencystop: release"):
        rws.motors(True)


def test_a_wrong_password_is_a_401_without_the_password(
    controller: tuple[Controller, RwsServer], caplog: pytest.LogCaptureFixture
) -> None:
    _, server = controller
    caplog.set_level(logging.DEBUG)
    wrong = "not-the-" + PASSWORD
    client = RwsClient(server.url, password=wrong, timeout=5.0)
    with client, pytest.raises(RwsError) as info:
        client.opmode()
    assert info.value.status == 401
    assert "password" in str(info.value)
    for text in (str(info.value), repr(client), caplog.text):
        assert wrong not in text
        assert PASSWORD not in text


def test_an_unreachable_controller_fails_at_once() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nobody listens there
    t0 = time.monotonic()
    with (
        RwsClient(f"http://127.0.0.1:{port}", timeout=1.0) as rws,
        pytest.raises(RwsError, match="unreachable"),
    ):
        rws.status()
    assert time.monotonic() - t0 < 2.0


def test_bad_urls_and_versions_are_usage_errors() -> None:
    with pytest.raises(ValueError, match="RWS URL"):
        RwsClient("ftp://robot")
    with pytest.raises(ValueError, match="version"):
        RwsClient("http://127.0.0.1", version=3)


# --- a hostile controller --------------------------------------------------------------


class _Hostile(BaseHTTPRequestHandler):
    """Answers by path: /500, /503 (then OK), /slow, /garbage, /truncated, /elog."""

    protocol_version = "HTTP/1.1"
    calls: ClassVar[collections.Counter[str]] = collections.Counter()

    def log_message(self, format: str, *args: object) -> None:
        del format, args

    def _json(self, status: int, doc: object) -> None:
        body = json.dumps(doc).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def do_GET(self) -> None:
        path = self.path.split("?")[0]
        key = "elog" if path.startswith("/rw/elog/") else path.split("/")[1]
        self.calls[key] += 1
        ok = {"_embedded": {"_state": [{"opmode": "AUTO", "ctrlexecstate": "stopped"}]}}
        if key == "500":
            self._json(500, {"_embedded": {"status": {"code": -1073442811, "msg": "internal"}}})
        elif key == "503":
            if self.calls[key] < 3:
                self._json(503, {})
            else:
                self._json(200, ok)
        elif key == "slow":
            time.sleep(5.0)
            self._json(200, ok)
        elif key == "garbage":
            body = b"\x00\xff<html>not json"
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)
        elif key == "truncated":
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", "400")
            self.end_headers()
            self.wfile.write(b'{"_embedded": {"_sta')
            self.wfile.flush()
            self.close_connection = True
        elif key == "noshape":
            self._json(200, [1, 2, 3])
        elif key == "elog":
            states = [
                {"_title": "/rw/elog/0/7", "msgtype": "3", "code": "99999", "title": "Unknown"},
                {"_title": "/rw/elog/0/9", "msgtype": "1", "code": "10011", "title": "Motors ON"},
                {"_title": "/rw/elog/0/8", "msgtype": "x", "code": "oops"},
            ]
            self._json(200, {"_embedded": {"_state": states}})
        else:
            self._json(404, {})


@pytest.fixture
def hostile() -> collections.abc.Iterator[str]:
    _Hostile.calls = collections.Counter()
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Hostile)
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05})
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5.0)


def _get(url: str, path: str, **kw: object) -> list[dict[str, object]]:
    with RwsClient(url, **kw) as rws:  # type: ignore[arg-type]
        return rws._call("GET", path, "probe")


def test_http_500_is_a_clear_error_with_the_code(hostile: str) -> None:
    with pytest.raises(RwsError, match=r"controller error \(HTTP 500, code -1073442811"):
        _get(hostile, "/500")
    assert _Hostile.calls["500"] == 1, "a 500 is not retried"


def test_http_503_is_retried_and_counted(hostile: str, caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)
    with RwsClient(hostile, attempts=3) as rws:
        assert rws._call("GET", "/503", "probe")[0]["opmode"] == "AUTO"
        assert rws.retries == 2
    assert caplog.text.count("HTTP 503") == 2
    with RwsClient(hostile, attempts=1) as rws, pytest.raises(RwsError, match="503"):
        _Hostile.calls["503"] = 0
        rws._call("GET", "/503", "probe")


def test_a_slow_answer_times_out_within_the_budget(hostile: str) -> None:
    t0 = time.monotonic()
    with RwsClient(hostile, timeout=0.3, attempts=2) as rws:
        with pytest.raises(RwsError, match=r"no answer within 0\.3 s, 2 attempts"):
            rws._call("GET", "/slow", "probe")
        assert rws.retries == 1
    assert time.monotonic() - t0 < 2.5


@pytest.mark.parametrize("path", ["/garbage", "/noshape"])
def test_garbage_bodies_are_malformed_answers(hostile: str, path: str) -> None:
    with pytest.raises(RwsError, match="malformed answer"):
        _get(hostile, path)


def test_a_truncated_body_is_retried_then_an_error(hostile: str) -> None:
    with pytest.raises(RwsError, match=r"connection dropped|malformed"):
        _get(hostile, "/truncated", attempts=2, timeout=1.0)


def test_unknown_event_codes_are_kept_and_bad_entries_skipped(
    hostile: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.WARNING)
    with RwsClient(hostile) as rws:
        log = rws.elog(domain=0)
    assert [(e.seqnum, e.code, e.severity) for e in log] == [
        (9, 10011, "info"),
        (7, 99999, "error"),
    ]
    assert "skipped an entry" in caplog.text
