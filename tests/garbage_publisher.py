"""A node that answers every /clock tick with malformed messages on the team's topics.

Run beside a team (same ROS_DOMAIN_ID): `python tests/garbage_publisher.py robot_0 robot_2
robot_0,robot_1,...` (all robot names), with `afford team CONFIG --await garbage`.
On each tick it publishes, stamped with that tick: a targets cloud whose data is one byte
short, one (after tick 0) with a target count that is not the episode's, a NaN and an infinite pose for
the first robot, a negative and a NaN capability for the second, and a NaN cmd_vel for the
first. A team must drop all of it and play exactly as without it.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped, TwistStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32

from sim_node import messages, ros_io, topics


class Garbage(Node):
    def __init__(self, pose_robot: str, capability_robot: str, robots: list[str]):
        super().__init__("garbage")
        self.pub_targets = self.create_publisher(PointCloud2, "/world/targets", ros_io.writer_qos(topics.TARGETS))
        self.pub_pose = self.create_publisher(PoseStamped, f"/{pose_robot}/pose", ros_io.writer_qos(topics.POSE))
        self.pub_cap = self.create_publisher(Float32, f"/{capability_robot}/capability", ros_io.writer_qos(topics.CAPABILITY))
        self.pub_cmd = self.create_publisher(TwistStamped, f"/{pose_robot}/cmd_vel", ros_io.writer_qos(topics.CMD_VEL))
        self.create_subscription(Clock, "/clock", self.on_clock, ros_io.writer_qos(topics.CLOCK))
        # Listening to the world too, so `afford team --await garbage` starts tick 0 only
        # once this node has been discovered.
        self.create_subscription(PointCloud2, "/world/targets", lambda msg: None, ros_io.writer_qos(topics.TARGETS))
        for name in robots:
            self.create_subscription(PoseStamped, f"/{name}/pose", lambda msg: None, ros_io.writer_qos(topics.POSE))
        self.sent = 0

    def on_clock(self, msg: Clock) -> None:
        tick = messages.stamp_tick(msg.clock)
        short = messages.targets_to_cloud(tick, np.zeros((3, 2)), np.full(3, 0.5), np.zeros(3), np.full(3, -1.0))
        short.data = bytes(short.data)[:-1]
        self.pub_targets.publish(short)
        if tick > 0:  # at tick 0 a new episode may bring any targets
            other = messages.targets_to_cloud(tick, np.zeros((1, 2)), np.full(1, 0.5), np.zeros(1), np.full(1, -1.0))
            self.pub_targets.publish(other)
        for bad in (math.nan, math.inf):
            self.pub_pose.publish(messages.make_pose(tick, bad, 0.0))
        for bad in (-1.0, math.nan):
            self.pub_cap.publish(Float32(data=bad))
        self.pub_cmd.publish(messages.make_command(tick, math.nan, 0.0))
        self.sent += 1


def main() -> int:
    rclpy.init(args=None)
    node = Garbage(sys.argv[1], sys.argv[2], sys.argv[3].split(","))
    try:
        ros_io.spin_until([node], lambda: False)
    except KeyboardInterrupt:
        pass
    finally:
        print(f"garbage: answered {node.sent} ticks", flush=True)
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
