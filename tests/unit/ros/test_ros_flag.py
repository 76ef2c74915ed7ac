"""``--ros`` and ``[ros]``: validation and the bridge's settings."""

from __future__ import annotations

import pytest

from egm_dmp.config import load_config
from egm_dmp.errors import ConfigError
from egm_dmp.ros.bridge import BridgeSettings, ros_environment


def test_ros_needs_a_log(tmp_path: object) -> None:
    from egm_dmp.cli import main

    assert main(["run", "--ros", "--seconds", "0.1"]) == 2


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"namespace": "bad name"}, "namespace"),
        ({"namespace": ""}, "namespace"),
        ({"domain_id": 300}, "domain_id"),
        ({"diagnostics_rate": 50.0}, "diagnostics_rate"),
        ({"joint_states_rate": 0.0}, "joint_states_rate"),
    ],
)
def test_bad_ros_settings_are_refused(table: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        load_config(data={"ros": table})


def test_defaults_and_environment() -> None:
    ros = load_config(data={}).ros
    assert (ros.enabled, ros.namespace, ros.domain_id) == (False, "egm_dmp", -1)
    assert ros_environment(-1, True) == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    assert ros_environment(7, False) == {"ROS_DOMAIN_ID": "7"}
    s = BridgeSettings(1, 2, "{}", ("right",), "<robot/>")
    assert BridgeSettings.from_json(s.to_json()) == s
