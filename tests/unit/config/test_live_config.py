"""The live view's configuration and the link transforms it draws the robot with."""

from __future__ import annotations

import numpy as np
import pytest

from egm_dmp.commands.run import build_config, register
from egm_dmp.config import DEFAULT_LIVE_ADDRESS, load_config
from egm_dmp.dmp import quaternion as quat
from egm_dmp.errors import ConfigError
from egm_dmp.robot.kinematics import HOME_CONFIGURATION, ArmModel


def test_the_live_view_is_off_unless_configured() -> None:
    assert load_config().live.address == ""


@pytest.mark.parametrize(
    ("address", "host", "port"),
    [("9000", "127.0.0.1", 9000), ("127.0.0.2:0", "127.0.0.2", 0), ("localhost:1", "localhost", 1)],
)
def test_loopback_addresses_are_accepted(address: str, host: str, port: int) -> None:
    live = load_config(data={"live": {"address": address}}).live
    assert (live.host, live.port) == (host, port)


@pytest.mark.parametrize("address", ["0.0.0.0:8765", "192.168.1.5:8765", "robot-pc:8765"])
def test_a_non_loopback_address_needs_allow_remote(address: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(data={"live": {"address": address}})
    assert err.value.field == "live.address" and "allow_remote" in err.value.reason
    live = load_config(data={"live": {"address": address, "allow_remote": True}}).live
    assert live.address == address


@pytest.mark.parametrize("address", ["127.0.0.1:", "127.0.0.1:70000", "bad host:1", "x:y"])
def test_malformed_addresses_are_refused(address: str) -> None:
    with pytest.raises(ConfigError):
        load_config(data={"live": {"address": address}})


def _args(argv: list[str]) -> object:
    import argparse

    parser = argparse.ArgumentParser()
    register(parser)
    return parser.parse_args(argv)


def test_live_flag_without_value_is_the_default_address_and_needs_a_log() -> None:
    config = build_config(_args(["--live", "--log", "s.mcap"]))  # type: ignore[arg-type]
    assert config.live.address == DEFAULT_LIVE_ADDRESS
    with pytest.raises(ConfigError) as err:
        build_config(_args(["--live"]))  # type: ignore[arg-type]
    assert "log" in err.value.reason
    with pytest.raises(ConfigError):
        build_config(_args(["--live", "0.0.0.0:8765", "--log", "s.mcap"]))  # type: ignore[arg-type]


def test_link_transforms_compose_to_the_tool_pose() -> None:
    model = ArmModel("right")
    q = HOME_CONFIGURATION["right"]
    chain = [
        ("yumi_body", "yumi_link_1_r"),
        ("yumi_link_1_r", "yumi_link_2_r"),
        ("yumi_link_2_r", "yumi_link_3_r"),
        ("yumi_link_3_r", "yumi_link_4_r"),
        ("yumi_link_4_r", "yumi_link_5_r"),
        ("yumi_link_5_r", "yumi_link_6_r"),
        ("yumi_link_6_r", "yumi_link_7_r"),
        ("yumi_link_7_r", "yumi_tool0_r"),
        ("yumi_body", "no_such_link"),
    ]
    transforms = model.link_transforms(q, chain)
    assert [(p, c) for p, c, _ in transforms] == chain[:-1]
    position, orientation = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    for _parent, _child, pose in transforms:
        position = position + quat.to_matrix(orientation) @ np.array(pose[:3])
        orientation = quat.multiply(orientation, np.array(pose[3:]))
    y, q_tool = model.fk(q)
    np.testing.assert_allclose(position, y, atol=1e-9)
    assert quat.so3_angle(orientation, q_tool) < 1e-6  # acos near 1: about 1e-7
