"""egm-sim's Robot Web Services, driven by a client written apart from this project.

abb-robot-client's ``RWS`` class (RWS 1.0, ``requests`` with Digest authentication) talks to
a real HTTP server on 127.0.0.1 in front of the controller state machine; the EGM stream of
a simulated arm must follow RAPID as a controller's ``EGMRunJoint`` would.
"""

from __future__ import annotations

import collections.abc

import httpx
import pytest
from abb_robot_client.rws import RWS, ABBException
from egm_peer import EgmPeer
from rws_controller import drain as _drain
from rws_controller import simulated_controller

from egm_dmp.egm import egm_pb2
from sim_server.rws import (
    CODE_MASTERSHIP_HELD,
    Controller,
    RwsServer,
    split_fault_spec,
)

YUMI_TASKS = ["T_ROB_L", "T_ROB_R"]


@pytest.fixture
def rig() -> collections.abc.Iterator[tuple[EgmPeer, Controller, RwsServer]]:
    with simulated_controller() as parts:
        yield parts


def test_abb_robot_client_starts_and_stops_rapid_and_the_egm_stream(
    rig: tuple[EgmPeer, Controller, RwsServer],
) -> None:
    peer, _controller, server = rig
    assert peer.receive(0.3) is None, "no EGM stream before RAPID runs"
    rws = RWS(server.url)
    assert rws.get_operation_mode() == "AUTO"
    assert rws.get_controller_state() == "motoroff"
    with pytest.raises(ABBException):
        rws.start(cycle="forever", tasks=YUMI_TASKS)  # motors off
    rws.set_controller_state("motoron")
    assert rws.get_controller_state() == "motoron"
    rws.resetpp()
    rws.start(cycle="forever", tasks=YUMI_TASKS)
    assert rws.get_execution_state().ctrlexecstate == "running"
    tasks = rws.get_tasks()
    assert sorted(tasks) == YUMI_TASKS
    assert all(t.active and t.motiontask for t in tasks.values())
    msg = peer.receive(2.0)
    assert msg is not None, "RAPID start starts the EGM stream"
    assert msg.mciState.state == egm_pb2.EgmMCIState.MCI_RUNNING
    with pytest.raises(ABBException):
        rws.resetpp()  # RAPID is running

    rws.set_digital_io("EGM_STOP", 1)
    assert rws.get_digital_io("EGM_STOP") == 1
    rws.set_digital_io("EGM_STOP", 0)
    assert rws.get_digital_io("EGM_STOP") == 0

    rws.stop()
    assert rws.get_execution_state().ctrlexecstate == "stopped"
    _drain(peer)
    assert peer.receive(0.3) is None, "RAPID stop ends the EGM stream"
    codes = [e.code for e in rws.read_event_log()]
    assert codes[:3] == [10005, 10052, 10002], "newest first: stopped, started, PP to main"
    rws.logout()


def test_a_supervision_fault_stops_rapid_and_the_stream_and_is_logged(
    rig: tuple[EgmPeer, Controller, RwsServer],
) -> None:
    peer, controller, server = rig
    rws = RWS(server.url)
    rws.set_controller_state("motoron")
    rws.start(cycle="forever", tasks=YUMI_TASKS)
    assert peer.receive(2.0) is not None
    controller.fault("supervision")
    assert rws.get_execution_state().ctrlexecstate == "stopped"
    _drain(peer)
    assert peer.receive(0.3) is None
    errors = [e for e in rws.read_event_log() if e.msgtype == 3]
    assert errors[0].code == 50204
    assert errors[0].title == "Motion supervision"
    # A new start after the fault brings the stream back (seqno from 0).
    rws.resetpp()
    rws.start(cycle="forever", tasks=YUMI_TASKS)
    msg = peer.receive(2.0)
    assert msg is not None
    assert msg.header.seqno < 5


def test_manual_mode_refuses_remote_start_with_the_mastership_code() -> None:
    controller = Controller(opmode="MANR")
    with RwsServer(controller, ("127.0.0.1", 0)) as server:
        rws = RWS(server.url)
        assert rws.get_operation_mode() == "MANR"
        with pytest.raises(ABBException):
            rws.set_controller_state("motoron")
        resp = httpx.post(
            server.url + "/rw/mastership/rapid?action=request&json=1",
            auth=httpx.DigestAuth("Default User", "robotics"),
            timeout=2.0,
        )
        assert resp.status_code == 403
        assert resp.json()["_embedded"]["status"]["code"] == CODE_MASTERSHIP_HELD
    assert not controller.running


@pytest.mark.parametrize("version", [1, 2])
def test_a_wrong_password_gets_401(version: int) -> None:
    with RwsServer(Controller(), ("127.0.0.1", 0), version=version, password="s3cret") as server:
        auth: httpx.Auth = (
            httpx.DigestAuth("Default User", "robotics")
            if version == 1
            else httpx.BasicAuth("Default User", "robotics")
        )
        good: httpx.Auth = (
            httpx.DigestAuth("Default User", "s3cret")
            if version == 1
            else httpx.BasicAuth("Default User", "s3cret")
        )
        url = server.url + "/rw/panel/opmode?json=1"
        headers = {"Accept": "application/hal+json;v=2.0"}
        assert httpx.get(url, auth=auth, verify=False, timeout=5.0).status_code == 401
        ok = httpx.get(url, auth=good, verify=False, timeout=5.0, headers=headers)
        assert ok.status_code == 200
        assert "-http-session-" in ok.cookies


def test_rws_2_answers_hal_json_over_https() -> None:
    with RwsServer(Controller(), ("127.0.0.1", 0), version=2) as server:
        assert server.url.startswith("https://")
        with httpx.Client(
            base_url=server.url,
            auth=httpx.BasicAuth("Default User", "robotics"),
            verify=False,
            timeout=5.0,
            headers={"Accept": "application/hal+json;v=2.0"},
        ) as http:
            resp = http.get("/rw/panel/ctrl-state")
            assert resp.headers["Content-Type"] == "application/hal+json;v=2.0"
            assert resp.json()["state"][0]["ctrlstate"] == "motoroff"
            assert (
                http.post("/rw/panel/ctrl-state", data={"ctrl-state": "motoron"}).status_code == 204
            )
            wrong = http.post("/rw/rapid/execution?action=start")  # the RWS 1.0 form
            assert wrong.status_code == 404
            assert http.post("/rw/rapid/execution/resetpp?mastership=implicit").status_code == 204


def test_controller_faults_are_split_from_the_datagram_faults() -> None:
    rest, faults = split_fault_spec("drop=0.1,collision@3.5,supervision@2")
    assert rest == "drop=0.1"
    assert faults == [("supervision", 2.0), ("collision", 3.5)]
    with pytest.raises(ValueError, match="unknown controller fault"):
        split_fault_spec("meltdown@1")
    with pytest.raises(ValueError, match="seconds"):
        split_fault_spec("supervision@soon")
