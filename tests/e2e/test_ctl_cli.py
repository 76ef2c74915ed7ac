"""``egm-dmp ctl`` as a process, against a stand-in daemon on the real ControlServer.

The stand-in (``control_responder.Responder``) runs in the test process and answers on
127.0.0.1; each test checks what the command printed, its exit code, and what reached
the "daemon".
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from control_responder import Responder
from processes import REPO, egm_dmp, free_udp_port

from egm_dmp.remote import control_pb2
from egm_dmp.remote.client import STATUS_KEYS
from egm_dmp.remote.server import ControlServer

pytestmark = pytest.mark.timeout(60)
KEY = b"ctl test key"


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "control.key"
    path.write_bytes(KEY + b"\n")
    return path


@pytest.fixture
def daemon() -> Iterator[Responder]:
    responder = Responder(ControlServer("127.0.0.1", 0, key=KEY))
    yield responder
    responder.close()


def ctl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        egm_dmp("ctl", *args), cwd=REPO, capture_output=True, text=True, timeout=30
    )


def test_status_json_has_both_arms_and_the_documented_keys(
    daemon: Responder, key_file: Path
) -> None:
    proc = ctl("--daemon", daemon.address, "--key", str(key_file), "status", "--json")
    assert proc.returncode == 0, proc.stderr
    status = json.loads(proc.stdout)
    assert set(status) == {"arms", "counters", "kernels"}
    assert set(status["arms"]) == {"right", "left"}
    assert set(status["arms"]["right"]) == set(STATUS_KEYS)
    assert status["counters"]["requests"] == 1


def test_status_table_and_list(daemon: Responder, key_file: Path) -> None:
    table = ctl("--daemon", daemon.address, "--key", str(key_file), "status", "--arm", "left")
    listing = ctl("--daemon", daemon.address, "--key", str(key_file), "list", "--json")
    assert table.returncode == 0 and listing.returncode == 0, table.stderr + listing.stderr
    assert table.stdout.startswith("left: holding")
    assert "position    [0.300, 0.200, 0.250] m" in table.stdout
    assert "right" not in table.stdout
    assert [(d["name"], d["arm"]) for d in json.loads(listing.stdout)] == [
        ("reach", "right"),
        ("wave", "right"),
    ]
    text = ctl("--daemon", daemon.address, "--key", str(key_file), "list")
    assert text.returncode == 0, text.stderr
    assert text.stdout.splitlines()[0].startswith("reach  right  tau 2.000 s  goal [0.300, -0.200")


def test_start_sends_goal_and_duration(daemon: Responder, key_file: Path) -> None:
    proc = ctl(
        "--daemon",
        daemon.address,
        "--key",
        str(key_file),
        "start",
        "reach",
        "--arm",
        "both",
        "--goal-position=-0.1,0.2,0.3",
        "--goal-orientation",
        "0,1,0,0",
        "--duration",
        "2.5",
    )
    assert proc.returncode == 0, proc.stderr
    (request,) = daemon.handled
    assert request.arm == control_pb2.ARM_BOTH
    assert request.start.name == "reach" and request.start.duration == 2.5
    assert list(request.start.goal_position) == [-0.1, 0.2, 0.3]
    assert list(request.start.goal_orientation) == [0.0, 1.0, 0.0, 0.0]
    assert "right: running reach" in proc.stdout and "left: running reach" in proc.stdout


def test_vectors_with_a_minus_sign_need_no_equals_sign(daemon: Responder, key_file: Path) -> None:
    common = ("--daemon", daemon.address, "--key", str(key_file))
    goal = ctl(*common, "goal", "--orientation", "-0.5,0.5,0.5,0.5", "--position", "-0.1,0.2,0.3")
    start = ctl(*common, "start", "reach", "--goal-position", "-0.2,-0.1,0.3")
    assert [goal.returncode, start.returncode] == [0, 0], goal.stderr + start.stderr
    assert goal.stderr == start.stderr == ""
    first, second = daemon.handled
    assert list(first.goal.orientation) == [-0.5, 0.5, 0.5, 0.5]
    assert list(first.goal.position) == pytest.approx([-0.1, 0.2, 0.3])
    assert list(second.start.goal_position) == pytest.approx([-0.2, -0.1, 0.3])


def test_goal_queue_stop_and_wait(daemon: Responder, key_file: Path) -> None:
    common = ("--daemon", daemon.address, "--key", str(key_file))
    runs = [
        ctl(*common, "goal", "--position", "0.4,0.1,0.2"),
        ctl(*common, "queue", "wave", "reach", "--arm", "left"),
        ctl(*common, "stop", "--arm", "left"),
        ctl(*common, "wait", "--timeout", "10"),
    ]
    assert [p.returncode for p in runs] == [0, 0, 0, 0], [p.stderr for p in runs]
    assert daemon.commands()[:3] == ["goal", "queue", "stop"]
    assert set(daemon.commands()[3:]) == {"wait"}
    assert list(daemon.handled[1].queue.names) == ["wave", "reach"]
    assert runs[3].stdout.strip() == "right: done"


def test_queue_blend_sends_the_radius_and_without_it_nothing(
    daemon: Responder, key_file: Path
) -> None:
    common = ("--daemon", daemon.address, "--key", str(key_file))
    runs = [
        ctl(*common, "queue", "wave", "reach"),
        ctl(*common, "queue", "wave", "reach", "--blend"),
        ctl(*common, "queue", "wave", "reach", "--blend", "0.01"),
        ctl(*common, "queue", "--blend", "-0.001", "wave"),
    ]
    assert [p.returncode for p in runs] == [0, 0, 0, 0], [p.stderr for p in runs]
    plain, default, radius, negative = (h.queue for h in daemon.handled[:4])
    assert list(plain.names) == ["wave", "reach"] and not plain.HasField("blend")
    assert default.HasField("blend") and default.blend == 0.0  # the daemon's default
    assert radius.blend == pytest.approx(0.01)
    assert negative.blend == pytest.approx(-0.001)  # the daemon judges it (bad_value)


def test_a_refusal_exits_1_with_the_reason(daemon: Responder, key_file: Path) -> None:
    proc = ctl("--daemon", daemon.address, "--key", str(key_file), "start", "nonexistent")
    assert proc.returncode == 1
    assert proc.stderr.startswith("egm-dmp ctl: refused: unknown_dmp: ")
    assert "nonexistent" in proc.stderr and proc.stdout == ""


def test_wait_that_times_out_exits_1(key_file: Path) -> None:
    responder = Responder(ControlServer("127.0.0.1", 0, key=KEY), done_after=None)
    try:
        common = ("--daemon", responder.address, "--key", str(key_file))
        proc = ctl(*common, "wait", "--timeout", "0.3")
    finally:
        responder.close()
    assert proc.returncode == 1
    assert proc.stderr.startswith("egm-dmp ctl: timed out: right: not done")


def test_wait_ready_returns_once_the_arms_have_a_robot(daemon: Responder, key_file: Path) -> None:
    """The stand-in's arms hold (a robot streams): ready at once, naming each arm's mode."""
    proc = ctl(
        "--daemon", daemon.address, "--key", str(key_file), "wait", "--ready", "--arm", "both"
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "both: ready (right holding, left holding)"
    assert set(daemon.commands()) == {"status"}


def test_wait_ready_without_a_daemon_times_out_with_exit_1(key_file: Path) -> None:
    """Nobody answers (a daemon that never came up): asked again until the timeout."""
    address = f"127.0.0.1:{free_udp_port()}"
    proc = ctl("--daemon", address, "--key", str(key_file), "wait", "--ready", "--timeout", "1")
    assert proc.returncode == 1
    assert proc.stderr.startswith("egm-dmp ctl: timed out: right: not ready after 1 s")


def test_no_answer_exits_2(daemon: Responder, tmp_path: Path) -> None:
    wrong = tmp_path / "wrong.key"
    wrong.write_bytes(b"not the key")
    silent = ctl("--daemon", f"127.0.0.1:{free_udp_port()}", "status")
    forged = ctl("--daemon", daemon.address, "--key", str(wrong), "stop")
    for proc in (silent, forged):
        assert proc.returncode == 2
        assert proc.stderr.startswith("egm-dmp ctl: no answer from 127.0.0.1:")
    assert daemon.handled == []
    assert daemon.server.rejections["bad_mac"] == 4  # the first attempt and 3 retries


@pytest.mark.parametrize(
    "args",
    [
        ("start",),  # no name
        ("start", "reach", "--goal-position", "1,2"),
        ("goal", "--orientation", "1,0,0,nan"),
        ("stop", "--arm", "middle"),
        ("wait", "--timeout", "-1"),
        ("jump",),
    ],
    ids=["no-name", "short-vector", "nan", "bad-arm", "bad-timeout", "unknown-command"],
)
def test_usage_errors_exit_2_before_sending(args: tuple[str, ...], daemon: Responder) -> None:
    proc = ctl("--daemon", daemon.address, *args)
    assert proc.returncode == 2
    assert "usage: egm-dmp ctl" in proc.stderr
    assert daemon.server.requests == 0 and sum(daemon.server.rejections.values()) == 0


def test_an_unreadable_key_file_exits_2(tmp_path: Path) -> None:
    proc = ctl("--key", str(tmp_path / "missing.key"), "status")
    assert proc.returncode == 2
    assert "cannot read the key file" in proc.stderr
