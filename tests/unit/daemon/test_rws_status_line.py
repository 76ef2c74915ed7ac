"""The RWS supervisor's part of the daemon's status line."""

from __future__ import annotations

from egm_dmp.daemon.reporting import rws_status_part


def test_state_restarts_and_cause() -> None:
    part = rws_status_part(
        {"state": "running", "restarts": 2, "last_cause": "50204 Motion supervision"}
    )
    assert part == "rws running restarts 2 last cause 50204 Motion supervision"


def test_no_cause_yet() -> None:
    assert rws_status_part({"state": "starting", "restarts": 0, "last_cause": None}) == (
        "rws starting restarts 0"
    )


def test_a_long_instruction_is_shortened() -> None:
    cause = "the controller is in manual mode (MANR): turn the key switch " + "x" * 80
    part = rws_status_part({"state": "refused", "restarts": 0, "last_cause": cause})
    assert part.startswith("rws refused restarts 0 last cause the controller is in manual")
    assert part.endswith("...") and len(part) < len("rws refused restarts 0 last cause ") + 61


def test_the_cut_movement_once_there_is_one() -> None:
    status = {"state": "running", "restarts": 1, "last_cause": "50204 Motion supervision"}
    none = {"policy": "hold", "dmp": "", "action": "none", "arms": [], "session": 0}
    assert " cut " not in rws_status_part({**status, "cut_movement": none})
    held = {**none, "dmp": "slow", "action": "held", "arms": ["right"], "session": 2}
    assert rws_status_part({**status, "cut_movement": held}).endswith(" cut slow held")
