"""Nodes that attack a team, for `afford faults` and the tests: run beside a team (same
ROS_DOMAIN_ID), `python -m afford_bringup.launch.saboteurs garbage ROBOT_A ROBOT_B ALL
[--per-tick N]` or `... impostor ROBOT [ALL]`.

garbage (node `garbage`): on every /clock tick, N times (default 1), malformed messages
stamped with that tick: a targets cloud one byte short, one (after tick 0) with a target
count that is not the episode's, a NaN and an infinite pose for ROBOT_A, a negative and a
NaN capability for ROBOT_B, and a NaN cmd_vel for ROBOT_A. A team must drop all of it and
play exactly as without it. It subscribes to the world, so `afford team --await garbage`
starts tick 0 only once it is there.

impostor (node `impostor`): answers every /ROBOT/pose with a "stay" command on
/ROBOT/cmd_vel, stamped with its tick: a node that tries to take the robot over. Given
ALL, it also subscribes to the rest of the world (unread), so that `await_subscribers`
can hold tick 0 until it is there.
"""

from __future__ import annotations

import argparse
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


def _hear_the_world(node: Node, robots: list[str], on_clock=None, on_pose: dict | None = None) -> None:
    """Subscribe `node` to /clock, the targets and every robot's pose, what the simulator's
    `await_subscribers` asks of a node before tick 0; topics without a callback are unread."""
    on_pose = on_pose or {}
    node.create_subscription(Clock, topics.CLOCK.path(), on_clock or (lambda msg: None), ros_io.reader_qos(topics.CLOCK))
    node.create_subscription(PointCloud2, topics.TARGETS.path(), lambda msg: None, ros_io.reader_qos(topics.TARGETS))
    for name in robots:
        callback = on_pose.get(name, lambda msg: None)
        node.create_subscription(PoseStamped, topics.POSE.path(name), callback, ros_io.reader_qos(topics.POSE))


class Garbage(Node):
    def __init__(self, pose_robot: str, capability_robot: str, robots: list[str], per_tick: int = 1):
        super().__init__("garbage")
        self.per_tick = per_tick
        self.pub_targets = self.create_publisher(PointCloud2, topics.TARGETS.path(), ros_io.writer_qos(topics.TARGETS))
        self.pub_pose = self.create_publisher(PoseStamped, topics.POSE.path(pose_robot), ros_io.writer_qos(topics.POSE))
        self.pub_cap = self.create_publisher(Float32, topics.CAPABILITY.path(capability_robot), ros_io.writer_qos(topics.CAPABILITY))
        self.pub_cmd = self.create_publisher(TwistStamped, topics.CMD_VEL.path(pose_robot), ros_io.writer_qos(topics.CMD_VEL))
        _hear_the_world(self, robots, on_clock=self.on_clock)
        self.sent = 0

    def on_clock(self, msg: Clock) -> None:
        tick = messages.stamp_tick(msg.clock)
        for _ in range(self.per_tick):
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


class Impostor(Node):
    def __init__(self, robot: str, robots: list[str] = ()):
        super().__init__("impostor")
        self.pub = self.create_publisher(TwistStamped, topics.CMD_VEL.path(robot), ros_io.writer_qos(topics.CMD_VEL))
        if robots:  # awaitable: the whole world, its victim's pose answered
            _hear_the_world(self, sorted(set(robots) | {robot}), on_pose={robot: self.on_pose})
        else:
            self.create_subscription(PoseStamped, topics.POSE.path(robot), self.on_pose, ros_io.reader_qos(topics.POSE))
        self.sent = 0

    def on_pose(self, msg: PoseStamped) -> None:
        tick, _, _ = messages.read_pose(msg)
        self.pub.publish(messages.make_command(tick, 0.0, 0.0))
        self.sent += 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m afford_bringup.launch.saboteurs")
    kinds = ap.add_subparsers(dest="kind", required=True)
    g = kinds.add_parser("garbage")
    g.add_argument("pose_robot")
    g.add_argument("capability_robot")
    g.add_argument("robots", help="every robot, comma separated")
    g.add_argument("--per-tick", type=int, default=1)
    i = kinds.add_parser("impostor")
    i.add_argument("robot")
    i.add_argument("robots", nargs="?", default="", help="every robot, comma separated (to be awaited)")
    args = ap.parse_args(argv)
    rclpy.init(args=None)
    garbage = args.kind == "garbage"
    everyone = [n for n in args.robots.split(",") if n]
    node = Garbage(args.pose_robot, args.capability_robot, everyone, args.per_tick) if garbage else Impostor(args.robot, everyone)
    try:
        ros_io.spin_until([node], lambda: False)
    except KeyboardInterrupt:
        pass
    finally:
        print(f"{args.kind}: answered {node.sent} ticks", flush=True)
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
