"""Both YuMi arms at once: two EGM channels, two sockets, two sensor ports."""

from __future__ import annotations

import threading

import numpy as np
from egm_peer import EgmPeer, angle_deg, chain_joints

from egm_dmp.egm import egm_pb2
from egm_dmp.robot.kinematics import HOME_CONFIGURATION
from sim_server import ArmConfig, SimConfig, SimRobot


def test_two_arms_stream_on_their_own_ports_and_follow_their_own_references() -> None:
    right, left = EgmPeer(), EgmPeer()
    offsets = {"right": np.radians(3.0), "left": np.radians(-3.0)}
    cfg = SimConfig(
        arms=(
            ArmConfig("right", right.address, local_host="127.0.0.1"),
            ArmConfig("left", left.address, local_host="127.0.0.1"),
        ),
        lockstep=True,
        reply_timeout=0.5,
    )
    results: dict[str, list[egm_pb2.EgmRobot]] = {}

    def serve(name: str, peer: EgmPeer) -> None:
        first = peer.receive(2.0)
        assert first is not None
        target = chain_joints(first) + offsets[name]
        peer.send(target)
        results[name] = [first, *peer.serve(lambda m: target, count=400)]

    threads = [
        threading.Thread(target=serve, args=("right", right)),
        threading.Thread(target=serve, args=("left", left)),
    ]
    with SimRobot(cfg) as sim:
        for t in threads:
            t.start()
        sim.start_background(lockstep_ticks=400)
        for t in threads:
            t.join(20.0)
        sim.stop()
        assert sim.channel("right").local_address != sim.channel("left").local_address
        assert right.robot == sim.channel("right").local_address
        assert left.robot == sim.channel("left").local_address
    right.close()
    left.close()
    for name in ("right", "left"):
        msgs = results[name]
        assert len(msgs) == 401
        home = np.asarray(HOME_CONFIGURATION[name])
        assert angle_deg(chain_joints(msgs[0]), home) < 1e-9
        assert angle_deg(chain_joints(msgs[-1]), home + offsets[name]) < 0.1
    # Mirror-image arms: tool0 is on the right (y < 0) for the right arm, left for the left.
    assert results["right"][0].feedBack.cartesian.pos.y < 0.0
    assert results["left"][0].feedBack.cartesian.pos.y > 0.0
