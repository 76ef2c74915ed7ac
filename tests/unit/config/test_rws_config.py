"""The ``[rws]`` section: the controller session's URL, user, password file and policy."""

from __future__ import annotations

import pytest

from egm_dmp.config import RwsConfig, load_config
from egm_dmp.errors import ConfigError


def test_defaults_run_no_supervisor_and_start_both_yumi_tasks() -> None:
    rws = load_config().rws
    assert rws == RwsConfig()
    assert rws.url == ""
    assert rws.tasks == ("T_ROB_L", "T_ROB_R")
    assert rws.restart == "on_error"
    assert rws.cut_movement == "hold"


@pytest.mark.parametrize("policy", ["hold", "restart", "drop"])
def test_each_cut_movement_policy_is_taken(policy: str) -> None:
    assert load_config(data={"rws": {"cut_movement": policy}}).rws.cut_movement == policy


def test_a_full_section() -> None:
    rws = load_config(
        data={
            "rws": {
                "url": "https://10.0.0.5:443",
                "user": "admin",
                "password_file": "",
                "version": 2,
                "tasks": ["T_ROB_R"],
                "restart": "always",
                "max_restarts": 3,
                "window_minutes": 5.0,
                "backoff": 1.0,
            }
        }
    ).rws
    assert (rws.version, rws.tasks, rws.max_restarts) == (2, ("T_ROB_R",), 3)


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"url": "ftp://robot"}, "rws.url"),
        ({"version": 3}, "rws.version"),
        ({"restart": "sometimes"}, "rws.restart"),
        ({"tasks": []}, "rws.tasks"),
        ({"max_restarts": -1}, "rws.max_restarts"),
        ({"window_minutes": 0.0}, "rws.window_minutes"),
        ({"backoff": 60.0}, "rws.backoff"),
        ({"password": "robotics"}, "rws.password"),
        ({"cut_movement": "resume"}, "rws.cut_movement"),
        ({"cut_movement": 1}, "rws.cut_movement"),
    ],
)
def test_bad_values_name_their_field(table: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(data={"rws": table})
    assert info.value.field == field
