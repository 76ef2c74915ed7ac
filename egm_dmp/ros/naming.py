"""ROS 2 topic names, frame ids and the extra's install hint."""

from __future__ import annotations

__all__ = [
    "BASE_FRAME",
    "DIAGNOSTICS",
    "INSTALL_HINT",
    "JOINT_STATES",
    "ROBOT_DESCRIPTION",
    "ArmTopics",
    "events_topic",
]

JOINT_STATES = "/joint_states"
ROBOT_DESCRIPTION = "/robot_description"
DIAGNOSTICS = "/diagnostics"
#: The URDF's root link, the frame of every pose and wrench.
BASE_FRAME = "yumi_base_link"
INSTALL_HINT = "pip install 'egm-dmp[ros]'  (or, in a checkout, pip install -e '.[ros]')"


def events_topic(namespace: str) -> str:
    """``/NS/events``: one JSON object per command answer or mode change."""
    return f"/{namespace.strip('/')}/events"


class ArmTopics:
    """The per-arm topics under ``/NS/ARM``."""

    def __init__(self, namespace: str, arm: str) -> None:
        self.prefix = f"/{namespace.strip('/')}/{arm}"
        self.joint_reference = f"{self.prefix}/joint_reference"
        self.tcp_pose = f"{self.prefix}/tcp_pose"
        self.goal_pose = f"{self.prefix}/goal_pose"
        self.wrench = f"{self.prefix}/wrench"
        self.stop = f"{self.prefix}/stop"
        self.set_goal = f"{self.prefix}/set_goal"
        self.start = f"{self.prefix}/start"
