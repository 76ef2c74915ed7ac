"""A simulated controller for RWS tests: egm-sim's RWS server on 127.0.0.1 in front of the
controller state machine, and one simulated arm whose EGM stream follows RAPID (to an
:class:`~egm_peer.EgmPeer`)."""

from __future__ import annotations

import collections.abc
import contextlib

from egm_peer import EgmPeer

from sim_server import ArmConfig, SessionConfig, SimConfig, SimRobot
from sim_server.rws import Controller, RwsServer, drive_channels


@contextlib.contextmanager
def simulated_controller(
    *, version: int = 1, seconds: float = 30.0
) -> collections.abc.Iterator[tuple[EgmPeer, Controller, RwsServer]]:
    """The peer that receives the right arm's stream, the controller, its RWS server
    (``version`` 1 or 2); the arm runs for at most ``seconds`` of real time."""
    peer = EgmPeer()
    cfg = SimConfig(
        arms=(ArmConfig("right", peer.address, local_host="127.0.0.1"),),
        session=SessionConfig(comm_timeout=30.0, auto_start=False),
    )
    sim = SimRobot(cfg)
    controller = Controller(on_rapid=drive_channels([sim.channel("right")]))
    server = RwsServer(controller, ("127.0.0.1", 0), version=version)
    server.start()
    sim.start_background(seconds=seconds)
    try:
        yield peer, controller, server
    finally:
        server.close()
        sim.close()
        peer.close()


def drain(peer: EgmPeer, quiet: float = 0.3) -> int:
    """Receive until ``quiet`` seconds pass without a message; the count received."""
    n = 0
    while peer.receive(quiet) is not None:
        n += 1
    return n
