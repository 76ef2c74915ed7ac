"""egm-sim's RWS 2.0, driven by a RobotWare 7 client written apart from this project.

rwswrap's ``RWS`` class (``requests``, Basic authentication, ``application/hal+json;v=2.0``,
the RWS 2.0 action paths) talks to egm-sim's HTTPS server on 127.0.0.1: motors, mastership,
PP to main, a RAPID start that starts every active task (both YuMi arms) and the EGM stream,
the execution state, a stop. The parts rwswrap has no call for (operating mode, the event
log, the tasks, per-domain mastership) are plain ``httpx`` requests written from ABB's
published RWS 2.0 endpoint list, not through egm-dmp's own client.
"""

from __future__ import annotations

import collections.abc
import contextlib
import io
import warnings

import httpx
import pytest
from egm_peer import EgmPeer
from rws_controller import drain as _drain
from rws_controller import simulated_controller
from rwswrap.RWS import RWS

from sim_server.rws import CODE_MASTERSHIP_HELD, Controller, RwsServer

HAL = {"Accept": "application/hal+json;v=2.0"}


@pytest.fixture
def rig() -> collections.abc.Iterator[tuple[EgmPeer, Controller, RwsServer]]:
    with simulated_controller(version=2) as parts, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # requests with verify=False: the self-signed cert
        yield parts


def _client(server: RwsServer) -> RWS:
    return RWS(server.url, username="Default User", password="robotics", task="T_ROB_L")


def _quietly(call: collections.abc.Callable[[], object]) -> object:
    """rwswrap prints what it thinks of some answers; keep the test's output clean."""
    with contextlib.redirect_stdout(io.StringIO()):
        return call()


def test_rwswrap_starts_and_stops_rapid_and_the_egm_stream(
    rig: tuple[EgmPeer, Controller, RwsServer],
) -> None:
    peer, controller, server = rig
    rws = _client(server)
    assert rws.toggle_motors(1).status_code == 204
    assert controller.ctrlstate == "motoron"
    assert rws.toggle_mastership(1).status_code == 204  # every domain at once
    assert rws.toggle_mastership(0).status_code == 204
    assert controller.mastership["edit"] == "" and controller.mastership["motion"] == ""
    assert not rws.is_running()
    started = _quietly(rws.start_RAPID)  # PP to main, then start with mastership=implicit
    assert getattr(started, "status_code", None) == 204
    assert rws.get_exec_state() == "running"
    assert controller.snapshot()["active"] == {"T_ROB_L": True, "T_ROB_R": True}
    assert peer.receive(2.0) is not None  # the EGM session started with RAPID
    assert rws.stop_RAPID().status_code == 204
    assert not rws.is_running()
    _drain(peer)
    assert peer.receive(0.3) is None  # and ended with it
    assert rws.toggle_motors(0).status_code == 204
    assert controller.ctrlstate == "motoroff"


def test_a_fault_seen_through_rwswrap_and_the_published_endpoints(
    rig: tuple[EgmPeer, Controller, RwsServer],
) -> None:
    peer, controller, server = rig
    rws = _client(server)
    rws.toggle_motors(1)
    _quietly(rws.start_RAPID)
    assert peer.receive(2.0) is not None
    controller.fault("supervision")
    assert rws.get_exec_state() == "stopped"
    with httpx.Client(
        base_url=server.url,
        auth=httpx.BasicAuth("Default User", "robotics"),
        verify=False,
        timeout=5.0,
        headers=HAL,
    ) as http:
        assert http.get("/rw/panel/opmode").json()["state"][0]["opmode"] == "AUTO"
        assert http.get("/rw/panel/ctrl-state").json()["state"][0]["ctrlstate"] == "motoron"
        tasks = {t["name"]: t for t in http.get("/rw/rapid/tasks").json()["state"]}
        assert {n: t["active"] for n, t in tasks.items()} == {"T_ROB_L": "On", "T_ROB_R": "On"}
        newest = http.get("/rw/elog/0").json()["state"]
        error = next(e for e in newest if e["msgtype"] == "3")
        assert (error["code"], error["title"]) == ("50204", "Motion supervision")
        seqnums = [int(e["_title"].rsplit("/", 1)[1]) for e in newest]
        assert seqnums == sorted(seqnums, reverse=True)  # newest first
        assert http.post("/rw/mastership/edit/request").status_code == 204
        assert http.post("/rw/mastership/edit/release").status_code == 204
    # The restart after the fault, as the supervisor does it: PP to main, start.
    assert getattr(_quietly(rws.start_RAPID), "status_code", None) == 204
    assert rws.is_running()
    assert peer.receive(2.0) is not None


def test_manual_mode_refuses_rwswrap_with_the_controllers_code() -> None:
    controller = Controller(opmode="MANR")
    with RwsServer(controller, ("127.0.0.1", 0), version=2) as server, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rws = _client(server)
        refused = rws.toggle_motors(1)
        assert refused.status_code == 403
        assert rws.toggle_mastership(1).json()["status"]["code"] == CODE_MASTERSHIP_HELD
        assert controller.ctrlstate == "motoroff"
        assert not rws.is_running()
