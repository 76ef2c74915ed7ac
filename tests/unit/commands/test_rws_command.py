"""``egm-dmp rws`` against the simulated controller's RWS server (in process, real HTTP)."""

from __future__ import annotations

import collections.abc
import json
import pathlib

import pytest

from egm_dmp.cli import main
from sim_server.rws import Controller, RwsServer

SECRET = "robotics-but-not-the-default"


@pytest.fixture
def served() -> collections.abc.Iterator[tuple[Controller, RwsServer]]:
    c = Controller()
    with RwsServer(c, ("127.0.0.1", 0), password=SECRET) as server:
        yield c, server


@pytest.fixture
def password_file(tmp_path: pathlib.Path) -> pathlib.Path:
    path = tmp_path / "rws.pw"
    path.write_text(SECRET + "\n", encoding="utf-8")
    return path


def test_operator_commands(
    served: tuple[Controller, RwsServer],
    password_file: pathlib.Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    c, server = served
    base = ["rws", "--url", server.url, "--password-file", str(password_file)]
    assert main([*base, "status", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["opmode"] == "AUTO"
    assert doc["version"] == 1
    assert [t["name"] for t in doc["tasks"]] == ["T_ROB_L", "T_ROB_R"]
    assert main([*base, "motors", "on"]) == 0
    assert main([*base, "pp-to-main"]) == 0
    assert main([*base, "start"]) == 0
    assert c.running
    assert "T_ROB_L, T_ROB_R" in capsys.readouterr().out
    assert main([*base, "start"]) == 1
    assert "already running" in capsys.readouterr().err
    assert main([*base, "signal", "EGM_STOP", "1"]) == 0
    assert capsys.readouterr().out.strip() == "EGM_STOP = 1"
    assert main([*base, "stop"]) == 0
    assert not c.running
    capsys.readouterr()
    assert main([*base, "log", "--limit", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "10005" in lines[0]
    assert "Program stopped" in lines[0]
    assert len(lines) == 2


def test_password_from_the_environment_and_refusals(
    served: tuple[Controller, RwsServer],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    _, server = served
    monkeypatch.setenv("EGM_DMP_RWS_URL", server.url)
    assert main(["rws", "status"]) == 1  # the factory password is wrong here
    err = capsys.readouterr().err
    assert "HTTP 401" in err
    assert err.count("\n") == 1
    monkeypatch.setenv("EGM_DMP_RWS_PASSWORD", SECRET)
    assert main(["rws", "status"]) == 0
    assert "operating mode  AUTO" in capsys.readouterr().out


def test_no_password_on_the_command_line(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["rws", "--url", "http://127.0.0.1:1", "--password", SECRET, "status"])
    assert info.value.code == 2
    missing = ["--password-file", "/nonexistent", "status"]
    assert main(["rws", "--url", "http://127.0.0.1:1", *missing]) == 2
    assert "password file" in capsys.readouterr().err


def test_manual_mode_says_what_to_do(
    served: tuple[Controller, RwsServer],
    password_file: pathlib.Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    c, server = served
    c.opmode = "MANR"
    base = ["rws", "--url", server.url, "--password-file", str(password_file)]
    assert main([*base, "start"]) == 1
    assert "turn the key switch on the controller to AUTO" in capsys.readouterr().err
    assert not c.running
