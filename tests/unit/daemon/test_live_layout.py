"""The Foxglove layout's start button, pressed against a daemon whose library is the one
the README's walkthrough builds: its request goes through the live view's service to the
real command channel and starts the movement."""

from __future__ import annotations

import json
import re
import threading
from pathlib import Path

from test_daemon_commands import FAST, Bench

from egm_dmp.control.telemetry import Mode
from egm_dmp.record.live import LiveServer, LiveSettings

REPO = Path(__file__).resolve().parents[3]
LAYOUT = REPO / "examples" / "egm-dmp.foxglove-layout.json"


def _walkthrough_dmp_name() -> str:
    """The DMP the README's walkthrough learns (``egm-dmp learn ... -o library/NAME.json``)."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    (name,) = set(re.findall(r"egm-dmp learn \S+ -o library/(\w+)\.json", text))
    return name


def test_the_layouts_start_button_starts_the_walkthroughs_dmp() -> None:
    panels = json.loads(LAYOUT.read_text(encoding="utf-8"))["configById"]
    payload = panels["CallService!start"]["requestPayload"]
    name = _walkthrough_dmp_name()
    assert json.loads(payload)["name"] == name
    bench = Bench()
    commands = bench.daemon.commands
    server = bench.daemon.control_server
    assert commands is not None and server is not None
    commands.library["right"] = {name: FAST["right"]}  # the library of the walkthrough
    host, port = server.local_address
    live = LiveServer(
        LiveSettings(
            host="127.0.0.1", port=0, urdf="<robot name='r'/>", control_address=f"{host}:{port}"
        ),
        arm_names=("right",),
        base_frame="yumi_body",
        layout=None,
    )
    answers: list[bytes] = []
    try:
        bench.cycle(10)
        # The service blocks until the daemon answers: the daemon's loop runs meanwhile.
        press = threading.Thread(
            target=lambda: answers.append(live.call("start", payload.encode()))
        )
        press.start()
        while press.is_alive():
            bench.daemon.poll_once(0.01)
        press.join()
        answer = json.loads(answers[0])
        assert answer["ok"], answer
        assert answer["answer"]["arms"]["right"]["dmp"] == name
        bench.cycle(5)
        assert bench.mode() is Mode.RUNNING
    finally:
        live.close()
        bench.close()
