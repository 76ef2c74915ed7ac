"""The ``[control]`` section: the command channel's address, key file and allowed clients."""

from __future__ import annotations

from pathlib import Path

import pytest

from egm_dmp.config import ControlConfig, load_config
from egm_dmp.errors import ConfigError


def _control(table: dict[str, object]) -> ControlConfig:
    control: ControlConfig = load_config(data={"control": table}).control
    return control


def test_defaults() -> None:
    control = load_config().control
    assert control == ControlConfig()
    assert (control.address, control.key_file, control.allow) == ("127.0.0.1:6600", "", ())
    assert control.goal_time_constant == 0.1
    assert control.key is None
    assert (control.host, control.port) == ("127.0.0.1", 6600)


def test_address_forms() -> None:
    assert _control({"address": "127.0.0.1:0"}).port == 0  # any free port
    assert _control({"address": "localhost"}).port == 6600
    assert _control({"address": "off"}).address == "off"


@pytest.mark.parametrize("address", ["127.0.0.1:", "127.0.0.1:x", "127.0.0.1:70000", ":6600", ""])
def test_malformed_addresses(address: str) -> None:
    with pytest.raises(ConfigError) as bad:
        _control({"address": address})
    assert bad.value.field == "control.address"


@pytest.mark.parametrize("address", ["0.0.0.0:6600", "192.168.125.1:6600", "robot-pc:6600"])
def test_a_non_loopback_address_needs_a_key_file(address: str, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not a loopback address") as refused:
        _control({"address": address})
    assert refused.value.field == "control.key_file"
    key = tmp_path / "control.key"
    key.write_bytes(b"secret\n")
    control = _control({"address": address, "key_file": str(key)})
    assert control.key == b"secret"  # read once, without the trailing newline


def test_the_key_file_must_be_readable_and_not_empty(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read") as missing:
        _control({"key_file": str(tmp_path / "missing")})
    assert missing.value.field == "control.key_file"
    empty = tmp_path / "empty"
    empty.write_bytes(b"\n")
    with pytest.raises(ConfigError, match="empty"):
        _control({"key_file": str(empty)})


def test_the_key_stays_out_of_repr(tmp_path: Path) -> None:
    key = tmp_path / "control.key"
    key.write_bytes(b"do-not-print")
    assert "do-not-print" not in repr(_control({"key_file": str(key)}))


def test_allow_list() -> None:
    control = _control({"allow": ["192.168.125.10", "127.0.0.1:50000"]})
    assert control.allow == ("192.168.125.10", "127.0.0.1:50000")
    for bad in (["127.0.0.1:0"], ["not a host"], "127.0.0.1"):
        with pytest.raises(ConfigError) as refused:
            _control({"allow": bad})
        assert refused.value.field.startswith("control.allow")


@pytest.mark.parametrize("value", [0, -0.1, "0.1"])
def test_goal_time_constant_is_positive(value: object) -> None:
    with pytest.raises(ConfigError) as refused:
        _control({"goal_time_constant": value})
    assert refused.value.field == "control.goal_time_constant"


def test_unknown_keys_are_refused() -> None:
    with pytest.raises(ConfigError, match="unknown key") as refused:
        _control({"key": "inline"})  # the key itself never goes into the file
    assert refused.value.field == "control.key"
