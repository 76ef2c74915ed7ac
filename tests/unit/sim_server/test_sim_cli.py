"""``egm-sim`` as a separate process (the contract the daemon's end-to-end tests rely on)."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import pytest
from egm_peer import EgmPeer, chain_joints

from sim_server.cli import main


def test_subprocess_lockstep_run_with_truth_log(tmp_path: pathlib.Path) -> None:
    peer = EgmPeer()
    port = peer.address[1]
    log = tmp_path / "truth.jsonl"
    cmd = [
        sys.executable, "-m", "sim_server",
        "--sensor", f"127.0.0.1:{port}",
        "--lockstep", "--seconds", "1.0", "--reply-timeout", "0.5",
        "--scenario", "static-push", "--seed", "3", "--truth-log", str(log),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = peer.receive(20.0)
        assert first is not None
        hold = chain_joints(first)
        peer.send(hold)
        msgs = [first, *peer.serve(lambda m: hold, count=250, timeout=5.0)]
        out, err = proc.communicate(timeout=20.0)
    finally:
        proc.kill()
        peer.close()
    assert proc.returncode == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("egm-sim: right arm")
    assert f"-> 127.0.0.1:{port}" in lines[0]
    assert "lock-step" in lines[0] and "scenario static-push" in lines[0]
    assert len(msgs) == 251
    summary = "\n".join(lines[1:])
    assert "sent 251" in summary and "replies received 250" in summary
    assert "session 1 started" in err
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(rows) == 251
    assert set(rows[0]) >= {"t", "seqno", "wrench", "q", "tau", "position", "quaternion"}
    assert rows[-1]["wrench"] == pytest.approx([-10.0, 0, 0, 0, 0, 0])
    assert rows[0]["wrench"] == pytest.approx([0.0] * 6)
    assert [r["seqno"] for r in rows] == [m.header.seqno for m in msgs]


def test_bad_arguments_exit_with_status_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--scenario", "nope", "--seconds", "0"]) == 2
    assert main(["--sensor", "no-port", "--seconds", "0"]) == 2
    assert main(["--faults", "drop=7", "--seconds", "0"]) == 2
    assert "error" in capsys.readouterr().err
    assert main(["--list-scenarios"]) == 0
    assert "push-twice" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("flag", "retry"),
    [([], 1.0), (["--session-retry", "0.25"], 0.25), (["--session-retry", "off"], None)],
)
def test_session_retry_is_on_by_default_and_can_be_turned_off(
    flag: list[str], retry: float | None
) -> None:
    from sim_server.cli import build_config, parse_args

    assert build_config(parse_args(flag)).session.retry_after == retry


@pytest.mark.parametrize("value", ["-1", "soon", "nan"])
def test_a_bad_session_retry_exits_2(value: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--session-retry", value, "--seconds", "0"]) == 2
    assert "session_retry" in capsys.readouterr().err
