"""Named scenarios: scripted wrenches and controller-state events over time, as data.

A :class:`Scenario` is a list of :class:`~sim_server.contact.WrenchEvent` (pushes on the
TCP) and :class:`StateEvent` (motors off/on, RAPID stop/start, session start/end). Times
are relative to the arm's current session start (``time_base="session"``, the default)
or to the simulation start (``"sim"``). To add a scenario, add an entry to
:data:`SCENARIOS` (or pass a :class:`Scenario` to ``SimRobot``). The DMP side of the
paper's setups is defined by the daemon; these only script what the environment does.
Wrenches are on the robot, world axes at tool0 (sign convention: :mod:`sim_server.contact`).
"""

from __future__ import annotations

import types
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

from egm_dmp.errors import ConfigError

from .contact import TimeBase, WrenchEvent

__all__ = ["SCENARIOS", "Scenario", "StateAction", "StateEvent", "get_scenario"]

#: What a state event does.
StateAction = Literal[
    "motors_off", "motors_on", "rapid_stop", "rapid_start", "start_session", "end_session"
]
_ACTIONS = ("motors_off", "motors_on", "rapid_stop", "rapid_start", "start_session", "end_session")


@dataclass(frozen=True)
class StateEvent:
    """A change of the controller state at one instant.

    Attributes:
        time: When [s], relative to ``time_base``.
        action: See :data:`StateAction`. ``start_session`` starts a new EGM session
            (seqno from 0), ``end_session`` ends the current one (mciState STOPPED).
        arm: ``"right"``, ``"left"`` or ``None`` for both.
        time_base: ``"session"`` (fires once per session) or ``"sim"`` (fires once).
    """

    time: float
    action: StateAction
    arm: str | None = None
    time_base: TimeBase = "session"

    def __post_init__(self) -> None:
        if self.action not in _ACTIONS:
            raise ConfigError("state_event.action", self.action, f"must be one of {_ACTIONS}")
        if self.arm not in (None, "right", "left"):
            raise ConfigError("state_event.arm", self.arm, "must be 'right', 'left' or None")


@dataclass(frozen=True)
class Scenario:
    """A named script of wrenches and state events."""

    name: str
    description: str
    wrenches: tuple[WrenchEvent, ...] = ()
    events: tuple[StateEvent, ...] = ()


def _push(start: float, duration: float | None, *wrench: float, ramp: float = 0.25) -> WrenchEvent:
    w = (tuple(wrench) + (0.0,) * 6)[:6]
    return WrenchEvent(start=start, duration=duration, wrench=w, ramp=ramp)  # type: ignore[arg-type]


_ALL = (
    Scenario("hold", "No contact; the arm follows the sensor."),
    Scenario(
        "static-push",
        "From 0.5 s a constant 10 N push along -x (towards the body), faded in over 0.2 s.",
        wrenches=(_push(0.5, None, -10.0, ramp=0.2),),
    ),
    Scenario(
        "sideways-push",
        "A human-like 12 N push along +y from 1.0 s for 1.5 s (0.3 s ramps).",
        wrenches=(_push(1.0, 1.5, 0.0, 12.0, ramp=0.3),),
    ),
    Scenario(
        "push-twice",
        "Two human-like pushes: 15 N along +y at 1.0-2.0 s, 15 N along -z at 3.0-4.0 s.",
        wrenches=(_push(1.0, 1.0, 0.0, 15.0), _push(3.0, 1.0, 0.0, 0.0, -15.0)),
    ),
    Scenario(
        "setup1",
        "Paper setup 1: the operator pushes the converged arm away (20 N along +y and "
        "1 N·m about z, 0.5-3.0 s) and releases it quickly (0.1 s).",
        wrenches=(
            WrenchEvent(start=0.5, duration=2.5, wrench=(0.0, 20.0, 0.0, 0.0, 0.0, 1.0), ramp=0.1),
        ),
    ),
    Scenario(
        "setup2",
        "Paper setup 2: two perturbations during the reaching motion, 15 N along -x at "
        "1.5-2.3 s and 15 N along +z at 3.5-4.3 s.",
        wrenches=(_push(1.5, 0.8, -15.0), _push(3.5, 0.8, 0.0, 0.0, 15.0)),
    ),
    Scenario(
        "setup3",
        "Paper setup 3 (right arm hands over): two perturbations with torque, "
        "10 N along +y with 1 N·m about z at 1.5-2.3 s, 1.2 N·m about x at 3.5-4.3 s.",
        wrenches=(_push(1.5, 0.8, 0.0, 10.0, 0.0, 0.0, 0.0, 1.0), _push(3.5, 0.8, 0, 0, 0, 1.2)),
    ),
    Scenario(
        "motors-off",
        "Motors off at 1.0 s and on again at 1.5 s (references ignored meanwhile).",
        events=(StateEvent(1.0, "motors_off"), StateEvent(1.5, "motors_on")),
    ),
    Scenario(
        "rapid-stop",
        "RAPID stopped at 1.0 s and restarted at 1.5 s (references ignored meanwhile).",
        events=(StateEvent(1.0, "rapid_stop"), StateEvent(1.5, "rapid_start")),
    ),
    Scenario(
        "restart",
        "The session ends at 1.0 s and a new one (seqno 0) starts at sim time 2.0 s.",
        events=(
            StateEvent(1.0, "end_session", time_base="sim"),
            StateEvent(2.0, "start_session", time_base="sim"),
        ),
    ),
)

#: The scenario registry, by name.
SCENARIOS: Mapping[str, Scenario] = types.MappingProxyType({s.name: s for s in _ALL})


def get_scenario(name: str) -> Scenario:
    """Look up a scenario by name.

    Raises:
        ConfigError: Unknown name.
    """
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ConfigError("scenario", name, f"unknown; known: {', '.join(SCENARIOS)}") from None
