"""Configuration: every bad value is a ConfigError naming its dotted TOML field."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import typing
from pathlib import Path
from typing import Any

import pytest

from egm_dmp.config import (
    ArmChannelConfig,
    DaemonConfig,
    LimitsConfig,
    RealtimeConfig,
    RecordingConfig,
    load_config,
    parse_address,
)
from egm_dmp.dmp.coupling import CouplingGains
from egm_dmp.errors import ConfigError
from egm_dmp.robot.ik import IkConfig
from egm_dmp.robot.wrench import NetFtConfig, WrenchConfig, WrenchSensorConfig

REPO = Path(__file__).resolve().parents[3]

#: TOML table path -> the dataclass it builds.
SECTIONS: dict[str, type[Any]] = {
    "daemon": DaemonConfig,
    "realtime": RealtimeConfig,
    "limits": LimitsConfig,
    "recording": RecordingConfig,
    "coupling": CouplingGains,
    "ik": IkConfig,
    "wrench": WrenchConfig,
    "wrench.sensor": WrenchSensorConfig,
    "wrench.netft": NetFtConfig,
    "arms.right": ArmChannelConfig,
}


def _nest(path: str, key: str, value: Any) -> dict[str, Any]:
    table: dict[str, Any] = {key: value}
    for part in reversed(path.split(".")):
        table = {part: table}
    return table


def _error(data: dict[str, Any]) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_config(data=data)
    return info.value


def _wrong_type(annotation: Any) -> Any:
    """A TOML value of a type the field does not take."""
    if annotation is str:
        return 5
    if annotation is bool:
        return "yes"
    return "text"


def _fields() -> list[tuple[str, str, Any]]:
    return [
        (path, f.name, typing.get_type_hints(cls)[f.name])
        for path, cls in SECTIONS.items()
        for f in dataclasses.fields(cls)
        if f.init
    ]


def test_defaults_load_and_follow_the_paper() -> None:
    config = load_config()
    assert list(config.arms) == ["right"] and config.arms["right"].port == 6512
    assert config.coupling == CouplingGains()
    assert config.coupling.k_p == config.coupling.k_v**2 / 4.0  # critically damped


@pytest.mark.parametrize("path", list(SECTIONS))
def test_unknown_key_names_the_field(path: str) -> None:
    err = _error(_nest(path, "no_such_key", 1))
    assert err.field == f"{path}.no_such_key"
    assert "unknown key" in err.reason


@pytest.mark.parametrize(("path", "key", "annotation"), _fields())
def test_wrong_type_names_the_field(path: str, key: str, annotation: Any) -> None:
    err = _error(_nest(path, key, _wrong_type(annotation)))
    assert err.field == f"{path}.{key}", err


@pytest.mark.parametrize(
    ("path", "key", "annotation"), [f for f in _fields() if f[2] in (float, int)]
)
def test_non_finite_or_negative_numbers_name_the_field(
    path: str, key: str, annotation: Any
) -> None:
    if annotation is float:
        for bad in (math.nan, math.inf):
            assert _error(_nest(path, key, bad)).field == f"{path}.{key}"
    # Every numeric setting here is a gain, a time, a count, a size or a port:
    # none may be negative.
    assert _error(_nest(path, key, -1 if annotation is int else -1.0)).field == f"{path}.{key}"


@pytest.mark.parametrize(
    ("path", "key", "value"),
    [
        ("daemon", "watchdog_timeout", 0.0),
        ("daemon", "status_interval", 0.0),
        ("daemon", "dmp_substeps", 17),
        ("daemon", "stop_hold_cycles", 0),
        ("realtime", "fifo_priority", 100),
        ("realtime", "policy", "sometimes"),
        ("realtime", "cpu_affinity", [0, -1]),
        ("realtime", "cpu_affinity", ["a"]),
        ("limits", "joint_speed_scale", 1.5),
        ("limits", "joint_speed_scale", 0.0),
        ("limits", "joint_accel_limit", 0.0),
        ("recording", "flush_interval", 0.0),
        ("recording", "capacity", 8),
        ("coupling", "alpha_e", 0.0),
        ("ik", "speed_scale", 2.0),
        ("ik", "limit_margin", 1.0),
        ("wrench", "observer_gain", [1.0, 2.0]),
        ("wrench", "axis_mask", [True, False]),
        ("wrench", "contact_enter_cycles", 0),
        ("wrench", "source", "joint_torques"),
        ("wrench", "sensor", 3),
        ("wrench.sensor", "pose", [0.0, 0.0, 0.0, 1.0]),
        ("wrench.sensor", "pose", [0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0]),
        ("wrench.sensor", "tool_com", [0.0, 0.0]),
        ("wrench.sensor", "stale_after", 0.0),
        ("wrench.sensor", "max_force", 0.0),
        ("wrench.netft", "address", "sensor box"),
        ("wrench.netft", "address", "192.168.1.1:0"),
        ("wrench.netft", "counts_per_torque", 0.0),
        ("wrench.netft", "bind", "localhost"),
        ("wrench.netft", "local_port", 65536),
        ("arms.right", "port", -1),
        ("arms.right", "port", 65536),
        ("arms.right", "max_datagram", 10),
        ("arms.right", "bind", "localhost"),
        ("arms.right", "bind", "300.1.1.1"),
        ("arms.right", "robot", ""),
        ("arms.right", "robot", "bad host!"),
        ("arms.right", "robot", "192.168.125.1:0"),
        ("arms.right", "robot", "192.168.125.1:99999"),
        ("arms.right", "robot", "192.168.125.1:http"),
        ("arms.left", "robot", "-yumi"),
    ],
)
def test_out_of_range_names_the_field(path: str, key: str, value: Any) -> None:
    err = _error(_nest(path, key, value))
    assert err.field.startswith(f"{path}.{key}"), err
    assert str(err).startswith(err.field)


def test_good_addresses() -> None:
    assert parse_address("192.168.125.1", "robot") == ("192.168.125.1", None)
    assert parse_address("192.168.125.1:6510", "robot") == ("192.168.125.1", 6510)
    assert parse_address("yumi-controller.local", "robot") == ("yumi-controller.local", None)
    config = load_config(data={"arms": {"left": {"bind": "0.0.0.0", "robot": "yumi:6511"}}})
    assert config.arms["left"].robot_host == "yumi" and config.arms["left"].robot_port == 6511


def test_duplicate_ports_name_the_second_arm() -> None:
    err = _error({"arms": {"right": {"port": 6600}, "left": {"port": 6600}}})
    assert err.field == "arms.left.port" and "arms.right" in err.reason
    # The wildcard address overlaps any other local address on the same port.
    err = _error({"arms": {"right": {"port": 6600}, "left": {"port": 6600, "bind": "0.0.0.0"}}})
    assert err.field == "arms.left.port"
    # Two interfaces may use the same port number.
    two = {"arms": {"right": {"port": 6600}, "left": {"port": 6600, "bind": "127.0.0.2"}}}
    assert load_config(data=two).arms["left"].port == 6600


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"demon": {}}, "demon"),
        ({"daemon": 3}, "daemon"),
        ({"arms": {}}, "arms"),
        ({"arms": {"middle": {}}}, "arms.middle"),
        ({"arms": {"right": 6512}}, "arms.right"),
    ],
)
def test_structure_errors_name_the_table(data: dict[str, Any], field: str) -> None:
    assert _error(data).field == field


def test_unreadable_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read") as info:
        load_config(tmp_path / "missing.toml")
    assert info.value.field == "<file>"
    bad = tmp_path / "bad.toml"
    bad.write_text("[daemon\nseconds = 1\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(bad)


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "examples").glob("*.toml")))
def test_example_configs_load(name: str) -> None:
    config = load_config(REPO / "examples" / name)
    assert config.arms and config.source.endswith(name)


def test_examples_exist() -> None:
    assert {"sim.toml", "yumi_real.toml"} <= {p.name for p in (REPO / "examples").glob("*.toml")}


@pytest.mark.timeout(30)
def test_run_with_a_bad_config_exits_2_naming_the_field(tmp_path: Path) -> None:
    config = tmp_path / "bad.toml"
    config.write_text("[coupling]\nk_c = -5.0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "egm_dmp.cli", "run", "--config", str(config)],
        capture_output=True,
        text=True,
        timeout=30,
        cwd=REPO,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("egm-dmp run: coupling.k_c = -5.0: ")
    assert proc.stdout == ""


def test_busy_poll_with_fifo_is_refused_under_rt_throttling(tmp_path: Path) -> None:
    """A spinning SCHED_FIFO loop would be paused by RT throttling every second."""
    from egm_dmp.config import RealtimeConfig
    from egm_dmp.daemon import realtime

    limit = tmp_path / "sched_rt_runtime_us"
    limit.write_text("950000\n")
    assert realtime._rt_throttling(str(limit)) == 950000
    limit.write_text("-1\n")
    assert realtime._rt_throttling(str(limit)) is None
    if realtime._rt_throttling() is None:
        pytest.skip("this kernel does not throttle RT tasks")
    spinning_fifo = RealtimeConfig(
        fifo_priority=10, busy_poll=True, policy="enforce", gc_freeze=False
    )
    with pytest.raises(ConfigError, match="busy_poll"):
        realtime.apply_policy(spinning_fifo)
    report = realtime.apply_policy(
        RealtimeConfig(fifo_priority=10, busy_poll=True, gc_freeze=False)
    )
    assert report.fifo_priority == 0 and any("busy_poll" in r for r in report.refusals)
