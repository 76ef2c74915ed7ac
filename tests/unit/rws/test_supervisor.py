"""The session supervisor against the simulated controller: RWS over real HTTP, the EGM
stream of a simulated arm, faults injected into the controller state machine."""

from __future__ import annotations

import collections.abc

import pytest
from egm_peer import EgmPeer
from rws_controller import drain, simulated_controller

from egm_dmp.rws import RwsClient
from egm_dmp.rws.supervisor import RestartPolicy, SessionSupervisor
from sim_server.rws import Controller

Rig = tuple[EgmPeer, Controller, RwsClient]


@pytest.fixture
def rig() -> collections.abc.Iterator[Rig]:
    with simulated_controller(seconds=60.0) as (peer, controller, server):
        client = RwsClient(server.url, timeout=2.0)
        try:
            yield peer, controller, client
        finally:
            client.close()


def _drain(peer: EgmPeer) -> None:
    drain(peer, 0.2)


def _no_sleep(seconds: float) -> None:
    del seconds


def test_start_fault_cause_restart(rig: Rig) -> None:
    peer, controller, client = rig
    sup = SessionSupervisor(client, RestartPolicy("on_error", backoff_s=0.0))
    assert sup.begin()
    assert sup.snapshot() == {"state": "running", "restarts": 0, "last_cause": None}
    assert controller.running and controller.ctrlstate == "motoron"
    assert peer.receive(2.0) is not None
    assert not sup.watch(), "nothing ended yet"
    controller.fault("supervision")
    _drain(peer)
    assert sup.watch()
    assert sup.snapshot() == {
        "state": "running",
        "restarts": 1,
        "last_cause": "50204 Motion supervision",
    }
    assert controller.running
    assert peer.receive(2.0) is not None, "the stream is back"
    assert all(h == "" for h in controller.mastership.values())


def test_policy_never_and_on_error_without_an_error(rig: Rig) -> None:
    _peer, controller, client = rig
    sup = SessionSupervisor(client, RestartPolicy("never"))
    assert sup.begin()
    controller.fault("collision")
    assert sup.watch()
    assert sup.state == "ended"
    assert sup.last_cause == "50204 Motion supervision"
    assert not controller.running
    sup = SessionSupervisor(client, RestartPolicy("on_error", backoff_s=0.0))
    assert sup.begin()
    controller.stop()  # stopped without an error (someone pressed stop)
    assert sup.watch()
    assert sup.state == "ended"
    assert sup.last_cause == "no error in the event log"


def test_at_most_n_restarts_in_the_window_with_backoff(rig: Rig) -> None:
    _peer, controller, client = rig
    waits: list[float] = []
    now = [0.0]
    sup = SessionSupervisor(
        client,
        RestartPolicy("always", max_restarts=2, window_s=60.0, backoff_s=0.5),
        clock=lambda: now[0],
        sleep=waits.append,
    )
    assert sup.begin()
    for _ in range(2):
        controller.fault("joint_range")
        assert sup.watch()
        assert sup.state == "running"
    controller.fault("joint_range")
    assert sup.watch()
    assert sup.state == "given_up"
    assert sup.restarts == 2
    assert waits == [0.5, 1.0]
    assert sup.last_cause == "50027 Joint Out of Range"
    now[0] = 61.0  # the window has passed: an operator restart is always possible
    assert sup.restart()


def test_manual_mode_is_refused_and_nothing_started(rig: Rig) -> None:
    _peer, controller, client = rig
    controller.opmode = "MANR"
    sup = SessionSupervisor(client, RestartPolicy(), sleep=_no_sleep)
    assert not sup.begin()
    assert sup.state == "refused"
    assert "turn the key switch on the controller to AUTO" in (sup.last_cause or "")
    assert not controller.running
    assert controller.ctrlstate == "motoroff"


def test_stop_stops_rapid(rig: Rig) -> None:
    peer, controller, client = rig
    sup = SessionSupervisor(client, RestartPolicy())
    assert sup.begin()
    assert peer.receive(2.0) is not None
    sup.stop()
    assert sup.state == "stopped"
    assert not controller.running


def test_bad_policies_are_refused() -> None:
    with pytest.raises(ValueError, match="restart must be"):
        RestartPolicy("sometimes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="backoff"):
        RestartPolicy(backoff_s=5.0, backoff_max_s=1.0)
