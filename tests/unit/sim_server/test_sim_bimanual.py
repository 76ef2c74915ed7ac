"""The ``bimanual`` scenario: both arms on their own EGM channels, one push on the left arm."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from egm_peer import EgmPeer, chain_joints

from egm_dmp.config import DaemonConfig
from egm_dmp.egm import egm_pb2
from sim_server import SCENARIOS, SimRobot
from sim_server.cli import build_config, main, parse_args
from sim_server.contact import wrench_at
from sim_server.scenarios import BIMANUAL_PUSH

pytestmark = pytest.mark.timeout(120)

#: The movement the scenario is timed for: 4 s after the daemon's initial hold.
MOVE_START = DaemonConfig().hold_before_start
MOVE_END = MOVE_START + 4.0


def test_the_push_is_on_the_left_arm_in_the_middle_of_the_movement() -> None:
    scenario = SCENARIOS["bimanual"]
    assert scenario.wrenches == (BIMANUAL_PUSH,)
    push = BIMANUAL_PUSH
    assert push.arm == "left" and push.time_base == "session"
    assert push.duration == pytest.approx(1.0)
    assert push.start > MOVE_START and push.start + push.duration < MOVE_END  # type: ignore[operator]
    middle = push.start + 0.5 * push.duration  # type: ignore[operator]
    assert middle == pytest.approx(0.5 * (MOVE_START + MOVE_END), abs=0.05)
    for t in np.arange(0.0, 8.0, 0.01):
        assert not np.any(wrench_at(scenario.wrenches, "right", t, t))
    left = wrench_at(scenario.wrenches, "left", middle, middle)
    assert left == pytest.approx([-15.0, 0, 0, 0, 0, 0])


def test_listed_by_list_scenarios(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--list-scenarios"]) == 0
    assert any(line.startswith("bimanual ") for line in capsys.readouterr().out.splitlines())


def test_two_channels_from_the_command_line_and_only_the_left_arm_is_pushed() -> None:
    right, left = EgmPeer(), EgmPeer()
    args = parse_args(
        [
            "--sensor-right", f"127.0.0.1:{right.address[1]}",
            "--sensor-left", f"127.0.0.1:{left.address[1]}",
            "--scenario", "bimanual", "--lockstep", "--reply-timeout", "0.5",
        ]
    )  # fmt: skip
    config = build_config(args)
    assert [a.arm for a in config.arms] == ["right", "left"]
    ticks = 700  # 2.8 s: through the push
    results: dict[str, list[egm_pb2.EgmRobot]] = {}

    def hold(name: str, peer: EgmPeer) -> None:
        first = peer.receive(5.0)
        assert first is not None
        q0 = chain_joints(first)
        peer.send(q0)
        results[name] = [first, *peer.serve(lambda m: q0, count=ticks, timeout=5.0)]

    with SimRobot(config) as sim:
        threads = [
            threading.Thread(target=hold, args=("right", right)),
            threading.Thread(target=hold, args=("left", left)),
        ]
        for thread in threads:
            thread.start()
        sim.start_background(lockstep_ticks=ticks)
        for thread in threads:
            thread.join(30.0)
        sim.stop()
        assert sim.channel("right").local_address != sim.channel("left").local_address
    right.close()
    left.close()
    for name in ("right", "left"):
        assert len(results[name]) == ticks + 1
    assert (
        results["right"][0].feedBack.cartesian.pos.y
        < 0.0
        < (results["left"][0].feedBack.cartesian.pos.y)
    )
    # During the push the left arm gave way a little (the servo holds it), the right not.

    def travel(msgs: list[egm_pb2.EgmRobot]) -> float:
        p = np.array([[m.feedBack.cartesian.pos.x, m.feedBack.cartesian.pos.y] for m in msgs])
        return float(np.max(np.linalg.norm(p - p[0], axis=1)))  # [mm]

    assert travel(results["right"]) < 0.01
    assert travel(results["left"]) > 0.1
    # torqueRef of the held left arm carries the push; the right arm's does not change.
    peak = round(0.5 * (BIMANUAL_PUSH.start + 2.7) / 0.004)
    tau = {
        name: np.array([list(msgs[k].torqueRef.joints) for k in (0, peak)])
        for name, msgs in results.items()
    }
    assert np.max(np.abs(tau["left"][1] - tau["left"][0])) > 0.5
    assert np.max(np.abs(tau["right"][1] - tau["right"][0])) < 0.05
