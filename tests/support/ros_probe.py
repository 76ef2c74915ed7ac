"""A ROS 2 node in a process of its own, for the bridge's end-to-end test.

``python tests/support/ros_probe.py OUT.json NS`` subscribes to the bridge's topics,
then commands the right arm through ROS only (start, a moved goal, stop, three bad
commands), and writes everything it saw to OUT.json. It exits by itself."""

from __future__ import annotations

import json
import math
import sys
import time
from typing import Any

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger


def main() -> int:
    out, ns = sys.argv[1], sys.argv[2]
    rclpy.init()
    node = rclpy.create_node("egm_dmp_probe")
    seen: dict[str, list[Any]] = {"joint_states": [], "events": [], "goal_pose": [], "urdf": []}
    reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)  # fmt: skip

    def on_js(m: JointState) -> None:
        t = m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
        seen["joint_states"].append([time.monotonic(), t, list(m.name), list(m.position)])

    latest_goal: list[PoseStamped] = []

    def on_goal(m: PoseStamped) -> None:
        latest_goal[:] = [m]
        p = m.pose.position
        seen["goal_pose"].append([time.monotonic(), p.x, p.y, p.z])

    node.create_subscription(JointState, "/joint_states", on_js, qos_profile_sensor_data)
    node.create_subscription(PoseStamped, f"/{ns}/right/goal_pose", on_goal,
                             qos_profile_sensor_data)  # fmt: skip
    node.create_subscription(String, "/robot_description",
                             lambda m: seen["urdf"].append(m.data), latched)  # fmt: skip
    node.create_subscription(String, f"/{ns}/events",
                             lambda m: seen["events"].append([time.monotonic(), m.data]),
                             reliable)  # fmt: skip
    start = node.create_publisher(String, f"/{ns}/right/start", reliable)
    set_goal = node.create_publisher(PoseStamped, f"/{ns}/right/set_goal", reliable)
    stop = node.create_client(Trigger, f"/{ns}/right/stop")

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.01)

    def wait_subscribers(pub: Any) -> None:
        end = time.monotonic() + 10.0
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            spin(0.05)

    marks: dict[str, float] = {}
    end = time.monotonic() + 30.0
    while not seen["joint_states"] and time.monotonic() < end:
        spin(0.05)
    marks["first"] = time.monotonic()
    spin(4.0)  # holding: the joint states whose values and rate are checked
    marks["hold_end"] = time.monotonic()
    wait_subscribers(start)
    wait_subscribers(set_goal)
    start.publish(String(data="reach"))
    marks["start"] = time.monotonic()
    spin(0.6)
    # Take the goal the DMP runs to, and move it 3 cm in y (orientation unchanged).
    last = seen["goal_pose"][-1] if seen["goal_pose"] else None
    moved = [last[1], last[2] + 0.03, last[3]] if last else [0.0, 0.0, 0.0]
    m = PoseStamped()
    m.header.frame_id = "yumi_base_link"
    m.pose.position.x, m.pose.position.y, m.pose.position.z = moved
    if latest_goal:
        m.pose.orientation = latest_goal[0].pose.orientation
    set_goal.publish(m)
    marks["goal"] = time.monotonic()
    seen["moved_goal"] = moved
    spin(0.8)
    stop.wait_for_service(timeout_sec=5.0)
    future = stop.call_async(Trigger.Request())
    rclpy.spin_until_future_complete(node, future, timeout_sec=5.0)
    r = future.result()
    seen["stop"] = [bool(r.success), r.message] if r is not None else None
    marks["stop"] = time.monotonic()
    spin(1.5)
    marks["bad"] = time.monotonic()
    start.publish(String(data="no-such-movement"))
    bad = PoseStamped()
    bad.header.frame_id = "yumi_base_link"
    bad.pose.position.x, bad.pose.position.y, bad.pose.position.z = 0.4, math.nan, 0.3
    bad.pose.orientation.w = 1.0
    set_goal.publish(bad)
    world = PoseStamped()
    world.header.frame_id = "world"
    world.pose.position.x, world.pose.position.y, world.pose.position.z = moved
    world.pose.orientation.w = 1.0
    set_goal.publish(world)
    spin(1.5)
    node.destroy_node()
    rclpy.shutdown()
    marks["left"] = time.monotonic()
    seen["marks"] = marks  # type: ignore[assignment]
    with open(out, "w", encoding="utf-8") as f:
        json.dump(seen, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
